"""Test-only harness for rf-polygon: a tiny in-process kinematic simulation (numpy allowed).

N differential-drive robots (wheel radius 0.06 m, axle 0.28 m, max wheel speed 12.5 rad/s),
control at 10 Hz: each tick every robot gets an exact range-and-bearing reading of every other
robot within 10 m, a proximity ring that reads its maximum (no obstacles) and the radio
payloads all robots broadcast on the previous tick, and (``run(goals=...)``) the range and
bearing of every goal beacon within ``beacon_range_m``, in ``obs.goals`` in the order given;
its (v, omega) is turned into wheel speeds,
saturated keeping the curvature, and integrated exactly (circular arcs) in a few sub-steps.
By default the wheels follow their set-points at once; ``run(motors=True)`` adds hostsim's
motor response (50 ms first-order lag, 25 rad/s^2 acceleration limit). Bodies are not
simulated: robots may overlap, and the minimum pair distance is reported instead.

Metrics:
  * E_D (seed 001 eq. 13 applied to the polygon graph): mean over robots of the mean over its
    graph neighbours of |r_ij - d_ij| / d_ij.
  * shape error: RMS distance between the positions and ``polygon_positions`` after the best
    rotation, translation and reflection (orthogonal Procrustes, no scaling), divided by d.
  * with goals: the centroid per tick, its distance to goal 0 and the distance of the robot
    nearest to goal 0.
This is not the project's simulator (hostsim); it exists so the app can be tested alone.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field

import numpy as np

import harness_util

from firmware_py.app import Geometry, Neighbour, Observation
from firmware_py.apps.rf_polygon import RfPolygon
from firmware_py.formation import polygon_desired_distance, polygon_edges, polygon_positions

DT_S = 0.1               # control period
SUBSTEPS = 5             # integration sub-steps per tick
MOTOR_TAU_S = 0.05       # first-order wheel response of hostsim's motors (RobotSpec)...
WHEEL_ACCEL_RAD_S2 = 25.0  # ...and their acceleration limit; run(motors=True) uses both
SENSOR_RANGE_M = 10.0    # range-and-bearing sensor range
PROX_BEAMS = 8           # proximity ring size
PROX_MAX_M = 0.5         # proximity reading meaning "no hit"
ARENA_M = 4.0            # random starts in an ARENA_M x ARENA_M square
MIN_SEP_M = 0.5          # minimum start separation
BEACON_RANGE_M = 50.0    # goal-beacon sensor range (default: every goal in sight)


def wrap(a):
    """Wrap angle(s) in rad to (-pi, pi], the bearing convention of ``Neighbour``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def random_start(n: int, seed: int, arena_m: float = ARENA_M,
                 min_sep_m: float = MIN_SEP_M) -> np.ndarray:
    """(n, 3) poses uniform in the square with pairwise separation >= min_sep_m, uniform
    headings, from numpy Generator ``seed`` (rejection sampling, one robot at a time)."""
    return harness_util.random_start(n, seed, (0.0, 0.0, arena_m, arena_m), min_sep_m)


class PolygonMetrics:
    """E_D and shape error of n robots against the n-gon of side d."""

    def __init__(self, n: int, d: float) -> None:
        self.n, self.d = n, d
        edges = polygon_edges(n)
        self.ei = np.array([e[0] for e in edges], dtype=int)
        self.ej = np.array([e[1] for e in edges], dtype=int)
        self.dd = np.array([polygon_desired_distance(n, d, i, j) for i, j in edges])
        self.deg = np.bincount(np.concatenate([self.ei, self.ej]), minlength=n).astype(float)
        self.target = np.array(polygon_positions(n, d))
        self.target_c = self.target - self.target.mean(axis=0)

    def e_d(self, pos: np.ndarray) -> float:
        if len(self.ei) == 0:
            return 0.0
        r = np.hypot(*(pos[self.ej, :2] - pos[self.ei, :2]).T)
        rel = np.abs(r - self.dd) / self.dd
        per = np.bincount(self.ei, rel, self.n) + np.bincount(self.ej, rel, self.n)
        return float(np.mean(per / self.deg))

    def shape_error(self, pos: np.ndarray) -> float:
        x = pos[:, :2] - pos[:, :2].mean(axis=0)
        # Orthogonal Procrustes: Q = U V^T from svd(X^T Y) minimises ||X Q - Y|| over all
        # orthogonal Q (rotations and reflections); translation is removed by centring.
        u, _, vt = np.linalg.svd(x.T @ self.target_c)
        res = x @ (u @ vt) - self.target_c
        return float(np.sqrt(np.mean(np.sum(res * res, axis=1))) / self.d)


def min_pair_distance(pos: np.ndarray) -> float:
    p = pos[:, :2]
    diff = p[:, None, :] - p[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    np.fill_diagonal(dist, np.inf)
    return float(dist.min())


@dataclass
class RunResult:
    n: int
    seed: int
    t_s: np.ndarray                 # (T,) time at the end of each tick
    e_d: np.ndarray                 # (T,) E_D
    shape: np.ndarray               # (T,) shape error
    energy: np.ndarray              # (T,) total tension energy as robot 0 learns it (radio)
    min_pair_m: np.ndarray          # (T,) minimum pair distance at the end of each tick
    final_poses: np.ndarray         # (n, 3)
    centroid: np.ndarray            # (T, 2) formation centroid
    goal_dist: np.ndarray           # (T,) centroid to goal 0 (nan without goals)
    goal_nearest_m: np.ndarray      # (T,) nearest robot centre to goal 0 (nan without goals)
    stop: str                       # "converged", "still" or "time"
    apps: list = field(repr=False, default_factory=list)

    @property
    def final_e_d(self) -> float:
        return float(self.e_d[-1])

    @property
    def final_shape(self) -> float:
        return float(self.shape[-1])

    @property
    def min_pair_overall_m(self) -> float:
        return float(self.min_pair_m.min())

    def converged_at(self, thr: float = 0.05) -> float | None:
        """First time from which E_D < thr and shape error < thr hold to the end, or None."""
        ok = (self.e_d < thr) & (self.shape < thr)
        if not ok[-1]:
            return None
        bad = np.nonzero(~ok)[0]
        return float(self.t_s[bad[-1] + 1]) if len(bad) else float(self.t_s[0])

    @property
    def true_polygon(self) -> bool:
        return self.final_e_d < 0.05 and self.final_shape < 0.05

    @property
    def folded(self) -> bool:
        """Edges (nearly) satisfied but the wrong shape: E_D < 0.05, shape error > 0.05."""
        return self.final_e_d < 0.05 and self.final_shape > 0.05


def run(n: int, seed: int, params: dict | None = None, t_max_s: float = 60.0,
        poses: np.ndarray | None = None, stop_e_d: float | None = 0.01,
        stop_shape: float = 0.01, stop_hold_s: float = 2.0, stop_still_s: float | None = None,
        still_tol_m: float = 0.01, motors: bool = False,
        geometry: Geometry | None = None, goals=(),
        beacon_range_m: float = BEACON_RANGE_M) -> RunResult:
    """Simulate n robots running rf-polygon from ``poses`` (default: ``random_start(n, seed)``).

    Stops at t_max_s ("time"); or once E_D < stop_e_d and shape error < stop_shape have held
    for stop_hold_s ("converged"; stop_e_d None: never); or once no robot has moved more than
    still_tol_m in the last stop_still_s ("still"; None: never; meant for runs that cannot
    leave a standstill on their own, e.g. without avoidance). ``motors``: the wheels follow
    their set-points with hostsim's first-order lag MOTOR_TAU_S and acceleration limit
    WHEEL_ACCEL_RAD_S2 instead of instantly. ``goals``: goal beacons, each a fixed (x, y) or a
    function t -> (x, y); a robot senses those within beacon_range_m. Robot i's app gets
    ``random.Random(seed * 1000 + i)``.
    """
    geo = geometry or Geometry()
    params = dict(params or {})
    d = float(params.get("edge_m", RfPolygon.DEFAULTS["edge_m"]))
    pose = random_start(n, seed) if poses is None else np.array(poses, dtype=float)
    apps = [RfPolygon(i, n, params, geo, random.Random(seed * 1000 + i)) for i in range(n)]
    metrics = PolygonMetrics(n, d)
    r_w, axle, w_max = geo.wheel_radius_m, geo.axle_m, geo.max_wheel_speed_rad_s
    ticks = int(round(t_max_s / DT_S))
    hold_ticks = int(round(stop_hold_s / DT_S))
    still_ticks = None if stop_still_s is None else max(1, int(round(stop_still_s / DT_S)))
    history: list[np.ndarray] = []
    wheels = np.zeros((n, 2))                                 # actual wheel speeds, rad/s
    prox = [PROX_MAX_M] * PROX_BEAMS
    radio_prev: list[bytes | None] = [None] * n
    goal_fns = [g if callable(g) else (lambda t, g=g: g) for g in goals]
    ts, eds, shapes, energies, mins = [], [], [], [], []
    cents, gdists, gnear = [], [], []
    below = 0
    stop = "time"
    for tick in range(ticks):
        t_s = tick * DT_S
        # Sense (one snapshot for everybody), then compute, then move.
        diff = pose[None, :, :2] - pose[:, None, :2]          # [i, j] = p_j - p_i
        rng_m = np.hypot(diff[..., 0], diff[..., 1])
        bear = wrap(np.arctan2(diff[..., 1], diff[..., 0]) - pose[:, 2:3])
        v = np.empty(n)
        w = np.empty(n)
        radio_now: list[bytes | None] = [None] * n
        gpos = [np.asarray(f(t_s), dtype=float) for f in goal_fns]
        for i in range(n):
            nbs = [Neighbour(j, float(rng_m[i, j]), float(bear[i, j]))
                   for j in range(n) if j != i and rng_m[i, j] <= SENSOR_RANGE_M]
            rx = [(j, radio_prev[j]) for j in range(n) if j != i and radio_prev[j] is not None]
            gl = []
            for g in gpos:
                gd = g - pose[i, :2]
                rg = float(np.hypot(gd[0], gd[1]))
                if rg <= beacon_range_m:
                    gl.append((rg, float(wrap(np.arctan2(gd[1], gd[0]) - pose[i, 2]))))
            obs = Observation(tick=tick, t_s=t_s, dt_s=DT_S, neighbours=nbs,
                              proximity_m=list(prox), proximity_max_m=PROX_MAX_M, radio=rx,
                              goals=gl)
            cmd = apps[i].step(obs)
            v[i], w[i] = cmd.v_mps, cmd.omega_rad_s
            radio_now[i] = cmd.radio
        radio_prev = radio_now
        pose = integrate(pose, v, w, r_w, axle, w_max, DT_S, wheels=wheels if motors else None)
        ed = metrics.e_d(pose)
        sh = metrics.shape_error(pose)
        ts.append(t_s + DT_S)
        eds.append(ed)
        shapes.append(sh)
        energies.append(apps[0].e_total)
        mins.append(min_pair_distance(pose))
        cent = pose[:, :2].mean(axis=0)
        cents.append(cent)
        if goal_fns:
            g0 = np.asarray(goal_fns[0](t_s + DT_S), dtype=float)
            gdists.append(float(np.hypot(*(cent - g0))))
            gnear.append(float(np.hypot(*(pose[:, :2] - g0).T).min()))
        else:
            gdists.append(np.nan)
            gnear.append(np.nan)
        if stop_e_d is not None:
            below = below + 1 if (ed < stop_e_d and sh < stop_shape) else 0
            if below >= hold_ticks:
                stop = "converged"
                break
        if still_ticks is not None:
            history.append(pose[:, :2].copy())
            if len(history) > still_ticks:
                old = history.pop(0)
                if np.hypot(*(pose[:, :2] - old).T).max() < still_tol_m:
                    stop = "still"
                    break
    return RunResult(n, seed, np.array(ts), np.array(eds), np.array(shapes),
                     np.array(energies), np.array(mins), pose.copy(), np.array(cents),
                     np.array(gdists), np.array(gnear), stop, apps)


def integrate(pose: np.ndarray, v: np.ndarray, w: np.ndarray, r_w: float, axle: float,
              w_max: float, dt: float, substeps: int = SUBSTEPS,
              wheels: np.ndarray | None = None) -> np.ndarray:
    """Turn body twists (v m/s, w rad/s) into wheel set-points, saturate them at w_max keeping
    the curvature, and integrate the poses exactly (circular arcs) in ``substeps`` steps.
    ``wheels`` (n, 2) [left, right] rad/s, updated in place: the wheels then follow the
    set-points with the motor lag and acceleration limit; None: they follow instantly."""
    wl = (v - 0.5 * axle * w) / r_w
    wr = (v + 0.5 * axle * w) / r_w
    scale = np.maximum(1.0, np.maximum(np.abs(wl), np.abs(wr)) / w_max)
    target = np.stack([wl / scale, wr / scale], axis=1)
    out = pose.copy()
    h = dt / substeps
    alpha = -np.expm1(-h / MOTOR_TAU_S)
    for _ in range(substeps):
        if wheels is None:
            cur = target
        else:
            wheels += np.clip((target - wheels) * alpha, -WHEEL_ACCEL_RAD_S2 * h, WHEEL_ACCEL_RAD_S2 * h)
            cur = wheels
        vb = 0.5 * r_w * (cur[:, 0] + cur[:, 1])
        wb = r_w * (cur[:, 1] - cur[:, 0]) / axle
        dth = wb * h
        chord = vb * h * np.sinc(dth / (2.0 * np.pi))
        mid = out[:, 2] + 0.5 * dth
        out[:, 0] += chord * np.cos(mid)
        out[:, 1] += chord * np.sin(mid)
        out[:, 2] = wrap(out[:, 2] + dth)
    return out
