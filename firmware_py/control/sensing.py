"""Readings made usable: neighbour readings as points sorted by (range, bearing), the goal
beacons (nearest, or beacon 0), proximity beams with the hits on visible robots' bodies opened.
Each function runs its loop once per tick (the apps call it, never per reading)."""
from __future__ import annotations

import math
from bisect import bisect_left

from .angles import PI as _PI, TWO_PI as _TWO_PI, wrap_angle

_INF = math.inf
_PRUNE_M = 1e-6              # open_beams' early exit: a robot this much beyond reach is not near the hit


class Pt:
    """A point in the robot's frame: range r, bearing a, Cartesian x, y (virtual: not a robot).
    ``s``, ``c``, ``reached`` are control.lattice.outside_group's scratch. The readings' points
    are a pool refilled each step (``points``); none is kept past a step."""
    __slots__ = ("r", "a", "x", "y", "virtual", "s", "c", "reached")

    def __init__(self, r: float, a: float, virtual: bool = False) -> None:
        self.r = r
        self.a = a
        self.x = r * math.cos(a)
        self.y = r * math.sin(a)
        self.virtual = virtual


def points(neighbours, pool: list[Pt]) -> list[Pt]:
    """Valid readings (range > 0, both finite) as points, sorted by (range, bearing): every later
    choice and every sum runs in this order, so the result does not depend on the order the
    sensor lists its readings in. The points are ``pool``'s (grown as needed), refilled."""
    raw = []
    append = raw.append
    fmod = math.fmod
    inf, pi, two_pi = _INF, _PI, _TWO_PI
    ninf = -inf
    for nb in neighbours:
        r, a = nb.range_m, nb.bearing_rad
        if r > 0.0 and r < inf and a > ninf and a < inf:   # r > 0 and both finite
            a = fmod(a + pi, two_pi)                  # wrap_angle(a), inlined
            if a <= 0.0:
                a += two_pi
            append((r, a - pi))
    raw.sort()
    n = len(raw)
    while len(pool) < n:
        pool.append(Pt(0.0, 0.0))
    pts = pool[:n]
    cos, sin = math.cos, math.sin
    for p, (r, a) in zip(pts, raw):                   # as Pt(r, a)
        p.r = r
        p.a = a
        p.x = r * cos(a)
        p.y = r * sin(a)
    return pts


def nearest_goal(obs) -> tuple[float, float] | None:
    """The nearest goal beacon of ``obs.goals`` as (range, bearing wrapped); ties by bearing;
    malformed entries skipped. None when no goal is in sight."""
    best = None
    for item in getattr(obs, "goals", None) or ():
        try:
            r, a = float(item[0]), float(item[1])
        except (TypeError, ValueError, IndexError):
            continue
        if not (r >= 0.0 and math.isfinite(r) and math.isfinite(a)):
            continue
        key = (r, wrap_angle(a))
        if best is None or key < best:
            best = key
    return best


def first_goal(obs) -> tuple[float, float] | None:
    """Goal beacon 0, the first entry of obs.goals, as (range m, bearing rad); None when there is
    none or it is malformed (a later beacon is not used instead)."""
    goals = obs.goals
    if not goals:
        return None
    try:
        r = float(goals[0][0])
        a = float(goals[0][1])
    except (TypeError, ValueError, IndexError):
        return None
    if not (r >= 0.0 and math.isfinite(r) and math.isfinite(a)):
        return None
    return r, a


def sure_bounds(limit2: float) -> tuple[float, float]:
    """(lo2, hi2) around a squared distance limit, for tests written ``dx ** 2 + dy ** 2 <
    limit2``: ``**`` is the C library's pow, which can differ from x * x by an ulp, so the cheap
    d2 = dx * dx + dy * dy (correctly rounded products) decides only where the two sums cannot
    disagree: d2 < lo2 is a pass, d2 > hi2 (and finite: ``**`` raises on an overflow) a fail;
    in between the ``**`` form decides, as it always did. 1e-12 relative, far above the few
    ulps the sums can differ by; outside 1e-280..1e280 ``**`` always decides."""
    if 1e-280 < limit2 < 1e280:
        return limit2 * (1.0 - 1e-12), limit2 * (1.0 + 1e-12)
    return -1.0, _INF


def beam_table(k: int, cache: dict) -> list[tuple[float, float, float]]:
    """(alpha, cos alpha, sin alpha) of each of K beams, alpha = 2 pi b / K (kept in ``cache``)."""
    trig = cache.get(k)
    if trig is None:
        trig = cache[k] = [(a, math.cos(a), math.sin(a)) for a in (_TWO_PI * b / k for b in range(k))]
    return trig


def open_beams(prox, pmax: float, body: float, tol: float, pts: list[Pt], cache: dict) -> list:
    """Per beam: (alpha, rho, hx, hy, cos alpha, sin alpha) for an obstacle hit (rad, m from the
    rim, hit point in m), None for an open beam (no hit, or a hit within ``tol`` of a visible
    robot's body). ``pts`` are sorted by range: only robots whose range is within the reach of
    the hit's (plus a margin far above rounding) can be near it, a window found by bisection.
    The test is (hx - x) ** 2 + (hy - y) ** 2 < reach^2, decided as ``sure_bounds`` says."""
    k = len(prox)
    reach = abs(body + tol)
    reach2 = reach ** 2                            # = (body + tol) ** 2
    lo2, hi2 = sure_bounds(reach2)
    trig = beam_table(k, cache)
    out: list = []
    append = out.append
    isfinite = math.isfinite
    rs = None
    n = len(pts)
    for b in range(k):
        rho = prox[b]
        if not (rho < pmax) or not isfinite(rho):     # no hit (or NaN)
            append(None)
            continue
        if rho < 0.0:                                 # = max(rho, 0.0), without the call
            rho = 0.0
        alpha, ca, sa = trig[b]
        rh = body + rho
        hx = rh * ca
        hy = rh * sa
        robot = False
        if n:
            if rs is None:
                rs = [p.r for p in pts]
            # any robot within reach makes the beam open: first those at least as far as the
            # hit (where the body it hit has its centre), then the nearer ones
            mid = bisect_left(rs, rh)
            hi = rh + reach + _PRUNE_M
            for j in range(mid, n):
                p = pts[j]
                if p.r > hi:
                    break
                dx = hx - p.x
                dy = hy - p.y
                d2 = dx * dx + dy * dy
                if d2 < lo2 or ((d2 <= hi2 or d2 == _INF) and dx ** 2 + dy ** 2 < reach2):
                    robot = True
                    break
            if not robot:
                for j in range(bisect_left(rs, rh - reach - _PRUNE_M, 0, mid), mid):
                    p = pts[j]
                    dx = hx - p.x
                    dy = hy - p.y
                    d2 = dx * dx + dy * dy
                    if d2 < lo2 or ((d2 <= hi2 or d2 == _INF) and dx ** 2 + dy ** 2 < reach2):
                        robot = True
                        break
        append(None if robot else (alpha, rho, hx, hy, ca, sa))
    return out


def own_pose(obs) -> tuple[float, float, float] | None:
    """obs.pose (the robot's localisation) as (x, y, theta) floats, or None when it is absent,
    malformed or not finite."""
    pose = getattr(obs, "pose", None)
    if pose is None:
        return None
    try:
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    except (TypeError, ValueError, IndexError):
        return None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        return None
    return x, y, th


def obstacle_points(prox, pmax: float, pose, body: float, reach: float, robots,
                    cluster: float) -> list:
    """World points (x, y) of the obstacle objects the proximity ring sees from ``pose``: the
    closest hit of each cluster of consecutive hits (neighbours closer than ``cluster`` m), a hit
    closer than ``reach`` to a seen robot's centre (``robots``: (id, world x, y, range)) being
    that robot, not an obstacle."""
    k = len(prox)
    if not k:
        return []
    x, y, th = pose
    pts = []                                       # (wx, wy, rho) or None
    for i, rho in enumerate(prox):
        if not (rho < pmax) or not math.isfinite(rho):
            pts.append(None)
            continue
        rho = max(rho, 0.0)
        a = th + _TWO_PI * i / k
        hx = x + (body + rho) * math.cos(a)
        hy = y + (body + rho) * math.sin(a)
        robot = False                          # any(...) over the robots, without the generator
        for _, rx, ry, _ in robots:
            if math.hypot(hx - rx, hy - ry) < reach:
                robot = True
                break
        if robot:
            pts.append(None)
            continue
        pts.append((hx, hy, rho))
    if all(q is None for q in pts):
        return []
    # Clusters of consecutive hits around the ring; start after a gap if there is one.
    start = 0
    for i in range(k):
        if pts[i] is None or pts[i - 1] is None or \
                math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]) > cluster:
            start = i
            break
    out = []
    best = None
    prev = None
    for m in range(k):
        q = pts[(start + m) % k]
        if q is None:
            if best is not None:
                out.append(best)
            best = prev = None
            continue
        if prev is not None and math.hypot(q[0] - prev[0], q[1] - prev[1]) > cluster:
            out.append(best)
            best = None
        if best is None or q[2] < best[2]:
            best = q
        prev = q
    if best is not None:
        out.append(best)
    return [(q[0], q[1]) for q in out]
