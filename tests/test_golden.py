"""Every built-in scenario's first seconds, in the in-process lockstep, give the trajectory hash
and the counters' hash recorded in tools/golden_hashes.json: a change meant to alter trajectories updates that file
(``python -m tools.golden --update``) in the same commit and says so; nothing else may move it."""
import pytest

from tools import golden
from tools.scenario import builtin_scenarios


@pytest.mark.parametrize("name", builtin_scenarios())
def test_builtin_scenario_keeps_its_golden_trajectory_and_counters(name):
    trajectory, state = golden.scenario_hashes(name, golden.SHORT_S)
    entry = golden.load()[name]
    assert trajectory == entry["short"]
    assert state == entry["short_state"]          # radio, links, collisions, motors: unchanged too


def test_every_builtin_scenario_has_a_golden_hash():
    assert set(golden.load()) == set(builtin_scenarios())
