"""plot_run writes a PNG for a small synthetic run."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.plots import plot_run
from tools.scenario import CircleObstacle, PolygonObstacle

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def small_run(n: int = 4, steps: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """n robots spiralling outwards: t (T,), poses (T, n, 3)."""
    t = np.linspace(0.0, 3.0, steps)
    a = t[:, None] + 2.0 * np.pi * np.arange(n)[None, :] / n
    r = 0.5 + 0.3 * t[:, None]
    return t, np.stack([r * np.cos(a), r * np.sin(a), a + math.pi / 2], axis=-1)


def is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data.startswith(PNG_MAGIC)


def test_plot_without_obstacles(tmp_path):
    t, poses = small_run()
    out = plot_run(tmp_path / "plot.png", t, poses)
    assert is_png(out)


def test_plot_with_everything(tmp_path):
    t, poses = small_run()
    obstacles = [{"type": "circle", "center": [2.0, 0.0], "radius": 0.3},
                 {"type": "polygon", "points": [[-2.0, -2.0], [-1.5, -2.0], [-1.5, -1.0]]},
                 CircleObstacle(center=(0.0, 2.5), radius=0.2),
                 PolygonObstacle(points=((1.0, 1.0), (1.5, 1.0), (1.2, 1.6)))]
    series = {"formation error E_D": np.exp(-t), "other": 0.5 * np.exp(-t)}
    out = plot_run(tmp_path / "sub" / "plot.png", t, poses, obstacles=obstacles,
                   arena=(-3.0, -3.0, 3.0, 3.0), edges=[(0, 1), (1, 2), (2, 3), (3, 0)],
                   series=series, title="synthetic")
    assert is_png(out)


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plot_moving_obstacles_goals_energy_and_lattice_snapshot(tmp_path):
    t, poses = small_run(n=7)
    offsets = np.zeros((len(t), 2, 2))
    offsets[:, 1, 1] = np.linspace(0.0, 2.0, len(t))            # obstacle 1 walks up 2 m
    goals = [np.array([2.5, 2.5]), np.column_stack([t, -t])]     # a fixed and a moving beacon
    common = dict(obstacles=[{"type": "circle", "center": [2.0, 0.0], "radius": 0.3},
                             {"type": "circle", "center": [0.0, -2.5], "radius": 0.2}],
                  obstacle_offsets=offsets, goals=goals, series={"lattice quality": np.linspace(0, 1, len(t))},
                  secondary={"groups": np.ones(len(t))})
    flat = plot_run(tmp_path / "a.png", t, poses, **common)
    wide = plot_run(tmp_path / "b.png", t, poses, lattice_d_u=0.6, **common)
    assert is_png(flat) and is_png(wide)
    (wf, hf), (ww, hw) = png_size(flat), png_size(wide)
    assert hf == hw and ww / hw == pytest.approx(18.0 / 5.5, rel=0.02) and wf / hf == pytest.approx(12.0 / 5.5, rel=0.02)


def test_plot_rejects_series_of_wrong_length(tmp_path):
    t, poses = small_run()
    with pytest.raises(ValueError, match="series 'bad'"):
        plot_run(tmp_path / "plot.png", t, poses, series={"bad": np.zeros(3)})


def test_importing_plots_does_not_import_matplotlib():
    """The CLI imports tools.plots at start-up; matplotlib loads only when a plot is drawn."""
    code = "import sys, tools.plots; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "False"


def test_view_zooms_to_where_the_robots_went_and_reaches_near_walls():
    from tools.plots import WALL_PAD_M, view_box
    t, poses = small_run()                                  # within about 1.5 m of the origin
    far = view_box(poses, arena=(-6.0, -6.0, 6.0, 6.0))
    assert all(-4.0 < v < 4.0 for v in far)                 # a 12 m arena, robots in the middle: zoomed in
    near = view_box(poses + np.array([4.0, 0.0, 0.0]), arena=(-6.0, -6.0, 6.0, 6.0))
    assert near[2] == 6.0 + WALL_PAD_M                      # the right wall is near: it is in view
    assert near[0] > -6.0                                   # the left one is not
    assert view_box(poses, arena=(-1.0, -1.0, 1.0, 1.0)) == (-1.0 - WALL_PAD_M,) * 2 + (1.0 + WALL_PAD_M,) * 2


def test_plots_log_no_library_warning(tmp_path, caplog):
    """Fish runs printed matplotlib's "Ignoring fixed x limits to fulfill fixed data aspect with
    adjustable data limits" (a logging warning, not a Python one): the lattice panel fixed both
    limits of an equal-aspect axes that adjusts its data limits. The panels now adjust their box."""
    import logging
    import warnings
    t = np.linspace(0.0, 3.0, 20)
    x, y = np.meshgrid(np.arange(6) * 0.52, np.arange(20) * 0.6)      # a school taller than wide
    poses = np.broadcast_to(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1), (len(t), x.size, 3)).copy()
    poses[..., 0] += t[:, None]
    with warnings.catch_warnings(), caplog.at_level(logging.WARNING):
        warnings.simplefilter("error")
        plot_run(tmp_path / "a.png", t, poses, arena=(-6.0, -6.0, 20.0, 16.0), lattice_d_u=0.6,
                 series={"lattice quality": np.linspace(0, 1, len(t))})
    assert not [r for r in caplog.records if r.name.startswith("matplotlib")], caplog.text
