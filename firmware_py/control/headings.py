"""Relative headings from exchanged bearings (lft 1., docs/lft.md): with alpha_ij what robot i
sees of j and alpha_ji what j sees of i at the same tick, phi_j - phi_i = wrap(alpha_ij -
alpha_ji + pi). Once per tick, over the robots (not inside a per-message loop)."""
from __future__ import annotations

import math

from .angles import wrap_angle


def update_relative_headings(me: int, n: int, t: float, dt: float, w_me: float, timeout: float,
                             gain: float, rel: list, rel_t: list, rx_t: list, rx_w: list,
                             rx_new: list, rx_bear: list, prev_bear: dict) -> None:
    """Update rel[j] (phi_j - phi_i) and rel_t[j] (its time) in place for every other robot j:
    propagate by (omega_j - omega_i) dt while j's broadcast is fresh, and where j's new bearings
    (rx_bear[j][me], one tick old) pair with this robot's own of the last tick (prev_bear[j]),
    filter the measurement in with ``gain`` (1 = take it), or take it if the estimate expired."""
    for j in range(n):
        if j == me:
            continue
        fresh = t - rx_t[j] <= timeout
        have = t - rel_t[j] <= timeout
        prop = rel[j] + (rx_w[j] - w_me) * dt if fresh else rel[j]
        meas = None
        if rx_new[j]:
            a_ji = rx_bear[j].get(me)
            a_ij = prev_bear.get(j)
            if a_ji is not None and a_ij is not None:
                meas = wrap_angle(a_ij - a_ji + math.pi + (rx_w[j] - w_me) * dt)
        if meas is not None:
            rel[j] = wrap_angle(prop + gain * wrap_angle(meas - prop)) if have else meas
            rel_t[j] = t
        elif have:
            rel[j] = wrap_angle(prop)


def leader_heading(me: int, n: int, lid: int, t: float, timeout: float, rel: list, rel_t: list,
                   rx_t: list, rx_hops: list, rx_psi: list, hops_none: int) -> tuple:
    """(psi, hops): phi_L - phi_i from the leader directly (1 hop) when its estimate is fresh,
    else through the fresh neighbour with the fewest hops (psi_j + (phi_j - phi_i)); (None,
    hops_none) if there is none."""
    if t - rel_t[lid] <= timeout:
        return rel[lid], 1
    best, best_h = None, hops_none
    for j in range(n):
        if j == me or j == lid:
            continue
        h = rx_hops[j]
        if h < best_h - 1 and t - rx_t[j] <= timeout and t - rel_t[j] <= timeout:
            best, best_h = j, h + 1
    if best is None:
        return None, hops_none
    return wrap_angle(rel[best] + rx_psi[best]), best_h
