"""The in-process lockstep (tools.inprocess: the same simulator, runtimes and host loop, no
transport) is the reference the real multi-process run must reproduce bit for bit."""
import pytest

from tools.inprocess import run_inprocess
from tools.metrics import trajectory_sha256
from tools.scenario import load_scenario


@pytest.mark.parametrize("name,robots,duration_s", [("polygon", 5, 8.0), ("fish-maintenance", 12, 4.0),
                                                    ("ap-vs-rf-moving", None, 4.0)])
def test_processes_over_zenoh_reproduce_the_in_process_lockstep(run, name, robots, duration_s):
    cli = {"run.duration_s": duration_s, **({"run.robots": robots} if robots else {})}
    result, _sim, _tr = run_inprocess(load_scenario(name, [], cli))
    multi = run(name, duration_s=duration_s, **({"robots": robots} if robots else {})).metrics
    assert multi["deadline_misses"] == 0
    assert trajectory_sha256(result.t, result.poses) == multi["trajectory_sha256"]


def test_the_in_process_runner_is_lockstep_only():
    with pytest.raises(ValueError, match="lockstep"):
        run_inprocess(load_scenario("polygon", [], {"run.clock": "realtime"}))
