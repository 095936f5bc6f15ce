"""Nobody else on the bus (docs/security.md): a run's zenoh router admits only its robots, each
with its own credentials, and lets each publish and subscribe only its own keys. Real processes
attack a real router, and a real lockstep run with two intruders at it keeps its trajectory."""
import json
import os
import secrets
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bus import topics, zenoh_auth
from bus.zenoh_auth import Credentials, RunAuth
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint

INTRUDER = str(Path(__file__).with_name("intruder.py"))
ROOT = Path(__file__).resolve().parents[1]


def intruder(endpoint, run_id, *args, **kw):
    return subprocess.Popen([sys.executable, INTRUDER, endpoint, run_id, *args], cwd=ROOT, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def subscribed(bus, topic: str) -> bool:
    """Wait until the router knows of a subscriber to ``topic`` (zenoh's matching status of a
    publisher on the router's own session): a publication before that would reach no one."""
    pub = bus.session.declare_publisher(bus.key(topic))
    matched = threading.Event()
    listener = pub.declare_matching_listener(lambda status: status.matching and matched.set())
    try:
        return pub.matching_status.matching or matched.wait(30.0)
    finally:
        listener.undeclare()
        pub.undeclare()


@pytest.fixture
def router():
    """A run's router as the launcher opens it: credentials for 3 robots, its token declared."""
    run_id = "s" + secrets.token_hex(4)
    endpoint = free_tcp_endpoint()
    with RunAuth(run_id, 3) as auth, ZenohBus(run_id, mode="router", endpoint=endpoint, auth=auth) as bus:
        token = bus.declare_token(topics.HOST_ALIVE)
        yield bus, auth, endpoint, token


def test_credentials_are_private_files_and_never_printed(router):
    _bus, auth, _ep, _tok = router
    assert stat.S_IMODE(os.stat(auth.directory).st_mode) == 0o700
    files = sorted(p.name for p in auth.directory.iterdir())
    assert files == ["observer.json", "owner", "robot_0.json", "robot_1.json", "robot_2.json", "users.txt"]
    for p in auth.directory.iterdir():
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    creds = [auth.credentials(k) for k in range(3)]
    assert len({c.password for c in creds}) == 3 and all(len(c.password) >= 32 for c in creds)
    assert creds[1].password not in repr(creds[1])
    other = RunAuth("other", 3)            # another run: other passwords
    try:
        assert other.credentials(1).password != creds[1].password
    finally:
        other.close()
    assert not other.directory.exists()


def test_a_killed_launchers_credentials_are_removed_by_the_next_run(tmp_path):
    """A launcher killed with SIGKILL cannot remove its credentials directory; the next run's
    RunAuth does (its owner, pid and start time, is gone), and leaves a live run's alone."""
    code = ("import sys, os, signal; sys.path.insert(0, sys.argv[2]);"
            "from bus.zenoh_auth import RunAuth; a = RunAuth('dead', 2, parent=sys.argv[1]);"
            "print(a.directory, flush=True); os.kill(os.getpid(), signal.SIGKILL)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(ROOT)], capture_output=True, text=True)
    dead = Path(out.stdout.strip())
    assert out.returncode == -9 and (dead / "robot_1.json").exists()          # what SIGKILL leaves behind
    foreign = tmp_path / "shoal-old-format"                                    # no owner file: not ours to judge
    foreign.mkdir()
    with RunAuth("live", 2, parent=tmp_path) as live:
        assert not dead.exists() and foreign.exists() and live.directory.exists()
        with RunAuth("next", 2, parent=tmp_path) as nxt:
            assert live.directory.exists() and nxt.directory.exists()          # a live owner keeps its own
        assert zenoh_auth.sweep_orphans(tmp_path) == []


@pytest.mark.parametrize("how", ["none", "wrong password", "another run's credentials"])
def test_a_client_without_the_runs_credentials_is_refused(router, how, tmp_path):
    _bus, auth, endpoint, _tok = router
    if how == "none":
        args = []
    elif how == "wrong password":
        args = ["--credentials", str(auth.path(1)), "--password", "guess"]
    else:
        with RunAuth("elsewhere", 3) as other:
            stolen = tmp_path / "c.json"
            stolen.write_text(other.path(1).read_text())
        args = ["--credentials", str(stolen)]
    out, err = intruder(endpoint, "x", "--probe", *args).communicate(timeout=60)
    assert out.splitlines() == ["refused"], err
    # ... while the robot's own credentials get in (the test could fail)
    out, err = intruder(endpoint, "x", "--probe", "--credentials", str(auth.path(1))).communicate(timeout=60)
    assert out.splitlines() == ["connected"], err


def test_the_firmware_refused_says_why(router):
    _bus, _auth, endpoint, _tok = router
    p = subprocess.run([sys.executable, "-m", "firmware_py", "--robot-id", "1", "--run-id", "x", "--n-robots", "3",
                        "--connect", endpoint], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 1 and "without credentials" in p.stderr and "--credentials" in p.stderr


def test_a_robots_credentials_cannot_publish_another_robots_keys_nor_the_hosts(router):
    """Robot 1's credentials in another process: every forbidden publication, declaration and
    subscription is dropped by the router; its own tx key goes through. No sleeps: the intruder's
    allowed ``fence`` on its tx comes after everything it tried, on the same link, and the host's
    fence on the intruder's rx after everything the host sent the victim."""
    bus, auth, endpoint, host_token = router
    host_tx = bus.subscribe(topics.ALL_ROBOT_TX, depth=4096)
    robot_tokens, victim_host = [], []
    victim_joined, host_gone = threading.Event(), threading.Event()

    def on_robot_token(topic: str, alive: bool) -> None:
        robot_tokens.append((topic, alive))
        victim_joined.set()

    def on_host_token(_topic: str, alive: bool) -> None:
        victim_host.append(alive)
        if not alive:
            host_gone.set()
    bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, on_robot_token)
    with ZenohBus(bus.run_id, mode="client", endpoint=endpoint, auth=auth.credentials(2)) as victim:
        victim_rx = victim.subscribe(topics.robot_rx(2), depth=4096)
        victim.watch_tokens(topics.HOST_ALIVE, on_host_token)
        evil = intruder(endpoint, bus.run_id, "--credentials", str(auth.path(1)), "--victim", "2")
        try:
            assert evil.stdout.readline().strip() == "connected"
            assert evil.stdout.readline().strip() == "round 1"
            got = []
            while not got or got[-1] != ("robot/1/tx", b"fence"):
                item = host_tx.recv(30.0)
                assert item is not None, "the intruder's own tx never reached the host"
                got.append(item)
            assert got == [("robot/1/tx", b"fence")]     # nothing on robot/2/tx or the host's keys
            assert robot_tokens == []                     # its alive/robot/2 was dropped
            assert subscribed(bus, topics.robot_rx(2))      # robot 2 (the intruder may not subscribe)
            bus.publish(topics.robot_rx(2), b"host to 2")
            bus.publish(topics.robot_rx(1), b"fence")
            assert victim_rx.recv(30.0) == ("robot/2/rx", b"host to 2")   # first: no end-of-run before it
            evil.stdin.write("report\n")
            evil.stdin.flush()
            heard = json.loads(evil.stdout.readline())
            assert heard["victim_rx"] == []                                 # its eavesdropping got nothing
            assert set(heard["all"]) <= {f"shoal/{bus.run_id}/robot/1/rx"}  # nor did `**`, but its own rx
            victim.declare_token(topics.robot_alive(2))                    # the real robot 2 is heard
            assert victim_joined.wait(30.0) and robot_tokens == [("alive/robot/2", True)]
            # its alive/host was dropped too: when the host's token goes, the victim sees it go (a
            # spoofed token would keep the host "alive" for the robots)
            # (on a machine loaded past the 1 s link lease the victim may lose and regain its link,
            # seeing the token go and come back meanwhile: what counts is that it ends gone)
            host_token()
            assert host_gone.wait(30.0) and victim_host[0] is True and victim_host[-1] is False
            assert victim_rx.try_recv() is None
        finally:
            evil.kill()
            evil.communicate()


def test_the_observer_may_watch_everything_and_publish_nothing(router):
    bus, auth, endpoint, _tok = router
    host_tx = bus.subscribe(topics.ALL_ROBOT_TX, depth=64)
    joined = threading.Event()
    bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, lambda _t, alive: alive and joined.set())
    with ZenohBus(bus.run_id, mode="client", endpoint=endpoint, auth=Credentials.load(auth.observer_path)) as obs:
        seen = obs.subscribe("**", depth=64)
        obs.publish(topics.robot_rx(0), b"evil")
        obs.publish(topics.robot_tx(0), b"evil")
        with ZenohBus(bus.run_id, mode="client", endpoint=endpoint, auth=auth.credentials(0)) as robot:
            rx = robot.subscribe(topics.robot_rx(0), depth=64)
            robot.declare_token(topics.robot_alive(0))     # after its subscription, on the same link
            assert joined.wait(30.0)
            bus.publish(topics.robot_rx(0), b"rx")
            assert rx.recv(30.0) == ("robot/0/rx", b"rx")           # no "evil" before it
            robot.publish(topics.robot_tx(0), b"tx")
            assert host_tx.recv(30.0) == ("robot/0/tx", b"tx")      # nor here
            heard = set()
            while not {("robot/0/rx", b"rx"), ("robot/0/tx", b"tx")} <= heard:
                item = seen.recv(30.0)
                assert item is not None, heard
                heard.add(item)
        assert host_tx.try_recv() is None and rx.try_recv() is None


def test_a_lockstep_run_keeps_its_trajectory_with_intruders_at_it(tmp_path):
    """polygon, lockstep, its golden first seconds, while one process without credentials keeps
    trying to connect and another, with robot 1's credentials, keeps publishing end-of-run bundles
    on robots 2's and 1's rx keys, tick answers on robot 2's tx, and declaring alive/host."""
    from tools import golden
    from tools.launcher import run_scenario
    from tools.scenario import load_scenario
    sc = load_scenario("polygon", [], {"run.duration_s": golden.SHORT_S})
    seen = {}
    intruders = []

    def log(line: str) -> None:
        if "zenoh router on" in line:
            seen["endpoint"] = line.split("zenoh router on ")[1].split(",")[0]
            seen["run_id"] = line.split("run id ")[1].split(";")[0]

    def on_joined(robots) -> None:
        cred = next(r.credentials for r in robots if r.robot_id == 1)
        assert cred is not None and cred.exists()
        for args in ([], ["--credentials", str(cred), "--victim", "2"]):
            p = intruder(seen["endpoint"], seen["run_id"], "--loop", *args)
            intruders.append(p)
        first = [p.stdout.readline().strip() for p in intruders]   # each is at it before tick 0
        assert first[0] == "refused 1" and first[1] == "connected", first
        assert intruders[1].stdout.readline().strip() == "round 1"

    try:
        out = run_scenario(sc, tmp_path / "o", log=log, on_joined=on_joined, record="off")
    finally:
        for p in intruders:
            p.kill()
    outs = [p.communicate()[0].splitlines() for p in intruders]
    assert len(outs[0]) > 1 and all(line.startswith("refused") for line in outs[0])
    assert len(outs[1]) > 2                                           # it kept at it during the run
    m = out.metrics
    assert m["completed"] and m["robots_joined"] == 8 and not out.failed and m["deadline_misses"] == 0
    assert m["endpoints"]["zenoh_auth"] is True
    assert m["trajectory_sha256"] == golden.load()["polygon"]["short"]
    assert not (next(r.credentials for r in out.robots)).parent.exists()   # removed with the run


def test_the_bench_floor_runs_with_the_runs_credentials(monkeypatch):
    """The floor's router admits its echo robots as a run's router does (same config)."""
    from tools import bench
    opened = []
    real = bench.ZenohBus

    def recording(*a, **kw):
        opened.append(kw.get("auth"))
        return real(*a, **kw)
    monkeypatch.setattr(bench, "ZenohBus", recording)
    assert bench.floor_ticks_per_s(2, 20) > 0
    assert len(opened) == 1 and isinstance(opened[0], RunAuth) and opened[0].n_robots == 2


def test_auth_can_be_switched_off_for_measuring_its_cost(monkeypatch):
    monkeypatch.setenv(zenoh_auth.DISABLE_ENV, "off")
    assert not zenoh_auth.enabled()
    monkeypatch.delenv(zenoh_auth.DISABLE_ENV)
    assert zenoh_auth.enabled()
