"""What watching a run costs (``shoal bench recording``, or ``python -m tools.bench_watch``).

The same lockstep run (robot processes, zenoh, the simulator; same seed, so the same
trajectory) with recording off, at the default level, at the full level, and with the live
server up and nobody connected; the configurations interleaved, ``repeats`` times each, medians:
  * loop    the host's run loop (metrics.json wall_s): what the per-tick sampling costs
  * tick    the recorder's own time in on_tick, per control tick, in that run (robot processes
            compete for the cores: preemption inflates it) and in the same lockstep run in one
            process (tools.inprocess: nothing else runs, the recorder's own cost)
  * end     the whole run_scenario call: spawn, run, results, run.mcap and replay.html
  * files   run.mcap's and replay.html's size
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

CASE = ("polygon", 60.0)      # the lockstep being optimised to ~1 ms a tick at 8 robots
CONFIGS = (("off", "off", None), ("default", "default", None), ("full", "full", None),
           ("live, nobody connected", "default", 0))


def one_run(name: str, duration_s: float, record: str, live_port: int | None) -> dict:
    from .launcher import run_scenario
    from .scenario import load_scenario
    sc = load_scenario(name, [], {"run.duration_s": duration_s})
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        m = run_scenario(sc, Path(d), log=lambda s: None, record=record, live_port=live_port).metrics
        end = time.perf_counter() - t0
        sizes = {f: (Path(d) / f).stat().st_size if (Path(d) / f).exists() else 0 for f in ("run.mcap", "replay.html")}
    rec = m.get("recording") or {}
    ticks = max(1, round(duration_s * sc.run.control_hz))
    return {"loop_s": m["wall_s"], "end_s": end, "tick_us": 1e6 * rec.get("tick_s", 0.0) / ticks,
            "finish_s": rec.get("finish_s", 0.0), "mcap_bytes": sizes["run.mcap"],
            "replay_bytes": sizes["replay.html"], "sha": m["trajectory_sha256"]}


def inprocess_tick_us(name: str, duration_s: float, record: str, live_port: int | None) -> float:
    """The watch's time in on_tick per control tick, the lockstep run in one process."""
    from hostsim.host import Host
    from .inprocess import DirectTransport, make_runtime
    from .launcher import build_simulator, telemetry_names
    from .scenario import load_scenario
    from .watch import Watch
    sc = load_scenario(name, [], {"run.duration_s": duration_s})
    sim = build_simulator(sc)
    sim.set_telemetry(len(telemetry_names(sc)))
    watch = Watch(sc, sim, record=record, live_port=live_port, telemetry_names=telemetry_names(sc), log=lambda s: None)
    transport = DirectTransport([make_runtime(sc, i) for i in range(sc.run.robots)])
    host = Host(sim, transport, control_hz=sc.run.control_hz, duration_s=duration_s, clock="lockstep",
                join_timeout_s=1.0, on_tick=watch.on_tick)
    host.run()
    watch.stop_live()
    return 1e6 * watch.tick_s / max(1, round(duration_s * sc.run.control_hz))


def recording_section(case=CASE, repeats: int = 5, say=print) -> dict:
    name, duration_s = case
    say(f"recording: {name}, {duration_s:g} s lockstep; medians of {repeats} runs per configuration (interleaved)")
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in CONFIGS}
    for _ in range(repeats):
        for label, record, port in CONFIGS:
            row = one_run(name, duration_s, record, port)
            row["tick_inproc_us"] = inprocess_tick_us(name, duration_s, record, port)
            runs[label].append(row)
    shas = {r["sha"] for rows in runs.values() for r in rows}
    out = {"case": {"scenario": name, "duration_s": duration_s, "repeats": repeats}, "same_trajectory": len(shas) == 1}
    base = statistics.median(r["loop_s"] for r in runs["off"])
    base_end = statistics.median(r["end_s"] for r in runs["off"])
    say(f"  {'configuration':<24} {'loop s':>7} {'vs off':>7} {'tick us':>8} {'in-proc':>8} {'end s':>6} {'vs off':>7} "
        f"{'finish s':>8} {'run.mcap':>9} {'replay':>8}")
    for label, rows in runs.items():
        med = {k: statistics.median(r[k] for r in rows) for k in ("loop_s", "end_s", "tick_us", "tick_inproc_us",
                                                                  "finish_s", "mcap_bytes", "replay_bytes")}
        med["loop_vs_off"] = med["loop_s"] / base - 1.0
        med["end_vs_off"] = med["end_s"] / base_end - 1.0
        med["loop_all_s"] = [round(r["loop_s"], 3) for r in rows]
        out[label] = med
        say(f"  {label:<24} {med['loop_s']:>7.2f} {100 * med['loop_vs_off']:>+6.1f}% {med['tick_us']:>8.1f} "
            f"{med['tick_inproc_us']:>8.1f} "
            f"{med['end_s']:>6.2f} {100 * med['end_vs_off']:>+6.1f}% {med['finish_s']:>8.2f} "
            f"{med['mcap_bytes'] / 1e6:>7.2f}MB {med['replay_bytes'] / 1e3:>6.0f}kB")
    say(f"  trajectories identical in every run: {out['same_trajectory']}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_watch", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default=CASE[0])
    p.add_argument("--duration", type=float, default=CASE[1])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    say = (lambda s: print(s, file=sys.stderr, flush=True)) if a.json else print
    out = recording_section((a.scenario, a.duration), a.repeats, say)
    if a.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
