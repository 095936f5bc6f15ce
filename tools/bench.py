"""``shoal bench``: lockstep throughput against the bare transport floor, measured in one run.

For each N it measures
  * floor - N echo processes (tools.bench_echo) answering a host that publishes each a bundle of
    the size a real N-robot tick has and waits for all answers: the cost of the transport alone;
  * shoal - the real lockstep (the polygon scenario with N robots: sensing, device emulation,
    firmware, physics), its robot-ticks per second over the run loop (start-up excluded);
and prints both and their ratio (ratios hold on a noisy machine; absolute figures do not). It
also measures one robot process's start-up time (spawn to liveliness token) and resident memory.
"""
from __future__ import annotations

import math
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bus import topics
from bus.robot_link import END_OF_RUN_BUNDLE
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint
from hostsim.transport import BundleTransport


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def floor_ticks_per_s(n: int, ticks: int) -> float:
    """Robot-ticks/s of a lockstep over ``n`` echo robots: the host's own transport
    (``BundleTransport`` on the launcher's router session) publishes each a bundle of the size
    an n-robot tick has and waits for all answers; nothing is simulated or computed."""
    run_id = "b" + secrets.token_hex(5)
    endpoint = free_tcp_endpoint()
    payload = bytes(11 * (n - 1) + 60)          # a tick bundle of an N-robot swarm that all see each other
    with ZenohBus(run_id, mode="router", endpoint=endpoint) as bus:
        joined = set()
        transport = BundleTransport(bus)
        transport.start(n, lambda rid, alive: alive and joined.add(rid))
        procs = [subprocess.Popen([sys.executable, "-m", "tools.bench_echo", "--robot-id", str(i),
                                   "--run-id", run_id, "--connect", endpoint]) for i in range(n)]
        try:
            if not _wait(lambda: len(joined) == n, 120):
                raise RuntimeError(f"only {len(joined)} of {n} echo robots joined")
            time.sleep(0.2)
            t0 = 0.0
            for k in range(ticks + 5):
                if k == 5:
                    t0 = time.perf_counter()            # 5 warm-up ticks
                for i in range(n):
                    transport.send(i, payload)
                for _ in range(n):
                    if transport.recv(5.0) is None:
                        raise RuntimeError("an echo robot did not answer within 5 s")
            return ticks * n / (time.perf_counter() - t0)
        finally:
            transport.end_of_run()
            for p in procs:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()


def shoal_ticks_per_s(n: int, ticks: int) -> float:
    from .launcher import run_scenario
    from .scenario import load_scenario
    side = math.ceil(math.sqrt(n)) * 0.8
    sc = load_scenario("polygon", ["start.mode=\"grid\"", f"start.area=[{-side/2}, {-side/2}, {side/2}, {side/2}]",
                                   f"world.arena=[{-side}, {-side}, {side}, {side}]"],
                       {"run.robots": n, "run.duration_s": ticks / 10.0, "run.deadline_s": 10.0})
    with tempfile.TemporaryDirectory() as d:
        out = run_scenario(sc, Path(d))
    if out.metrics["deadline_misses"]:
        print(f"  warning: {out.metrics['deadline_misses']} deadline misses at N = {n}")
    return out.metrics["robot_ticks_per_s"]


def robot_process_figures(samples: int = 5) -> tuple[float, float]:
    """(median start-up time to liveliness token in ms, median RSS in MB) of one firmware process."""
    from .launcher import firmware_command
    from .scenario import load_scenario
    sc = load_scenario("polygon", [], {"run.robots": 1})
    startup, rss = [], []
    for _ in range(samples):
        run_id = "b" + secrets.token_hex(5)
        endpoint = free_tcp_endpoint()
        with ZenohBus(run_id, mode="router", endpoint=endpoint) as bus:
            bus.declare_token(topics.HOST_ALIVE)
            joined = []
            bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, lambda t, alive: alive and joined.append(time.perf_counter()))
            t0 = time.perf_counter()
            p = subprocess.Popen(firmware_command(sc, 0, run_id, endpoint), stdout=subprocess.DEVNULL)
            try:
                if not _wait(lambda: joined, 60):
                    raise RuntimeError("robot did not join")
                startup.append(1000.0 * (joined[0] - t0))
                time.sleep(0.3)
                status = Path(f"/proc/{p.pid}/status").read_text()
                rss.append(int(status.split("VmRSS:")[1].split()[0]) / 1024.0)
            finally:
                bus.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
    return statistics.median(startup), statistics.median(rss)


def main(ns: list[int], ticks: int = 100) -> int:
    print(f"shoal bench: lockstep robot-ticks/s over {ticks} ticks, against the bare transport floor (same run)")
    print(f"  {'N':>4}  {'floor':>10}  {'shoal':>10}  {'shoal/floor':>11}")
    for n in ns:
        floor = floor_ticks_per_s(n, ticks)
        real = shoal_ticks_per_s(n, ticks)
        print(f"  {n:>4}  {floor:>10.0f}  {real:>10.0f}  {real / floor:>11.2f}", flush=True)
    startup_ms, rss_mb = robot_process_figures()
    print(f"  one robot process: start-up to liveliness token {startup_ms:.0f} ms (median of 5), RSS {rss_mb:.1f} MB")
    return 0
