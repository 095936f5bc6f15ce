"""Robots that crash, reboot and hang come back: real processes killed (SIGKILL), stopped
(SIGSTOP) and resumed, started again; the host admits them again. Lockstep runs stay
bit-deterministic through all of it."""
import json
import math
import os
import signal
import subprocess
import sys
import threading

import pytest

from conftest import pid_alive, wait_until
from hostsim.processes import Action, RestartPolicy, scheduled_actions
from tools.scenario import ScenarioError, load_scenario

REBOOT_3 = 'faults.events=[{kind="reboot", at_s=10.0, down_s=5.0, robots=[3]}]'
HANG_3 = 'faults.events=[{kind="hang", at_s=10.0, until_s=13.0, robots=[3]}]'


def events(out) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_a_rebooted_robot_rejoins_and_the_octagon_reforms_the_same_twice(run, tmp_path):
    """The issue's acceptance: polygon (8 robots), robot 3 rebooted at 10 s for 5 s."""
    a = run("polygon", REBOOT_3, out=tmp_path / "a")
    b = run("polygon", REBOOT_3, out=tmp_path / "b")
    m = a.metrics
    assert m["shape_error_final"] < 0.05 and m["collisions"] == 0
    assert m["trajectory_sha256"] == b.metrics["trajectory_sha256"]
    plain = run("polygon", out=tmp_path / "plain").metrics
    assert m["trajectory_sha256"] != plain["trajectory_sha256"]          # the reboot did something
    assert m["robots_died"] == [{"robot": 3, "t_s": 10.0, "cause": "reboot"}]
    assert m["robots_rejoined"] == [{"robot": 3, "t_s": 15.0}]
    assert m["downtime_s"][3] == pytest.approx(5.0) and sum(m["downtime_s"]) == pytest.approx(5.0)
    assert m["robots_failed"] == [] and m["deadline_misses"] == 0
    from tools.results import outages
    assert outages(a.result) == [(3, 10.0, 15.0, "reboot")]          # plot.png's band and square
    assert [(e["event"], e["t_s"]) for e in events(a.out_dir) if e.get("robot") == 3] == [
        ("kill", 10.0), ("down", 10.0), ("start", 15.0), ("up", 15.0)]
    # two processes were robot 3: the first killed, the second ran from 15 s to the end
    mine = [r for r in a.robots if r.robot_id == 3]
    assert [r.returncode for r in mine] == [-signal.SIGKILL, 0]
    log = (a.out_dir / "logs" / "robot_3.log").read_text()
    assert log.count("robot 3: app rf-polygon") == 2 and "ticks=450 " in log     # 45 s from scratch


@pytest.mark.slow
def test_a_hung_robot_resumes_where_it_was_deterministically(run, tmp_path):
    a = run("polygon", HANG_3, out=tmp_path / "a")
    b = run("polygon", HANG_3, out=tmp_path / "b")
    assert a.metrics["trajectory_sha256"] == b.metrics["trajectory_sha256"]
    m = a.metrics
    assert m["robots_died"] == [{"robot": 3, "t_s": 10.0, "cause": "hang"}]
    assert m["robots_rejoined"] == [{"robot": 3, "t_s": 13.0}]
    assert m["shape_error_final"] < 0.05 and m["collisions"] == 0 and m["deadline_misses"] == 0
    mine = [r for r in a.robots if r.robot_id == 3]
    assert [r.returncode for r in mine] == [0]                   # one process throughout
    log = (a.out_dir / "logs" / "robot_3.log").read_text()
    assert "ticks=570 " in log                                   # 600 ticks but the 30 it was stopped


@pytest.mark.slow
def test_reboot_and_hang_on_can_too(run, tmp_path):
    both = 'faults.events=[{kind="reboot", at_s=10.0, down_s=5.0, robots=[3]}, ' \
           '{kind="hang", at_s=20.0, until_s=23.0, robots=[5]}]'
    can = run("polygon", both, "run.bus=can", "run.duration_s=30", out=tmp_path / "can").metrics
    zen = run("polygon", both, "run.duration_s=30", out=tmp_path / "zenoh").metrics
    assert can["trajectory_sha256"] == zen["trajectory_sha256"]
    assert [d["cause"] for d in can["robots_died"]] == ["reboot", "hang"]
    assert [r["robot"] for r in can["robots_rejoined"]] == [3, 5]


@pytest.mark.slow
def test_a_hang_in_real_time_the_robot_is_back_in_the_formation_by_the_end(run, tmp_path):
    """Stopped for 3 s of wall time: its 1 s lease runs out, the host drops it; resumed, its
    zenoh session reconnects by itself, the host admits it again, it rejoins the octagon."""
    o = run("polygon", 'faults.events=[{kind="hang", at_s=4.0, until_s=7.0, robots=[3]}]',
            clock="realtime", duration_s=35.0, out=tmp_path / "rt")
    m = o.metrics
    assert [(d["robot"], d["cause"]) for d in m["robots_died"]] == [(3, "hang")]
    back = [r for r in m["robots_rejoined"] if r["robot"] == 3]
    assert back and 7.0 <= back[0]["t_s"] < 11.0
    assert m["shape_error_final"] < 0.05
    assert m["realtime"]["robot_overruns_injected"] >= 20      # the ticks it slept through, set apart
    assert m["robots_failed"] == []


def test_a_crashed_robot_is_restarted_on_failure(run, tmp_path):
    """run.restart = on-failure: a robot process killed from outside (no goodbye) is started
    again after the back-off, and rejoins; its first process is reported as failed."""
    def kill_robot_3(robots):
        r = next(r for r in robots if r.robot_id == 3)
        os.kill(r.proc.pid, signal.SIGKILL)
    from tools.launcher import run_scenario
    sc = load_scenario("polygon", ["run.restart=on-failure", "run.restart_backoff_s=2.0", "run.duration_s=40"])
    o = run_scenario(sc, tmp_path / "o", on_joined=kill_robot_3, log=lambda s: None)
    m = o.metrics
    assert [(d["robot"], d["cause"]) for d in m["robots_died"]] == [(3, "lost")]
    (died,) = m["robots_died"]
    (back,) = m["robots_rejoined"]
    assert back["robot"] == 3 and back["t_s"] == pytest.approx(died["t_s"] + 2.0)
    assert m["robots_failed"] == [{"robot": 3, "returncode": -signal.SIGKILL}]
    assert m["shape_error_final"] < 0.05
    kinds = [e["event"] for e in events(o.out_dir) if e.get("robot") == 3]
    assert kinds == ["down", "exit", "start", "up"]


def test_restart_limit_zero_leaves_it_down(run, tmp_path):
    def kill_robot_3(robots):
        os.kill(next(r for r in robots if r.robot_id == 3).proc.pid, signal.SIGKILL)
    from tools.launcher import run_scenario
    sc = load_scenario("polygon", ["run.restart=on-failure", "run.restart_limit=0", "run.duration_s=10"])
    o = run_scenario(sc, tmp_path / "o", on_joined=kill_robot_3, log=lambda s: None)
    assert o.metrics["robots_rejoined"] == [] and len(o.metrics["robots_died"]) == 1
    assert o.metrics["downtime_s"][3] > 9.0


def test_a_robot_started_by_hand_after_a_crash_is_admitted_again(tmp_path):
    """kill -9 of robot 3, then its firmware started by hand (as under a debugger) with the
    command the launcher prints: the host takes it back into the run."""
    from tools.launcher import firmware_command, run_scenario
    sc = load_scenario("polygon", ["run.duration_s=40"])
    started = []

    def crash_and_restart(robots):
        r = next(r for r in robots if r.robot_id == 3)
        first = r.log_path.read_text().splitlines()[0]          # "... via tcp/127.0.0.1:P, run RID"
        endpoint, run_id = first.split(" via ")[1].split(", run ")
        os.kill(r.proc.pid, signal.SIGKILL)
        assert wait_until(lambda: r.proc.poll() is not None, 10)
        cmd = firmware_command(sc, 3, run_id.strip(), endpoint, managed=False, credentials=r.credentials)
        started.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    try:
        o = run_scenario(sc, tmp_path / "o", on_joined=crash_and_restart, log=lambda s: None)
        assert started[0].wait(30) == 0                          # it heard the end of the run
    finally:
        for p in started:
            p.kill()
    m = o.metrics
    assert [r["robot"] for r in m["robots_rejoined"]] == [3]
    assert m["robots_died"][0]["cause"] == "lost" and m["shape_error_final"] < 0.05


def test_schedule_of_process_actions():
    evs = [{"kind": "hang", "at_s": 2.0, "until_s": 4.0, "robots": [1]},
           {"kind": "reboot", "at_s": 2.0, "down_s": 1.5},
           {"kind": "motor", "mode": "dead", "at_s": 0.0}]
    acts = scheduled_actions(evs, 2)
    assert [(a.t_s, a.what, a.robot) for a in acts] == [
        (2.0, "stop", 1), (2.0, "kill", 0), (2.0, "kill", 1), (3.5, "start", 0), (3.5, "start", 1),
        (4.0, "resume", 1)]
    assert all(isinstance(a, Action) for a in acts)
    p = RestartPolicy("on-failure", backoff_s=0.5, limit=3)
    assert [p.delay_s(k) for k in range(4)] == [0.5, 1.0, 2.0, None]
    assert RestartPolicy().delay_s(0) is None


@pytest.mark.parametrize("event, message", [
    ('{kind="reboot", at_s=1.0}', "down_s is required"),
    ('{kind="reboot", at_s=1.0, down_s=1.0, until_s=3.0}', "it has no until_s"),
    ('{kind="hang", at_s=1.0}', "until_s is required"),
    ('{kind="hang", at_s=1.0, until_s=2.0, robots=[9]}', "robot ids 0..7"),
])
def test_bad_process_events_are_refused_at_load(event, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario("polygon", [f"faults.events=[{event}]"])


def test_bad_restart_values_are_refused_at_load():
    with pytest.raises(ScenarioError, match="run.restart"):
        load_scenario("polygon", ["run.restart=always"])


@pytest.mark.slow
def test_chaos_run_checks_hold_and_a_damaged_folder_is_caught(tmp_path):
    """``shoal chaos``: 120 s of polygon under seeded kills, hangs, reboots and partitions; the
    results folder is complete and consistent, nothing is left running, the exit status is 0.
    Then the same checks on a copy with an event removed and a pose corrupted must fail."""
    import shutil
    import numpy as np
    from tools.chaos import chaos_plan, chaos_scenario, check_results, verify
    from tools.cli import run_exit_status
    from tools.launcher import run_scenario
    assert chaos_plan(8, 120.0, 1) == chaos_plan(8, 120.0, 1) != chaos_plan(8, 120.0, 2)
    sc, plan = chaos_scenario(load_scenario("polygon", ["run.duration_s=120"]))
    assert {ev["kind"] for ev in plan} == {"kill", "hang", "reboot", "partition"}
    o = run_scenario(sc, tmp_path / "o", log=lambda s: None)
    status = run_exit_status(o)
    assert status == 0
    assert verify(o, sc, plan, status) == []
    assert len(o.metrics["robots_rejoined"]) == len(o.metrics["robots_died"]) >= 4
    assert o.metrics["shape_error_final"] < 0.05 and o.metrics["collisions"] == 0
    bad = tmp_path / "bad"
    shutil.copytree(o.out_dir, bad)
    lines = (bad / "events.jsonl").read_text().splitlines()
    (bad / "events.jsonl").write_text("\n".join(l for l in lines if '"event": "stop"' not in l) + "\n")
    traj = dict(np.load(bad / "trajectory.npz"))
    traj["poses"][7, 2, 0] = np.nan
    np.savez(bad / "trajectory.npz", **traj)
    problems = check_results(bad, plan, 8, 1200, True)
    assert any("non-finite" in p for p in problems)
    assert any("lacks the hang" in p for p in problems)
    assert any("trajectory_sha256" in p for p in problems)
