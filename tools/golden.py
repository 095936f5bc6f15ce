"""Golden trajectory hashes of the built-in scenarios, from the in-process lockstep.

``python -m tools.golden`` checks every built-in scenario against ``golden_hashes.json`` (its first
``SHORT_S`` seconds, as the test suite does, and with ``--full`` its whole duration): the
trajectory hash and a hash of the run's counters (radio, links, collisions, motors); ``--update``
rewrites the file. A change that is meant to alter trajectories (a different integration order,
a new default) updates the file in the same commit and says so; any other change keeps it.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from .inprocess import run_inprocess
from .metrics import trajectory_sha256
from .scenario import builtin_scenarios, load_scenario

GOLDEN = Path(__file__).with_name("golden_hashes.json")
SHORT_S = 4.0


def scenario_hash(name: str, duration_s: float | None = None) -> str:
    """The trajectory hash of a built-in scenario's in-process lockstep."""
    return scenario_hashes(name, duration_s)[0]


def scenario_hashes(name: str, duration_s: float | None = None) -> tuple[str, str]:
    """(trajectory hash, hash of the run's counters: radio and link statistics, collisions,
    simulator counters, deadline misses, the motors' final state)."""
    cli = {} if duration_s is None else {"run.duration_s": duration_s}
    result, sim, _tr = run_inprocess(load_scenario(name, [], cli))
    state = {"radio": sim.radio.counters(), "links": {k: v.as_dict() for k, v in sim.link_stats.items()},
             "collisions": [sim.collisions.total, sim.collisions.robot_robot, sim.collisions.robot_obstacle],
             "counters": vars(sim.counters), "misses": result.deadline_misses.tolist(),
             "motors": [sim.motors.position_rad.tolist(), sim.motors.velocity_rad_s.tolist()]}
    digest = hashlib.sha256(json.dumps(state, sort_keys=True, default=str).encode()).hexdigest()
    return trajectory_sha256(result.t, result.poses), digest


def load() -> dict:
    return json.loads(GOLDEN.read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.golden", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="scenarios (default: every built-in one)")
    p.add_argument("--full", action="store_true", help="also the whole duration (minutes)")
    p.add_argument("--update", action="store_true", help="rewrite golden_hashes.json with what this run gives")
    a = p.parse_args(argv)
    golden = load() if GOLDEN.exists() else {}
    bad = 0
    for name in a.names or builtin_scenarios():
        entry = golden.setdefault(name, {})
        for kind, dur in (("short", SHORT_S), ("full", None)):
            if kind == "full" and not a.full:
                continue
            t0 = time.perf_counter()
            got = dict(zip((kind, kind + "_state"), scenario_hashes(name, dur)))
            ok = all(entry.get(k) == h for k, h in got.items())
            bad += not ok and not a.update
            print(f"{name:18s} {kind:5s} {got[kind][:16]} "
                  f"{'ok' if ok else ('new' if a.update else 'DIFFERS: ' + ', '.join(k for k in got if entry.get(k) != got[k]))}"
                  f"  ({time.perf_counter() - t0:.1f} s)", flush=True)
            if a.update:
                entry.update(got)
    if a.update:
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
