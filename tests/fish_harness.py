"""Test-only harness for fish-school: a small in-process numpy simulation.

N differential-drive robots (wheel radius 0.06 m, axle 0.28 m, max wheel speed 12.5 rad/s,
body radius 0.18 m), control at 10 Hz. Each tick every robot gets, from one snapshot of the
world:
  * an anonymous range-and-bearing reading (id -1) of every other robot within ``rab_range_m``,
    in a shuffled order when ``shuffle_seed`` is given;
  * a proximity ring of ``beams`` beams (beam k at 2 pi k / K CCW from the heading) reading the
    distance from its rim to the first wall or robot body, ``prox_range_m`` when nothing is hit;
  * goal beacons within ``beacon_range_m`` as (range_m, bearing_rad), in ``obs.goals``.
Its (v, omega) becomes wheel set-points saturated keeping the curvature (as the firmware
runtime does). By default these go to hostsim's own wheel-motor model (``hostsim.motors``: a
50 ms first-order lag, 25 rad/s^2 acceleration limit, 12.5 rad/s top speed, from
``hostsim.spec.RobotSpec``), stepped at PHYSICS_DT_S like hostsim at physics_hz = 100; the
robot observes its wheel speeds as encoder-count differences over the last tick
(``obs.wheel_vel_rad_s``, as the firmware's wheel driver computes them). ``ideal_motors=True``
restores the old model (the command is achieved at once). Wheel speeds are integrated exactly
(arcs); after each sub-step overlapping robots are pushed apart and out of the walls (a few
relaxation sweeps) and contact onsets are counted (a sustained contact counts once).
Walls are axis-aligned rectangles (``Rect``); the arena is four thin rectangles.

Metrics (d = d_u):
  * lattice_quality: of the pairs closer than 1.3 d, the fraction within 10 % of d (0 if none);
  * groups: connected components of the graph linking robots closer than 1.5 d;
  * goal distance: |centroid - goal 0|; goal_reached_time: first time it is below 1 m;
  * min pair distance (centre to centre) and collisions (robot-robot, robot-wall onsets).
This is not the project's simulator (hostsim); it exists so the app can be tested alone.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

import harness_util

from firmware_py.app import Geometry, Neighbour, Observation
from firmware_py.apps.fish_school import FishSchool
from hostsim.kinematics import integrate_diff_drive
from hostsim.motors import AXIS_CLOSED_LOOP, WheelMotors
from hostsim.spec import RobotSpec
from tools import metrics as mt

DT_S = 0.1
PHYSICS_DT_S = 0.01         # hostsim's default physics_hz = 100
IDEAL_SUBSTEPS = 4          # sub-steps per tick with ideal_motors
RELAX_SWEEPS = 4
BODY_M = 0.18


@dataclass(slots=True)
class FishObservation(Observation):
    """Observation plus the goal-beacon reading the lead will add: (range_m, bearing_rad)."""
    goals: list[tuple[float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class Rect:
    """An axis-aligned wall block [x0, x1] x [y0, y1] in m."""
    x0: float
    y0: float
    x1: float
    y1: float

    def segments(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        a, b, c, d = (self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1)
        return [(a, b), (b, c), (c, d), (d, a)]


def arena(x0: float, y0: float, x1: float, y1: float, t: float = 0.1) -> list[Rect]:
    """Four thin walls enclosing [x0, x1] x [y0, y1]."""
    return [Rect(x0 - t, y0 - t, x1 + t, y0), Rect(x0 - t, y1, x1 + t, y1 + t),
            Rect(x0 - t, y0, x0, y1), Rect(x1, y0, x1 + t, y1)]


def wall_with_gaps(x: float, y0: float, y1: float, gaps: Sequence[tuple[float, float]],
                   thickness: float = 0.2) -> list[Rect]:
    """A wall across y in [y0, y1] at x (its near face), with openings (y_centre, width)."""
    edges = [y0]
    for yc, w in sorted(gaps):
        edges += [yc - 0.5 * w, yc + 0.5 * w]
    edges.append(y1)
    return [Rect(x, a, x + thickness, b) for a, b in zip(edges[::2], edges[1::2]) if b > a]


def wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def random_start(n: int, seed: int, box: tuple[float, float, float, float],
                 min_sep_m: float = 0.5) -> np.ndarray:
    """(n, 3) poses uniform in box (x0, y0, x1, y1), pairwise >= min_sep_m, uniform headings."""
    return harness_util.random_start(n, seed, box, min_sep_m)


def lattice_block(n: int, origin: tuple[float, float], d: float, cols: int,
                  heading: float = 0.0) -> np.ndarray:
    """(n, 3) poses on a triangular lattice of spacing d, rows of ``cols`` along y."""
    poses = np.zeros((n, 3))
    for k in range(n):
        row, col = divmod(k, cols)
        poses[k] = (origin[0] + row * d * np.sqrt(3) / 2, origin[1] + (col + 0.5 * (row % 2)) * d,
                    heading)
    return poses


# ------------------------------------------------------------------------------- metrics
def pair_distances(xy: np.ndarray) -> np.ndarray:
    diff = xy[:, None, :] - xy[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1])


def lattice_quality(xy: np.ndarray, d: float) -> float:
    """tools.metrics' lattice quality, 0 when no pair is close enough to judge."""
    return mt.lattice_quality(xy, d) or 0.0


def groups(xy: np.ndarray, d: float) -> int:
    """tools.metrics' group count, robots linked when closer than 1.5 d."""
    return mt.groups(xy, 1.5 * d)


# ----------------------------------------------------------------------------- geometry
def _ray_segments(o, u, a, b) -> np.ndarray:
    """Distance (M,) along rays o + t u (unit u) to the nearest of segments a -> b (inf: none)."""
    if len(a) == 0:
        return np.full(len(o), np.inf)
    e = b - a                                              # (S, 2)
    w = a[None, :, :] - o[:, None, :]                      # (M, S, 2)
    den = u[:, None, 0] * e[None, :, 1] - u[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        s = (w[..., 0] * u[:, None, 1] - w[..., 1] * u[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
    return np.where(ok, t, np.inf).min(axis=1)


def _ray_circles(o, u, c, r, skip) -> np.ndarray:
    """Distance (M,) along rays to circles c (C, 2) of radius r; ray m ignores circle skip[m]."""
    w = c[None, :, :] - o[:, None, :]                      # (M, C, 2)
    proj = w[..., 0] * u[:, None, 0] + w[..., 1] * u[:, None, 1]
    perp2 = w[..., 0] ** 2 + w[..., 1] ** 2 - proj ** 2
    disc = r * r - perp2
    t = proj - np.sqrt(np.maximum(disc, 0.0))
    ok = (disc >= 0.0) & (proj > 0.0)
    ok[np.arange(len(o)), skip] = False
    return np.where(ok, np.maximum(t, 0.0), np.inf).min(axis=1)


def _seg_closest(p, a, b):
    """Closest points (N, S, 2) on segments a -> b (S, 2) to points p (N, 2)."""
    e = b - a
    len2 = np.maximum((e * e).sum(axis=1), 1e-12)
    t = ((p[:, None, :] - a[None]) * e[None]).sum(axis=2) / len2
    t = np.clip(t, 0.0, 1.0)
    return a[None] + t[..., None] * e[None]


@dataclass
class RunResult:
    t_s: np.ndarray
    lattice: np.ndarray            # (T,) lattice quality
    groups: np.ndarray             # (T,) number of groups
    goal_dist: np.ndarray          # (T,) centroid to goal 0 (nan without goals)
    min_pair_m: np.ndarray         # (T,)
    modes: list                    # (T,) dict mode -> count
    xy: np.ndarray                 # (T, n, 2) positions
    final_poses: np.ndarray
    collisions_robot: int = 0
    collisions_wall: int = 0
    apps: list = field(repr=False, default_factory=list)

    @property
    def collisions(self) -> int:
        return self.collisions_robot + self.collisions_wall

    def goal_reached_time(self, radius_m: float = 1.0) -> float | None:
        ok = np.flatnonzero(self.goal_dist < radius_m)
        return float(self.t_s[ok[0]]) if len(ok) else None

    def first_time(self, pred: Callable[[np.ndarray], bool]) -> float | None:
        """First time at which pred(xy (n, 2)) holds."""
        for t, xy in zip(self.t_s, self.xy):
            if pred(xy):
                return float(t)
        return None


def run(poses: np.ndarray, params: dict | None = None, walls: Sequence[Rect] = (),
        goals: Sequence = (), t_max_s: float = 60.0, rab_range_m: float = 3.0,
        beacon_range_m: float = 50.0, beams: int = 16, prox_range_m: float = 2.0,
        shuffle_seed: int | None = None, seed: int = 0, d_u: float | None = None,
        stop: Callable[[float, np.ndarray], bool] | None = None,
        geometry: Geometry | None = None, ideal_motors: bool = False,
        spec: RobotSpec | None = None) -> RunResult:
    """Simulate fish-school robots from ``poses`` (n, 3). goals: fixed (x, y) or t -> (x, y).

    Robot i's app gets ``random.Random(seed * 1000 + i)``. ``stop(t, xy)`` ends the run early.
    ``spec`` (default RobotSpec()) sets the motor model unless ``ideal_motors``.
    """
    geo = geometry or Geometry()
    params = dict(params or {})
    du = d_u if d_u is not None else float(params.get("d_u_m", FishSchool.DEFAULTS["d_u_m"]))
    pose = np.array(poses, dtype=float)
    n = len(pose)
    apps = [FishSchool(i, n, params, geo, random.Random(seed * 1000 + i)) for i in range(n)]
    shuf = None if shuffle_seed is None else random.Random(shuffle_seed)
    seg = [s for w in walls for s in w.segments()]
    seg_owner = np.array([k for k, w in enumerate(walls) for _ in range(4)], dtype=int)
    sa = np.array([s[0] for s in seg], dtype=float).reshape(-1, 2)
    sb = np.array([s[1] for s in seg], dtype=float).reshape(-1, 2)
    goal_fns = [g if callable(g) else (lambda t, g=g: g) for g in goals]
    r_w, axle, w_max = geo.wheel_radius_m, geo.axle_m, geo.max_wheel_speed_rad_s
    body = geo.body_radius_m
    beam_ang = 2.0 * np.pi * np.arange(beams) / beams
    ticks = int(round(t_max_s / DT_S))
    spec = spec or RobotSpec()
    motors = WheelMotors(n, spec)
    motors.axis_state[:] = AXIS_CLOSED_LOOP
    cpr = spec.encoder_cpr
    prev_counts = motors.encoder_counts()
    wheel_vel = np.zeros((n, 2))                                    # from encoder counts
    t_phys = 0.0
    contacts_prev: set = set()
    n_rr = n_rw = 0
    ts, lat, grp, gd, mins, modes, xys = [], [], [], [], [], [], []
    for tick in range(ticks):
        t_s = tick * DT_S
        xy = pose[:, :2]
        diff = xy[None, :, :] - xy[:, None, :]                      # [i, j] = p_j - p_i
        rng_m = np.hypot(diff[..., 0], diff[..., 1])
        bear = wrap(np.arctan2(diff[..., 1], diff[..., 0]) - pose[:, 2:3])
        # Proximity ring from one snapshot.
        ang = (pose[:, 2:3] + beam_ang[None, :]).reshape(-1)
        u = np.column_stack([np.cos(ang), np.sin(ang)])
        o = np.repeat(xy, beams, axis=0) + body * u
        dist = np.minimum(_ray_segments(o, u, sa, sb),
                          _ray_circles(o, u, xy, body, np.repeat(np.arange(n), beams)))
        prox = np.minimum(dist, prox_range_m).reshape(n, beams)
        gpos = [np.asarray(f(t_s), dtype=float) for f in goal_fns]
        v = np.empty(n)
        w = np.empty(n)
        for i in range(n):
            nbs = [Neighbour(-1, float(rng_m[i, j]), float(bear[i, j]))
                   for j in range(n) if j != i and rng_m[i, j] <= rab_range_m]
            if shuf is not None:
                shuf.shuffle(nbs)
            gl = []
            for gp in gpos:
                dg = gp - xy[i]
                rg = float(np.hypot(*dg))
                if rg <= beacon_range_m:
                    gl.append((rg, float(wrap(np.arctan2(dg[1], dg[0]) - pose[i, 2]))))
            obs = FishObservation(tick=tick, t_s=t_s, dt_s=DT_S, neighbours=nbs,
                                  wheel_vel_rad_s=(float(wheel_vel[i, 0]),
                                                   float(wheel_vel[i, 1])),
                                  proximity_m=[float(x) for x in prox[i]],
                                  proximity_max_m=prox_range_m, goals=gl)
            cmd = apps[i].step(obs)
            v[i], w[i] = cmd.v_mps, cmd.omega_rad_s
        # Wheel set-points, saturated keeping the curvature.
        wl = (v - 0.5 * axle * w) / r_w
        wr = (v + 0.5 * axle * w) / r_w
        scale = np.maximum(1.0, np.maximum(np.abs(wl), np.abs(wr)) / w_max)
        wl, wr = wl / scale, wr / scale
        if ideal_motors:
            vb = 0.5 * r_w * (wl + wr)
            wb = r_w * (wr - wl) / axle
            substeps = IDEAL_SUBSTEPS
        else:
            motors.setpoint_rad_s[:, 0] = wl
            motors.setpoint_rad_s[:, 1] = wr
            motors.last_cmd_s[:] = t_phys
            substeps = int(round(DT_S / PHYSICS_DT_S))
        h = DT_S / substeps
        for _ in range(substeps):
            if ideal_motors:
                dth = wb * h
                chord = vb * h * np.sinc(dth / (2.0 * np.pi))
                mid = pose[:, 2] + 0.5 * dth
                pose[:, 0] += chord * np.cos(mid)
                pose[:, 1] += chord * np.sin(mid)
                pose[:, 2] = wrap(pose[:, 2] + dth)
            else:
                t_phys += h
                motors.step(h, t_phys)
                pose[:] = integrate_diff_drive(pose, motors.velocity_rad_s, r_w, axle, h)
            contacts = _resolve(pose, body, sa, sb, seg_owner)
            new = contacts - contacts_prev
            n_rr += sum(1 for c in new if c[0] == "r")
            n_rw += sum(1 for c in new if c[0] == "w")
            contacts_prev = contacts
        counts = motors.encoder_counts()
        wheel_vel = (counts - prev_counts) * (2.0 * np.pi / cpr) / DT_S
        prev_counts = counts
        xy = pose[:, :2]
        ts.append(t_s + DT_S)
        lat.append(lattice_quality(xy, du))
        grp.append(groups(xy, du))
        g0 = np.asarray(goal_fns[0](t_s + DT_S), dtype=float) if goal_fns else None
        gd.append(float(np.hypot(*(xy.mean(axis=0) - g0))) if g0 is not None else np.nan)
        pd = pair_distances(xy)
        np.fill_diagonal(pd, np.inf)
        mins.append(float(pd.min()) if n > 1 else np.inf)
        m: dict = {}
        for a in apps:
            m[a.mode] = m.get(a.mode, 0) + 1
        modes.append(m)
        xys.append(xy.copy())
        if stop is not None and stop(t_s + DT_S, xy):
            break
    return RunResult(np.array(ts), np.array(lat), np.array(grp), np.array(gd), np.array(mins),
                     modes, np.array(xys), pose.copy(), n_rr, n_rw, apps)


def _resolve(pose: np.ndarray, body: float, sa: np.ndarray, sb: np.ndarray,
             owner: np.ndarray) -> set:
    """Push overlapping robots apart (equal split) and out of walls; returns the contact keys
    ("r", i, j) and ("w", i, wall) that overlapped during the sweeps."""
    xy = pose[:, :2]
    n = len(xy)
    contacts: set = set()
    iu = np.triu_indices(n, 1)
    for _ in range(RELAX_SWEEPS):
        moved = False
        diff = xy[None, :, :] - xy[:, None, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        over = (dist < 2.0 * body - 1e-9)
        over[np.diag_indices(n)] = False
        ii, jj = iu
        sel = over[ii, jj]
        for i, j in zip(ii[sel], jj[sel]):
            d = dist[i, j]
            e = diff[i, j] / d if d > 1e-12 else np.array([1.0, 0.0])
            push = 0.5 * (2.0 * body - d) * e
            xy[i] -= push
            xy[j] += push
            contacts.add(("r", int(i), int(j)))
            moved = True
        if len(sa):
            cp = _seg_closest(xy, sa, sb)                    # (n, S, 2)
            dv = xy[:, None, :] - cp
            dd = np.hypot(dv[..., 0], dv[..., 1])
            k = dd.argmin(axis=1)
            dmin = dd[np.arange(n), k]
            for i in np.flatnonzero(dmin < body - 1e-9):
                vec = dv[i, k[i]]
                d = dmin[i]
                e = vec / d if d > 1e-12 else np.array([1.0, 0.0])
                xy[i] += (body - d) * e
                contacts.add(("w", int(i), int(owner[k[i]])))
                moved = True
        if not moved:
            break
    return contacts


# ------------------------------------------------------------------ measurements (docs)
def _experiments(seeds: Sequence[int]) -> None:
    """Print the figures of docs/fish-school.md: ``python tests/fish_harness.py [n_seeds]``."""
    du = FishSchool.DEFAULTS["d_u_m"]

    def through(r, x=6.4):
        return r.first_time(lambda xy: bool((xy[:, 0] > x).all()))

    def fmt(x):
        return "never" if x is None else f"{x:.1f}"

    print("S4-A maintenance: 15 robots, random start in 3x3 m, goal 10.5 m away, 90 s")
    for s in seeds:
        r = run(random_start(15, s, (0, 0, 3, 3), 0.5), {}, walls=arena(-3, -5, 16, 8),
                goals=[(12.0, 1.5)], t_max_s=90.0)
        moving = r.lattice[(r.t_s > 20) & (r.t_s < 40)].mean()
        front = float(np.hypot(*(r.xy[-1] - np.array([12.0, 1.5])).T).min())
        print(f"  seed {s}: lattice moving(20-40 s) {moving:.2f} final {r.lattice[-1]:.2f}  "
              f"groups final {r.groups[-1]} max(after 10 s) {r.groups[100:].max()}  "
              f"goal reached {fmt(r.goal_reached_time())} s  centroid-goal end "
              f"{r.goal_dist[-1]:.2f} m  nearest robot {front:.2f} m  collisions {r.collisions}  "
              f"min pair {r.min_pair_m.min():.3f} m")
    print("S4-B partition: wall at x = 6 m with three 1 m passageways at y = -1.5, 0, 1.5 m")
    for s in seeds:
        for params in ({}, {"partition": False}):
            walls = arena(-3, -5, 16, 6) + wall_with_gaps(
                6.0, -5, 6, [(-1.5, 1.0), (0.0, 1.0), (1.5, 1.0)])
            r = run(random_start(15, s, (0, -1.5, 3, 1.5), 0.5), params, walls=walls,
                    goals=[(12.0, 0.0)], t_max_s=90.0)
            t_all = through(r)
            ys = [r.xy[np.flatnonzero(r.xy[:, i, 0] > 6.1)[0], i, 1]
                  for i in range(15) if (r.xy[:, i, 0] > 6.1).any()]
            side = sum(1 for y in ys if abs(y) > 0.75)
            passing = (r.t_s > 15.0) & (r.t_s <= (t_all or r.t_s[-1]))
            print(f"  seed {s} {'partition' if not params else 'no partition'}: all through "
                  f"{fmt(t_all)} s  via side passages {side}/15  max groups while passing "
                  f"{r.groups[passing].max()}  groups end {r.groups[-1]}  final lattice "
                  f"{r.lattice[-1]:.2f}  collisions {r.collisions}")
    print("S4-C unification: two 7-robot lattice patches 2.2 m apart, no goal, 30 s")
    a = lattice_block(7, (0.0, 0.0), du, 3)
    b = a.copy()
    b[:, 1] += a[:, 1].max() + 2.2
    for params in ({}, {"unification": False}):
        r = run(np.vstack([a, b]), params, walls=arena(-6, -6, 14, 10), t_max_s=30.0)
        merged = r.first_time(lambda xy: groups(xy, du) == 1)
        print(f"  {'unification' if not params else 'no unification'}: first one group at "
              f"{fmt(merged)} s  groups end {r.groups[-1]}  final lattice {r.lattice[-1]:.2f}  "
              f"collisions {r.collisions}")
    for gap_y in (-2.0, 2.0):
        print(f"S4-D passage: one 1 m passageway at y = {gap_y:+.0f} m (goal line y = 0), "
              f"64 beams / 3 m, 200 s; whole school through = first time every x > 6.4 m")
        for s in seeds:
            out = []
            for params in ({}, {"partition": False}):
                walls = arena(-3, -5, 16, 6) + wall_with_gaps(6.0, -5, 6, [(gap_y, 1.0)])
                r = run(random_start(15, s, (0, -1.5, 3, 1.5), 0.5), params, walls=walls,
                        goals=[(12.0, 0.0)], t_max_s=200.0, beams=64, prox_range_m=3.0,
                        stop=lambda t, xy: bool((xy[:, 0] > 6.4).all()))
                first = r.first_time(lambda xy: bool((xy[:, 0] > 6.4).any()))
                kicks = sum(ap.kicks for ap in r.apps)
                out.append(f"first {fmt(first)} all {fmt(through(r))} s (kicks {kicks}, "
                           f"collisions {r.collisions})")
            print(f"  seed {s}: partition {out[0]};  no partition {out[1]}")
    print("Tracking: a goal moving at 0.1 m/s along +x (12 robots, 80 s)")
    for s in seeds:
        r = run(random_start(12, s, (0, -1.5, 3, 1.5), 0.5), {}, walls=arena(-4, -8, 30, 8),
                goals=[lambda t: (6.0 + 0.1 * t, 0.0)], t_max_s=80.0)
        late = r.t_s > 50.0
        g = np.array([[6.0 + 0.1 * t, 0.0] for t in r.t_s[late]])
        near = np.hypot(*(r.xy[late] - g[:, None, :]).transpose(2, 0, 1)).min(axis=1)
        print(f"  seed {s}: after 50 s nearest robot to goal max {near.max():.2f} m  centroid-goal "
              f"mean {np.mean(r.goal_dist[late]):.2f} max {r.goal_dist[late].max():.2f} m  "
              f"groups max {r.groups[late].max()}  lattice end {r.lattice[-1]:.2f}  "
              f"collisions {r.collisions}")
    print("Tracking: two goals at (10, +-3.5) m (15 robots, 70 s)")
    goals2 = [(10.0, 3.5), (10.0, -3.5)]
    for s in seeds:
        r = run(random_start(15, s, (0, -1.5, 3, 1.5), 0.5), {}, walls=arena(-4, -8, 16, 8),
                goals=goals2, t_max_s=70.0)
        fin = r.final_poses[:, :2]
        d = [np.hypot(*(fin - np.array(g)).T) for g in goals2]
        split = [int((x < 2.0).sum()) for x in d]
        print(f"  seed {s}: groups end {r.groups[-1]}  robots within 2 m of each goal {split}  "
              f"nearest robot {[round(float(x.min()), 2) for x in d]} m  lattice end "
              f"{r.lattice[-1]:.2f}  collisions {r.collisions}")


if __name__ == "__main__":
    import sys
    import time
    t0 = time.time()
    _experiments(range(1, 1 + (int(sys.argv[1]) if len(sys.argv) > 1 else 8)))
    print(f"({time.time() - t0:.0f} s)")
