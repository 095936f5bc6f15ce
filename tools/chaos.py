"""``shoal chaos``: a formation run under a seeded storm of faults, then a check of its results.

During the run robots are killed (SIGKILL; ``run.restart = "on-failure"`` brings them back),
hung (SIGSTOP for 1-4 s) and rebooted (down 1-5 s), and the radio is partitioned (a random
group cut off for 2-8 s), at random times drawn from the seed: the same seed gives the same
plan, and in lockstep the same trajectory. The results folder is then checked:

  * a pose for every robot at every tick, all finite; the trajectory hash matches the file;
  * every injected fault in events.jsonl, at its time (lockstep) or as a start/end (real time);
  * metrics consistent with events.jsonl: one ``down`` event per death, one ``up`` per rejoin,
    downtime equal to the time between them;
  * no process left behind (every robot process reaped, none of ours still running);
  * the exit status the CLI documents for it (0: injected faults are not failures).

Exit status: the run's (0, 3 for a real-time run that did not keep real time, 130 interrupted),
or 1 when a check failed (each is named); 2 bad input.
"""
from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np

KINDS = ("kill", "hang", "reboot", "partition")


def chaos_plan(n: int, duration_s: float, seed: int, mean_gap_s: float = 8.0,
               quiet_end_s: float = 20.0) -> list[dict]:
    """Fault events for an ``n``-robot run of ``duration_s``: about one every ``mean_gap_s``
    (exponential gaps) from 5 s until ``quiet_end_s`` before the end (time to re-form), none
    overlapping on one robot. Seeded: the same arguments give the same plan."""
    rng = random.Random(f"shoal-chaos/{seed}/{n}/{duration_s}")
    busy = [0.0] * n                      # each robot's process faults end by then
    out: list[dict] = []
    t = 5.0
    end = duration_s - quiet_end_s
    while True:
        t += rng.expovariate(1.0 / mean_gap_s)
        if t >= end:
            return out
        at = round(t, 1)
        kind = rng.choice(KINDS)
        if kind == "partition":
            k = rng.randint(1, max(1, n // 2))
            group = sorted(rng.sample(range(n), k))
            out.append({"kind": "partition", "at_s": at, "until_s": round(at + rng.uniform(2.0, 8.0), 1),
                        "group": group})
            continue
        free = [r for r in range(n) if busy[r] <= at]
        if not free:
            continue
        rid = rng.choice(free)
        if kind == "kill":
            out.append({"kind": "kill", "at_s": at, "robots": [rid]})
            busy[rid] = at + 10.0             # the restart's back-off
        elif kind == "hang":
            until = round(at + rng.uniform(1.0, 4.0), 1)
            out.append({"kind": "hang", "at_s": at, "until_s": until, "robots": [rid]})
            busy[rid] = until + 1.0
        else:
            down = round(rng.uniform(1.0, 5.0), 1)
            out.append({"kind": "reboot", "at_s": at, "down_s": down, "robots": [rid]})
            busy[rid] = at + down + 1.0


def check_results(out_dir: Path, plan: list[dict], n: int, ticks: int, lockstep: bool) -> list[str]:
    """What is wrong with a chaos run's results folder (empty: nothing)."""
    from .metrics import trajectory_sha256
    bad: list[str] = []
    m = json.loads((out_dir / "metrics.json").read_text())
    traj = np.load(out_dir / "trajectory.npz")
    t, poses = traj["t"], traj["poses"]
    if poses.shape != (ticks + 1, n, 3):
        bad.append(f"trajectory has shape {poses.shape}, expected {(ticks + 1, n, 3)} (a pose per robot per tick)")
    if not np.isfinite(poses).all():
        bad.append("trajectory has non-finite poses")
    if trajectory_sha256(t, poses) != m["trajectory_sha256"]:
        bad.append("metrics.json's trajectory_sha256 is not the hash of trajectory.npz")
    events = [json.loads(line) for line in (out_dir / "events.jsonl").read_text().splitlines()]
    for ev in plan:
        if ev["kind"] == "partition":
            hit = [e for e in events if e.get("event") == "scheduled" and e.get("kind") == "partition"
                   and e["at_s"] == ev["at_s"] and e.get("group") == ev["group"]]
            what = "scheduled"
        else:
            rid = ev["robots"][0]
            first = {"kill": "kill", "reboot": "kill", "hang": "stop"}[ev["kind"]]
            hit = [e for e in events if e.get("event") == first and e.get("robot") == rid
                   and e.get("cause") == ev["kind"] and (not lockstep or math.isclose(e["t_s"], ev["at_s"]))]
            what = first
        if not hit:
            bad.append(f"events.jsonl lacks the {ev['kind']} at {ev['at_s']} s ({what})")
    downs = [e for e in events if e.get("event") == "down"]
    ups = [e for e in events if e.get("event") == "up"]
    if len(downs) != len(m["robots_died"]):
        bad.append(f"{len(downs)} down events but metrics.json lists {len(m['robots_died'])} deaths")
    if len(ups) != len(m["robots_rejoined"]):
        bad.append(f"{len(ups)} up events but metrics.json lists {len(m['robots_rejoined'])} rejoins")
    downtime = [0.0] * n
    since: dict[int, float] = {}
    for e in sorted(downs + ups, key=lambda e: (e["t_s"], e["event"] == "up")):
        if e["event"] == "down":
            since[e["robot"]] = e["t_s"]
        elif e["robot"] in since:
            downtime[e["robot"]] += e["t_s"] - since.pop(e["robot"])
    for rid, t0 in since.items():
        downtime[rid] += float(t[-1]) - t0
    if not np.allclose(downtime, m["downtime_s"], atol=1e-6):
        bad.append(f"downtime_s {m['downtime_s']} does not match events.jsonl's {downtime}")
    return bad


def leftover_processes() -> list[int]:
    """Processes of ours still running (children of this one): there must be none after a run."""
    import os
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                out.append(int(entry))
    return out


def chaos_scenario(sc):
    """``sc`` with a chaos plan (from its seed) added to its [[faults.events]], and robots
    restarted on failure; and the plan."""
    import dataclasses
    plan = chaos_plan(sc.run.robots, sc.run.duration_s, sc.run.seed)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, restart="on-failure", restart_limit=1000),
                             faults=dataclasses.replace(sc.faults, events=[*sc.faults.events, *plan]))
    return sc, plan


def verify(outcome, sc, plan: list[dict], status: int) -> list[str]:
    """Everything wrong with a finished chaos run (empty: nothing); ``status`` its exit status."""
    ticks = int(round(sc.run.duration_s * sc.run.control_hz))
    bad = [] if outcome.result.interrupted else check_results(outcome.out_dir, plan, sc.run.robots, ticks,
                                                              sc.run.clock == "lockstep")
    if any(r.returncode is None for r in outcome.robots):
        bad.append("a robot process was not reaped")
    left = leftover_processes()
    if left:
        bad.append(f"processes left behind: {left}")
    if status not in (0, 3, 130):
        bad.append(f"the run's exit status is {status}: a robot failed or was lost outside the plan")
    return bad
