"""Moving obstacles: how an obstacle's position changes with simulated time.

A motion is a pure function of time, ``offset(t_s) -> (dx, dy)`` in metres, added to every point
of the obstacle it moves (a circle's centre, a polygon's vertices); obstacles translate and never
rotate. Three kinds, each built from a scenario table by ``make_motion``:

  waypoints        {type = "waypoints", points = [[t_s, dx, dy], ...], repeat = "hold"}
                   piecewise-linear through the keyframes (times strictly increasing); before
                   the first keyframe the obstacle sits at the first offset; after the last,
                   ``repeat`` says what happens: "hold" (stay), "loop" (start again from the
                   first keyframe, as a patrol) or "bounce" (go back through them, ping-pong).
                   A timed crossing (a person walking across the arena) is two keyframes.
  velocity         {type = "velocity", velocity = [vx, vy]}   constant drift, m/s.
  random-waypoint  {type = "random-waypoint", extent = [ax, ay], speed_mps = 0.3, pause_s = 0}
                   the random waypoint mobility model inside the box [-ax, ax] x [-ay, ay]
                   around the obstacle's defined position: go in a straight line at speed_mps
                   to a point drawn uniformly in the box, pause, draw the next. extent = [0, a]
                   is seed 000's "random vertical motion". The draws come from a generator
                   seeded by (run seed, obstacle index), so a run is reproducible, and the legs
                   are drawn lazily and kept, so ``offset(t)`` is a function of t alone.
"""
from __future__ import annotations

import bisect
import math
from typing import Protocol, Sequence

import numpy as np

STREAM_OBSTACLE = 8        # rng stream of random-waypoint motions (see hostsim.sim's STREAM_*)
REPEATS = ("hold", "loop", "bounce")


class Motion(Protocol):
    def offset(self, t_s: float) -> tuple[float, float]: ...


class Waypoints:
    """Piecewise-linear offsets through keyframes (t_s, dx, dy); see the module docstring."""

    def __init__(self, points: Sequence[Sequence[float]], repeat: str = "hold"):
        pts = [tuple(float(c) for c in p) for p in points]
        if len(pts) < 1 or any(len(p) != 3 for p in pts):
            raise ValueError(f"waypoints need [t_s, dx, dy] keyframes, got {points!r}")
        if not all(math.isfinite(c) for p in pts for c in p):
            raise ValueError("waypoint keyframes must be finite")
        times = [p[0] for p in pts]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"waypoint times must increase strictly, got {times}")
        if repeat not in REPEATS:
            raise ValueError(f"repeat must be one of {', '.join(REPEATS)}, got {repeat!r}")
        if repeat != "hold" and len(pts) < 2:
            raise ValueError(f"repeat = {repeat!r} needs at least two keyframes")
        self.times = times
        self.points = [(p[1], p[2]) for p in pts]
        self.repeat = repeat

    def offset(self, t_s: float) -> tuple[float, float]:
        t0, t1 = self.times[0], self.times[-1]
        t = float(t_s)
        if t > t1 and self.repeat != "hold":
            span = t1 - t0
            k, rem = divmod(t - t0, span)
            t = t0 + (span - rem if self.repeat == "bounce" and int(k) % 2 == 1 else rem)
        if t <= t0:
            return self.points[0]
        if t >= t1:
            return self.points[-1]
        j = bisect.bisect_right(self.times, t)        # times[j-1] <= t < times[j]
        ta, tb = self.times[j - 1], self.times[j]
        (xa, ya), (xb, yb) = self.points[j - 1], self.points[j]
        s = (t - ta) / (tb - ta)
        return xa + s * (xb - xa), ya + s * (yb - ya)


class Velocity:
    """Constant drift (vx, vy) m/s from t = 0."""

    def __init__(self, velocity: Sequence[float]):
        vx, vy = (float(c) for c in velocity)
        if not (math.isfinite(vx) and math.isfinite(vy)):
            raise ValueError(f"velocity must be finite, got {velocity!r}")
        self.velocity = (vx, vy)

    def offset(self, t_s: float) -> tuple[float, float]:
        return self.velocity[0] * t_s, self.velocity[1] * t_s


class RandomWaypoint:
    """Random waypoint mobility in the box [-ax, ax] x [-ay, ay]; see the module docstring."""

    def __init__(self, extent: Sequence[float], speed_mps: float, rng: np.random.Generator,
                 pause_s: float = 0.0):
        ax, ay = (float(c) for c in extent)
        if not (ax >= 0.0 and ay >= 0.0 and (ax > 0.0 or ay > 0.0)) or not math.isfinite(ax + ay):
            raise ValueError(f"extent must be [ax, ay] >= 0, not both 0, got {extent!r}")
        if not (math.isfinite(speed_mps) and speed_mps > 0.0):
            raise ValueError(f"speed_mps must be > 0, got {speed_mps!r}")
        if not (math.isfinite(pause_s) and pause_s >= 0.0):
            raise ValueError(f"pause_s must be >= 0, got {pause_s!r}")
        self.extent, self.speed, self.pause = (ax, ay), float(speed_mps), float(pause_s)
        self._rng = rng
        # Legs: leg k leaves _pts[k] at _t[k] and arrives at _pts[k + 1] at _arrive[k].
        self._t: list[float] = [0.0]
        self._arrive: list[float] = []
        self._pts: list[tuple[float, float]] = [(0.0, 0.0)]

    def _extend(self, t_s: float) -> None:
        while self._t[-1] <= t_s:
            x0, y0 = self._pts[-1]
            ax, ay = self.extent
            x1 = float(self._rng.uniform(-ax, ax)) if ax > 0 else 0.0
            y1 = float(self._rng.uniform(-ay, ay)) if ay > 0 else 0.0
            dur = max(math.hypot(x1 - x0, y1 - y0) / self.speed, 1e-6)
            self._arrive.append(self._t[-1] + dur)
            self._pts.append((x1, y1))
            self._t.append(self._arrive[-1] + self.pause)

    def offset(self, t_s: float) -> tuple[float, float]:
        t = max(0.0, float(t_s))
        self._extend(t)
        k = bisect.bisect_right(self._t, t) - 1          # the leg under way at t
        (xa, ya), (xb, yb) = self._pts[k], self._pts[k + 1]
        s = min(1.0, (t - self._t[k]) / (self._arrive[k] - self._t[k]))
        return xa + s * (xb - xa), ya + s * (yb - ya)


def make_motion(spec: dict | None, seed: int = 0, index: int = 0) -> Motion | None:
    """A motion from its scenario table (see the module docstring), or None for a static one."""
    if not spec:
        return None
    kind = spec.get("type")
    if kind == "waypoints":
        return Waypoints(spec["points"], spec.get("repeat", "hold"))
    if kind == "velocity":
        return Velocity(spec["velocity"])
    if kind == "random-waypoint":
        rng = np.random.default_rng([int(seed), int(index), STREAM_OBSTACLE])
        return RandomWaypoint(spec["extent"], float(spec["speed_mps"]), rng, float(spec.get("pause_s", 0.0)))
    raise ValueError(f"unknown motion type {kind!r}: waypoints, velocity or random-waypoint")


MOTION_KINDS = ("waypoints", "velocity", "random-waypoint")
