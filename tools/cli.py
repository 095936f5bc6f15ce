"""The ``shoal`` command.

  shoal run SCENARIO [--robots N] [--clock lockstep|realtime] [--duration S] [--seed K]
                     [--bus zenoh] [--out DIR] [--set key=value ...]
                     [--no-record | --record full] [--live [PORT]]
  shoal view RESULTS  open a run's replay.html in a browser (or print its path)
  shoal demo         the built-in ``polygon`` scenario (8 robots, random start)
  shoal list         the built-in scenarios
  shoal sweep SCENARIO --param KEY=V1,V2 [--param ...] [--seeds 5] [--jobs J] [--out DIR]
  shoal bench [SECTION ...] [--json]   lockstep against the transport floor, real time, CAN, start-up
  shoal robots --connect tcp|tls/HOST:PORT [--robots IDS]   this machine's robots of a run started
                     elsewhere with --listen and --remote (docs/multi-host.md)
  shoal chaos [SCENARIO] [run options]   a run (default polygon, 120 s) under seeded kills, hangs,
                     reboots and partitions; its results checked

Exit status: 0 the run completed; 1 it completed but a robot process failed or a robot was lost
(died unscheduled, whether or not it came back; scheduled reboots and hangs are not failures);
2 bad input (nothing was started); 3 a real-time run that did not keep real time (the host
fell behind the wall clock or robots overran: metrics.json's "realtime" says how far and how
long); 130 interrupted (the results so far are written).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from .scenario import ScenarioError, builtin_scenarios, load_scenario

EXIT_OK, EXIT_ROBOT_FAILED, EXIT_BAD_INPUT, EXIT_REALTIME_NOT_KEPT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class Progress:
    """A one-line progress bar on stderr, only on a terminal."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, t_s: float, total_s: float) -> None:
        now = time.monotonic()
        if not self.enabled or (now - self.last < 0.1 and t_s < total_s):
            return
        self.last = now
        frac = min(1.0, t_s / total_s) if total_s > 0 else 1.0
        bar = "#" * int(30 * frac)
        rate = t_s / (now - self.t0) if now > self.t0 else 0.0
        sys.stderr.write(f"\r  [{bar:<30}] {100 * frac:5.1f}%  t = {t_s:6.1f} / {total_s:.1f} s  ({rate:.1f}x)")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def duration_ms(text: str) -> float:
    """'200ms', '0.2s', '200' (milliseconds) -> 200.0"""
    t = text.strip().lower()
    try:
        if t.endswith("ms"):
            return float(t[:-2])
        if t.endswith("s"):
            return 1000.0 * float(t[:-1])
        return float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a duration: {text!r} (use e.g. 200ms or 0.2s)") from None


def burst_pair(text: str) -> tuple[float, float]:
    """'0.05,0.25' -> (0.05, 0.25): the Gilbert-Elliott P (good -> bad) and R (bad -> good); their
    range is the scenario's to check (faults.radio.ge_p, ge_r)."""
    try:
        p, r = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"takes P,R (e.g. 0.05,0.25), got {text!r}") from None
    return p, r


def positive_float(text: str) -> float:
    """A finite number > 0 (argparse type)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def make_out_dir(path: Path, prog: str = "shoal", what: str = "results folder") -> bool:
    """Create the results folder (and its parents) before anything starts; False, with the
    reason on stderr, if it cannot be."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{prog}: --out {path}: cannot create the {what}: {exc.strerror or exc}",
              file=sys.stderr)
        return False
    return True


def burst_fields(pair: tuple[float, float] | None) -> dict:
    if pair is None:
        return {}
    return {"faults.radio.ge_p": pair[0], "faults.radio.ge_r": pair[1]}


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, help="number of robots (run.robots)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="run.clock")
    p.add_argument("--duration", type=float, help="simulated seconds (run.duration_s)")
    p.add_argument("--seed", type=int, help="run.seed")
    p.add_argument("--bus", choices=["zenoh", "can"], help="run.bus")
    p.add_argument("--record-can", action="store_true",
                   help="capture every robot's CAN channel to DIR/can/robotK.log (candump format)")
    p.add_argument("--out", type=Path, help="results folder (default results/NAME-TIME-PID)")
    w = p.add_argument_group("watching (run.mcap, replay.html, live)")
    rec = w.add_mutually_exclusive_group()
    rec.add_argument("--record", choices=["default", "full"], default="default",
                     help="run.mcap's level: full adds every range-and-bearing reading and proximity beam")
    rec.add_argument("--no-record", dest="record", action="store_const", const="off",
                     help="no run.mcap (replay.html then has no sensed links)")
    w.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the run as a Foxglove WebSocket on ws://127.0.0.1:PORT while it runs "
                        "(default 8765; 0 picks a free port)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any scenario key, e.g. --set app.params.edge_m=0.8 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--external", type=int, action="append", default=[], metavar="K",
                   help="do not spawn robot K: wait for a firmware you start (the command is printed)")
    p.add_argument("--listen", action="append", default=[], metavar="tcp/ADDR:PORT",
                   help="the run's router also listens here, for robots on other machines (explicit only: "
                        "by default everything stays on loopback); tls/ADDR:PORT: mutual TLS with "
                        "certificates the run makes")
    p.add_argument("--remote", metavar="IDS",
                   help="robots IDS (e.g. 60-119 or 3,5,7) are started by `shoal robots` on other machines")
    p.add_argument("--restart", choices=["no", "on-failure"],
                   help="run.restart: start a robot process again when it exits on its own")
    g = p.add_argument_group("radio impairments (faults.radio.*)")
    g.add_argument("--delay", type=duration_ms, help="fixed radio delay, e.g. 200ms or 0.2s")
    g.add_argument("--jitter", type=duration_ms, help="radio delay jitter (uniform +-), e.g. 20ms")
    g.add_argument("--loss", type=float, help="Bernoulli loss probability of each radio copy, e.g. 0.1")
    g.add_argument("--burst", metavar="P,R", type=burst_pair,
                   help="Gilbert-Elliott bursts: P good->bad, R bad->good")


def run_exit_status(outcome) -> int:
    """The exit status of a finished run (the module docstring's table)."""
    if outcome.result.interrupted:
        return EXIT_INTERRUPTED
    if outcome.failed or any(d["cause"] == "lost" for d in outcome.metrics["robots_died"]):
        return EXIT_ROBOT_FAILED
    rt = outcome.metrics.get("realtime")
    return EXIT_REALTIME_NOT_KEPT if rt and not rt["kept"] else EXIT_OK


def cmd_run(args: argparse.Namespace, scenario: str, chaos: bool = False) -> int:
    cli = {"run.robots": args.robots, "run.clock": args.clock, "run.duration_s": args.duration,
           "run.seed": args.seed, "run.bus": args.bus, "run.restart": args.restart, "faults.radio.delay_ms": args.delay,
           "faults.radio.jitter_ms": args.jitter, "faults.radio.loss": args.loss, **burst_fields(args.burst)}
    try:
        sc = load_scenario(scenario, args.overrides, cli)
    except ScenarioError as exc:
        print(f"shoal: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from .launcher import default_out_dir, run_scenario
    from .results import summary
    if chaos:
        from .chaos import chaos_scenario
        sc, plan = chaos_scenario(sc)
        print(f"shoal: chaos plan, {len(plan)} faults from seed {sc.run.seed}:", file=sys.stderr)
        for ev in plan:
            print("  " + ", ".join(f"{k}={v}" for k, v in ev.items()), file=sys.stderr)
    out = args.out or default_out_dir(sc)
    if not make_out_dir(out):
        return EXIT_BAD_INPUT
    print(f"shoal: running {sc.name} ({sc.run.robots} robots, {sc.run.clock}, {sc.run.duration_s:g} s) -> {out}",
          file=sys.stderr)
    progress = Progress(enabled=sys.stderr.isatty() and not args.quiet)
    def log(line: str) -> None:
        if progress.enabled:
            sys.stderr.write("\n")
        print(f"shoal: {line}", file=sys.stderr, flush=True)

    try:
        from .remote import parse_ids
        remote = parse_ids(args.remote, sc.run.robots) if args.remote else frozenset()
        outcome = run_scenario(sc, out, progress=progress, log=log, external=frozenset(args.external),
                               record_can=args.record_can, record=args.record, live_port=args.live,
                               listen=tuple(args.listen), remote=remote)
    except ValueError as exc:
        print(f"shoal: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    progress.done()
    print(summary(outcome.metrics, outcome.out_dir))
    for r in outcome.failed:
        print(f"\nrobot {r.robot_id} exited with status {r.returncode}; last lines of {r.log_path}:", file=sys.stderr)
        print("\n".join("    " + line for line in r.tail().splitlines()), file=sys.stderr)
    status = run_exit_status(outcome)
    if chaos:
        from .chaos import verify
        bad = verify(outcome, sc, plan, status)
        for line in bad:
            print(f"shoal: chaos check failed: {line}", file=sys.stderr)
        print(f"  chaos checks         {'all held' if not bad else f'{len(bad)} FAILED'} (poses complete, "
              "every fault in events.jsonl, metrics consistent, no process left, exit status)")
        if bad:
            return EXIT_ROBOT_FAILED
    return status


def cmd_view(results: Path) -> int:
    """Open replay.html with the desktop's browser; without a display, print its path."""
    import os
    page = results if results.suffix == ".html" else results / "replay.html"
    if not page.is_file():
        print(f"shoal: no replay page at {page}", file=sys.stderr)
        return EXIT_BAD_INPUT
    url = page.resolve().as_uri()
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")
    if has_display:
        import webbrowser
        if webbrowser.open(url):
            print(f"shoal: opened {url}", file=sys.stderr)
            return EXIT_OK
    print(page.resolve())
    print(f"shoal: no display to open a browser on; open {url} in any browser", file=sys.stderr)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="shoal", description="Run a robot swarm as firmware processes over a real bus.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario (a TOML file or a built-in name)")
    run.add_argument("scenario")
    add_run_args(run)
    demo = sub.add_parser("demo", help="run the built-in polygon scenario")
    add_run_args(demo)
    robots = sub.add_parser("robots", help="start this machine's share of a run hosted elsewhere (--remote)")
    from .remote import add_robots_args, cmd_robots
    add_robots_args(robots)
    chaos = sub.add_parser("chaos", help="a run under seeded random kills, hangs, reboots and partitions, then checked")
    chaos.add_argument("scenario", nargs="?", default="polygon")
    add_run_args(chaos)
    chaos.set_defaults(duration=None)
    sub.add_parser("list", help="list the built-in scenarios")
    view = sub.add_parser("view", help="open a run's replay.html in a browser (or print its path)")
    view.add_argument("results", type=Path, help="a results folder (or its replay.html)")
    from . import sweep as sweep_mod
    sweep_mod.add_arguments(sub.add_parser("sweep", help="run a grid of parameters x seeds; CSV and plot"))
    from .bench import DEFAULT_SECTIONS, REALTIME_CASE, SECTIONS
    bench = sub.add_parser("bench", help="what users run against the bare transport: lockstep, real time, CAN, start-up")
    bench.add_argument("sections", nargs="*", choices=[[], *SECTIONS], default=[], metavar="SECTION",
                       help=f"which to run ({', '.join(SECTIONS)}; default {', '.join(DEFAULT_SECTIONS)})")
    bench.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    bench.add_argument("--realtime-s", type=positive_float, default=REALTIME_CASE[1], help="length of the real-time run")
    bench.add_argument("--realtime-robots", type=positive_int, nargs="+",
                       help="robot counts for the real-time run (default: the scenario's)")
    args = p.parse_args(argv)
    try:
        if args.command == "run":
            return cmd_run(args, args.scenario)
        if args.command == "demo":
            return cmd_run(args, "polygon")
        if args.command == "robots":
            return cmd_robots(args)
        if args.command == "chaos":
            if args.duration is None:
                args.duration = 120.0
            return cmd_run(args, args.scenario, chaos=True)
        if args.command == "sweep":
            return sweep_mod.run(args)
        if args.command == "view":
            return cmd_view(args.results)
        if args.command == "list":
            names = builtin_scenarios()
            width = max(map(len, names))
            for name in names:
                sc = load_scenario(name)
                print(f"{name:<{width}}  {sc.run.robots:>3} robots  {sc.app.name:<12}  {sc.description}")
            return EXIT_OK
        from .bench import main as bench_main
        try:
            return bench_main(args.sections or DEFAULT_SECTIONS, args.json, args.realtime_s, args.realtime_robots)
        except ScenarioError as exc:                   # e.g. --realtime-robots beyond run.robots' range
            print(f"shoal bench: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
