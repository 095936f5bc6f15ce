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


def obstacle_term(prox, pmax: float, R: float, k_o: float, clear: float, body: float,
                  reach2: float, bc: list, bs: list, nb_x: list, nb_y: list, valid: int,
                  ignore_robots: bool, gv_c: list, gv_gap: list) -> tuple[float, float, float, float, int]:
    """Seed 000's obstacle term (docs/rf-polygon.md 4.) from the proximity ring (beam b along
    (bc[b], bs[b])): the hits closer than R (and the ring's range) to the rim, a hit within
    sqrt(reach2) of one of the ``valid`` robots seen being no obstacle when ``ignore_robots``.
    Returns (u_obs x, u_obs y, E_obs, closest hit's rim distance or inf, number of governor
    constraints); appends each hit (cosine, gap - clear) to gv_c, gv_gap after the robots'."""
    n_gv = valid
    ox = oy = e_obs = 0.0
    rho_min = math.inf
    if not prox:
        return ox, oy, e_obs, rho_min, n_gv
    lim = R
    if 0.0 < pmax < lim:
        lim = pmax
    for b, rho in enumerate(prox):
        if not rho < lim:                          # no hit (also rejects NaN)
            continue
        if rho < 0.0:
            rho = 0.0
        if ignore_robots and valid:
            hx = (body + rho) * bc[b]
            hy = (body + rho) * bs[b]
            if hits_robot(hx, hy, nb_x, nb_y, valid, reach2):
                continue
        err = rho - R
        ox += 2.0 * k_o * err * bc[b]
        oy += 2.0 * k_o * err * bs[b]
        e_obs += k_o * err * err
        if rho < rho_min:
            rho_min = rho
        gv_c[n_gv] = bc[b]
        gv_gap[n_gv] = rho - clear
        n_gv += 1
    return ox, oy, e_obs, rho_min, n_gv
