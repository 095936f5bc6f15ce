"""Seed 001's Local Formation Transformation (eq. 11) and its safety constraint (eq. 9): where a
follower's slot goes as the obstacle density eta rises from 0 (the default slot) to 1 (its
place in the column behind the leader). Slots are (ahead, left) in the leader's frame, metres.
Not in a per-tick loop: the slots move once per LFT period, the check runs at start-up."""
from __future__ import annotations

import math

from .paths import wedge_slots

#: column_lon_eta values the automatic choice tries, the seed's linear psi^y (1.0) first.
LON_ETA_CHOICES = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3)


def formation_slots(n: int, leader: int, slots: list, side_m: float, ranks: list,
                    spacing_m: float) -> tuple[list, list]:
    """(slots0, col_lon): every robot's default slot relative to the leader's (``slots`` per id,
    or [] for the wedge of side_m with the leader at its apex and the others by id), and its
    column place ahead-back, -spacing_m x its rank (``ranks`` per id, or [] for the followers
    by id: 1, 2, ...)."""
    if not slots:
        base = wedge_slots(n, side_m)
        order = [leader] + [j for j in range(n) if j != leader]
        slots = [None] * n
        for k, j in enumerate(order):
            slots[j] = base[k]
    lx, ly = slots[leader]
    slots0 = [(float(s[0]) - lx, float(s[1]) - ly) for s in slots]   # leader at 0
    if ranks:
        rank = [float(r) for r in ranks]
    else:
        rank, k = [0.0] * n, 0
        for j in range(n):
            if j != leader:
                k += 1
                rank[j] = float(k)
    return slots0, [-spacing_m * rank[j] for j in range(n)]


def sig(x: float) -> float:
    """The logistic function, without overflow."""
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def lft_lateral(lat0: float, eta: float, k1: float, k2: float, normalise: bool = True) -> float:
    """psi^x of eq. 11 (our lateral axis): lat0 (1 - S(eta)), S rescaled to S(0) = 0, S(1) = 1
    with ``normalise``."""
    s = sig(k1 * (eta - k2))
    if normalise:
        s0 = sig(-k1 * k2)
        s1 = sig(k1 * (1.0 - k2))
        s = (s - s0) / (s1 - s0) if s1 > s0 else (1.0 if eta >= k2 else 0.0)
    return lat0 * (1.0 - s)


def lft_longitudinal(lon0: float, lon_col: float, eta: float, lon_eta: float = 1.0) -> float:
    """psi^y of eq. 11 (our longitudinal axis): linear from lon0 (eta 0) to lon_col, reached at
    eta = lon_eta and kept beyond (lon_eta = 1: the seed's linear psi^y, exactly)."""
    return lon0 + (lon_col - lon0) * min(1.0, eta / lon_eta)


def slot_target(slot0: tuple[float, float], lon_col: float, eta: float, k1: float, k2: float,
                normalise: bool, lon_eta: float) -> tuple[float, float]:
    """psi_i(eta) for a follower with default slot ``slot0`` and column place ``lon_col``."""
    return (lft_longitudinal(slot0[0], lon_col, eta, lon_eta),
            lft_lateral(slot0[1], eta, k1, k2, normalise))


def closest_slots(slots0: list, col_lon: list, leader: int, k1: float, k2: float,
                  normalise: bool, lon_eta: float, steps: int = 10) -> float:
    """Remark 1 (eq. 9): the smallest distance between two robots' slots, the followers' eta
    each on a grid of ``steps`` + 1 values in [0, 1], independently (the leader stays at its
    slot)."""
    grid = [k / steps for k in range(steps + 1)]
    curves = []
    for j, s0 in enumerate(slots0):
        if j == leader:
            curves.append([s0])
        else:
            curves.append([slot_target(s0, col_lon[j], e, k1, k2, normalise, lon_eta) for e in grid])
    best = math.inf
    for i in range(len(curves)):
        for j in range(i + 1, len(curves)):
            for a in curves[i]:
                for b in curves[j]:
                    d = math.hypot(a[0] - b[0], a[1] - b[1])
                    if d < best:
                        best = d
    return best


def choose_lon_eta(slots0: list, col_lon: list, leader: int, k1: float, k2: float,
                   normalise: bool, eps: float) -> tuple[float, float]:
    """The separation-keeping approach into the column: the seed's linear psi^y (lon_eta = 1)
    if it keeps eq. 9 (closest slots >= eps), else the largest lon_eta of LON_ETA_CHOICES that
    does, i.e. the follower drops back to its column place before it closes in sideways.
    Returns (lon_eta, closest); with none keeping eq. 9, the one with the largest closest."""
    best = None
    for lon_eta in LON_ETA_CHOICES:
        d = closest_slots(slots0, col_lon, leader, k1, k2, normalise, lon_eta)
        if d >= eps:
            return lon_eta, d
        if best is None or d > best[1]:
            best = (lon_eta, d)
    return best
