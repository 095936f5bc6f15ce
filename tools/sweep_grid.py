"""``shoal sweep``'s grid and statistics: ``--param`` values, the grid of points and runs, the
metrics a run's metrics.json gives, a run's status and the summary of a grid point (tools.sweep)."""
from __future__ import annotations

import difflib
import itertools
import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from .scenario import ScenarioError, parse_set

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
