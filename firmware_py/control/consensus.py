"""Consensus over the radio: the swarm's total energy from the latest broadcasts, and the
chirality vote of the seed-000 polygon apps (which way the ring i-1, i, i+1 turns)."""
from __future__ import annotations

import math

TINY = 1e-12


def total_energy(e_local: float, rx_e: list, rx_t: list, cutoff: float) -> float:
    """E_tot = (own E_local + the received E_local of every source heard since ``cutoff``) / 2:
    each edge's energy is counted from both of its ends."""
    total = e_local
    for j in range(len(rx_t)):
        if rx_t[j] >= cutoff:
            total += rx_e[j]
    return 0.5 * total


def turn_sign(ax: float, ay: float, bx: float, by: float, min_turn: float) -> int:
    """sigma: the sign of turn = (b x a) / (|a| |b|) for a = p_{i-1} - p_i, b = p_{i+1} - p_i
    (+1 counter-clockwise), 0 when |turn| <= min_turn or a or b (nearly) vanishes."""
    den = math.hypot(ax, ay) * math.hypot(bx, by)
    if den < TINY:
        return 0
    turn = (bx * ay - by * ax) / den
    if turn > min_turn:
        return 1
    if turn < -min_turn:
        return -1
    return 0


def majority(votes) -> int:
    """The sign of the sum of the votes; a tie goes to the first non-zero vote; 0 if none."""
    total = first = 0
    for s in votes:
        if s:
            total += s
            if not first:
                first = s
    return 1 if total > 0 else (-1 if total < 0 else first)


def mirror_pull(ax: float, ay: float, ex: float, ey: float, k_c: float) -> tuple[float, float] | None:
    """The pull 2 k_c (q - p_i) toward the mirror image q = 2 F of p_i across the line through
    its ring neighbours (which keeps both adjacent lengths); a = p_{i-1} - p_i, e = p_{i+1} -
    p_{i-1}, F the foot of the perpendicular from p_i. None when the neighbours coincide."""
    ee = ex * ex + ey * ey
    if not ee > TINY:
        return None
    t = -(ax * ex + ay * ey) / ee
    return 4.0 * k_c * (ax + t * ex), 4.0 * k_c * (ay + t * ey)
