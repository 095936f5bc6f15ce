"""Rays against circles: the proximity beams' and the world's ray casts into round bodies and
obstacles (hostsim.world, hostsim.sensors). numpy; the rays against segments are in
hostsim/_kernels.c (``ray_segments_min``)."""
from __future__ import annotations

import numpy as np

RAY_EPS_M = 1e-9          # a hit this far behind a ray origin still counts (touching, at 0)

_RAY_CIRCLES_DIRECT = 4096   # ray-circle pairs up to which ray_circles tests every pair


def ray_circles(o, d, centres, radii, max_range) -> np.ndarray:
    """Nearest entry distance (M,) of rays o + t*d (o, d: (M, 2)) into circles (K,), inf if none.

    Only circles whose centre x lies within max_range + max radius of the ray origin are
    tested (a sorted sweep), so a swarm's worth of bodies costs O(M * neighbours), not O(M * K).
    """
    best = np.full(len(o), np.inf)
    reach = max_range + float(radii.max())
    if len(o) * len(centres) <= _RAY_CIRCLES_DIRECT:
        # Few pairs: test them all. Circles the band below would skip lie farther than
        # max_range, so they cannot change what the caller keeps (it caps at max_range).
        fx = o[:, None, 0] - centres[None, :, 0]
        fy = o[:, None, 1] - centres[None, :, 1]
        b = fx * d[:, 0, None] + fy * d[:, 1, None]
        c = fx * fx + fy * fy - radii[None, :] ** 2
        disc = b * b - c
        root = np.sqrt(np.maximum(disc, 0.0))
        t = c / np.where(b < 0.0, root - b, 1.0)
        hit = (b < 0.0) & (disc >= 0.0) & (t >= -RAY_EPS_M)
        return np.where(hit, np.maximum(t, 0.0), np.inf).min(axis=1, initial=np.inf)
    order = np.argsort(centres[:, 0], kind="stable")
    lo = np.searchsorted(centres[order, 0], o[:, 0] - reach, side="left")
    hi = np.searchsorted(centres[order, 0], o[:, 0] + reach, side="right")
    counts = hi - lo
    if counts.sum() == 0:
        return best
    ray = np.repeat(np.arange(len(o)), counts)            # candidate (ray, circle) pairs
    start = np.cumsum(counts) - counts
    circ = order[np.arange(len(ray)) + np.repeat(lo - start, counts)]
    fx, fy = o[ray, 0] - centres[circ, 0], o[ray, 1] - centres[circ, 1]
    near = np.flatnonzero(fx * fx + fy * fy < reach * reach)   # the band is wide in y
    return ray_circle_pairs(o, d, centres, radii, ray[near], circ[near], best)


def ray_circle_pairs(o, d, centres, radii, ray, circ, best) -> np.ndarray:
    """Lower best (M,) to the entry distance of each candidate pair (ray[k], circ[k]) that hits:
    rays o + t*d (o, d: (M, 2)), circles centres (K, 2), radii (K,). Returns best."""
    fx, fy = o[ray, 0] - centres[circ, 0], o[ray, 1] - centres[circ, 1]
    b = fx * d[ray, 0] + fy * d[ray, 1]                   # < 0 when heading towards the centre
    c = fx * fx + fy * fy - radii[circ] ** 2              # < 0 when the origin is inside
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    # Entry root -b - root, written as c / (-b + root) to avoid cancellation near contact.
    t = c / np.where(b < 0.0, root - b, 1.0)
    hit = (b < 0.0) & (disc >= 0.0) & (t >= -RAY_EPS_M)
    np.minimum.at(best, ray[hit], np.maximum(t[hit], 0.0))
    return best
