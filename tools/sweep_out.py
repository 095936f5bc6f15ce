"""``shoal sweep``'s output: sweep.csv, summary.csv, sweep.png and the summary table printed at
the end (tools.sweep)."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

from .sweep_grid import (ALWAYS_METRICS, CONVERGENCE, COUNTED, Param, Point, RunResult, as_number,  # noqa: F401
                         metric_value)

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
