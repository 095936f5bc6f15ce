"""``python -m tools.soak``: a long real-time run, watched for leaks (not part of the test suite).

Runs SCENARIO (default fish-maintenance) with N robots (default 50) in real time for M minutes
(default 30) in this process (the launcher), with no recording (run.mcap buffers the run's
samples in memory by design: that growth is the recorder's, measured in docs/benchmarks.md).
Every ``--every`` seconds it samples the resident memory of the launcher and of every robot
process, the launcher's open file descriptors and threads, and the robots' overruns so far.
It reports each figure's growth from the first sample after the warm-up to the last; the goal
is < 5 % for every process's resident memory, and flat descriptors and threads.

  python -m tools.soak [--scenario fish-maintenance] [--robots 50] [--minutes 30] [--every 30]
                       [--warmup 60] [--json FILE] [--set key=value ...]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import threading
import time
from pathlib import Path


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


class Sampler:
    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self.robots: list = []
        self.overruns = 0
        self.samples: list[dict] = []
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def on_joined(self, robots) -> None:
        self.robots = robots
        self._thread.start()

    def on_tick(self, _tick: int, sim) -> None:
        self.overruns = int(sim.robot_overruns.sum() + sim.overruns_banked.sum())

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            me = os.getpid()
            self.samples.append({
                "t_s": time.monotonic() - self.t0,
                "launcher_rss_kb": rss_kb(me), "launcher_fds": fds(me), "launcher_threads": threading.active_count(),
                "launcher_os_threads": len(os.listdir(f"/proc/{me}/task")),
                "robots_rss_kb": {r.robot_id: rss_kb(r.proc.pid) for r in list(self.robots) if r.proc.poll() is None},
                "robot_overruns": self.overruns,
            })

    def stop(self) -> None:
        self._stop.set()


def growth(first: float, last: float) -> float:
    return (last - first) / first if first else 0.0


def report(samples: list[dict], warmup_s: float) -> dict:
    """Growth from the first sample after the warm-up to the last one taken while the robots
    ran (a sample taken as they exit at the end of the run does not count)."""
    most = max((len(s["robots_rss_kb"]) for s in samples), default=0)
    running = [s for s in samples if most and len(s["robots_rss_kb"]) >= 0.9 * most]
    steady = [s for s in running if s["t_s"] >= warmup_s] or running
    if len(steady) < 2:
        return {"samples": len(steady), "goal_met": False, "error": "fewer than two samples while the robots ran"}
    a, b = steady[0], steady[-1]
    robot_growth = {rid: growth(a["robots_rss_kb"][rid], b["robots_rss_kb"][rid])
                    for rid in a["robots_rss_kb"] if rid in b["robots_rss_kb"] and a["robots_rss_kb"][rid]}
    g = sorted(robot_growth.values())
    return {
        "from_s": a["t_s"], "to_s": b["t_s"], "samples": len(steady),
        "launcher_rss_kb": [a["launcher_rss_kb"], b["launcher_rss_kb"]],
        "launcher_rss_growth": growth(a["launcher_rss_kb"], b["launcher_rss_kb"]),
        "robot_rss_growth_median": statistics.median(g) if g else None,
        "robot_rss_growth_max": max(g) if g else None,
        "robot_rss_kb_median": [statistics.median(a["robots_rss_kb"].values()), statistics.median(b["robots_rss_kb"].values())],
        "launcher_fds": [a["launcher_fds"], b["launcher_fds"]],
        "launcher_threads": [a["launcher_os_threads"], b["launcher_os_threads"]],
        "robot_overruns": [a["robot_overruns"], b["robot_overruns"]],
        "goal_rss_growth_below": 0.05,
        "goal_met": bool(abs(growth(a["launcher_rss_kb"], b["launcher_rss_kb"])) < 0.05 and g and max(g) < 0.05
                         and b["launcher_fds"] <= a["launcher_fds"] and b["launcher_os_threads"] <= a["launcher_os_threads"]),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="fish-maintenance")
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--every", type=float, default=30.0, help="seconds between samples")
    p.add_argument("--warmup", type=float, default=60.0, help="seconds before the growth baseline")
    p.add_argument("--json", type=Path, help="write the samples and the report here")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)
    from .launcher import run_scenario
    from .results import summary
    from .scenario import ScenarioError, load_scenario
    try:
        sc = load_scenario(a.scenario, a.overrides, {"run.robots": a.robots, "run.clock": "realtime",
                                                     "run.duration_s": 60.0 * a.minutes})
    except ScenarioError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    sampler = Sampler(a.every)
    out = Path(f"results/soak-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"soak: {sc.name}, {sc.run.robots} robots, real time, {a.minutes:g} min -> {out}", file=sys.stderr)
    try:
        outcome = run_scenario(sc, out, log=lambda s: print(f"soak: {s}", file=sys.stderr), record="off",
                               on_joined=sampler.on_joined, on_tick=sampler.on_tick)
    finally:
        sampler.stop()
    print(summary(outcome.metrics, outcome.out_dir))
    if a.json:                                   # the samples first: they are what a soak costs
        a.json.write_text(json.dumps({"samples": sampler.samples}, indent=1) + "\n")
    rep = report(sampler.samples, a.warmup)
    rep["robots_lost_and_back"] = [len(outcome.metrics["robots_died"]), len(outcome.metrics["robots_rejoined"])]
    print(json.dumps(rep, indent=2))
    if a.json:
        a.json.write_text(json.dumps({"report": rep, "samples": sampler.samples}, indent=1) + "\n")
    return 0 if rep["goal_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
