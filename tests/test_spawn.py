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
        assert proc.wait(30) == 1
        assert "unknown app 'no-such-app'" in (tmp_path / "r4.log").read_text()
    finally:
        sp.close()


def test_a_killed_robot_is_reported_killed_and_its_name_is_robotK(tmp_path):
    sp = Spawner()
    try:
        # no host answers: the firmware waits for one (HOST_JOIN_TIMEOUT_S), long enough to look at it
        proc = sp.spawn(7, ["--robot-id", "7", "--run-id", "x", "--n-robots", "8", "--connect", "tcp/127.0.0.1:9"],
                        tmp_path / "r7.log")
        assert wait_until(lambda: open(f"/proc/{proc.pid}/comm").read().strip() == "robot7", 10)
        assert proc.poll() is None
        proc.kill()
        assert proc.wait(10) == -signal.SIGKILL and not pid_alive(proc.pid)
        proc.kill()                                   # a dead robot's pid is never signalled again
    finally:
        sp.close()


def test_robots_die_with_the_spawner(tmp_path):
    sp = Spawner()
    proc = sp.spawn(1, ["--robot-id", "1", "--run-id", "x", "--n-robots", "2", "--connect", "tcp/127.0.0.1:9"],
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
