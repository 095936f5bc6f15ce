"""Pieces the in-process test harnesses (rf, pose, lf, fish) share."""
from __future__ import annotations

import numpy as np


def random_start(n: int, seed: int, box: tuple[float, float, float, float],
                 min_sep_m: float = 0.5) -> np.ndarray:
    """(n, 3) poses uniform in box (x0, y0, x1, y1), pairwise >= min_sep_m, uniform headings
    (numpy Generator ``seed``, rejection sampling, one robot at a time)."""
    gen = np.random.default_rng(seed)
    lo, hi = np.asarray(box[:2], dtype=float), np.asarray(box[2:], dtype=float)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = gen.uniform(lo, hi)
        if all(np.hypot(*(p - q)) >= min_sep_m for q in pts):
            pts.append(p)
    poses = np.empty((n, 3))
    poses[:, :2] = np.array(pts)
    poses[:, 2] = gen.uniform(-np.pi, np.pi, size=n)
    return poses
