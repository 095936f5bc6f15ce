"""Real time: robots run on the host's sensor bundles and count the ticks they skip; a run that
could not keep the wall clock says so (summary, metrics.json, exit status 3). The "could not"
case is made certain with an injected host stall, not by hoping the machine is slow."""
import json
import random
import subprocess
import sys
import threading
from types import SimpleNamespace

import numpy as np

from bus import messages as m
from bus import topics
from bus.frames import pack, unpack
from bus.local import LocalBus, LocalHub
from bus.robot_link import END_OF_RUN_BUNDLE, BundleLink
from conftest import wait_until
from firmware_py.app import App, Command, Geometry
from firmware_py.runtime import Runtime
from hostsim.host import RealtimeStats
from tools.results import MAX_OVERRUN_FRACTION, realtime_line, realtime_report

STALL = """
name = "stall"
[run]
robots = 3
duration_s = 4.0
clock = "realtime"
[start]
mode = "random"
area = [-1.0, -1.0, 1.0, 1.0]
min_separation_m = 0.6
[app]
name = "rf-polygon"
[[faults.events]]
kind = "host"
mode = "stall"
at_s = 1.0
until_s = 2.0
stall_ms = 150
"""


def test_a_stalled_real_time_run_says_so_and_exits_3(tmp_path):
    sc = tmp_path / "stall.toml"
    sc.write_text(STALL)
    p = subprocess.run([sys.executable, "-m", "tools.cli", "run", str(sc), "--quiet", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stdout + p.stderr
    assert "NOT KEPT" in p.stdout
    rt = json.loads((tmp_path / "o" / "metrics.json").read_text())["realtime"]
    # 10 ticks lose 150 ms each: 1.5 s against a tolerance of 0.1 s and a slip threshold of 0.5 s
    assert not rt["kept"] and rt["lag_max_s"] > 0.5 and rt["lag_events"] >= 1 and rt["behind_s"] > 0.3


def test_a_stall_in_lockstep_costs_wall_time_only(run):
    a = run("polygon", robots=3, duration_s=3.0).metrics
    b = run("polygon", "faults.events=[{kind = \"host\", mode = \"stall\", at_s = 1.0, until_s = 1.5, stall_ms = 50}]",
            robots=3, duration_s=3.0).metrics
    assert a["trajectory_sha256"] == b["trajectory_sha256"] and b["realtime"] is None


def result(lag_max=0.02, events=0, overruns=(0, 0), ticks=1000):
    return SimpleNamespace(realtime=RealtimeStats(0.1, lag_max, 0.0, 0.0), ticks=ticks, joined=[0, 1],
                           robot_overruns=np.array(overruns), host_lag_events=events)


def test_realtime_verdict():
    assert realtime_report(SimpleNamespace(realtime=None), 2) is None          # lockstep
    assert realtime_report(result(), 2)["kept"]
    assert not realtime_report(result(lag_max=0.2), 2)["kept"]                  # beyond the tolerance
    assert not realtime_report(result(events=1), 2)["kept"]                     # slipped its clock
    limit = int(MAX_OVERRUN_FRACTION * 2000)
    assert realtime_report(result(overruns=(limit, 0)), 2)["kept"]
    bad = realtime_report(result(overruns=(limit, 1)), 2)
    assert not bad["kept"] and bad["robot_overruns"] == limit + 1 and bad["robot_ticks"] == 2000
    assert "NOT KEPT" in realtime_line(bad) and "kept" in realtime_line(realtime_report(result(), 2))


def test_realtime_stats_measure_lag_and_time_behind():
    rt = RealtimeStats(tolerance_s=0.1)
    for behind in (0.01, 0.05, 0.2, 0.3, 0.05):
        rt.observe(behind, 0.01)
    assert rt.lag_max_s == 0.3 and abs(rt.behind_s - 0.02) < 1e-12


class Echo(App):
    name = "test-echo"

    def step(self, obs):
        return Command(0.0, 0.0)


def tick(k):
    return pack([m.encode(m.ClockTick(k, 100 * k))])


def test_realtime_robot_steps_on_each_bundle_with_the_hosts_time_and_counts_skipped_ticks():
    hub = LocalHub()
    host, robot_bus = LocalBus("t", hub), LocalBus("t", hub)
    answers = host.subscribe(topics.robot_tx(0))
    host.declare_token(topics.HOST_ALIVE)
    rt = Runtime(0, BundleLink(robot_bus, 0), Echo(0, 1, {}, Geometry(), random.Random(1)), Geometry(),
                 clock="realtime", rate_hz=10)
    th = threading.Thread(target=rt.run)
    th.start()
    try:
        assert wait_until(lambda: rt.link.rx is not None, 5)
        done = []
        for k in (0, 1, 4):                  # the robot never saw ticks 2 and 3
            host.publish(topics.robot_rx(0), tick(k))
            frames = unpack(answers.recv(5)[1])
            done.append(m.decode(*frames[-1])[1])
        assert [d.tick for d in done] == [0, 1, 4]
        assert [d.overruns for d in done] == [0, 0, 2]
        assert rt.obs.t_s == 0.4                            # the host's time, from CLOCK_TICK
    finally:
        host.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
        th.join(5)
    assert not th.is_alive() and rt.stop_reason == "end of run"


def test_observers_see_each_ticks_readings(run):
    seen = []
    from tools.launcher import run_scenario
    from tools.scenario import load_scenario
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        run_scenario(load_scenario("polygon", [], {"run.robots": 3, "run.duration_s": 1.0}), Path(d), log=lambda s: None,
                     on_tick=lambda k, sim: seen.append((k, sim.last.tick, sim.last.rab_counts.tolist(),
                                                         sim.last.proximity_m.shape, len(sim.last.radio))))
    assert [s[0] for s in seen] == list(range(10)) and all(s[0] == s[1] for s in seen)
    assert seen[0][2] == [2, 2, 2] and seen[0][3] == (3, 8) and seen[0][4] == 3


def test_robots_run_below_the_host_in_real_time_only():
    """The simulator stands in for physics: on a loaded machine a real-time robot overruns, the
    world does not lag. In lockstep the host waits for the robots anyway."""
    import os
    import tempfile
    from pathlib import Path
    from tools.launcher import ROBOT_NICE, run_scenario
    from tools.scenario import load_scenario
    seen = {}
    for clock in ("realtime", "lockstep"):
        with tempfile.TemporaryDirectory() as d:
            run_scenario(load_scenario("polygon", [], {"run.robots": 2, "run.duration_s": 0.5, "run.clock": clock}),
                         Path(d), log=lambda s: None, on_joined=lambda robots: seen.__setitem__(
                             clock, [os.getpriority(os.PRIO_PROCESS, r.proc.pid) for r in robots]))
    assert seen["realtime"] == [ROBOT_NICE] * 2
    assert seen["lockstep"] == [os.getpriority(os.PRIO_PROCESS, 0)] * 2
