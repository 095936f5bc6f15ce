"""The world: obstacles (static or moving), arena walls, collision resolution and ray queries.

Coordinates are metres in the world frame. Robots are discs of radius ``body_radius_m`` centred
on their pose (N, 3) ``[x, y, theta]``. Obstacles are circles and simple polygons (either
winding, convex or not); the optional arena is an axis-aligned rectangle of four walls that the
robots stay inside. An obstacle may move (``hostsim.motion``: it translates by an offset that is
a function of simulated time); ``World.set_time`` places every moving obstacle, and every query
after it (collisions, rays, line of sight) sees them there. Everything here is pure numpy and
deterministic.

Contact keys (hashable tuples of Python ints):
  ("robot", i, j)     robots i < j touch or overlap
  ("obstacle", i, k)  robot i touches obstacle k (index into ``World.obstacles``)
  ("wall", i, w)      robot i touches arena wall w: 0 bottom (ymin), 1 right (xmax),
                      2 top (ymax), 3 left (xmin)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

from hostsim._kernels import first_touch_robots, ray_segments_min
from hostsim.motion import Motion, make_motion
from hostsim.rays import RAY_EPS_M, ray_circles

OVERLAP_TOL_M = 1e-9      # relaxation stops once no overlap is deeper than this
CONTACT_SLOP_M = 1e-6     # a gap below this counts as contact, so resting contact persists
MAX_RELAX_ITERS = 10      # cap on sweeps; only jams of many robots reach it
MAX_PAIR_ITERS = 20       # cap on relaxation rounds per sweep (see _relax)
CANDIDATE_MARGIN_M = 0.02 # pairs and surfaces this close take part in the rounds, so a push
                          # into a near neighbour or wall is answered in the same sweep
COINCIDENT_M = 1e-12      # centres closer than this have no usable direction between them
TOUCH_M = CONTACT_SLOP_M + 1e-9   # first_touch: a gap below this may be acted on; the 1 nm guard
                                  # covers rounding between its arithmetic and resolve_collisions'

WALL_BOTTOM, WALL_RIGHT, WALL_TOP, WALL_LEFT = 0, 1, 2, 3
_WALL_IDS = np.arange(4)
_WALL_NORMALS = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])  # into the arena


@dataclass(frozen=True)
class Circle:
    """A circular obstacle: centre (x, y) in m, radius in m (> 0)."""
    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        if len(self.center) != 2:
            raise ValueError(f"Circle center must be (x, y), got {self.center!r}")
        cx, cy = float(self.center[0]), float(self.center[1])
        r = float(self.radius)
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise ValueError(f"Circle center must be finite, got {self.center!r}")
        if not (math.isfinite(r) and r > 0.0):
            raise ValueError(f"Circle radius must be finite and > 0, got {self.radius!r}")
        object.__setattr__(self, "center", (cx, cy))
        object.__setattr__(self, "radius", r)


@dataclass(frozen=True)
class Polygon:
    """A simple polygon obstacle: vertices ((x, y), ...) in m, either winding, >= 3 points.

    The closing edge (last vertex back to the first) is implicit.
    """
    points: tuple[tuple[float, float], ...]

    def __post_init__(self):
        pts = tuple(_as_point(p) for p in self.points)
        if len(pts) < 3:
            raise ValueError(f"Polygon needs at least 3 points, got {len(pts)}")
        if signed_area(pts) == 0.0:
            raise ValueError("Polygon has zero area (all points collinear)")
        object.__setattr__(self, "points", pts)


Obstacle = Union[Circle, Polygon]


def _as_point(p) -> tuple[float, float]:
    if len(p) != 2:
        raise ValueError(f"Polygon point must be (x, y), got {p!r}")
    x, y = float(p[0]), float(p[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"Polygon point must be finite, got {p!r}")
    return x, y


def signed_area(points: Sequence[tuple[float, float]]) -> float:
    """Shoelace area in m^2: > 0 for counter-clockwise vertices, < 0 for clockwise."""
    pts = np.asarray(points, dtype=np.float64)
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _edges(points) -> tuple[np.ndarray, np.ndarray]:
    """Edges (a (S, 2), b (S, 2)) of a closed vertex loop, zero-length edges dropped."""
    a = np.asarray(points, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    keep = np.any(a != b, axis=1)
    return a[keep], b[keep]


def _cross(ux, uy, vx, vy):
    """z component of the 2-D cross product u x v (broadcasts)."""
    return ux * vy - uy * vx


def _segments_intersect(px, py, qx, qy, ax, ay, bx, by) -> np.ndarray:
    """Whether closed segments p->q and a->b share a point (broadcasts; touching counts)."""
    ex, ey = bx - ax, by - ay
    fx, fy = qx - px, qy - py
    d1 = _cross(ex, ey, px - ax, py - ay)
    d2 = _cross(ex, ey, qx - ax, qy - ay)
    d3 = _cross(fx, fy, ax - px, ay - py)
    d4 = _cross(fx, fy, bx - px, by - py)
    straddle = (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0)
    # The bounding-box test only matters for collinear segments, where all d's are 0.
    boxes = ((np.minimum(px, qx) <= np.maximum(ax, bx))
             & (np.minimum(ax, bx) <= np.maximum(px, qx))
             & (np.minimum(py, qy) <= np.maximum(ay, by))
             & (np.minimum(ay, by) <= np.maximum(py, qy)))
    return straddle & boxes


def _crossings(px, py, ax, ay, bx, by) -> np.ndarray:
    """Even-odd rule: whether the ray from p towards +x crosses edge a->b (broadcasts)."""
    spans = (ay > py) != (by > py)
    dy = np.where(spans, by - ay, 1.0)   # spans implies by != ay
    x_cross = ax + (py - ay) * (bx - ax) / dy
    return spans & (px < x_cross)


def _point_segment_dist2(px, py, ax, ay, bx, by):
    """Squared distance (m^2) from points p to closed segments a->b (broadcasts)."""
    ex, ey = bx - ax, by - ay
    len2 = ex * ex + ey * ey
    safe = np.where(len2 > 0.0, len2, 1.0)
    t = np.clip(((px - ax) * ex + (py - ay) * ey) / safe, 0.0, 1.0)
    dx, dy = px - (ax + t * ex), py - (ay + t * ey)
    return dx * dx + dy * dy


def _check_arena(arena) -> tuple[float, float, float, float]:
    if len(arena) != 4:
        raise ValueError(f"arena must be (xmin, ymin, xmax, ymax), got {arena!r}")
    xmin, ymin, xmax, ymax = (float(v) for v in arena)
    if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
        raise ValueError(f"arena bounds must be finite, got {arena!r}")
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"arena needs xmin < xmax and ymin < ymax, got {arena!r}")
    return xmin, ymin, xmax, ymax


class World:
    """Obstacles plus an optional arena (xmin, ymin, xmax, ymax) in m whose walls keep robots in.

    ``obstacles`` keeps the given order: contact keys and indices refer to it.
    """

    def __init__(self, obstacles: Sequence[Obstacle] = (),
                 arena: tuple[float, float, float, float] | None = None,
                 motions: Sequence[Motion | None] | None = None):
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        for k, ob in enumerate(self.obstacles):
            if not isinstance(ob, (Circle, Polygon)):
                raise TypeError(f"obstacle {k} is {type(ob).__name__}, not Circle or Polygon")
        self.arena = None if arena is None else _check_arena(arena)
        motions = tuple(motions) if motions is not None else ()
        if len(motions) not in (0, len(self.obstacles)):
            raise ValueError(f"motions has {len(motions)} entries for {len(self.obstacles)} obstacles")
        self.motions: tuple[Motion | None, ...] = motions or (None,) * len(self.obstacles)
        self.moving = np.array([mo is not None for mo in self.motions], dtype=bool)
        self._moving_k = [k for k, mo in enumerate(self.motions) if mo is not None]
        self.t_s = 0.0
        self._build_circles()
        self._build_polygons()
        self._build_ray_segments()
        if self._moving_k:
            self._base = (self._circ_c.copy(), self._pa.copy(), self._pb.copy(), self._poly_bbox.copy(),
                          [(a.copy(), b.copy()) for a, b in self._poly_edges])
            self.set_time(0.0)

    # ----------------------------------------------------------------- moving obstacles

    def offsets(self, t_s: float) -> np.ndarray:
        """(K, 2) m: each obstacle's displacement from its defined position at time t (0 if static)."""
        off = np.zeros((len(self.obstacles), 2))
        for k in self._moving_k:
            off[k] = self.motions[k].offset(t_s)
        return off

    def set_time(self, t_s: float) -> None:
        """Place the moving obstacles where they are at simulated time t (no-op if none move)."""
        self.t_s = float(t_s)
        if not self._moving_k:
            return
        off = self.offsets(t_s)
        circ_c, pa, pb, bbox, edges = self._base
        self._circ_c = circ_c + off[self._circ_k]
        po = off[self._poly_k]                               # (P, 2)
        self._pa = pa + po[:, None, :]
        self._pb = pb + po[:, None, :]
        self._poly_bbox = bbox + np.tile(po, 2)
        self._poly_edges = [(a + o, b + o) for (a, b), o in zip(edges, po)]
        self._build_ray_segments()

    # ----------------------------------------------------------------- precomputation

    def _build_circles(self) -> None:
        """Circle arrays: centres (C, 2), radii (C,), obstacle index (C,)."""
        circles = [(k, ob) for k, ob in enumerate(self.obstacles) if isinstance(ob, Circle)]
        self._circ_k = np.array([k for k, _ in circles], dtype=np.int64)
        self._circ_c = np.array([ob.center for _, ob in circles], dtype=np.float64).reshape(-1, 2)
        self._circ_r = np.array([ob.radius for _, ob in circles], dtype=np.float64)

    def _build_polygons(self) -> None:
        """Per-polygon edge lists plus a padded (P, S_max) layout for the vectorised push-out.

        Padding edges are degenerate (a == b) and masked invalid, so they never cross a ray
        and never count as the closest edge. Normals point out of the polygon.
        """
        polys = [(k, ob) for k, ob in enumerate(self.obstacles) if isinstance(ob, Polygon)]
        self._poly_k = np.array([k for k, _ in polys], dtype=np.int64)
        self._poly_edges = [_edges(ob.points) for _, ob in polys]
        self._poly_bbox = np.array([[*ob_pts.min(axis=0), *ob_pts.max(axis=0)]
                                    for ob_pts in (np.asarray(ob.points) for _, ob in polys)],
                                   dtype=np.float64).reshape(-1, 4)
        n_poly = len(polys)
        s_max = max((len(a) for a, _ in self._poly_edges), default=0)
        pa = np.zeros((n_poly, s_max, 2))
        pb = np.zeros((n_poly, s_max, 2))
        normal = np.zeros((n_poly, s_max, 2))
        valid = np.zeros((n_poly, s_max), dtype=bool)
        for p, ((a, b), (_, ob)) in enumerate(zip(self._poly_edges, polys)):
            s = len(a)
            pa[p, :s], pb[p, :s], valid[p, :s] = a, b, True
            e = b - a
            winding = 1.0 if signed_area(ob.points) > 0.0 else -1.0
            # For a counter-clockwise loop the outside is to the right of each edge.
            normal[p, :s] = winding * np.column_stack([e[:, 1], -e[:, 0]]) \
                / np.hypot(e[:, 0], e[:, 1])[:, None]
        self._pa, self._pb, self._pnormal, self._pvalid = pa, pb, normal, valid

    def _build_ray_segments(self) -> None:
        """Flat segment arrays (S, 2) that rays hit: polygon edges, then the arena walls."""
        a_parts = [a for a, _ in self._poly_edges]
        b_parts = [b for _, b in self._poly_edges]
        if self.arena is not None:
            xmin, ymin, xmax, ymax = self.arena
            corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
            a_parts.append(corners)   # wall w runs from corner w to corner w + 1
            b_parts.append(np.roll(corners, -1, axis=0))
        self._ray_a = np.concatenate(a_parts) if a_parts else np.zeros((0, 2))
        self._ray_b = np.concatenate(b_parts) if b_parts else np.zeros((0, 2))

    # ----------------------------------------------------------------- collisions

    def resolve_collisions(self, poses: np.ndarray,
                           body_radius_m: float) -> tuple[np.ndarray, list[tuple]]:
        """Push robots (discs) apart and out of obstacles and walls.

        poses: (N, 3) [x, y, theta]. Returns (corrected copy (N, 3), sorted contact keys).
        Robot-robot overlap is split equally along the centre line; a robot overlapping an
        obstacle or a wall is pushed out along the surface normal (walls last, so robots end
        inside the arena). Each sweep looks at the robots moved by the previous one (all of
        them at first) and their neighbours: exact push-out from obstacles and walls, then
        up to MAX_PAIR_ITERS cheap relaxation rounds over the robot pairs and the tangent
        half-planes of nearby surfaces. Sweeps repeat until no overlap is deeper than
        OVERLAP_TOL_M or MAX_RELAX_ITERS sweeps have run (only in jams or very deep overlaps:
        a small overlap may then remain, which the next call keeps reducing).
        Contacts: everything that overlapped or touched (gap below CONTACT_SLOP_M) during
        the sweeps. Headings are untouched.
        """
        out = np.array(poses, dtype=np.float64, copy=True)
        r = float(body_radius_m)
        self._check_fits(r)
        xy = out[:, :2]                       # a view: pushes land in ``out``
        contacts: set[tuple] = set()
        dirty = np.ones(len(xy), dtype=bool)  # robots moved since they were last checked
        for _ in range(MAX_RELAX_ITERS):
            if not dirty.any():
                break
            dirty = self._sweep(xy, r, np.flatnonzero(dirty), contacts)
        if dirty.any():                       # iteration cap: still never leave the arena
            self._static_pass(xy, r, np.flatnonzero(dirty), contacts)
        return out, sorted(contacts)

    def first_touch(self, x: np.ndarray, y: np.ndarray, body_radius_m: float,
                    times: Sequence[float], travel_m: np.ndarray) -> int | None:
        """The first of M physics substeps at which ``resolve_collisions`` could act.

        x, y: (M, N) robot centres in m at the end of each substep, before collisions are
        resolved; times: (M,) sim time of each (moving obstacles are placed there); travel_m:
        (N,) a bound on how far each robot moves from row 0 over the M rows. Returns the index
        of the first row where a robot pair's gap or a robot's gap to an obstacle or wall is
        below ``TOUCH_M``, or None. None guarantees that ``resolve_collisions`` returns every
        row's poses unchanged with no contacts (it acts only on gaps below CONTACT_SLOP_M), so a
        free run of substeps needs no call (hostsim.sim's fast path). Pairs and obstacles far
        from each other at row 0, given the travel bound, are never looked at again.
        """
        m = len(x)
        if m == 0 or x.shape[1] == 0:
            return None
        r = float(body_radius_m)
        travel = np.ascontiguousarray(travel_m, dtype=np.float64)
        xmin, ymin, xmax, ymax = self.arena if self.arena is not None else (0.0, 0.0, 0.0, 0.0)
        lim = r + TOUCH_M
        first = first_touch_robots(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64),
                                   travel, m, x.shape[1], r, TOUCH_M, self.arena is not None,
                                   xmin + lim, ymin + lim, xmax - lim, ymax - lim)
        if self.obstacles and first > 0:
            off = None
            if self._moving_k:
                off = np.array([self.offsets(t) for t in times[:first]])      # (M', K, 2)
            first = self._first_circle_touch(x, y, r, travel, off, first)
            first = self._first_polygon_touch(x, y, r, travel, off, first)
        return None if first == m else first

    def _first_robot_touch_reference(self, x, y, r, travel) -> int:
        """first_touch's arena walls and robot pairs in numpy: the reference of the C kernel
        first_touch calls (hostsim/_kernels.c ``first_touch_robots``; tests/test_world.py compares)."""
        first = len(x)
        if self.arena is not None:
            xmin, ymin, xmax, ymax = self.arena
            lim = r + TOUCH_M
            near = (x < xmin + lim) | (x > xmax - lim) | (y < ymin + lim) | (y > ymax - lim)
            first = _first_row(near.any(axis=1), first)
        return self._first_pair_touch(x, y, r, travel, first)

    @staticmethod
    def _first_pair_touch(x, y, r, travel, first) -> int:
        """first_touch's robot pairs: candidates from row 0 and the travel bound, then exact rows."""
        if x.shape[1] < 2 or first == 0:
            return first
        dx = x[0, None, :] - x[0, :, None]
        dy = y[0, None, :] - y[0, :, None]
        reach = 2.0 * r + TOUCH_M + travel[:, None] + travel[None, :]
        i, j = np.nonzero(np.triu(dx * dx + dy * dy < reach * reach, k=1))
        if len(i) == 0:
            return first
        ux = x[:first, j] - x[:first, i]
        uy = y[:first, j] - y[:first, i]
        return _first_row((np.sqrt(ux * ux + uy * uy) - 2.0 * r < TOUCH_M).any(axis=1), first)

    def _first_circle_touch(self, x, y, r, travel, off, first) -> int:
        if len(self._circ_r) == 0 or first == 0:
            return first
        base = self._base[0] if self._moving_k else self._circ_c       # (C, 2) at zero offset
        if off is None:
            cx = np.broadcast_to(base[None, :, 0], (first, len(base)))
            cy = np.broadcast_to(base[None, :, 1], (first, len(base)))
        else:
            cx = base[None, :, 0] + off[:, self._circ_k, 0]            # (M', C)
            cy = base[None, :, 1] + off[:, self._circ_k, 1]
        swing = np.hypot(cx - cx[:1], cy - cy[:1]).max(axis=0)         # (C,) obstacle travel
        dx = x[0, :, None] - cx[0, None, :]
        dy = y[0, :, None] - cy[0, None, :]
        gap0 = np.hypot(dx, dy) - self._circ_r[None, :] - r
        a, c = np.nonzero(gap0 < TOUCH_M + travel[:, None] + swing[None, :])
        if len(a) == 0:
            return first
        gx = x[:first, a] - cx[:, c]
        gy = y[:first, a] - cy[:, c]
        gap = np.hypot(gx, gy) - self._circ_r[c][None, :] - r
        return _first_row((gap < TOUCH_M).any(axis=1), first)

    def _first_polygon_touch(self, x, y, r, travel, off, first) -> int:
        if len(self._poly_k) == 0 or first == 0:
            return first
        moving = self._moving_k and off is not None
        bbox = self._base[3] if self._moving_k else self._poly_bbox    # (P, 4) at zero offset
        po = off[:, self._poly_k, :] if moving else np.zeros((first, len(self._poly_k), 2))
        swing = np.hypot(po[..., 0] - po[:1, :, 0], po[..., 1] - po[:1, :, 1]).max(axis=0)   # (P,)
        # Row 0 candidates: robot inside a polygon's box grown by what robot and polygon can move.
        grow = r + TOUCH_M + travel[:, None] + swing[None, :]            # (N, P)
        rx = x[0, :, None] - po[0, None, :, 0]
        ry = y[0, :, None] - po[0, None, :, 1]
        inside = ((rx > bbox[None, :, 0] - grow) & (rx < bbox[None, :, 2] + grow)
                  & (ry > bbox[None, :, 1] - grow) & (ry < bbox[None, :, 3] + grow))
        for a, p in zip(*np.nonzero(inside)):
            ea, eb = self._base[4][p] if self._moving_k else self._poly_edges[p]
            px = (x[:first, a] - po[:first, p, 0])[:, None]            # (M', 1) against (S,)
            py = (y[:first, a] - po[:first, p, 1])[:, None]
            d2 = _point_segment_dist2(px, py, ea[:, 0], ea[:, 1], eb[:, 0], eb[:, 1]).min(axis=1)
            inner = (np.sum(_crossings(px, py, ea[:, 0], ea[:, 1], eb[:, 0], eb[:, 1]), axis=1) % 2) == 1
            first = _first_row(inner | (np.sqrt(d2) - r < TOUCH_M), first)
            if first == 0:
                break
        return first

    def _check_fits(self, r: float) -> None:
        if self.arena is not None:
            xmin, ymin, xmax, ymax = self.arena
            if xmax - xmin < 2.0 * r or ymax - ymin < 2.0 * r:
                raise ValueError(f"arena {self.arena} is too small for a robot of radius {r} m")

    def _sweep(self, xy, r, rows, contacts) -> np.ndarray:
        """One sweep over robots ``rows`` (k,) and their neighbours; returns moved (N,) bool."""
        before = xy.copy()
        i, j = _robot_pairs(xy, 2.0 * r + CANDIDATE_MARGIN_M, rows)
        touching = _pair_gaps(xy, r, i, j) < CONTACT_SLOP_M
        contacts.update(("robot", p, q) for p, q in zip(i[touching].tolist(),
                                                        j[touching].tolist()))
        members = np.union1d(rows, np.concatenate([i, j]))
        planes = self._static_pass(xy, r, members, contacts)
        _relax(xy, r, i, j, planes)
        return np.any(xy != before, axis=1)

    def _static_pass(self, xy, r, rows, contacts) -> tuple[np.ndarray, ...]:
        """Push robots ``rows`` out of obstacles, then back inside the walls.

        Records contacts; returns the tangent half-planes (idx (Q,), nx, ny, c) of surfaces
        within CANDIDATE_MARGIN_M of robot idx: the robot centre must satisfy n . x >= c.
        """
        planes: list[tuple[np.ndarray, ...]] = []
        push = np.zeros((len(xy), 2))
        depth = max(self._circle_surface(xy, r, rows, push, contacts, planes),
                    self._polygon_surface(xy, r, rows, push, contacts, planes))
        if depth > OVERLAP_TOL_M:
            xy += push
        if self.arena is not None:
            push[:] = 0.0
            if self._wall_surface(xy, r, rows, push, contacts, planes) > OVERLAP_TOL_M:
                xy += push
        if not planes:
            return (np.zeros(0, dtype=np.int64),) + (np.zeros(0),) * 3
        return tuple(np.concatenate(part) for part in zip(*planes))

    def _circle_surface(self, xy, r, rows, push, contacts, planes) -> float:
        """Robots ``rows`` against the circles; see _surface. Returns the deepest overlap."""
        if len(self._circ_r) == 0:
            return 0.0
        dx = xy[rows, None, 0] - self._circ_c[None, :, 0]   # (k, C) from the centre to the robot
        dy = xy[rows, None, 1] - self._circ_c[None, :, 1]
        dist = np.hypot(dx, dy)
        # Robot centre on the circle's centre: push along +x, deterministically.
        same = dist < COINCIDENT_M
        safe = np.where(same, 1.0, dist)
        nx = np.where(same, 1.0, dx / safe)
        ny = np.where(same, 0.0, dy / safe)
        gap = dist - self._circ_r[None, :] - r
        return _surface(xy, rows, gap, nx, ny, "obstacle", self._circ_k, push, contacts, planes)

    def _polygon_surface(self, xy, r, rows, push, contacts, planes) -> float:
        """Robots ``rows`` against the polygons; see _surface. Returns the deepest overlap.

        Only robots within the polygons' bounding boxes (grown by the body radius and the
        margin) are tested.
        """
        if len(self._poly_k) == 0 or len(rows) == 0:
            return 0.0
        grow = r + CANDIDATE_MARGIN_M
        lo, hi = self._poly_bbox[None, :, :2] - grow, self._poly_bbox[None, :, 2:] + grow
        c = xy[rows, None, :]                             # (k, 1, 2) against (1, P, 2)
        near = np.all((c > lo) & (c < hi), axis=2)        # (k, P)
        rows = rows[near.any(axis=1)]
        polys = np.flatnonzero(near.any(axis=0))
        if len(rows) == 0:
            return 0.0
        valid = self._pvalid[polys]
        px = xy[rows, 0, None, None]                      # (k, 1, 1) against (P, S)
        py = xy[rows, 1, None, None]
        pa, pb = self._pa[polys], self._pb[polys]
        ax, ay = pa[None, :, :, 0], pa[None, :, :, 1]
        bx, by = pb[None, :, :, 0], pb[None, :, :, 1]
        ex, ey = bx - ax, by - ay
        len2 = np.where(valid, ex * ex + ey * ey, 1.0)
        t = np.clip(((px - ax) * ex + (py - ay) * ey) / len2, 0.0, 1.0)
        vx, vy = px - (ax + t * ex), py - (ay + t * ey)   # closest edge point -> centre
        d2 = np.where(valid[None], vx * vx + vy * vy, np.inf)
        k = np.argmin(d2, axis=2)[..., None]              # (k, P, 1): closest edge per polygon
        vx = np.take_along_axis(vx, k, axis=2)[..., 0]
        vy = np.take_along_axis(vy, k, axis=2)[..., 0]
        dist = np.hypot(vx, vy)
        inside = (np.sum(_crossings(px, py, ax, ay, bx, by), axis=2) % 2) == 1
        # Push along boundary point -> centre, flipped when the centre is inside; exactly on
        # the boundary that direction is undefined, so use the closest edge's outward normal.
        sign = np.where(inside, -1.0, 1.0)
        normal = self._pnormal[polys[None, :], k[..., 0]]  # (k, P, 2)
        on_edge = dist < COINCIDENT_M
        safe = np.where(on_edge, 1.0, dist)
        nx = np.where(on_edge, normal[..., 0], sign * vx / safe)
        ny = np.where(on_edge, normal[..., 1], sign * vy / safe)
        return _surface(xy, rows, sign * dist - r, nx, ny, "obstacle", self._poly_k[polys],
                        push, contacts, planes)

    def _wall_surface(self, xy, r, rows, push, contacts, planes) -> float:
        """Robots ``rows`` against the arena walls; see _surface. Returns the deepest overlap."""
        xmin, ymin, xmax, ymax = self.arena
        x, y = xy[rows, 0, None], xy[rows, 1, None]
        # Columns: walls bottom, right, top, left; normals point into the arena.
        gap = np.hstack([y - ymin, xmax - x, ymax - y, x - xmin]) - r
        shape = gap.shape
        nx = np.broadcast_to(_WALL_NORMALS[:, 0], shape)
        ny = np.broadcast_to(_WALL_NORMALS[:, 1], shape)
        return _surface(xy, rows, gap, nx, ny, "wall", _WALL_IDS, push, contacts, planes)

    # ----------------------------------------------------------------- ray queries

    def segment_blocked(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Whether each segment p -> q (p, q: (M, 2) in m) meets an obstacle: (M,) bool.

        Circles block when the segment passes strictly inside them; polygons when the segment
        touches an edge or lies inside. Arena walls never block.
        """
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        blocked = np.zeros(len(p), dtype=bool)
        if len(p) == 0:
            return blocked
        if len(self._circ_r):
            d2 = _point_segment_dist2(self._circ_c[None, :, 0], self._circ_c[None, :, 1],
                                      p[:, 0, None], p[:, 1, None], q[:, 0, None], q[:, 1, None])
            blocked |= np.any(d2 < self._circ_r[None, :] ** 2, axis=1)
        for (a, b), box in zip(self._poly_edges, self._poly_bbox):
            blocked |= self._segment_hits_polygon(p, q, a, b, box, blocked)
        return blocked

    @staticmethod
    def _segment_hits_polygon(p, q, a, b, box, already) -> np.ndarray:
        """(M,) bool: segment meets the polygon with edges a->b; only bbox candidates tested."""
        lo, hi = np.minimum(p, q), np.maximum(p, q)
        cand = (~already & (lo[:, 0] <= box[2]) & (hi[:, 0] >= box[0])
                & (lo[:, 1] <= box[3]) & (hi[:, 1] >= box[1]))
        hit = np.zeros(len(p), dtype=bool)
        m = np.flatnonzero(cand)
        if len(m) == 0:
            return hit
        px, py = p[m, 0, None], p[m, 1, None]             # (m, 1) against (S,)
        qx, qy = q[m, 0, None], q[m, 1, None]
        ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
        crosses = np.any(_segments_intersect(px, py, qx, qy, ax, ay, bx, by), axis=1)
        # No edge crossed: the segment is wholly inside or wholly outside; test one end.
        inside = (np.sum(_crossings(px, py, ax, ay, bx, by), axis=1) % 2) == 1
        hit[m] = crosses | inside
        return hit

    def ray_segments(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The segments rays hit now, (S, 2) starts and ends (polygon edges, then the arena
        walls), when they are all the world has (no circle): what ``raycast`` tests; else None."""
        if len(self._circ_c):
            return None
        return self._ray_a, self._ray_b

    def raycast(self, origins: np.ndarray, angles: np.ndarray, max_range: float,
                extra_circles: tuple[np.ndarray, float | np.ndarray] | None = None) -> np.ndarray:
        """Distance (M,) in m along each ray to the first obstacle, wall or extra circle.

        origins: (M, 2) m; angles: (M,) rad in the world frame; rays that hit nothing within
        max_range read max_range. extra_circles = (centres (K, 2), radius scalar or (K,)) adds
        bodies to hit, e.g. the robots. A circle is only hit from outside: a ray whose origin
        is inside a circle (or on its rim, pointing out) does not see it, so a beam that starts
        on its own robot's rim ignores that robot. A ray starting exactly on a surface and
        pointing into it reads 0.
        """
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
        ang = np.asarray(angles, dtype=np.float64).reshape(-1)
        best = np.full(len(o), float(max_range))
        if len(o) == 0:
            return best
        d = np.column_stack([np.cos(ang), np.sin(ang)])
        if len(self._ray_a):
            ray_segments_min(np.ascontiguousarray(o), np.ascontiguousarray(d), self._ray_a, self._ray_b, best,
                             len(o), len(self._ray_a), RAY_EPS_M)
        circles = [(self._circ_c, self._circ_r)]
        if extra_circles is not None:
            centres = np.asarray(extra_circles[0], dtype=np.float64).reshape(-1, 2)
            radii = np.broadcast_to(np.asarray(extra_circles[1], dtype=np.float64),
                                    (len(centres),))
            circles.append((centres, radii))
        for centres, radii in circles:
            if len(centres):
                best = np.minimum(best, ray_circles(o, d, centres, radii, float(max_range)))
        return best


def world_from_tables(obstacles: Sequence[dict], arena=None, seed: int = 0) -> World:
    """A World from scenario-style tables ({"type": "circle", "center", "radius"} or
    {"type": "polygon", "points"}, each with an optional "motion", see hostsim.motion); the
    random draws of obstacle k's motion are seeded by (seed, k)."""
    obs, motions = [], []
    for k, d in enumerate(obstacles):
        if d["type"] == "circle":
            obs.append(Circle(tuple(d["center"]), float(d["radius"])))
        elif d["type"] == "polygon":
            obs.append(Polygon(tuple(tuple(p) for p in d["points"])))
        else:
            raise ValueError(f"obstacle {k}: unknown type {d['type']!r}")
        motions.append(make_motion(d.get("motion"), seed, k))
    return World(obs, None if arena is None else tuple(arena), motions)


class CollisionCounter:
    """Counts contact onsets: a contact key present this step but absent the step before.

    A sustained contact counts once. Walls count as obstacles. Attributes: ``total``,
    ``robot_robot``, ``robot_obstacle`` (all onsets since construction).
    """

    def __init__(self):
        self.total = 0
        self.robot_robot = 0
        self.robot_obstacle = 0
        self._previous: frozenset = frozenset()

    def update(self, contacts) -> int:
        """Feed this step's contact keys; returns the number of new contacts."""
        current = frozenset(contacts)
        onsets = current - self._previous
        self._previous = current
        n_robot = sum(1 for key in onsets if key[0] == "robot")
        self.robot_robot += n_robot
        self.robot_obstacle += len(onsets) - n_robot
        self.total += len(onsets)
        return len(onsets)


def _first_row(flags: np.ndarray, first: int) -> int:
    """min(first, index of the first True among flags[:first])."""
    hit = np.flatnonzero(flags[:first])
    return int(hit[0]) if len(hit) else first


def _robot_pairs(xy, reach, rows) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i (P,), j (P,)), i < j, of robots closer than reach with i or j in ``rows``."""
    n = len(xy)
    dx = xy[None, :, 0] - xy[rows, None, 0]           # (k, N): from robot rows[a] to robot j
    dy = xy[None, :, 1] - xy[rows, None, 1]
    near = (dx * dx + dy * dy) < reach * reach
    near[np.arange(len(rows)), rows] = False
    a, j = np.nonzero(near)
    checked = np.zeros(n, dtype=bool)
    checked[rows] = True
    keep = ~checked[j] | (rows[a] < j)                # a pair of two checked robots: once
    return np.minimum(rows[a], j)[keep], np.maximum(rows[a], j)[keep]


def _pair_gaps(xy, r, i, j) -> np.ndarray:
    """Gap (P,) in m between the bodies of each robot pair (negative when overlapping)."""
    u = xy[j] - xy[i]
    return np.hypot(u[:, 0], u[:, 1]) - 2.0 * r


def _half_overlaps(xy, r, i, j) -> np.ndarray | None:
    """Half-overlap vectors (P, 2) from robot i to robot j of each pair, None when no pair
    overlaps deeper than OVERLAP_TOL_M. Moving j by +h and i by -h splits it equally."""
    u = xy[j] - xy[i]
    dist = np.hypot(u[:, 0], u[:, 1])
    half = np.maximum(r - 0.5 * dist, 0.0)
    if len(half) == 0 or 2.0 * half.max() <= OVERLAP_TOL_M:
        return None
    same = dist < COINCIDENT_M
    if same.any():
        # Coincident centres: the lower id (i) goes to +x, the higher to -x.
        u[same] = (-1.0, 0.0)
        dist[same] = 1.0
    return u * (half / dist)[:, None]


def _project_planes(xy, planes) -> float:
    """Push robot centres onto the half-planes n . x >= c (Jacobi); returns the deepest miss."""
    idx, nx, ny, c = planes
    if len(idx) == 0:
        return 0.0
    depth = np.maximum(c - (nx * xy[idx, 0] + ny * xy[idx, 1]), 0.0)
    worst = float(depth.max())
    if worst > OVERLAP_TOL_M:
        n = len(xy)
        xy[:, 0] += np.bincount(idx, nx * depth, n)
        xy[:, 1] += np.bincount(idx, ny * depth, n)
    return worst


def _relax(xy, r, i, j, planes) -> None:
    """Up to MAX_PAIR_ITERS rounds: split every pair's overlap (Jacobi), then project onto the
    surface half-planes. Chains of robots, alone or pressed against a wall, converge
    geometrically (a 3-robot chain gains ~2x a round), so they need many rounds; each costs a
    few small array operations."""
    # Flat (x, y) slots of j then i, so one bincount adds +h to j and -h to i.
    slots = (2 * np.concatenate([j, i])[:, None] + np.array([0, 1])).ravel()
    for _ in range(MAX_PAIR_ITERS):
        h = _half_overlaps(xy, r, i, j)
        if h is not None:
            xy += np.bincount(slots, np.concatenate([h, -h]).ravel(), 2 * len(xy)).reshape(-1, 2)
        if _project_planes(xy, planes) <= OVERLAP_TOL_M and h is None:
            break


def _surface(xy, rows, gap, nx, ny, kind, feature_ids, push, contacts, planes) -> float:
    """Shared handling of robots ``rows`` (k,) against K surface features.

    gap (k, K): signed gap in m (negative when overlapping); nx, ny (k, K): unit normal
    pointing from the surface to the robot. Records (kind, robot, feature id) contacts for
    gaps below CONTACT_SLOP_M, adds the push-outs to push (N, 2), appends the tangent
    half-planes of features closer than CANDIDATE_MARGIN_M to ``planes``, and returns the
    deepest overlap in m.
    """
    a, f = np.nonzero(gap < CONTACT_SLOP_M)
    contacts.update((kind, i, k) for i, k in zip(rows[a].tolist(), feature_ids[f].tolist()))
    depth = np.maximum(-gap, 0.0)
    push[rows, 0] += np.sum(nx * depth, axis=1)
    push[rows, 1] += np.sum(ny * depth, axis=1)
    a, f = np.nonzero(gap < CANDIDATE_MARGIN_M)
    if len(a):
        ax, ay = nx[a, f], ny[a, f]
        idx = rows[a]
        planes.append((idx, ax, ay, ax * xy[idx, 0] + ay * xy[idx, 1] - gap[a, f]))
    return float(depth.max(initial=0.0))
