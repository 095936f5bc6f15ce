"""Every built-in scenario's first seconds, in the in-process lockstep, give the trajectory hash
recorded in tools/golden_hashes.json: a change meant to alter trajectories updates that file
(``python -m tools.golden --update``) in the same commit and says so; nothing else may move it."""
import pytest

from tools import golden
from tools.scenario import builtin_scenarios


@pytest.mark.parametrize("name", builtin_scenarios())
def test_builtin_scenario_keeps_its_golden_trajectory(name):
    assert golden.scenario_hash(name, golden.SHORT_S) == golden.load()[name]["short"]


def test_every_builtin_scenario_has_a_golden_hash():
    assert set(golden.load()) == set(builtin_scenarios())
