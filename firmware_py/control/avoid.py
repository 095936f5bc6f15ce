"""Collision and obstacle avoidance helpers shared by the apps (vectors in the robot's frame:
the robot at the origin, x ahead, y to the left; metres)."""
from __future__ import annotations

import math


def keep_right(ux: float, uy: float, nb_x: list, nb_y: list, count: int,
               safety: float, contact: float, bias: float) -> tuple[float, float]:
    """Jam resolution ("keep right"): for each of the first ``count`` robots at (nb_x, nb_y)
    closer than ``safety`` (centre to centre), the part a > 0 of u that drives toward it is
    removed in proportion lam = (safety - r) / (safety - contact) (at most 1) and
    ``bias * lam * a`` is added to the right of the bearing, so a head-on pair sidesteps and
    passes instead of deadlocking."""
    span = safety - contact
    for q in range(count):
        x = nb_x[q]
        y = nb_y[q]
        r = math.hypot(x, y)
        if r >= safety:
            continue
        lam = (safety - r) / span if span > 0.0 else 1.0
        if lam > 1.0:
            lam = 1.0
        cx = x / r
        cy = y / r
        a = ux * cx + uy * cy
        if a > 0.0:                                    # remove lam * a along e_j, add it to the right
            la = lam * a
            ux += la * (bias * cy - cx)
            uy -= la * (bias * cx + cy)
    return ux, uy


def hits_robot(hx: float, hy: float, nb_x: list, nb_y: list, count: int, reach2: float) -> bool:
    """Whether a proximity hit point (hx, hy) lies within sqrt(reach2) of one of the first
    ``count`` robots seen at (nb_x, nb_y): that robot's body, not an obstacle."""
    for q in range(count):
        dx = hx - nb_x[q]
        dy = hy - nb_y[q]
        if dx * dx + dy * dy < reach2:
            return True
    return False
