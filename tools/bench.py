"""``shoal bench``: what users run, against the bare transport, measured in one run.

Sections (each prints its figures as it goes; ``--json`` prints them all as one JSON object):
  * lockstep - each built-in scenario of LOCKSTEP_CASES runs for real (robot processes, zenoh,
    the simulator; robot-ticks/s of the run loop, start-up excluded), then the *floor* at the
    same N: N echo processes (tools.bench_echo, the firmware's own BundleLink) answering a host
    that sends each a bundle of the size the scenario's ticks had (BundleTransport, the same
    zenoh configuration) and waits for all answers. The ratio shoal/floor holds on a noisy
    machine where absolute figures do not. Then the *free host*: the scenario's own robot
    processes, the real firmware, under a host that replays the run's recorded bundles and
    simulates nothing (``free_host_ticks_per_s``): the most shoal/floor could be with a
    simulator that cost nothing.
  * realtime - fish-unification (120 robots) in real time: did the host keep the wall clock
    (lag, slips, robot overruns: metrics.json's "realtime").
  * quality - real time against lockstep on the same scenario and seed: collisions, closest
    approach (a scenario without collisions in lockstep should have none in real time).
  * can - polygon on --bus can against the same run on zenoh, and the CAN hub's aggregate
    frame rate with its timing model on.
  * split - the same lockstep swarm on one host, then with half its robots on a second host
    (a network namespace with its own router, tools.netns; root needed, else skipped): what the
    extra routing hop costs, and the round trips of local and remote robots.
  * startup - one robot process: spawn to its liveliness token and its resident memory
    (median of 5); and the 120-robot run's join time and total resident memory (RSS summed,
    and PSS, which counts shared pages once).
"""
from __future__ import annotations

import functools
import itertools
import json
import os
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bus import topics, zenoh_auth
from bus.robot_link import END_OF_RUN_BUNDLE
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint, lease_ms_for
from hostsim.transport import BundleTransport

# (scenario, simulated seconds measured): the issue's three, the seeds' swarm sizes.
LOCKSTEP_CASES = (("polygon", 30.0), ("fish-maintenance", 20.0), ("fish-unification", 10.0))
REALTIME_CASE = ("fish-unification", 60.0)
CAN_CASE = ("polygon", 6, 10.0)


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def _bundle_of(size: int) -> bytes:
    """A well-formed bundle of about ``size`` bytes (8-byte frames, a shorter one to finish)."""
    from bus.frames import pack
    k, rest = divmod(max(size, 3), 11)
    frames = [(0x100, bytes(8))] * k
    if rest >= 3:
        frames.append((0x700, bytes(rest - 3)))
    return pack(frames)


def floor_ticks_per_s(n: int, ticks: int, rx_bytes: int | None = None) -> float:
    """Robot-ticks/s of a lockstep over ``n`` echo robots: the host's own transport
    (``BundleTransport`` on the launcher's router session) publishes each a bundle of
    ``rx_bytes`` (default: the size an n-robot tick has when all see each other) and waits for
    all answers; nothing is simulated or computed. The router admits the echo robots with
    credentials and access control exactly as a run's does (unless ``SHOAL_ZENOH_AUTH=off``,
    as for runs), and they run under the scheduling policy of a lockstep run's robots
    (``launcher.robot_priority``)."""
    run_id = "b" + secrets.token_hex(5)
    endpoint = free_tcp_endpoint()
    payload = _bundle_of(rx_bytes if rx_bytes is not None else 11 * (n - 1) + 60)
    with _run_auth(run_id, n) as auth, ZenohBus(run_id, mode="router", endpoint=endpoint, auth=auth,
                                                lease_ms=lease_ms_for("lockstep")) as bus:
        joined = set()
        transport = BundleTransport(bus)
        transport.start(n, lambda rid, alive: alive and joined.add(rid))
        from .launcher import robot_priority
        batch = ["--batch"] if robot_priority("lockstep")[1] else []        # as a lockstep run's robots
        procs = [subprocess.Popen([sys.executable, "-m", "tools.bench_echo", "--robot-id", str(i),
                                   "--run-id", run_id, "--connect", endpoint, *_credentials_args(auth, i), *batch])
                 for i in range(n)]
        try:
            if not _wait(lambda: len(joined) == n, 120):
                raise RuntimeError(f"only {len(joined)} of {n} echo robots joined")
            time.sleep(0.2)
            return _timed_ticks(transport, itertools.repeat([(i, payload) for i in range(n)], ticks + 5),
                                "an echo robot")
        finally:
            transport.end_of_run()
            for p in procs:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()


def _timed_ticks(transport: BundleTransport, ticks, who: str) -> float:
    """Robot-ticks/s of a lockstep over ``ticks`` (per tick, the (robot id, bundle) to send): each
    tick's bundles out, then all its answers in; timed after 5 warm-up ticks."""
    t0, timed = time.perf_counter(), 0
    for k, bundles in enumerate(ticks):
        if k == 5:
            t0, timed = time.perf_counter(), 0
        for rid, bundle in bundles:
            transport.send(rid, bundle)
        for _ in bundles:
            if transport.recv(5.0) is None:
                raise RuntimeError(f"{who} did not answer tick {k} within 5 s")
        timed += len(bundles)
    return timed / (time.perf_counter() - t0)


@functools.lru_cache(maxsize=4)
def _recorded(name: str, duration_s: float, sets: tuple[str, ...]):
    """(scenario, its lockstep's rx bundles per tick), recorded once per process (the bench's
    repeats replay the same)."""
    from .inprocess import record_bundles
    from .scenario import load_scenario
    sc = load_scenario(name, list(sets), {"run.duration_s": duration_s})
    return sc, record_bundles(sc)


def free_host_ticks_per_s(name: str, duration_s: float, *sets: str) -> tuple[float, int]:
    """Robot-ticks/s of built-in scenario ``name``'s own robot processes (forked and scheduled as
    the launcher does, the real firmware) under a host that costs nothing: the host replays the
    rx bundles the scenario's lockstep really produces (``tools.inprocess.record_bundles``, the
    same seed: each robot computes exactly what it computes in a run) over the run's zenoh
    configuration and waits for every answer each tick, simulating nothing. Between the floor
    (robots that compute nothing) and shoal: shoal/floor can never exceed this/floor, whatever the
    simulator costs. Timed as the floor is (after 5 warm-up ticks); returns (figure, N)."""
    from .launcher import reap, spawn_robots, start_spawner
    sc, ticks = _recorded(name, duration_s, sets)
    n = sc.run.robots
    run_id = "f" + secrets.token_hex(5)
    endpoint = free_tcp_endpoint()
    with tempfile.TemporaryDirectory() as d, _run_auth(run_id, n) as auth, \
            ZenohBus(run_id, mode="router", endpoint=endpoint, auth=auth, lease_ms=lease_ms_for("lockstep")) as bus:
        bus.declare_token(topics.HOST_ALIVE)
        joined = set()
        transport = BundleTransport(bus)
        transport.start(n, lambda rid, alive: alive and joined.add(rid))
        spawner = start_spawner(sc)
        robots = []
        try:
            robots = spawn_robots(sc, run_id, endpoint, Path(d) / "logs", spawner, frozenset(), auth)
            if not _wait(lambda: len(joined) == n, 120):
                raise RuntimeError(f"only {len(joined)} of {n} robots joined")
            return _timed_ticks(transport, ticks, f"a robot of {name}"), n
        finally:
            transport.end_of_run()
            reap(robots)
            spawner.close()


def _run_auth(run_id: str, n: int):
    """The run's credentials as the launcher makes them (a context manager; None when runs are open)."""
    import contextlib
    return zenoh_auth.RunAuth(run_id, n) if zenoh_auth.enabled() else contextlib.nullcontext()


def _credentials_args(auth, robot_id: int) -> list[str]:
    return ["--credentials", str(auth.path(robot_id))] if auth is not None else []


def run_builtin(name: str, *sets: str, on_joined=None, **cli) -> dict:
    """Run a built-in scenario for real and return its metrics.json content."""
    from .launcher import run_scenario
    from .scenario import load_scenario
    sc = load_scenario(name, list(sets), {f"run.{k}": v for k, v in cli.items()})
    with tempfile.TemporaryDirectory() as d:
        return run_scenario(sc, Path(d), log=lambda s: None, on_joined=on_joined).metrics


def lockstep_section(cases=LOCKSTEP_CASES, floor_ticks: int = 200, repeats: int = 2, say=print) -> list[dict]:
    """Each scenario and its floor, interleaved ``repeats`` times (scenario, floor, scenario,
    floor, ...): this machine's speed drifts by tens of percent within a minute, so the ratio is
    of the means of runs made side by side, and the spread of each is printed."""
    say("lockstep: real scenarios against the bare zenoh floor at the same N (robot-ticks/s; "
        f"mean of {repeats} interleaved runs each, min-max)")
    say(f"  {'scenario':<18} {'N':>4}  {'shoal':>15}  {'x real':>6}  {'floor':>15}  {'shoal/floor':>11}"
        f"  {'free host':>15}  {'free/floor':>10}")
    rows = []
    for name, duration in cases:
        runs, floors, free = [], [], []
        for _ in range(repeats):
            m = run_builtin(name, duration_s=duration)
            runs.append(m)
            rx = m["transport"]["bytes_out"] // max(1, m["transport"]["bundles_out"])
            floors.append(floor_ticks_per_s(m["robots"], floor_ticks, rx))
            free.append(free_host_ticks_per_s(name, duration)[0])
        shoal = [r["robot_ticks_per_s"] for r in runs]
        n, mean_s, mean_f = runs[0]["robots"], statistics.fmean(shoal), statistics.fmean(floors)
        mean_free = statistics.fmean(free)
        misses = sum(r["deadline_misses"] for r in runs)
        row = {"scenario": name, "robots": n, "shoal": mean_s, "shoal_runs": shoal,
               "realtime_factor": statistics.fmean(r["realtime_factor"] for r in runs),
               "floor": mean_f, "floor_runs": floors, "ratio": mean_s / mean_f, "rx_bundle_bytes": rx,
               "free_host": mean_free, "free_host_runs": free, "free_host_ratio": mean_free / mean_f,
               "deadline_misses": misses, "same_trajectory": len({r["trajectory_sha256"] for r in runs}) == 1}
        rows.append(row)
        say(f"  {name:<18} {n:>4}  {mean_s:>5.0f} ({min(shoal):.0f}-{max(shoal):.0f})  {row['realtime_factor']:>5.1f}x  "
            f"{mean_f:>5.0f} ({min(floors):.0f}-{max(floors):.0f})  {row['ratio']:>11.2f}  "
            f"{mean_free:>5.0f} ({min(free):.0f}-{max(free):.0f})  {row['free_host_ratio']:>10.2f}"
            + (f"  ({misses} deadline misses)" if misses else "")
            + ("" if row["same_trajectory"] else "  (TRAJECTORIES DIFFER)"))
    return rows


def _memory_kb(pids: list[int]) -> tuple[int, int]:
    """(sum of RSS, sum of PSS) in kB of the live processes among ``pids``."""
    rss = pss = 0
    for pid in pids:
        try:
            rss += int(Path(f"/proc/{pid}/status").read_text().split("VmRSS:")[1].split()[0])
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    pss += int(line.split()[1])
        except (OSError, IndexError, ValueError):
            pass
    return rss, pss


def scaled_start(name: str, robots: int | None) -> list[str]:
    """``--set`` overrides that let a scenario with given start poses run with ``robots`` robots:
    a random start at the poses' density (their bounding box grown by sqrt(robots / N) about its
    centre, their closest spacing kept; for fish-unification that is one scattered school rather
    than two patches). Nothing for the scenario's own count or another start mode."""
    import math

    import numpy as np

    from .scenario import load_scenario
    sc = load_scenario(name)
    n0 = sc.run.robots
    if not robots or robots == n0 or sc.start.mode != "poses":
        return []
    xy = np.array(sc.start.poses, dtype=float)[:, :2]
    cx, cy = (xy.min(axis=0) + xy.max(axis=0)) / 2.0
    hw, hh = (xy.max(axis=0) - xy.min(axis=0)) / 2.0 * math.sqrt(robots / n0) + 0.5
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[np.arange(n0), np.arange(n0)] = np.inf
    sep = round(0.9 * float(d.min()), 3)
    return ['start.mode="random"', f"start.area=[{cx - hw:.3f},{cy - hh:.3f},{cx + hw:.3f},{cy + hh:.3f}]",
            f"start.min_separation_m={sep}", "start.poses=[]"]


def realtime_section(name: str = REALTIME_CASE[0], duration_s: float = REALTIME_CASE[1], robots: int | None = None,
                     say=print) -> dict:
    mem: dict = {}

    def sample(procs) -> None:
        import os
        time.sleep(1.0)                                   # let them settle into the loop
        mem["robots_rss_kb"], mem["robots_pss_kb"] = _memory_kb([r.proc.pid for r in procs])
        mem["launcher_rss_kb"], mem["launcher_pss_kb"] = _memory_kb([os.getpid()])
    m = run_builtin(name, *scaled_start(name, robots), on_joined=sample, clock="realtime", duration_s=duration_s,
                    **({"robots": robots} if robots else {}))
    rt = m["realtime"]
    row = {"scenario": name, "robots": m["robots"], "duration_s": m["duration_s"], "realtime_factor": m["realtime_factor"],
           **rt, "join_s": m["robots_join_s"], "collisions": m["collisions"], "robots_died": len(m["robots_died"]), **mem}
    say(f"realtime: {name}, {m['robots']} robots, {duration_s:g} s: "
        f"{'kept' if rt['kept'] else 'NOT KEPT'}; real-time factor {m['realtime_factor']:.3f}, lag max "
        f"{1000 * rt['lag_max_s']:.0f} ms, {rt['lag_events']} slips, robot overruns {rt['robot_overruns']} of "
        f"{rt['robot_ticks']} ticks ({100 * rt['overrun_fraction']:.3f} %), {m['collisions']} collisions, "
        f"{len(m['robots_died'])} died")
    if mem:
        say(f"  memory: robots RSS {mem['robots_rss_kb'] / 1024:.0f} MB in all (PSS {mem['robots_pss_kb'] / 1024:.0f} MB), "
            f"launcher RSS {mem['launcher_rss_kb'] / 1024:.0f} MB; joined in {m['robots_join_s']:.1f} s")
    return row


QUALITY_CASES = (("polygon", {"robots": 6, "seed": 5, "duration_s": 40.0}),
                 ("fish-maintenance", {"duration_s": 60.0}))


def quality_section(cases=QUALITY_CASES, say=print) -> list[dict]:
    """Real time against lockstep on the same scenario and seed: what the robots' timing costs
    the control (collisions, closest approach, formation error)."""
    rows = []
    for name, cli in cases:
        row = {"scenario": name, **cli}
        for clock in ("lockstep", "realtime"):
            m = run_builtin(name, clock=clock, **cli)
            row[clock] = {k: m.get(k) for k in ("collisions", "min_pair_distance_m", "formation_error_final",
                                                 "lattice_quality_final", "realtime")}
        rows.append(row)
        lo, rt = row["lockstep"], row["realtime"]
        say(f"quality: {name} {cli}: collisions lockstep {lo['collisions']}, real time {rt['collisions']}; "
            f"closest {lo['min_pair_distance_m']:.3f} / {rt['min_pair_distance_m']:.3f} m"
            + (f"; real time {'kept' if rt['realtime']['kept'] else 'NOT KEPT'}" if rt["realtime"] else ""))
    return rows


def can_section(say=print) -> dict:
    name, robots, duration = CAN_CASE
    z = run_builtin(name, robots=robots, duration_s=duration)
    c = run_builtin(name, robots=robots, duration_s=duration, bus="can")
    row = {"scenario": name, "robots": robots, "zenoh": z["robot_ticks_per_s"], "can": c["robot_ticks_per_s"],
           "ratio": c["robot_ticks_per_s"] / z["robot_ticks_per_s"],
           "same_trajectory": z["trajectory_sha256"] == c["trajectory_sha256"]}
    say(f"can: {name} with {robots} robots, lockstep: can {row['can']:.0f} robot-ticks/s, zenoh {row['zenoh']:.0f}, "
        f"can/zenoh {row['ratio']:.2f}{'' if row['same_trajectory'] else '  (TRAJECTORIES DIFFER)'}")
    try:
        from bus.can_hub import bench_throughput
    except ImportError:
        return row
    hub = bench_throughput()
    row["hub"] = hub
    say(f"  hub: {hub['frames_per_s']:.0f} frames/s in aggregate over {hub['channels']} channels (timing model on)")
    return row


SPLIT_CASE = ("polygon", 8, 30.0)


def _run_cli(*args: str, on_started=None, timeout_s: float = 600.0) -> dict:
    """``shoal run ARGS`` in a process of its own; its metrics.json. ``on_started(lines)`` is
    called with its output so far once it prints that it waits for remote robots."""
    import threading
    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", *args, "--quiet", "--no-record",
                              "--out", f"{tmp}/o"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
        reader.start()
        try:
            if on_started is not None:
                if not _wait(lambda: any("shoal robots --connect" in l for l in lines), 60):
                    raise RuntimeError("the run never asked for remote robots:\n" + "".join(lines))
                on_started(lines)
            p.wait(timeout_s)
        finally:
            p.kill()
        reader.join(5)
        path = Path(tmp) / "o" / "metrics.json"
        if not path.is_file():
            raise RuntimeError("the run wrote no metrics:\n" + "".join(lines))
        return json.loads(path.read_text())


def split_section(say=print) -> dict:
    """The same lockstep swarm on one host, then with half its robots on a second "host" (a
    network namespace, tools.netns) behind a router of its own: what the extra routing hop costs,
    over a plain TCP link and over the mutual-TLS link of ``--listen tls/...``."""
    from .netns import NamespaceError, other_host
    name, robots, duration = SPLIT_CASE
    base = ["--robots", str(robots), "--duration", str(duration)]
    one = _run_cli(name, *base)
    try:
        with other_host() as (ns, here, _there):
            remote = f"{robots // 2}-{robots - 1}"
            split = {}
            for i, scheme in enumerate(("tcp", "tls")):
                where = f"{scheme}/{here}:{17000 + i + os.getpid() % 1000 * 2}"
                holder: list = []

                def start_remote(lines, where=where, holder=holder) -> None:
                    cred = [l.split("a copy of ")[1].split(",")[0].strip()
                            for l in lines if "a copy of " in l]
                    holder.append(subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "tools.cli",
                                                    "robots", "--connect", where, "--logs", tempfile.mkdtemp(),
                                                    *(["--credentials", cred[0]] if cred else [])],
                                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
                try:
                    split[scheme] = _run_cli(name, *base, "--listen", where, "--remote", remote,
                                             on_started=start_remote)
                finally:
                    for p in holder:
                        p.kill()
                        p.wait()
            two, tls = split["tcp"], split["tls"]
    except NamespaceError as exc:
        say(f"split: skipped, no second host here ({exc})")
        return {"skipped": str(exc)}
    row = {"scenario": name, "robots": robots, "remote": remote, "one_host": one["robot_ticks_per_s"],
           "split": two["robot_ticks_per_s"], "ratio": two["robot_ticks_per_s"] / one["robot_ticks_per_s"],
           "same_trajectory": one["trajectory_sha256"] == two["trajectory_sha256"],
           "rtt_ms_local": _median(two["rtt_ms"]["by_robot_median"][: robots // 2]),
           "rtt_ms_remote": _median(two["rtt_ms"]["by_robot_median"][robots // 2:]),
           "rtt_ms_one_host": one["rtt_ms"]["median"],
           "split_tls": tls["robot_ticks_per_s"], "ratio_tls": tls["robot_ticks_per_s"] / one["robot_ticks_per_s"],
           "same_trajectory_tls": one["trajectory_sha256"] == tls["trajectory_sha256"],
           "rtt_ms_remote_tls": _median(tls["rtt_ms"]["by_robot_median"][robots // 2:])}
    say(f"split: {name} with {robots} robots, lockstep: one host {row['one_host']:.0f} robot-ticks/s, robots {remote} "
        f"on a second host {row['split']:.0f} (ratio {row['ratio']:.2f}); round trip median: local "
        f"{row['rtt_ms_local']:.2f} ms, remote {row['rtt_ms_remote']:.2f} ms; over TLS {row['split_tls']:.0f} "
        f"(ratio {row['ratio_tls']:.2f}), remote round trip {row['rtt_ms_remote_tls']:.2f} ms"
        f"{'' if row['same_trajectory'] and row['same_trajectory_tls'] else '  (TRAJECTORIES DIFFER)'}")
    return row


def _median(xs) -> float:
    return statistics.median(x for x in xs if x is not None)


def robot_process_figures(samples: int = 5, forked: bool = False) -> tuple[float, float]:
    """(median start-up time to liveliness token in ms, median RSS in MB) of one firmware process:
    ``python -m firmware_py`` (as a user starts one by hand), or forked from the spawner (as the
    launcher starts them; the spawner itself is started beforehand, once)."""
    from .launcher import firmware_command
    from .scenario import load_scenario
    from .spawn import Spawner
    sc = load_scenario("polygon", [], {"run.robots": 1})
    startup, rss = [], []
    spawner = Spawner() if forked else None
    for k in range(samples):
        run_id = "b" + secrets.token_hex(5)
        endpoint = free_tcp_endpoint()
        with _run_auth(run_id, 1) as auth, ZenohBus(run_id, mode="router", endpoint=endpoint, auth=auth) as bus:
            bus.declare_token(topics.HOST_ALIVE)
            cred = auth.path(0) if auth is not None else None
            joined = []
            bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, lambda t, alive: alive and joined.append(time.perf_counter()))
            t0 = time.perf_counter()
            if spawner is not None:
                p = spawner.spawn(k, firmware_command(sc, 0, run_id, endpoint, managed=False, credentials=cred)[3:],
                                  Path(os.devnull))
            else:
                p = subprocess.Popen(firmware_command(sc, 0, run_id, endpoint, credentials=cred),
                                     stdout=subprocess.DEVNULL)
            try:
                if not _wait(lambda: joined, 60):
                    raise RuntimeError("robot did not join")
                startup.append(1000.0 * (joined[0] - t0))
                time.sleep(0.3)
                rss.append(_memory_kb([p.pid])[0] / 1024.0)
            finally:
                bus.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
    if spawner is not None:
        spawner.close()
    return statistics.median(startup), statistics.median(rss)


def startup_section(say=print) -> dict:
    ms, mb = robot_process_figures()
    fms, fmb = robot_process_figures(forked=True)
    say(f"startup: one robot process, python -m firmware_py: {ms:.0f} ms from spawn to its liveliness token, "
        f"RSS {mb:.1f} MB; forked from the spawner (as the launcher starts them): {fms:.0f} ms, RSS {fmb:.1f} MB "
        f"(medians of 5)")
    return {"robot_startup_ms": ms, "robot_rss_mb": mb, "forked_startup_ms": fms, "forked_rss_mb": fmb}


SECTIONS = ("lockstep", "realtime", "quality", "can", "startup", "recording", "split")
DEFAULT_SECTIONS = ("lockstep", "realtime", "can", "startup")     # quality and recording on request


def main(sections=DEFAULT_SECTIONS, as_json: bool = False, realtime_s: float = REALTIME_CASE[1],
         realtime_robots: list[int] | None = None) -> int:
    say = (lambda s: print(s, file=sys.stderr, flush=True)) if as_json else (lambda s: print(s, flush=True))
    out: dict = {"machine": {"cpus": _cpus()}}
    if "lockstep" in sections:
        out["lockstep"] = lockstep_section(say=say)
    if "realtime" in sections:
        out["realtime"] = [realtime_section(duration_s=realtime_s, robots=n, say=say) for n in (realtime_robots or [None])]
    if "quality" in sections:
        out["quality"] = quality_section(say=say)
    if "can" in sections:
        out["can"] = can_section(say=say)
    if "startup" in sections:
        out["startup"] = startup_section(say=say)
    if "split" in sections:
        out["split"] = split_section(say=say)
    if "recording" in sections:                       # tools.bench_watch: recording on against off
        from .bench_watch import recording_section
        out["recording"] = recording_section(say=say)
    if as_json:
        print(json.dumps(out, indent=1))
    return 0


def _cpus() -> int:
    import os
    return len(os.sched_getaffinity(0))
