"""Run plots: a two-panel PNG of trajectories and metric series.

matplotlib is imported inside the functions (the CLI starts fast) and only through its
object API with the Agg canvas, so no global backend or pyplot state is touched.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .metrics import CONVERGED_E_D, lattice_links

Box = tuple[float, float, float, float]

VIEW_MARGIN_M = 1.0       # room around where the robots went
WALL_NEAR_M = 1.5         # an arena wall this close to that is drawn (the view reaches it)
WALL_PAD_M = 0.3          # room outside a wall that is drawn


def view_box(poses: np.ndarray, arena: Box | None = None, body_radius_m: float = 0.18,
             points: Sequence[np.ndarray] = (), margin_m: float = VIEW_MARGIN_M,
             wall_near_m: float = WALL_NEAR_M) -> Box:
    """(xmin, ymin, xmax, ymax) m to show: where the robots went (poses (..., 3)) and the
    ``points`` ((..., 2) arrays, e.g. goals), plus ``margin_m``; a side of the arena within
    ``wall_near_m`` of that is taken out to just past its wall, and no side goes further out
    than that (what lies beyond the walls is never shown)."""
    xy = [np.asarray(poses, dtype=np.float64)[..., :2].reshape(-1, 2)]
    xy += [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in points]
    xy = np.concatenate(xy)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if not len(xy):
        return tuple(arena) if arena is not None else (-1.0, -1.0, 1.0, 1.0)
    pad = margin_m + body_radius_m
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    if arena is not None:
        a_lo, a_hi = np.array(arena[:2], float), np.array(arena[2:], float)
        lo = np.where(lo - a_lo < wall_near_m, a_lo - WALL_PAD_M, lo)
        hi = np.where(a_hi - hi < wall_near_m, a_hi + WALL_PAD_M, hi)
        lo, hi = np.maximum(lo, a_lo - WALL_PAD_M), np.minimum(hi, a_hi + WALL_PAD_M)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _set_view(ax, box: Box) -> None:
    """Show exactly ``box`` at equal aspect (the axes box adapts, so no limit is ignored)."""
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(box[0], box[2])
    ax.set_ylim(box[1], box[3])


def plot_run(path: str | Path, t: np.ndarray, poses: np.ndarray, *,
             obstacles: Sequence[Any] = (), arena: Box | None = None,
             edges: Sequence[tuple[int, int]] = (),
             series: Mapping[str, np.ndarray] | None = None, title: str = "",
             threshold: float | None = CONVERGED_E_D, body_radius_m: float = 0.18,
             obstacle_offsets: np.ndarray | None = None, goals: Sequence[np.ndarray] = (),
             secondary: Mapping[str, np.ndarray] | None = None, lattice_d_u: float | None = None,
             outages: Sequence[tuple[int, float, float | None, str]] = (), dpi: int = 110) -> Path:
    """Write a PNG: left, the trajectories; right, the series over time. Returns the path.

    t (T,) s; poses (T, N, 3) [x m, y m, theta rad]; obstacles as scenario dicts
    ({"type": "circle", "center": [x, y], "radius": r} / {"type": "polygon", "points": [...]})
    or objects with ``to_dict()``; arena (xmin, ymin, xmax, ymax) m or None; edges (i, j) drawn
    between final positions; series name -> (T,) values, drawn with the threshold line;
    secondary name -> (T,) values on a second y axis (e.g. the tension energy).
    obstacle_offsets (T, K, 2) m: moving obstacles' displacement over time (their path is drawn
    dotted, their start outline dashed, the obstacle itself where it is at the end); goals: one
    (T, 2) or (2,) position track per goal beacon, drawn as a star (and its path if it moves).
    lattice_d_u (m): add a third panel, the lattice at the end, zoomed on the robots, with the
    links shorter than 1.3 d_u (green within 10 % of d_u, orange otherwise: lattice_quality).
    outages: (robot, down at s, back at s or None, cause) for every robot that went down (died,
    rebooted, hung): a shaded band on the series axis, a square where it was on the left.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = np.asarray(t, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    snapshot = lattice_d_u is not None and poses.ndim == 3 and len(poses) > 0
    fig = Figure(figsize=(18.0 if snapshot else 12.0, 5.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3 if snapshot else 2,
                        gridspec_kw={"width_ratios": [1.0, 1.0, 1.1] if snapshot else [1.0, 1.1]})
    left, right = axes[0], axes[-1]
    _draw_world(left, obstacles, arena, obstacle_offsets)
    _draw_goals(left, goals)
    _draw_trajectories(left, poses, edges, body_radius_m)
    if poses.ndim == 3 and poses.size:
        _set_view(left, view_box(poses, arena, body_radius_m, goals))
    if snapshot:
        _draw_lattice(axes[1], t, poses, float(lattice_d_u), body_radius_m, obstacles, arena,
                      obstacle_offsets, goals)
    _draw_series(right, t, series or {}, threshold, secondary or {})
    if outages:
        _draw_outages(left, right, t, poses, outages)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out


def _draw_world(ax, obstacles: Sequence[Any], arena: Box | None,
                offsets: np.ndarray | None = None) -> None:
    """Obstacles (grey) and arena walls (black) in world coordinates; a moving obstacle at its
    final place, with its start outline dashed and its path dotted."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    for k, o in enumerate(obstacles):
        o = o.to_dict() if hasattr(o, "to_dict") else o
        track = None if offsets is None or not np.any(offsets[:, k]) else offsets[:, k]
        shapes = [(track[-1], dict(fc="0.75", ec="0.4")), (track[0], dict(fill=False, ec="0.5", ls="--"))] \
            if track is not None else [((0.0, 0.0), dict(fc="0.75", ec="0.4"))]
        for (dx, dy), style in shapes:
            if o["type"] == "circle":
                cx, cy = o["center"]
                ax.add_patch(Circle((cx + dx, cy + dy), o["radius"], **style))
                ref = (cx, cy)
            elif o["type"] == "polygon":
                pts = np.asarray(o["points"], dtype=float)
                ax.add_patch(Polygon(pts + (dx, dy), closed=True, **style))
                ref = tuple(pts.mean(axis=0))
            else:
                raise ValueError(f"unknown obstacle type {o['type']!r}")
        if track is not None:
            ax.plot(ref[0] + track[:, 0], ref[1] + track[:, 1], ":", color="0.45", lw=0.8)
    if arena is not None:
        xmin, ymin, xmax, ymax = arena
        ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ec="k",
                               lw=2.0))


def _draw_goals(ax, goals: Sequence[np.ndarray]) -> None:
    """Goal beacons: a star where each is at the end, its path dotted if it moves."""
    for g in goals:
        g = np.asarray(g, dtype=float).reshape(-1, 2)
        if len(g) > 1 and np.ptp(g, axis=0).any():
            ax.plot(g[:, 0], g[:, 1], ":", color="goldenrod", lw=1.0, zorder=2)
        ax.plot(g[-1, 0], g[-1, 1], "*", color="goldenrod", mec="k", mew=0.5, ms=13, zorder=6)


def _draw_trajectories(ax, poses: np.ndarray, edges: Sequence[tuple[int, int]],
                       body_radius_m: float) -> None:
    """Thin paths, start crosses, final bodies with a heading tick, formation edges."""
    from matplotlib.patches import Circle

    n = poses.shape[1] if poses.ndim == 3 else 0
    colors = [f"C{i % 10}" for i in range(n)]
    if len(poses) and n:
        final = poses[-1]
        for i, j in edges:
            ax.plot(final[[i, j], 0], final[[i, j], 1], color="0.55", lw=0.8, ls="--", zorder=1)
        for i in range(n):
            x, y = poses[:, i, 0], poses[:, i, 1]
            ax.plot(x, y, color=colors[i], lw=0.8, zorder=2)
            ax.plot(x[0], y[0], "x", color=colors[i], ms=5, zorder=3)
            xf, yf, th = final[i]
            ax.add_patch(Circle((xf, yf), body_radius_m, fill=False, ec=colors[i], lw=1.2,
                                zorder=4))
            tip = (xf + body_radius_m * math.cos(th), yf + body_radius_m * math.sin(th))
            ax.plot([xf, tip[0]], [yf, tip[1]], color=colors[i], lw=1.2, zorder=4)
            if n <= 20:   # ids stay readable only for small swarms
                ax.annotate(str(i), (xf, yf), ha="center", va="center", fontsize=7, zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("trajectories (x start, circle final pose)")
    ax.grid(True, lw=0.3)


def _draw_outages(left, right, t: np.ndarray, poses: np.ndarray,
                  outages: Sequence[tuple[int, float, float | None, str]]) -> None:
    """Each robot's time down as a band over the metrics (labelled at its start), and where it
    was when it went down as a square on the trajectories."""
    end = float(t[-1]) if len(t) else 0.0
    for k, (rid, t1, t2, cause) in enumerate(outages):
        right.axvspan(t1, end if t2 is None else t2, color="0.85", alpha=0.6, lw=0, zorder=0)
        right.annotate(f"{rid}: {cause}", (t1, 1.0), xycoords=("data", "axes fraction"),
                       xytext=(2, -10 - 9 * (k % 4)), textcoords="offset points", fontsize=7, color="0.3")
        if len(t) and poses.ndim == 3:
            at = min(int(np.searchsorted(t, t1)), len(t) - 1)
            x, y = poses[at, rid, 0], poses[at, rid, 1]
            left.plot(x, y, "s", mfc="none", mec=f"C{rid % 10}", ms=9, mew=1.5, zorder=6)


def _draw_lattice(ax, t, poses, d_u, body_radius_m, obstacles, arena, offsets, goals) -> None:
    """The robots at the end and their lattice links, zoomed on the swarm."""
    from matplotlib.patches import Circle

    xy = poses[-1, :, :2]
    _draw_world(ax, obstacles, arena, offsets)
    _draw_goals(ax, [np.asarray(g, dtype=float).reshape(-1, 2)[-1:] for g in goals])
    ii, jj, good = lattice_links(xy, d_u)
    for i, j, ok in zip(ii, jj, good):
        ax.plot(xy[[i, j], 0], xy[[i, j], 1], color="tab:green" if ok else "tab:orange", lw=1.2, zorder=2)
    for x, y in xy:
        ax.add_patch(Circle((x, y), body_radius_m, fc="0.9", ec="0.2", lw=0.8, zorder=3))
    pad = 1.0 + body_radius_m
    _set_view(ax, (xy[:, 0].min() - pad, xy[:, 1].min() - pad, xy[:, 0].max() + pad, xy[:, 1].max() + pad))
    q = f"{np.mean(good):.2f}" if len(good) else "n/a"
    ax.set_title(f"lattice at t = {t[-1]:.1f} s: quality {q} (green: within 10 % of d_u = {d_u:g} m)",
                 fontsize=9)
    ax.set_xlabel("x [m]")
    ax.grid(True, lw=0.3)


def _draw_series(ax, t: np.ndarray, series: Mapping[str, np.ndarray], threshold: float | None,
                 secondary: Mapping[str, np.ndarray] | None = None) -> None:
    lines = []
    for name, values in series.items():
        lines += ax.plot(t, _checked(name, values, t), lw=1.2, label=name)
    if threshold is not None:          # E_D's convergence threshold; other series have none
        lines.append(ax.axhline(threshold, color="0.3", ls="--", lw=0.8, label=f"threshold {threshold:g}"))
    if secondary:
        ax2 = ax.twinx()
        for k, (name, values) in enumerate(secondary.items()):
            lines += ax2.plot(t, _checked(name, values, t), lw=1.0, color=f"C{len(series) + k + 1}",
                              label=f"{name} (right axis)")
        ax2.set_ylabel(", ".join(secondary))
    ax.set_xlabel("t [s]")
    ax.set_title("metrics")
    ax.grid(True, lw=0.3)
    if lines:
        ax.legend(handles=lines, loc="upper right", fontsize=8)


def _checked(name: str, values, t: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    if values.shape != t.shape:
        raise ValueError(f"series {name!r} has shape {values.shape}, t has {t.shape}")
    return values
