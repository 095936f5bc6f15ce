"""A proximity ring as seed 001's LFT reads it (lft 4.): the beam hit points that are not robots,
and the obstacle density of a field of view (body frame, x ahead; metres, radians). Once per
tick (hits) and once per LFT period (density): not inside a per-candidate loop."""
from __future__ import annotations

import math

from .angles import TWO_PI as _TWO_PI, wrap_angle


def beam_hits(prox, pmax: float, body: float, robot_tol: float, robots: list) -> list:
    """Hit points (x, y, beam angle) of the beams shorter than pmax (distances from the rim,
    beam b of k at 2 pi b / k) that lie farther than body + robot_tol from every robot centre
    (x, y, ...) of ``robots``."""
    k = len(prox)
    if not k:
        return []
    reach = body + robot_tol
    out = []
    for b, rho in enumerate(prox):
        if not (rho < pmax) or not math.isfinite(rho):
            continue
        if rho < 0.0:
            rho = 0.0
        a = _TWO_PI * b / k
        hx = (body + rho) * math.cos(a)
        hy = (body + rho) * math.sin(a)
        robot = False
        for x, y, _, _ in robots:
            if math.hypot(hx - x, hy - y) < reach:
                robot = True
                break
        if not robot:
            out.append((hx, hy, wrap_angle(a)))
    return out


def density(k: int, hits: list, centre: float, half: float, limit: float, body: float) -> float:
    """eta of a field of view: the fraction of the k beams within +-half of ``centre`` whose hit
    (of ``hits``) is closer than ``limit`` from the rim."""
    if not k:
        return 0.0
    total = 0
    for b in range(k):
        if abs(wrap_angle(_TWO_PI * b / k - centre)) <= half + 1e-9:
            total += 1
    if not total:
        return 0.0
    cnt = 0
    for hx, hy, a in hits:
        if abs(wrap_angle(a - centre)) <= half + 1e-9 and math.hypot(hx, hy) - body < limit:
            cnt += 1
    return cnt / total
