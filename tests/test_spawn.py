"""Robots forked from the spawner: real OS processes with their own pid and name, whose exits
(by themselves, by a signal) reach the launcher, and which die with the spawner."""
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import pid_alive, wait_until
from tools.spawn import Spawner, SpawnError


def test_a_robot_that_fails_reports_its_exit_code_and_output(tmp_path):
    sp = Spawner()
    try:
        proc = sp.spawn(4, ["--robot-id", "4", "--run-id", "x", "--n-robots", "5", "--app", "no-such-app"],
                        tmp_path / "r4.log")
        assert proc.wait(30) == 2          # bad input: the firmware's command line
        assert "unknown app 'no-such-app'" in (tmp_path / "r4.log").read_text()
    finally:
        sp.close()


@pytest.fixture
def router():
    """A real zenoh router for robots to connect to (no host on it: they wait for one)."""
    from bus.zenoh_bus import ZenohBus
    from tools.launcher import free_tcp_endpoint
    endpoint = free_tcp_endpoint()
    with ZenohBus("x", mode="router", endpoint=endpoint):
        yield endpoint


def test_a_killed_robot_is_reported_killed_and_its_name_is_robotK(tmp_path, router):
    sp = Spawner()
    try:
        # no host answers: the firmware waits for one (HOST_JOIN_TIMEOUT_S), long enough to look at it
        proc = sp.spawn(7, ["--robot-id", "7", "--run-id", "x", "--n-robots", "8", "--connect", router],
                        tmp_path / "r7.log")
        assert wait_until(lambda: open(f"/proc/{proc.pid}/comm").read().strip() == "robot7", 10)
        assert proc.poll() is None
        proc.kill()
        assert proc.wait(10) == -signal.SIGKILL and not pid_alive(proc.pid)
        proc.kill()                                   # a dead robot's pid is never signalled again
    finally:
        sp.close()


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_robots_run_under_the_clocks_scheduling(tmp_path, router, clock):
    """Lockstep robots: the host's nice and SCHED_BATCH (woken by a bundle, they do not preempt
    the host); real-time robots: nice 19 below the host, normal policy (tools.launcher.robot_priority)."""
    from tools.launcher import ROBOT_NICE, robot_priority
    nice, batch = robot_priority(clock)
    sp = Spawner()
    try:
        proc = sp.spawn(3, ["--robot-id", "3", "--run-id", "x", "--n-robots", "4", "--connect", router],
                        tmp_path / "r3.log", nice, batch=batch)
        assert wait_until(lambda: open(f"/proc/{proc.pid}/comm").read().strip() == "robot3", 10)
        policy, niceness = os.sched_getscheduler(proc.pid), os.getpriority(os.PRIO_PROCESS, proc.pid)
        if clock == "lockstep":
            assert (policy, niceness) == (os.SCHED_BATCH, os.getpriority(os.PRIO_PROCESS, 0))
        else:
            assert policy == os.SCHED_OTHER and niceness == min(19, os.getpriority(os.PRIO_PROCESS, 0) + ROBOT_NICE)
        proc.kill()
        proc.wait(10)
    finally:
        sp.close()


def test_robots_die_with_the_spawner(tmp_path, router):
    sp = Spawner()
    proc = sp.spawn(1, ["--robot-id", "1", "--run-id", "x", "--n-robots", "2", "--connect", router],
                    tmp_path / "r1.log")
    assert wait_until(lambda: pid_alive(proc.pid), 10)
    sp.proc.kill()                                    # SIGKILL: no chance to clean up
    assert wait_until(lambda: not pid_alive(proc.pid), 10)
    assert proc.wait(5) is not None
    with pytest.raises(SpawnError):
        sp.spawn(2, ["--robot-id", "2", "--run-id", "x", "--n-robots", "3"], tmp_path / "r2.log", timeout_s=5)
    sp.close()


def test_the_spawner_survives_a_bad_request():
    p = subprocess.Popen([sys.executable, "-m", "firmware_py.spawner"], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    out, _ = p.communicate(b"not json\n{\"argv\": []}\n", timeout=30)
    assert p.returncode == 0 and out.count(b"bad request") == 2


def test_sigterm_stops_a_robot_blocked_waiting_for_its_next_bundle(tmp_path, router):
    """A robot whose host said hello and then went quiet sits in the bus's native recv; SIGTERM
    must still stop it (a Python signal handler alone would wait for a message that never comes)."""
    from bus import topics
    from bus.zenoh_bus import ZenohBus
    with ZenohBus("x", mode="client", endpoint=router) as host:
        host.declare_token(topics.HOST_ALIVE)
        seen = []
        host.watch_tokens(topics.robot_alive(2), lambda _t, alive: seen.append(alive))
        p = subprocess.Popen([sys.executable, "-m", "firmware_py", "--robot-id", "2", "--run-id", "x",
                              "--n-robots", "3", "--connect", router], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
        try:
            assert wait_until(lambda: True in seen, 30), "the robot never joined"
            time.sleep(0.3)                     # let it reach its recv (nothing will arrive)
            p.send_signal(signal.SIGTERM)
            out, _ = p.communicate(timeout=10)
        finally:
            p.kill()
        assert p.returncode == 0, out
        assert "SIGTERM" in out, out
