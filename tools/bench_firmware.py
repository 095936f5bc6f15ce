"""Robot-side CPU per control tick, from the in-process lockstep (tools.inprocess).

``python -m tools.bench_firmware [SCENARIO ...] [--duration S] [--repeat N] [--profile]``

For each scenario: the wall time spent inside the robots (rx bundle unpack + ``Runtime.ingest_frames``
+ ``Runtime.step`` + packing the answer, as ``DirectTransport.robot_s`` measures it) per robot-tick,
the best of ``--repeat`` runs (``--split``: and its parts; ``cpu``: the same in thread CPU time,
which a busy machine disturbs less), and two hashes: the trajectory's (as tools.golden) and one of every
bundle the robots sent, in order (what a robot sends must not change either). ``--profile`` prints
cProfile's view of the robots' side (the host's simulator is not profiled).
"""
from __future__ import annotations

import argparse
import cProfile
import hashlib
import pstats
import sys
import time

from bus.frames import pack, unpack
from hostsim.host import Host

from .inprocess import DirectTransport, make_runtime
from .launcher import build_simulator, telemetry_names
from .metrics import trajectory_sha256
from .scenario import load_scenario

DEFAULT = ("polygon", "fish-maintenance", "fish-unification", "ap-polygon", "lft-rooms",
           "flores-four", "observer-leader", "fish-passage")


class HashingTransport(DirectTransport):
    """DirectTransport that also hashes every answer and can run the robots under a profiler."""

    def __init__(self, runtimes, profiler: cProfile.Profile | None = None) -> None:
        super().__init__(runtimes)
        self.tx_hash = hashlib.sha256()
        self.profiler = profiler
        self.split = [0.0, 0.0, 0.0, 0.0]        # unpack, ingest_frames, step, pack (wall s)
        self.cpu_s = 0.0                         # the robots' CPU time (thread time: robust to a busy machine)

    def send(self, rid: int, bundle: bytes) -> None:
        prof = self.profiler
        c0 = time.thread_time()
        t0 = time.perf_counter()
        if prof is not None:
            prof.enable()
        rt = self.runtimes[rid]
        rt.clock.fresh = False
        frames = unpack(bundle)
        t1 = time.perf_counter()
        rt.ingest_frames(frames)
        t2 = t3 = time.perf_counter()
        answer = None
        if rt.clock.fresh:
            out = rt.step(rt.clock.tick, rt.clock.t_s)
            t3 = time.perf_counter()
            answer = pack(out)
        if prof is not None:
            prof.disable()
        t4 = time.perf_counter()
        self.cpu_s += time.thread_time() - c0
        self.robot_s += t4 - t0
        sp = self.split
        sp[0] += t1 - t0
        sp[1] += t2 - t1
        sp[2] += t3 - t2
        sp[3] += t4 - t3
        if answer is not None:
            self.answers.append((rid, answer))
            self.tx_hash.update(rid.to_bytes(2, "little") + len(answer).to_bytes(2, "little") + answer)


def run(name: str, duration_s: float | None, profiler=None):
    cli = {} if duration_s is None else {"run.duration_s": duration_s}
    sc = load_scenario(name, [], cli)
    sim = build_simulator(sc)
    sim.set_telemetry(len(telemetry_names(sc)))
    tr = HashingTransport([make_runtime(sc, i) for i in range(sc.run.robots)], profiler)
    host = Host(sim, tr, control_hz=sc.run.control_hz, duration_s=sc.run.duration_s,
                clock="lockstep", deadline_s=sc.run.deadline_s, join_timeout_s=1.0)
    res = host.run()
    per = 1000.0 * tr.robot_s / res.ticks / sim.n
    return per, res, sim, tr


def cpu_ms(tr, res, sim) -> float:
    return 1000.0 * tr.cpu_s / res.ticks / sim.n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_firmware", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help=f"scenarios (default: {' '.join(DEFAULT)})")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (0: the scenario's own)")
    p.add_argument("--repeat", type=int, default=3, help="runs per scenario; the best is reported")
    p.add_argument("--profile", action="store_true", help="cProfile the robots' side (one run)")
    p.add_argument("--top", type=int, default=30, help="profile rows to print")
    p.add_argument("--split", action="store_true", help="also the split: unpack, ingest, step (app), pack")
    a = p.parse_args(argv)
    dur = a.duration or None
    for name in a.names or DEFAULT:
        if a.profile:
            prof = cProfile.Profile()
            per, res, sim, tr = run(name, dur, prof)
            print(f"== {name}: {per:.4f} ms per robot-tick under the profiler ({res.ticks} ticks x {sim.n} robots)")
            pstats.Stats(prof).sort_stats("tottime").print_stats(a.top)
            continue
        best = None
        cpu = None
        for _ in range(max(1, a.repeat)):
            per, res, sim, tr = run(name, dur)
            if best is None or per < best[0]:
                best = per, tr
            c = cpu_ms(tr, res, sim)
            cpu = c if cpu is None else min(cpu, c)
        per, btr = best
        k = 1000.0 / res.ticks / sim.n
        app_ms = sum(rt.compute_s_total for rt in btr.runtimes) * k
        split = " ".join(f"{lbl} {v * k:.4f}" for lbl, v in zip(("unpack", "ingest", "step", "pack"), btr.split))
        traj = trajectory_sha256(res.t, res.poses)
        print(f"{name:18s} {sim.n:4d} robots {res.ticks:5d} ticks  {per:7.4f} ms per robot-tick (cpu {cpu:7.4f})  "
              f"traj {traj[:16]}  tx {btr.tx_hash.hexdigest()[:16]}", flush=True)
        if a.split:
            print(f"{'':18s} ms per robot-tick: {split} (app.step {app_ms:.4f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
