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


def test_recorded_bundles_are_each_ticks_bundles_in_robot_order():
    """tools.inprocess.record_bundles (what bench's free host replays): one list per tick, every
    robot's bundle in id order, each closed by that tick's CLOCK_TICK."""
    from bus import messages as m
    from bus.frames import unpack
    from tools.inprocess import record_bundles
    ticks = record_bundles(load_scenario("polygon", ["run.robots=4"], {"run.duration_s": 1.0}))
    assert len(ticks) == 10
    for k, bundles in enumerate(ticks):
        assert [rid for rid, _ in bundles] == [0, 1, 2, 3]
        for _rid, bundle in bundles:
            _node, last = m.decode(*unpack(bundle)[-1])
            assert isinstance(last, m.ClockTick) and last.tick == k
