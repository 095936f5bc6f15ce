"""Test-only harness for the pose-based apps (flores, ap-polygon): a small in-process numpy
simulation. Not the project's simulator (hostsim); it exists so the apps can be tested alone.

N differential-drive robots (``Geometry``: wheel radius 0.06 m, axle 0.28 m, body radius
0.18 m, max wheel speed 12.5 rad/s), control at 10 Hz. Each tick, from one snapshot of the
world (sense, then every app computes, then everybody moves):
  * localisation: ``obs.pose`` = the true (x, y, theta) plus Gaussian noise of standard
    deviations ``pose_noise`` = (metres, radians), from a seeded generator;
  * range and bearing: an exact reading Neighbour(j, r, bearing) of every other robot whose
    centre is within ``rab_range_m``;
  * proximity ring: ``prox_beams`` beams, beam k at 2 pi k / K CCW from the heading, reading the
    distance from the body rim to the first circle obstacle (and, with ``prox_robots``, robot
    body) along it, ``prox_max_m`` when nothing is hit within that;
  * radio (``Radio``): what the others broadcast on earlier ticks. A broadcast of tick t is
    delivered at tick t + 1 + delay_ticks (so with no delay: last tick's broadcasts), each
    (sender, receiver) copy lost independently with probability ``loss``; optional range.
The command (v, omega) becomes wheel set-points saturated at the top wheel speed keeping the
curvature (as the runtime does), integrated exactly (circular arcs) in SUBSTEPS sub-steps;
``motors=True`` adds hostsim's wheel response (50 ms first-order lag, 25 rad/s^2). Bodies are
not resolved (robots may overlap): a collision is the onset of a pair's centre distance below
2 body radii (a sustained contact counts once), and the minimum pair distance is recorded.

Metrics (``FormationMetrics``), for a target shape s_0..s_{n-1} and an edge list with lengths:
  * E_D (seed 001 eq. 13 on the formation graph): mean over robots of the mean over its edges of
    |r_ij - d_ij| / d_ij;
  * shape error: RMS distance between the positions and the target after the best translation
    and (``rotation=True``) rotation and reflection (orthogonal Procrustes, no scaling), divided
    by ``scale_m``.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

import harness_util

from firmware_py.app import App, Geometry, Neighbour, Observation

DT_S = 0.1
SUBSTEPS = 5
MOTOR_TAU_S = 0.05
WHEEL_ACCEL_RAD_S2 = 25.0


if "pose" in Observation.__dataclass_fields__:
    PoseObservation = Observation
else:                                              # a runtime without the localisation field
    @dataclass(slots=True)
    class PoseObservation(Observation):            # type: ignore[no-redef]
        """Observation plus the localisation reading ``pose`` (x m, y m, theta rad)."""
        pose: tuple[float, float, float] | None = None


def wrap(a):
    """Wrap angle(s) in rad to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def random_start(n: int, seed: int, arena_m: float = 4.0, min_sep_m: float = 0.5) -> np.ndarray:
    """(n, 3) poses uniform in an arena_m square, pairwise separation >= min_sep_m, uniform
    headings (numpy Generator ``seed``, rejection sampling)."""
    return harness_util.random_start(n, seed, (0.0, 0.0, arena_m, arena_m), min_sep_m)


class Radio:
    """Broadcast radio with a fixed extra delay (ticks), independent per-copy loss and a range."""

    def __init__(self, n: int, delay_ticks: int = 0, loss: float = 0.0, seed: int = 0,
                 range_m: float = math.inf) -> None:
        self.n, self.delay, self.loss, self.range_m = n, int(delay_ticks), float(loss), range_m
        self.gen = np.random.default_rng(seed)
        self.queue: dict[int, list[list[tuple[int, bytes]]]] = {}
        self.sent = self.lost = 0

    def broadcast(self, tick: int, payloads: Sequence[bytes | None], poses: np.ndarray) -> None:
        due = tick + 1 + self.delay
        boxes = self.queue.setdefault(due, [[] for _ in range(self.n)])
        d = np.hypot(*(poses[None, :, :2] - poses[:, None, :2]).transpose(2, 0, 1))
        for src, pl in enumerate(payloads):
            if pl is None:
                continue
            for dst in range(self.n):
                if dst == src or d[src, dst] > self.range_m:
                    continue
                self.sent += 1
                if self.loss > 0.0 and self.gen.random() < self.loss:
                    self.lost += 1
                    continue
                boxes[dst].append((src, bytes(pl)))

    def deliver(self, tick: int) -> list[list[tuple[int, bytes]]]:
        return self.queue.pop(tick, None) or [[] for _ in range(self.n)]


class FormationMetrics:
    """E_D and shape error of n positions against a target shape (see the module docstring)."""

    def __init__(self, target: Sequence[Sequence[float]], edges: Sequence[tuple[int, int]],
                 lengths: Sequence[float] | None = None, rotation: bool = True,
                 scale_m: float = 1.0) -> None:
        self.target = np.asarray(target, dtype=float)
        self.n = len(self.target)
        self.ei = np.array([e[0] for e in edges], dtype=int)
        self.ej = np.array([e[1] for e in edges], dtype=int)
        if lengths is None:
            lengths = np.hypot(*(self.target[self.ej] - self.target[self.ei]).T)
        self.dd = np.asarray(lengths, dtype=float)
        self.deg = np.bincount(np.concatenate([self.ei, self.ej]), minlength=self.n).astype(float)
        self.target_c = self.target - self.target.mean(axis=0)
        self.rotation = rotation
        self.scale = scale_m

    def e_d(self, pos: np.ndarray) -> float:
        if len(self.ei) == 0:
            return 0.0
        r = np.hypot(*(pos[self.ej, :2] - pos[self.ei, :2]).T)
        rel = np.abs(r - self.dd) / self.dd
        per = np.bincount(self.ei, rel, self.n) + np.bincount(self.ej, rel, self.n)
        return float(np.mean(per[self.deg > 0] / self.deg[self.deg > 0]))

    def shape_error(self, pos: np.ndarray) -> float:
        x = pos[:, :2] - pos[:, :2].mean(axis=0)
        if self.rotation:
            # Orthogonal Procrustes: Q = U V^T from svd(X^T Y) minimises ||X Q - Y|| over all
            # orthogonal Q (rotations and reflections); centring removes the translation.
            u, _, vt = np.linalg.svd(x.T @ self.target_c)
            x = x @ (u @ vt)
        res = x - self.target_c
        return float(np.sqrt(np.mean(np.sum(res * res, axis=1))) / self.scale)


def pair_distances(pos: np.ndarray) -> np.ndarray:
    """(n, n) centre distances, inf on the diagonal."""
    p = pos[:, :2]
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return d


def offaxis_points(pos: np.ndarray, ell_m: float) -> np.ndarray:
    """(n, 2) points ell_m ahead of the wheel axles (seed 002 eq. 21)."""
    return pos[:, :2] + ell_m * np.stack([np.cos(pos[:, 2]), np.sin(pos[:, 2])], axis=1)


@dataclass
class RunResult:
    t_s: np.ndarray                  # (T,) time at the end of each tick
    poses: np.ndarray                # (T, n, 3) true poses at the end of each tick
    min_pair_m: np.ndarray           # (T,) minimum centre distance
    collisions: int                  # contact onsets (centre distance < 2 body radii)
    e_d: np.ndarray                  # (T,) E_D (empty without metrics)
    shape: np.ndarray                # (T,) shape error (empty without metrics)
    stop: str                        # "converged" or "time"
    apps: list = field(repr=False, default_factory=list)
    radio: Radio | None = field(repr=False, default=None)

    @property
    def final_poses(self) -> np.ndarray:
        return self.poses[-1]

    def converged_at(self, thr: float = 0.05) -> float | None:
        """First time from which E_D < thr and shape error < thr hold to the end, or None."""
        ok = (self.e_d < thr) & (self.shape < thr)
        if not len(ok) or not ok[-1]:
            return None
        bad = np.nonzero(~ok)[0]
        return float(self.t_s[bad[-1] + 1]) if len(bad) else float(self.t_s[0])


def run(apps: Sequence[App], poses: np.ndarray, t_max_s: float = 60.0, *,
        pose_noise: tuple[float, float] = (0.0, 0.0), radio: Radio | None = None,
        rab_range_m: float = 10.0, obstacles: Sequence[tuple[float, float, float]] = (),
        prox_beams: int = 8, prox_max_m: float = 0.5, prox_robots: bool = True,
        motors: bool = False, metrics: FormationMetrics | None = None,
        metric_points: Callable[[np.ndarray], np.ndarray] | None = None,
        stop_thr: float | None = None, stop_hold_s: float = 2.0, seed: int = 0,
        geometry: Geometry | None = None,
        hook: Callable[[int, list], None] | None = None) -> RunResult:
    """Simulate the apps (robot i runs apps[i]) from ``poses`` (n, 3) for t_max_s.

    ``obstacles``: circles (x, y, radius) in m. ``metrics``: evaluated each tick on
    ``metric_points(poses)`` (default the centres); with ``stop_thr`` the run stops once E_D and
    shape error have stayed below it for stop_hold_s. ``hook(tick, radio_inboxes)`` may mutate
    the inboxes before delivery (fault injection). Localisation noise comes from
    numpy Generator ``seed``.
    """
    geo = geometry or Geometry()
    n = len(apps)
    pose = np.array(poses, dtype=float).reshape(n, 3)
    radio = radio or Radio(n)
    gen = np.random.default_rng(seed)
    body = geo.body_radius_m
    beam_a = 2.0 * np.pi * np.arange(prox_beams) / max(prox_beams, 1)
    obst = np.array(obstacles, dtype=float).reshape(-1, 3)
    wheels = np.zeros((n, 2))
    ticks = int(round(t_max_s / DT_S))
    hold = max(1, int(round(stop_hold_s / DT_S)))
    ts, hist, mins, eds, shapes = [], [], [], [], []
    contact = np.zeros((n, n), dtype=bool)
    collisions = 0
    below = 0
    stop = "time"
    for tick in range(ticks):
        t_s = tick * DT_S
        diff = pose[None, :, :2] - pose[:, None, :2]            # [i, j] = p_j - p_i
        rng_m = np.hypot(diff[..., 0], diff[..., 1])
        bear = wrap(np.arctan2(diff[..., 1], diff[..., 0]) - pose[:, 2:3])
        prox = _proximity(pose, beam_a, body, obst, prox_max_m, prox_robots)
        inbox = radio.deliver(tick)
        if hook is not None:
            hook(tick, inbox)
        meas = pose.copy()
        if pose_noise[0] > 0.0:
            meas[:, :2] += gen.normal(0.0, pose_noise[0], size=(n, 2))
        if pose_noise[1] > 0.0:
            meas[:, 2] = wrap(meas[:, 2] + gen.normal(0.0, pose_noise[1], size=n))
        v = np.zeros(n)
        w = np.zeros(n)
        out: list[bytes | None] = [None] * n
        for i in range(n):
            nbs = [Neighbour(j, float(rng_m[i, j]), float(bear[i, j]))
                   for j in range(n) if j != i and rng_m[i, j] <= rab_range_m]
            obs = PoseObservation(tick=tick, t_s=t_s, dt_s=DT_S, neighbours=nbs,
                                  proximity_m=[float(x) for x in prox[i]],
                                  proximity_max_m=prox_max_m, radio=inbox[i],
                                  pose=(float(meas[i, 0]), float(meas[i, 1]), float(meas[i, 2])))
            cmd = apps[i].step(obs)
            v[i], w[i] = cmd.v_mps, cmd.omega_rad_s
            out[i] = cmd.radio
        radio.broadcast(tick, out, pose)
        pose, c = _integrate(pose, v, w, geo, wheels if motors else None, contact)
        collisions += c
        ts.append(t_s + DT_S)
        hist.append(pose.copy())
        mins.append(float(pair_distances(pose).min()) if n > 1 else math.inf)
        if metrics is not None:
            pts = metric_points(pose) if metric_points is not None else pose[:, :2]
            ed, sh = metrics.e_d(pts), metrics.shape_error(pts)
            eds.append(ed)
            shapes.append(sh)
            if stop_thr is not None:
                below = below + 1 if (ed < stop_thr and sh < stop_thr) else 0
                if below >= hold:
                    stop = "converged"
                    break
    return RunResult(np.array(ts), np.array(hist), np.array(mins), collisions,
                     np.array(eds), np.array(shapes), stop, list(apps), radio)


def _proximity(pose: np.ndarray, beam_a: np.ndarray, body: float, obst: np.ndarray,
               pmax: float, robots: bool) -> np.ndarray:
    """(n, K) rim distances along the beams to obstacle circles (and robot bodies)."""
    n, k = len(pose), len(beam_a)
    out = np.full((n, k), pmax)
    if k == 0:
        return out
    circles = obst
    if robots and n > 1:
        circles = np.vstack([obst, np.column_stack([pose[:, :2], np.full(n, body)])])
    if not len(circles):
        return out
    for i in range(n):
        ang = pose[i, 2] + beam_a
        u = np.stack([np.cos(ang), np.sin(ang)], axis=1)          # (K, 2)
        w = circles[None, :, :2] - pose[i, None, None, :2]        # (1, C, 2)
        proj = (w * u[:, None, :]).sum(axis=2)                    # (K, C)
        perp2 = (w * w).sum(axis=2) - proj ** 2
        disc = circles[None, :, 2] ** 2 - perp2
        t = proj - np.sqrt(np.maximum(disc, 0.0))
        ok = (disc >= 0.0) & (proj > 0.0)
        if robots and n > 1:
            ok[:, len(obst) + i] = False                          # not its own body
        hit = np.where(ok, np.maximum(t - body, 0.0), np.inf).min(axis=1)
        out[i] = np.minimum(hit, pmax)
    return out


def _integrate(pose: np.ndarray, v: np.ndarray, w: np.ndarray, geo: Geometry,
               wheels: np.ndarray | None, contact: np.ndarray) -> tuple[np.ndarray, int]:
    """Twists -> wheel set-points saturated keeping the curvature -> exact arcs in SUBSTEPS
    steps; returns the new poses and the number of contact onsets (``contact`` updated)."""
    r_w, axle, w_max = geo.wheel_radius_m, geo.axle_m, geo.max_wheel_speed_rad_s
    v = np.where(np.isfinite(v), v, 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    wl = (v - 0.5 * axle * w) / r_w
    wr = (v + 0.5 * axle * w) / r_w
    scale = np.maximum(1.0, np.maximum(np.abs(wl), np.abs(wr)) / w_max)
    target = np.stack([wl / scale, wr / scale], axis=1)
    out = pose.copy()
    h = DT_S / SUBSTEPS
    alpha = -np.expm1(-h / MOTOR_TAU_S)
    onsets = 0
    two_body = 2.0 * geo.body_radius_m
    for _ in range(SUBSTEPS):
        if wheels is None:
            cur = target
        else:
            wheels += np.clip((target - wheels) * alpha, -WHEEL_ACCEL_RAD_S2 * h,
                              WHEEL_ACCEL_RAD_S2 * h)
            cur = wheels
        vb = 0.5 * r_w * (cur[:, 0] + cur[:, 1])
        wb = r_w * (cur[:, 1] - cur[:, 0]) / axle
        dth = wb * h
        chord = vb * h * np.sinc(dth / (2.0 * np.pi))
        mid = out[:, 2] + 0.5 * dth
        out[:, 0] += chord * np.cos(mid)
        out[:, 1] += chord * np.sin(mid)
        out[:, 2] = wrap(out[:, 2] + dth)
        touch = pair_distances(out) < two_body
        onsets += int(np.triu(touch & ~contact, 1).sum())
        contact[:] = touch
    return out, onsets


def make_apps(cls: type[App], n: int, params: dict | None = None, seed: int = 0,
              geometry: Geometry | None = None) -> list[App]:
    """n instances of an app; robot i gets random.Random(seed * 1000 + i)."""
    geo = geometry or Geometry()
    return [cls(i, n, dict(params or {}), geo, random.Random(seed * 1000 + i)) for i in range(n)]
