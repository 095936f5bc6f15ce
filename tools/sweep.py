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
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import difflib
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from .cli import make_out_dir, positive_int
from .scenario import ScenarioError, load_scenario, parse_set

EXIT_OK, EXIT_SOME_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

# Written for every run, whatever --metrics says.
ALWAYS_METRICS = ("completed", "formation_error_final", "convergence_time_s", "shape_error_final",
                  "min_pair_distance_m", "collisions", "radio_loss_fraction",
                  "radio_latency_mean_ms")
DEFAULT_PLOT_METRICS = ("formation_error_final", "convergence_time_s", "min_pair_distance_m",
                        "collisions")
# Metrics not stored under their own name in metrics.json.
DERIVED_METRICS = {
    "radio_loss_fraction": "links.radio.dropped / links.radio.sent (None when nothing was sent)",
    "radio_latency_mean_ms": "links.radio.latency_mean_ms",
    "radio_latency_p99_ms": "links.radio.latency_p99_ms",
    "robots_died_count": "len(robots_died)",
    "robots_failed_count": "len(robots_failed)",
}
# Numeric top-level keys of metrics.json (tools/results.compute_metrics). Dotted paths into
# its tables (links.radio.*, transport.*, messages.*) are accepted too.
TOP_LEVEL_METRICS = (
    "robots", "seed", "duration_s", "completed", "interrupted", "wall_s", "total_wall_s",
    "realtime_factor", "robot_ticks_per_s", "formation_error_mean", "formation_error_final",
    "convergence_time_s", "shape_error_final", "min_pair_distance_m", "collisions",
    "collisions_robot_robot", "collisions_robot_obstacle", "deadline_misses",
    "radio_broadcasts", "host_lag_events", "robots_joined",
)
DOTTED_PREFIXES = ("links.", "transport.", "messages.")
CONVERGENCE = "convergence_time_s"

STATUS_OK, STATUS_ROBOT_FAILED = "ok", "robot-failed"
STATUS_INTERRUPTED, STATUS_FAILED = "interrupted", "failed"
COUNTED = (STATUS_OK, STATUS_ROBOT_FAILED)   # statuses whose metrics enter the summary

TERMINATE_WAIT_S = 20.0   # after SIGTERM, how long a run may take to write its results
POLL_S = 0.05
PR_SET_PDEATHSIG = 1


# --------------------------------------------------------------------------- the grid

@dataclass(frozen=True)
class Param:
    """One swept key: its values as typed (``texts``) and as parsed (``values``)."""
    key: str
    texts: tuple[str, ...]
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Point:
    """One grid point: ``index`` in grid order and ((key, text, value), ...) per parameter."""
    index: int
    settings: tuple[tuple[str, str, Any], ...]

    @property
    def name(self) -> str:
        """A folder-safe name such as ``p001_loss=0.5`` (the index keeps names unique)."""
        parts = [f"{key.rsplit('.', 1)[-1]}={text}" for key, text, _ in self.settings]
        tail = re.sub(r"[^A-Za-z0-9._=+-]+", "_", "_".join(parts))[:60]
        return f"p{self.index:03d}" + (f"_{tail}" if tail else "")

    @property
    def sets(self) -> list[str]:
        """The ``--set`` overrides of this point, as the user typed the values."""
        return [f"{key}={text}" for key, text, _ in self.settings]

    @property
    def label(self) -> str:
        return ", ".join(f"{key}={text}" for key, text, _ in self.settings)


@dataclass(frozen=True)
class RunSpec:
    """One run of the sweep: a grid point and a seed; ``index`` orders the rows."""
    index: int
    point: Point
    seed: int

    @property
    def name(self) -> str:
        return f"{self.point.name}-seed{self.seed}"


def split_values(text: str) -> list[str]:
    """Split a comma-separated list of TOML literals; commas inside [], {} or quotes stay.

    '0,100,200' -> ['0', '100', '200']; '[1, 2],[3, 4]' -> ['[1, 2]', '[3, 4]'].
    Raises ValueError on an empty item or unbalanced brackets or quotes.
    """
    items, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = ""
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ValueError(f"unbalanced {ch!r}")
        elif ch == "," and depth == 0:
            items.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    if quote or depth:
        raise ValueError("unbalanced quotes or brackets")
    items.append("".join(cur).strip())
    if any(not it for it in items):
        raise ValueError("empty value")
    return items


def parse_param(text: str) -> Param:
    """'KEY=V1,V2,...' -> Param; each value parsed exactly as ``--set KEY=V`` would parse it.

    Raises ScenarioError.
    """
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise ScenarioError(f"--param {text!r}: expected KEY=V1,V2,... e.g. faults.radio.loss=0,0.1,0.2")
    try:
        texts = split_values(values)
    except ValueError as exc:
        raise ScenarioError(f"--param {text!r}: {exc}") from None
    if len(set(texts)) != len(texts):
        raise ScenarioError(f"--param {text!r}: a value is repeated")
    return Param(key, tuple(texts), tuple(parse_set(f"{key}={t}")[1] for t in texts))


def parse_seed_list(text: str) -> list[int]:
    """'3,7,9' -> [3, 7, 9] (distinct integers >= 0). Raises ScenarioError."""
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise ScenarioError(f"--seed-list {text!r}: expected integers, e.g. 3,7,9") from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ScenarioError(f"--seed-list {text!r}: seeds must be distinct integers >= 0")
    return seeds


def expand_grid(params: Sequence[Param], seeds: Sequence[int]) -> tuple[list[Point], list[RunSpec]]:
    """The grid points (cartesian product, first parameter outermost) and the runs (each point
    times each seed, in that order)."""
    points = [Point(i, tuple((p.key, t, v) for p, (t, v) in zip(params, combo)))
              for i, combo in enumerate(itertools.product(*(list(zip(p.texts, p.values))
                                                            for p in params)))]
    runs = [RunSpec(k, pt, s) for k, (pt, s) in enumerate((pt, s) for pt in points for s in seeds)]
    return points, runs


# --------------------------------------------------------------------------- metrics

def check_metric_names(names: Iterable[str]) -> None:
    """Fail on a metric name that is neither known nor a dotted path into metrics.json."""
    known = list(TOP_LEVEL_METRICS) + list(DERIVED_METRICS)
    for name in names:
        if name in known or (name.startswith(DOTTED_PREFIXES) and not name.endswith(".")):
            continue
        m = difflib.get_close_matches(name, known, n=1)
        hint = f" — did you mean '{m[0]}'?" if m else ""
        raise ScenarioError(f"--metrics: unknown metric '{name}'{hint} (known: {', '.join(known)}; "
                            f"or a dotted path such as links.radio.latency_p99_ms)")


def metric_value(metrics: Mapping, name: str) -> Any:
    """A metric of a run's metrics.json by name (derived, top-level or dotted); None if absent."""
    radio = (metrics.get("links") or {}).get("radio") or {}
    if name == "radio_loss_fraction":
        sent, dropped = radio.get("sent"), radio.get("dropped")
        return dropped / sent if sent and dropped is not None else None
    if name == "radio_latency_mean_ms":
        return radio.get("latency_mean_ms")
    if name == "radio_latency_p99_ms":
        return radio.get("latency_p99_ms")
    if name in ("robots_died_count", "robots_failed_count"):
        v = metrics.get(name[:-len("_count")])
        return len(v) if isinstance(v, list) else None
    v: Any = metrics
    for part in name.split("."):
        if not isinstance(v, Mapping) or part not in v:
            return None
        v = v[part]
    return v


def as_number(v: Any) -> float | None:
    """A finite float of a metric value (bools as 0/1), or None."""
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def stats(values: Iterable[Any]) -> dict[str, float | None]:
    """mean, std (sample, ddof=1; None with < 2 values), min, max of the non-null values."""
    xs = [x for x in (as_number(v) for v in values) if x is not None]
    if not xs:
        return {"mean": None, "std": None, "min": None, "max": None}
    mean = sum(xs) / len(xs)
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else None
    return {"mean": mean, "std": std, "min": min(xs), "max": max(xs)}


@dataclass
class RunResult:
    """What one finished (or never started) run left: status, exit code and its metrics."""
    spec: RunSpec
    status: str
    exit_code: int | None
    metrics: dict = field(default_factory=dict)
    wall_s: float = 0.0


def classify(exit_code: int | None, metrics: dict | None) -> str:
    if exit_code == 130:
        return STATUS_INTERRUPTED
    if metrics is None or exit_code not in (0, 1):
        return STATUS_FAILED
    return STATUS_OK if exit_code == 0 else STATUS_ROBOT_FAILED


def summarize(points: Sequence[Point], results: Iterable[RunResult],
              metric_names: Sequence[str]) -> list[dict]:
    """One summary row per grid point that has at least one finished run, in grid order.

    Keys: point, runs, ok_runs (runs whose metrics count: ok or robot-failed), converged_fraction
    (share of counted runs with a non-null convergence_time_s; None without counted runs), and
    for each metric NAME_mean, NAME_std, NAME_min, NAME_max over the counted runs.
    """
    by_point: dict[int, list[RunResult]] = {}
    for r in results:
        by_point.setdefault(r.spec.point.index, []).append(r)
    rows = []
    for pt in points:
        rs = by_point.get(pt.index)
        if not rs:
            continue
        counted = [r for r in rs if r.status in COUNTED]
        conv = [metric_value(r.metrics, CONVERGENCE) for r in counted]
        row: dict[str, Any] = {"point": pt, "runs": len(rs), "ok_runs": len(counted),
                               "converged_fraction": (sum(c is not None for c in conv) / len(conv)
                                                      if conv else None)}
        for name in metric_names:
            for k, v in stats(metric_value(r.metrics, name) for r in counted).items():
                row[f"{name}_{k}"] = v
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- output files

def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def csv_metrics(chosen: Sequence[str]) -> list[str]:
    """The metric columns: the always-written ones, then the other chosen ones."""
    return list(ALWAYS_METRICS) + [m for m in chosen if m not in ALWAYS_METRICS]


def write_sweep_csv(path: Path, params: Sequence[Param], results: Sequence[RunResult],
                    metric_names: Sequence[str], out_dir: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", *(p.key for p in params), "seed", "status", "exit_code",
                    *metric_names, "run_dir"])
        for r in sorted(results, key=lambda r: r.spec.index):
            w.writerow([r.spec.point.name, *(text for _, text, _ in r.spec.point.settings),
                        r.spec.seed, r.status, _cell(r.exit_code),
                        *(_cell(metric_value(r.metrics, m)) for m in metric_names),
                        str(Path("runs") / r.spec.name)])


def write_summary_csv(path: Path, params: Sequence[Param], rows: Sequence[dict],
                      metric_names: Sequence[str]) -> None:
    stat_cols = [f"{m}_{k}" for m in metric_names for k in ("mean", "std", "min", "max")]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", *(p.key for p in params), "runs", "ok_runs", "converged_fraction",
                    *stat_cols])
        for row in rows:
            pt: Point = row["point"]
            w.writerow([pt.name, *(text for _, text, _ in pt.settings), row["runs"],
                        row["ok_runs"], _cell(row["converged_fraction"]),
                        *(_cell(row[c]) for c in stat_cols)])


def _num(v: Any) -> float:
    x = as_number(v)
    return math.nan if x is None else x


def plot_sweep(path: Path, params: Sequence[Param], rows: Sequence[dict],
               results: Sequence[RunResult], metric_names: Sequence[str], *,
               title: str = "", dpi: int = 100) -> Path:
    """sweep.png: per metric, mean +- std over seeds against the first parameter, one line per
    combination of the other parameters, each counted run as a faint dot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x_param = params[0] if params else None
    numeric_x = x_param is not None and all(as_number(v) is not None and not isinstance(v, bool)
                                            for v in x_param.values)

    def x_of(pt: Point) -> float:
        if x_param is None:
            return 0.0
        _, text, value = pt.settings[0]
        return float(value) if numeric_x else float(x_param.texts.index(text))

    def group_of(pt: Point) -> tuple[str, ...]:
        return tuple(text for _, text, _ in pt.settings[1:])

    others = [p.key for p in params[1:]]
    groups: list[tuple[str, ...]] = []
    for row in rows:
        g = group_of(row["point"])
        if g not in groups:
            groups.append(g)
    counted = [r for r in results if r.status in COUNTED]

    n = len(metric_names)
    ncols = 1 if n == 1 else 2
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(6.0 * ncols, 4.0 * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    colors = [f"C{i % 10}" for i in range(max(1, len(groups)))]
    all_x = [x_of(r["point"]) for r in rows]
    for ax, metric in zip(axes, metric_names):
        finite = False
        for g, color in zip(groups, colors):
            grow = sorted((r for r in rows if group_of(r["point"]) == g), key=lambda r: x_of(r["point"]))
            xs = [x_of(r["point"]) for r in grow]
            mean = [_num(r[f"{metric}_mean"]) for r in grow]
            std = [_num(r[f"{metric}_std"]) for r in grow]
            if len(others) == 1:
                label = g[0]
            else:
                label = ", ".join(f"{k}={t}" for k, t in zip(others, g)) or None
            ax.plot(xs, mean, "o-", color=color, label=label, lw=1.6, ms=4)
            lo = [m - s for m, s in zip(mean, std)]
            hi = [m + s for m, s in zip(mean, std)]
            ax.fill_between(xs, lo, hi, color=color, alpha=0.18, lw=0)
            dots = [(x_of(r.spec.point), _num(metric_value(r.metrics, metric)))
                    for r in counted if group_of(r.spec.point) == g]
            if dots:
                ax.scatter([d[0] for d in dots], [d[1] for d in dots], s=12, color=color,
                           alpha=0.35, lw=0)
            finite = finite or any(math.isfinite(m) for m in mean)
            if metric == CONVERGENCE:   # the share converged, at the foot of the panel
                for r, x in zip(grow, xs):
                    frac = r["converged_fraction"]
                    if frac is not None and frac < 1.0:
                        ax.annotate(f"{frac:.0%}", (x, 0.02 + 0.05 * groups.index(g)),
                                    xycoords=ax.get_xaxis_transform(), ha="center",
                                    fontsize=7, color=color)
        if not finite:
            ax.text(0.5, 0.5, "no run converged" if metric == CONVERGENCE else "no data",
                    transform=ax.transAxes, ha="center", va="center", color="0.4")
        if all_x:
            lo_x, hi_x = min(all_x), max(all_x)
            pad = 0.05 * (hi_x - lo_x) if numeric_x and hi_x > lo_x else 0.4
            ax.set_xlim(lo_x - pad, hi_x + pad)
        ax.set_title(metric + (" (converged runs; % = share converged)" if metric == CONVERGENCE
                               else ""),
                     fontsize=10)
        ax.set_xlabel(x_param.key if x_param else "")
        ax.grid(True, alpha=0.3)
        if x_param is not None and not numeric_x:
            ax.set_xticks(range(len(x_param.texts)), list(x_param.texts))
        if len(groups) > 1:
            ax.legend(title=others[0] if len(others) == 1 else None, fontsize=8, title_fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=dpi)
    return path


def _short(v: Any) -> str:
    return "-" if v is None else f"{v:.3g}"


def summary_table(params: Sequence[Param], rows: Sequence[dict], metric_names: Sequence[str]) -> str:
    """A compact text table: one line per grid point, mean±std of each chosen metric."""
    head = [p.key.rsplit(".", 1)[-1] for p in params] + ["ok/runs"] + list(metric_names) + ["converged"]
    body = []
    for row in rows:
        pt: Point = row["point"]
        cells = [text for _, text, _ in pt.settings] + [f"{row['ok_runs']}/{row['runs']}"]
        for m in metric_names:
            mean, std = row[f"{m}_mean"], row[f"{m}_std"]
            cells.append(_short(mean) + ("" if std is None else f"±{std:.2g}"))
        frac = row["converged_fraction"]
        cells.append("-" if frac is None else f"{frac:.0%}")
        body.append(cells)
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    return "\n".join("  " + "  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in [head, *body])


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
