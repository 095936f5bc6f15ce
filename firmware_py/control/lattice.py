"""Seed 004's lattice geometry on control.sensing's points (robot frame, sorted by range): the
local-interaction target, the second neighbour, sectors, the passageway of a beam ring, the
group search and the unification sweep. The law behind each: docs/fish-school.md."""
from __future__ import annotations

import math

from .angles import PI as _PI, TWO_PI as _TWO_PI, wrap_angle
from .sensing import Pt, sure_bounds

_FOUR_PI = 4.0 * math.pi
_INF = math.inf
_SQRT3 = math.sqrt(3.0)
_TINY = 1e-9
_CELL_MARGIN = 1.001         # outside_group's grid cell: this times the group range
_GRID_MAX_CELLS_PER_PT = 16  # outside_group's grid, at most this many cells per reading (else a plain scan)


def local_interaction(p_i: tuple[float, float], p_s1: tuple[float, float],
                      p_s2: tuple[float, float], d_u: float) -> tuple[float, float]:
    """Seed Algorithm-1: the target point of robot i (any common frame, metres).

    p_t = centroid(p_i, p_s1, p_s2) + (d_u / sqrt 3) n, n the unit normal of s1-s2 on p_i's side
    (the left normal of s1 -> s2 when p_i is on the line). Coincident s1 and s2: the point at d_u
    from them toward p_i (away along +x if p_i coincides too).
    """
    xi, yi = p_i
    x1, y1 = p_s1
    x2, y2 = p_s2
    ex, ey = x2 - x1, y2 - y1
    length = math.hypot(ex, ey)
    if length < _TINY:
        dx, dy = xi - x1, yi - y1
        r = math.hypot(dx, dy)
        if r < _TINY:
            return x1 + d_u, y1
        return x1 + d_u * dx / r, y1 + d_u * dy / r
    nx, ny = -ey / length, ex / length                     # left normal of s1 -> s2
    mx, my = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    if nx * (xi - mx) + ny * (yi - my) < 0.0:
        nx, ny = -nx, -ny
    k = d_u / _SQRT3
    return (xi + x1 + x2) / 3.0 + k * nx, (yi + y1 + y2) / 3.0 + k * ny


def dist(p: Pt, q: Pt) -> float:
    return math.hypot(p.x - q.x, p.y - q.y)


def second(s1: Pt, pts: list[Pt]) -> Pt | None:
    """s2 = argmin_j |p_s1 - p_j| + |p_j - p_i| over pts other than s1 (first in pts on a tie).
    pts are sorted by range: once p_j's range alone reaches the best cost, no later p_j (its cost
    is at least its range) can beat it, and the scan stops."""
    best = None
    best_c = _INF
    hypot = math.hypot
    x1, y1 = s1.x, s1.y
    for p in pts:
        r = p.r
        if r >= best_c:
            break
        if p is s1:
            continue
        c = hypot(x1 - p.x, y1 - p.y) + r            # dist(s1, p) + p.r
        if c < best_c:
            best, best_c = p, c
    return best


def in_sector(pts: list[Pt], direction: float, half: float) -> list[Pt]:
    return [p for p in pts if abs(wrap_angle(p.a - direction)) <= half]


def first_in_sector(pts: list[Pt], direction: float, half: float) -> Pt | None:
    """in_sector(...)[0], or None when it is empty."""
    fmod = math.fmod
    for p in pts:
        a = fmod(p.a - direction + _PI, _TWO_PI)       # abs(wrap_angle(p.a - direction)) <= half
        if a <= 0.0:
            a += _TWO_PI
        if abs(a - _PI) <= half:
            return p
    return None


def passage(beams, ref: float, w_open: float, body: float, w_min: float, fov: float) -> float | None:
    """Direction (rad) of the maximum-favourite passageway of ``beams`` (control.sensing's
    open_beams), or None when none is seen.

    A passageway is a run of open beams between two obstacle hits spanning at most pi (an
    opening the robot can measure; wider runs are open space, not a passage). Its width is
    w = min(|h_a - h_b|, w_open), its centre lies on the run's bisector at the mean hit range d,
    and |f| = w / d^2 (seed eq. 1). Only passages at least ``w_min`` wide and within ``fov`` of
    ref compete; ties go to the one nearer to ref.
    """
    k = len(beams)
    hits = [b for b in range(k) if beams[b] is not None]
    if not hits or len(hits) == k:
        return None
    step = _TWO_PI / k
    best = None                                  # (-|f|, |offset|, direction)
    start = hits[0]
    b = start
    while True:                                  # walk the ring once, hit to hit
        nxt = (b + 1) % k
        run = 0
        while beams[nxt] is None:
            run += 1
            nxt = (nxt + 1) % k
        span = (run + 1) * step
        if run and span <= math.pi + 1e-9:
            ha, hb = beams[b], beams[nxt]
            w = min(math.hypot(ha[2] - hb[2], ha[3] - hb[3]), w_open)
            d = body + 0.5 * (ha[1] + hb[1])
            direction = wrap_angle(ha[0] + 0.5 * span)
            off = abs(wrap_angle(direction - ref))
            if w >= w_min and off <= fov:
                key = (-w / (d * d), off, direction)
                if best is None or key < best:
                    best = key
        b = nxt
        if b == start:
            break
    return None if best is None else best[2]


def sweep_from(du: list[Pt], ref: Pt, sense: float, sweep: float) -> tuple[float, Pt]:
    """Seed 4.4 sweep (sense -1 clockwise, +1 counter-clockwise) over D_u from ref, at most
    ``sweep`` rad a step: total turn and last hit."""
    cur = ref
    total = 0.0
    avail = [q for q in du if q is not ref]           # not yet used, in du's order
    fmod = math.fmod
    while total < _TWO_PI:
        nxt = None
        nxt_d = 0.0
        at = -1
        ca = cur.a
        for i, q in enumerate(avail):
            d = fmod(sense * (q.a - ca) + _FOUR_PI, _TWO_PI)
            if 0.0 < d <= sweep and d > nxt_d:
                nxt, nxt_d, at = q, d, i
        if nxt is None:
            break
        del avail[at]
        total += nxt_d
        cur = nxt
    return total, cur


def outside_group(pts: list[Pt], g: float | None, gr: float,
                  half: float) -> tuple[list[Pt], list[Pt]]:
    """(D_u, the candidates of UA before the cone test): D_u = the robots closer than the group
    range ``gr``; the candidates = the visible robots not connected to this robot by links
    shorter than ``gr`` (its own group, computed from its own readings: its local view of its
    group), within ``half`` of G when there is a G, in pts order. The search: ``_reach``. The
    firmware's own path is ``unification``, which needs less of it; this whole answer is the rule
    unification is tested against (tests/test_fish_fast_paths2.py)."""
    group = []
    rest = []
    for p in pts:
        if p.r < gr:
            group.append(p)
        else:
            rest.append(p)
    n_du = len(group)
    if g is None:
        for q in rest:
            q.s = True
        need = len(rest)
    else:
        fmod = math.fmod
        need = 0
        for q in rest:
            a = fmod(q.a - g + _PI, _TWO_PI)            # abs(wrap_angle(q.a - g)) <= half
            if a <= 0.0:
                a += _TWO_PI
            q.s = inside = abs(a - _PI) <= half
            need += inside
    if need and n_du:                                   # n_du > 0: the range is > 0
        need = _reach(group, rest, need, gr, pts[-1].r, len(pts))
    return group[:n_du], ([q for q in rest if q.s] if need else [])


def _reach(group: list[Pt], rest: list[Pt], need: int, gr: float, r_max: float, n_pts: int) -> int:
    """The search of outside_group and unification: ``group`` (D_u, not empty, range > 0) grows
    by the robots of ``rest`` connected to it by links shorter than ``gr``; a reached robot's
    ``q.s`` is cleared, and the search stops early once ``need`` (the number of robots of rest
    with ``q.s`` set) reaches 0, the number it returns (0, or the count of those never reached:
    the search then ran to the end). ``r_max``: the largest range of the readings, ``n_pts``
    their number.

    A breadth-first search from D_u over the robots not reached yet, the link test
    (x_p - x_q)^2 + (y_p - y_q)^2 < gr^2 made only between robots in neighbouring cells of a grid
    a little coarser than the range (robots two cells apart are farther than the range: the test
    would fail); it stops early once no robot with ``q.s`` is left unreached (the others do not
    matter to the callers). The group, a connected component, does not depend on the order of the
    search. Each cell's list holds the robots of the cell and of its two neighbours along y (a
    strip of three), so a reached robot looks at three lists for the 3 x 3 cells around it. The
    link test is (x_p - x_q) ** 2 + (y_p - y_q) ** 2 < gr^2, decided as
    control.sensing.sure_bounds says."""
    gr2 = gr * gr
    lo2, hi2 = sure_bounds(gr2)                         # the link test's (the docstring)
    inv = 1.0 / (gr * _CELL_MARGIN)                     # cells per metre
    floor = math.floor
    lo = floor(-r_max * inv) - 1                        # a margin of one empty cell all round
    rows = floor(r_max * inv) - lo + 2
    if rows * rows > _GRID_MAX_CELLS_PER_PT * n_pts + 64:
        return _reach_scan(group, rest, need, gr2)
    base = lo * rows + lo
    grid: list = [None] * (rows * rows)
    for p in group:
        p.c = floor(p.x * inv) * rows + floor(p.y * inv) - base
    for q in rest:
        q.c = c = floor(q.x * inv) * rows + floor(q.y * inv) - base
        q.reached = False
        cell = grid[c - 1]                              # the strips that hold q's cell
        if cell is None:
            grid[c - 1] = [q]
        else:
            cell.append(q)
        cell = grid[c]
        if cell is None:
            grid[c] = [q]
        else:
            cell.append(q)
        cell = grid[c + 1]
        if cell is None:
            grid[c + 1] = [q]
        else:
            cell.append(q)
    for p in group:                                     # grows as robots are reached
        if not need:
            break
        px, py = p.x, p.y
        b = p.c
        for cell in (grid[b - rows], grid[b], grid[b + rows]):
            if cell is not None:
                for q in cell:
                    if not q.reached:
                        dx = px - q.x
                        dy = py - q.y
                        d2 = dx * dx + dy * dy
                        if d2 < lo2 or ((d2 <= hi2 or d2 == _INF) and dx ** 2 + dy ** 2 < gr2):
                            q.reached = True
                            group.append(q)
                            need -= q.s
                            q.s = False
    return need


def _reach_scan(group: list[Pt], rest: list[Pt], need: int, gr2: float) -> int:
    """_reach's search without the grid (readings spread too far for one): each reached robot
    tests every robot not reached yet."""
    k = 0
    while need and k < len(group):
        p = group[k]
        k += 1
        px, py = p.x, p.y
        keep = []
        for q in rest:
            if (px - q.x) ** 2 + (py - q.y) ** 2 < gr2:
                group.append(q)
                need -= q.s
                q.s = False
            else:
                keep.append(q)
        rest = keep
    return need


def unification(pts: list[Pt], g: float | None, gr: float, half: float, sweep: float,
                margin: float) -> tuple[Pt, Pt | None] | None:
    """(s1, s2) of seed 4.4's unification rule, or None when UA is empty: ``gr`` the group
    range, ``half`` the half-width of A(G), ``sweep`` the sweep step, ``margin`` the widening
    of the group's cone each side. ``pts`` sorted by range (D_u, the robots closer than gr, lead).

    UA = the robots of outside_group's candidates (within ``half`` of G, not connected to this
    robot's group) outside the group's widened cone, and only its first one (s1) is used: so
    the cone, which depends on D_u alone, is found first (a robot surrounded by its group has
    no UA: no search), and the group search (``_reach``) stops as soon as every robot in the
    sector and outside the cone is reached (UA is then empty). Without D_u, UA is the
    candidates: the robots in the sector."""
    n_du = 0
    for p in pts:                                       # sorted: D_u is a prefix
        if not p.r < gr:
            break
        n_du += 1
    if not n_du:
        if g is None:
            if not pts:
                return None
            s1 = pts[0]
        else:
            s1 = first_in_sector(pts, g, half)
            if s1 is None:
                return None
        return s1, second(s1, pts)
    du = pts[:n_du]
    if g is None:
        ref = du[0]
    else:
        ref = min(du, key=lambda p: (abs(wrap_angle(p.a - g)), p.r, p.a))
    cw, rn = sweep_from(du, ref, -1.0, sweep)
    ccw, ln = sweep_from(du, ref, 1.0, sweep)
    span = cw + ccw
    if span >= _TWO_PI - sweep:
        return None                                   # surrounded by its group
    lo = rn.a - margin
    width = span + 2.0 * margin
    rest = pts[n_du:]
    fmod = math.fmod
    need = 0
    if g is None:
        for q in rest:
            q.s = out = fmod(q.a - lo + _FOUR_PI, _TWO_PI) > width
            need += out
    else:
        for q in rest:
            a = fmod(q.a - g + _PI, _TWO_PI)            # abs(wrap_angle(q.a - g)) <= half
            if a <= 0.0:
                a += _TWO_PI
            q.s = out = abs(a - _PI) <= half and fmod(q.a - lo + _FOUR_PI, _TWO_PI) > width
            need += out
    if not need:
        return None
    if not _reach(du, rest, need, gr, pts[-1].r, len(pts)):
        return None
    for s1 in rest:                                     # UA's first
        if s1.s:
            break
    s2 = rn if dist(s1, rn) + rn.r <= dist(s1, ln) + ln.r else ln
    return s1, s2
