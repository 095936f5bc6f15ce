"""One swarm across machines: robots in another network namespace (a second "host", joined to
this one by a veth pair the test creates and removes) join a run through zenoh's router mesh.
A lockstep run split across the two gives the same trajectory as on one host; a robot host that
dies takes its robots with it and the run goes on; started again, its robots rejoin."""
import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from conftest import wait_until

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def other_host():
    """A network namespace with its own loopback, reachable from here (tools.netns)."""
    from tools.netns import NamespaceError, other_host as make
    try:
        ctx = make()
        ns, here, _there = ctx.__enter__()
    except NamespaceError as exc:
        pytest.skip(f"cannot create a network namespace here ({exc})")
    try:
        yield ns, here
    finally:
        ctx.__exit__(None, None, None)


def test_two_namespace_pairs_at_once_get_subnets_of_their_own():
    """Two users of tools.netns at once (two test workers) whose tags drew the same subnet
    number: the second takes the next free one, and each namespace reaches its own address."""
    from tools.netns import NamespaceError, other_host as make
    try:
        first = make("7")
        ns1, here1, there1 = first.__enter__()
    except NamespaceError as exc:
        pytest.skip(f"cannot create a network namespace here ({exc})")
    try:
        with make("107") as (ns2, here2, there2):
            assert here1 != here2 and there1.rsplit(".", 2)[0] != there2.rsplit(".", 2)[0]
            for ns, here in ((ns1, here1), (ns2, here2)):
                with socket.create_server((here, 0)) as srv:          # this side, on that pair's address
                    port = srv.getsockname()[1]
                    dial = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c",
                                           f"import socket; socket.create_connection(('{here}', {port}), 5)"],
                                          capture_output=True, text=True, timeout=30)
                    assert dial.returncode == 0, dial.stderr
    finally:
        first.__exit__(None, None, None)


def shoal(*args):
    return [sys.executable, "-m", "tools.cli", *args]


def start_run(tmp_path, addr, port, *extra, scheme="tcp"):
    """``shoal run polygon`` (6 robots, 3-5 remote) listening on ``scheme/addr:port`` too; its
    stderr lines, read as they come (tests/test_tls.py runs it over tls)."""
    p = subprocess.Popen(shoal("run", "polygon", "--robots", "6", "--quiet", "--no-record", "--out", str(tmp_path / "o"),
                               "--listen", f"{scheme}/{addr}:{port}", "--remote", "3-5", *extra),
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True).start()
    assert wait_until(lambda: any("shoal robots --connect" in l for l in lines), 60), lines
    return p, lines


def credentials_of(lines) -> list[str]:
    """The robot-host credentials file the run printed (the namespace shares this filesystem)."""
    for line in lines:
        if "a copy of " in line:
            return ["--credentials", line.split("a copy of ")[1].split(",")[0].strip()]
    return []


def robots_on(ns, addr, port, logs, lines=(), *extra, scheme="tcp"):
    return subprocess.Popen(["ip", "netns", "exec", ns, *shoal("robots", "--connect", f"{scheme}/{addr}:{port}",
                                                               "--logs", str(logs), *credentials_of(lines), *extra)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_a_swarm_split_across_two_hosts_gives_the_one_host_trajectory(other_host, tmp_path, run):
    ns, addr = other_host
    p, lines = start_run(tmp_path, addr, 17600 + os.getpid() % 300)
    r = robots_on(ns, addr, 17600 + os.getpid() % 300, tmp_path / "remote", lines)
    try:
        out, _ = p.communicate(timeout=120)
        rout, _ = r.communicate(timeout=30)
    finally:                                  # a run that waits for robots that never come: gone
        p.kill()
        r.kill()
    assert p.returncode == 0 and r.returncode == 0, (lines, rout)
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    one = run("polygon", robots=6, out=tmp_path / "one").metrics
    assert m["trajectory_sha256"] == one["trajectory_sha256"]
    assert m["robots_joined"] == 6 and m["deadline_misses"] == 0
    assert "robots 3-5" in rout and sorted(os.listdir(tmp_path / "remote")) == [f"robot_{k}.log" for k in (3, 4, 5)]
    assert all(x is not None for x in m["rtt_ms"]["by_robot_median"])   # remote ones measured too


@pytest.mark.slow
def test_a_robot_host_that_dies_takes_its_robots_and_they_rejoin_when_it_returns(other_host, tmp_path):
    ns, addr = other_host
    port = 17900 + os.getpid() % 300
    p, lines = start_run(tmp_path, addr, port, "--duration", "240")
    r = robots_on(ns, addr, port, tmp_path / "remote1", lines)
    try:
        assert wait_until(lambda: any("6 of 6 robots joined" in l for l in lines), 60), lines
        r.kill()                                            # the whole robot host: no goodbye
        r.wait()
        assert wait_until(lambda: sum("lost at" in l for l in lines) == 3, 30), lines
        r2 = robots_on(ns, addr, port, tmp_path / "remote2", lines)   # it comes back: its robots rejoin
        out, _ = p.communicate(timeout=180)
        r2.communicate(timeout=30)
    finally:
        p.kill()
        r.kill()
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert sorted(d["robot"] for d in m["robots_died"]) == [3, 4, 5]
    assert all(d["cause"] == "lost" for d in m["robots_died"])
    assert sorted(x["robot"] for x in m["robots_rejoined"]) == [3, 4, 5]
    assert m["completed"] and p.returncode == 1            # robots were lost: exit status 1
    assert m["shape_error_final"] < 0.05


def test_a_robot_host_without_the_run_credentials_is_refused(other_host, tmp_path):
    ns, addr = other_host
    port = 18200 + os.getpid() % 300
    p, lines = start_run(tmp_path, addr, port, "--duration", "5")
    try:
        r = robots_on(ns, addr, port, tmp_path / "remote", (), "--timeout", "5")    # no --credentials
        out, _ = r.communicate(timeout=60)
        assert r.returncode == 2 and "no zenoh router" in out, out           # refused at the handshake
        assert not any("handed to" in l for l in lines)
    finally:
        p.kill()
