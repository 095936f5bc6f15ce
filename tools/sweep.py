"""``shoal sweep``: run one scenario over a grid of parameter values and seeds, then tabulate and
plot the metrics.

  shoal sweep SCENARIO --param KEY=V1,V2,... [--param ...] [--seeds 5 | --seed-list 3,7,9]
              [--robots N] [--duration S] [--jobs J] [--metrics m1,m2,...] [--out DIR]
              [--set key=value ...] [--quiet]

The grid is the cartesian product of every ``--param`` (first parameter outermost), times the
seeds. Values are parsed like ``--set`` values (TOML literals: ``0,100,200`` are numbers,
``true,false`` booleans, a bare word is a string; commas inside ``[...]``, ``{...}`` or quotes do
not split). Every grid point's scenario is validated once up front, so a bad key or value fails
before anything runs (exit 2).

Each run is its own ``shoal run`` subprocess (``python -m tools.cli run ... --quiet --out
DIR/runs/<point>-seed<k>``), its output in ``sweep.log`` in its folder. Results folder ``DIR``
(default ``results/sweep-NAME-TIME-PID``):

  sweep.csv     one row per run, in grid order then seed order whatever order runs finish in:
                point, the swept parameters, seed, status, exit_code, the metrics, run_dir
  summary.csv   one row per grid point: runs, ok_runs, converged_fraction, and for each metric
                its _mean, _std (sample std over seeds, empty with fewer than 2), _min and _max
  sweep.png     one panel per chosen metric against the first swept parameter, one line per
                value of the other parameters, mean +- std band and each seed as a faint dot
  sweep.json    the sweep's definition (scenario, parameters, seeds, command line)

A run's ``status``: ``ok`` (exit 0), ``robot-failed`` (exit 1: it completed but a robot process
died or failed; its metrics are kept and counted), ``interrupted`` (exit 130; not counted in the
summary), ``failed`` (any other exit, or no readable metrics.json; no metrics).
``convergence_time_s`` is null when a run never converged: its statistics are over the runs that
converged, and ``converged_fraction`` is the share of counted runs that did.

Exit status: 0 every run ok; 1 some run failed or had a robot failure (all results written);
2 bad input (nothing was started); 130 interrupted (Ctrl-C or SIGTERM: no new run is started,
the running ones are terminated, each cleans up its own robots, and the CSVs and the plot of what
finished are written).

The grid and the statistics are tools.sweep_grid's, the output files tools.sweep_out's.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .cli import make_out_dir, positive_int
from .scenario import ScenarioError, load_scenario, parse_set
from .sweep_grid import (ALWAYS_METRICS, CONVERGENCE, COUNTED, DEFAULT_PLOT_METRICS,  # noqa: F401  (re-exported)
                         DERIVED_METRICS, DOTTED_PREFIXES, STATUS_FAILED, STATUS_INTERRUPTED,
                         STATUS_OK, STATUS_ROBOT_FAILED, TOP_LEVEL_METRICS, Param, Point, RunResult,
                         RunSpec, as_number, check_metric_names, classify, expand_grid, metric_value,
                         parse_param, parse_seed_list, split_values, stats, summarize)
from .sweep_out import (csv_metrics, plot_sweep, summary_table, write_summary_csv,  # noqa: F401
                        write_sweep_csv)

EXIT_OK, EXIT_SOME_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

TERMINATE_WAIT_S = 20.0   # after SIGTERM, how long a run may take to write its results
POLL_S = 0.05
PR_SET_PDEATHSIG = 1


# --------------------------------------------------------------------------- running

def _libc_prctl():
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl()


def _child_setup() -> None:
    """In each run's process before exec: SIGTERM it if the sweep dies (even by SIGKILL); its
    own robots already die with it. The run is in its own session (start_new_session), so a
    terminal's Ctrl-C reaches only the sweep, which then stops the runs in order."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def run_command(scenario: str, spec: RunSpec, out: Path, *, robots: int | None,
                duration: float | None, overrides: Sequence[str]) -> list[str]:
    cmd = [sys.executable, "-m", "tools.cli", "run", scenario, "--quiet", "--out", str(out),
           "--seed", str(spec.seed), "--no-record"]     # a sweep keeps metrics; watch a point with shoal run
    if robots is not None:
        cmd += ["--robots", str(robots)]
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    for s in [*overrides, *spec.point.sets]:
        cmd.append(f"--set={s}")
    return cmd


@dataclass
class _Running:
    spec: RunSpec
    proc: subprocess.Popen
    out: Path
    t0: float


def _read_metrics(out: Path) -> dict | None:
    try:
        m = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


class Sweep:
    """Runs the grid, ``jobs`` runs at a time, and keeps what each one left."""

    def __init__(self, scenario: str, runs: Sequence[RunSpec], out_dir: Path, *, jobs: int,
                 robots: int | None, duration: float | None, overrides: Sequence[str],
                 log=None) -> None:
        self.scenario, self.runs, self.out_dir, self.jobs = scenario, list(runs), out_dir, jobs
        self.robots, self.duration, self.overrides = robots, duration, list(overrides)
        self.log = log or (lambda line: None)
        self.results: dict[int, RunResult] = {}
        self.running: list[_Running] = []
        self.interrupted = False
        self.on_result = lambda: None

    def _launch(self, spec: RunSpec) -> None:
        out = self.out_dir / "runs" / spec.name
        out.mkdir(parents=True, exist_ok=True)
        cmd = run_command(self.scenario, spec, out, robots=self.robots, duration=self.duration,
                          overrides=self.overrides)
        try:
            with open(out / "sweep.log", "wb") as log:
                log.write((" ".join(cmd) + "\n\n").encode())
                log.flush()
                proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                        stderr=subprocess.STDOUT, close_fds=True,
                                        start_new_session=True, preexec_fn=_child_setup)
        except OSError as exc:
            self.log(f"{spec.name}: cannot start: {exc}")
            self._record(RunResult(spec, STATUS_FAILED, None))
            return
        self.running.append(_Running(spec, proc, out, time.monotonic()))

    def _record(self, result: RunResult) -> None:
        self.results[result.spec.index] = result
        n = len(self.results)
        code = "" if result.exit_code is None else f" (exit {result.exit_code})"
        self.log(f"[{n}/{len(self.runs)}] {result.spec.name}: {result.status}{code}, "
                 f"{result.wall_s:.1f} s")
        if result.status == STATUS_FAILED:
            tail = _tail(self.out_dir / "runs" / result.spec.name / "sweep.log")
            if tail:
                self.log("    " + tail.replace("\n", "\n    "))
        self.on_result()

    def _collect(self, r: _Running) -> None:
        code = r.proc.returncode
        metrics = _read_metrics(r.out)
        status = classify(code, metrics)
        self._record(RunResult(r.spec, status, code,
                               metrics if metrics is not None and status != STATUS_FAILED else {},
                               time.monotonic() - r.t0))

    def _reap_finished(self) -> None:
        still = []
        for r in self.running:
            if r.proc.poll() is None:
                still.append(r)
            else:
                self._collect(r)
        self.running = still

    def _stop_running(self) -> None:
        """SIGTERM every running run (each ends its robots and writes its results), wait, then
        SIGKILL the process group of any that is left; a second Ctrl-C kills at once."""
        for r in self.running:
            try:
                r.proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        end = time.monotonic() + TERMINATE_WAIT_S
        try:
            while time.monotonic() < end and any(r.proc.poll() is None for r in self.running):
                time.sleep(POLL_S)
        except KeyboardInterrupt:
            pass
        for r in self.running:
            if r.proc.poll() is None:
                try:
                    os.killpg(r.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            r.proc.wait()
        for r in self.running:
            self._collect(r)
        self.running = []

    def execute(self) -> None:
        """Run everything (or until Ctrl-C / SIGTERM: then stop and keep what finished)."""
        try:
            previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        except ValueError:   # not the main thread
            previous = None
        pending = list(self.runs)
        try:
            while pending or self.running:
                while pending and len(self.running) < self.jobs:
                    self._launch(pending.pop(0))
                self._reap_finished()
                time.sleep(POLL_S)
        except KeyboardInterrupt:
            self.interrupted = True
            self.log(f"interrupted: stopping {len(self.running)} running run(s), "
                     f"{len(pending)} not started")
            self._stop_running()
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- CLI

def default_jobs() -> int:
    """Half the CPUs: each run is already N robot processes plus a launcher (zenoh router and
    simulator), all busy while lockstep waits on the slowest of them; a run per CPU
    oversubscribes the machine, slows every run down and can turn the wall-clock lockstep
    deadline (run.deadline_s) into deadline misses that change the metrics being swept."""
    return max(1, (os.cpu_count() or 1) // 2)


_positive_int = positive_int        # the CLI's argparse type (tools.cli)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``shoal sweep`` (the scenario positional included)."""
    p.add_argument("scenario", help="a TOML file or a built-in scenario name")
    p.add_argument("--param", dest="params", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept scenario key and its values, TOML literals separated by commas, "
                        "e.g. faults.radio.loss=0,0.1,0.2 (repeatable: the grid is the product)")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=_positive_int, default=5, metavar="S",
                       help="run every grid point with seeds 1..S (default 5)")
    seeds.add_argument("--seed-list", metavar="K1,K2,...", help="run every grid point with these seeds")
    p.add_argument("--robots", type=int, help="number of robots of every run (run.robots)")
    p.add_argument("--duration", type=float, help="simulated seconds of every run (run.duration_s)")
    p.add_argument("--jobs", type=_positive_int, default=None, metavar="J",
                   help="runs at a time (default: half the CPUs, at least 1: each run is already "
                        "N+1 processes)")
    p.add_argument("--metrics", metavar="M1,M2,...",
                   help=f"metrics to plot and summarise (default {','.join(DEFAULT_PLOT_METRICS)}); "
                        f"{', '.join(ALWAYS_METRICS)} are always in the CSVs")
    p.add_argument("--out", type=Path, help="sweep folder (default results/sweep-NAME-TIME-PID)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key in every run (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no line per finished run")


def _prepare(args: argparse.Namespace):
    """Parse and validate everything; raises ScenarioError. Returns the sweep's definition."""
    if not args.params:
        raise ScenarioError("give at least one --param KEY=V1,V2,...")
    params = [parse_param(t) for t in args.params]
    keys = [p.key for p in params]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ScenarioError(f"--param {dup[0]} is given twice; give all its values in one --param")
    set_keys = {parse_set(s)[0] for s in args.overrides}
    reserved = {"run.seed": "--seeds / --seed-list",
                **({"run.robots": "--robots"} if args.robots is not None else {}),
                **({"run.duration_s": "--duration"} if args.duration is not None else {})}
    for k in keys:
        if k in reserved:
            raise ScenarioError(f"--param {k} conflicts with {reserved[k]}")
        if k in set_keys:
            raise ScenarioError(f"--param {k} conflicts with --set {k}")
    seeds = parse_seed_list(args.seed_list) if args.seed_list else list(range(1, args.seeds + 1))
    chosen = [m.strip() for m in args.metrics.split(",")] if args.metrics else list(DEFAULT_PLOT_METRICS)
    if not chosen or any(not m for m in chosen):
        raise ScenarioError(f"--metrics {args.metrics!r}: expected names separated by commas")
    check_metric_names(chosen)
    points, runs = expand_grid(params, seeds)
    cli = {"run.robots": args.robots, "run.duration_s": args.duration, "run.seed": seeds[0]}
    name = None
    for pt in points:
        try:
            sc = load_scenario(args.scenario, [*args.overrides, *pt.sets], cli)
        except ScenarioError as exc:
            msg = str(exc)
            for key, text, _ in pt.settings:   # name the --param, not the --set it became
                msg = msg.replace(f"(--set {key}={text})", f"(--param {key}={text})")
            raise ScenarioError(msg if "(--param " in msg else f"grid point {pt.label}: {msg}") from None
        name = name or sc.name
    scenario = args.scenario
    if Path(scenario).is_file():   # the runs get an absolute path: they may be started elsewhere
        scenario = str(Path(scenario).resolve())
    return scenario, name, params, seeds, chosen, points, runs


def run(args: argparse.Namespace) -> int:
    """``shoal sweep``: returns the exit status."""
    try:
        scenario, name, params, seeds, chosen, points, runs = _prepare(args)
    except ScenarioError as exc:
        print(f"shoal sweep: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    jobs = args.jobs or default_jobs()
    out_dir = args.out or Path("results") / f"sweep-{name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    if not make_out_dir(out_dir, "shoal sweep", "sweep folder"):
        return EXIT_BAD_INPUT
    columns = csv_metrics(chosen)
    (out_dir / "sweep.json").write_text(json.dumps({
        "scenario": args.scenario, "name": name,
        "params": {p.key: list(p.texts) for p in params}, "seeds": seeds,
        "robots": args.robots, "duration_s": args.duration, "overrides": list(args.overrides),
        "metrics": chosen, "jobs": jobs, "argv": sys.argv,
    }, indent=2) + "\n")
    print(f"shoal sweep: {name}: {len(points)} grid point(s) x {len(seeds)} seed(s) = {len(runs)} "
          f"runs, {jobs} at a time -> {out_dir}", file=sys.stderr)

    def log(line: str) -> None:
        print(f"shoal sweep: {line}", file=sys.stderr, flush=True)

    sweep = Sweep(scenario, runs, out_dir, jobs=jobs, robots=args.robots, duration=args.duration,
                  overrides=args.overrides, log=(lambda line: None) if args.quiet else log)
    csv_path, summary_path, png_path = out_dir / "sweep.csv", out_dir / "summary.csv", out_dir / "sweep.png"

    def write_csvs() -> list[dict]:   # after every run, so a killed sweep still leaves them
        results = list(sweep.results.values())
        write_sweep_csv(csv_path, params, results, columns, out_dir)
        rows = summarize(points, results, columns)
        write_summary_csv(summary_path, params, rows, columns)
        return rows

    sweep.on_result = write_csvs
    t0 = time.monotonic()
    sweep.execute()
    rows = write_csvs()
    results = sorted(sweep.results.values(), key=lambda r: r.spec.index)
    if rows:
        try:
            plot_sweep(png_path, params, rows, results, chosen,
                       title=f"{name}: {len(results)} runs, seeds {seeds[0]}..{seeds[-1]}"
                       if len(seeds) > 1 else f"{name}: {len(results)} runs, seed {seeds[0]}")
        except KeyboardInterrupt:
            pass
    counts = {s: sum(r.status == s for r in results)
              for s in (STATUS_OK, STATUS_ROBOT_FAILED, STATUS_INTERRUPTED, STATUS_FAILED)}
    print(summary_table(params, rows, chosen))
    print(f"\n  runs: {len(results)}/{len(runs)} finished in {time.monotonic() - t0:.1f} s ("
          + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + ")")
    print(f"  sweep.csv    {csv_path}\n  summary.csv  {summary_path}")
    if png_path.exists() and rows:
        print(f"  sweep.png    {png_path}")
    print(f"  runs         {out_dir / 'runs'}")
    if sweep.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if counts[STATUS_OK] == len(runs) else EXIT_SOME_FAILED


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="shoal sweep",
                                description="Run a scenario over a grid of parameters and seeds.")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
