"""Differential drive: body twist <-> wheel speeds, the wheel cap that keeps the curvature, the
braking governor, the wheel slew limit, and ``Drive``, which chains them for one robot.

Wheel speeds are rad/s (left, right), the twist (v m/s, omega rad/s); ``r`` is the wheel
radius (m), ``half`` half the axle (m). Standard library only.
"""
from __future__ import annotations

import math

from ..params import NON_NEGATIVE, UNIT
from .angles import wrap_angle


def wheels(v: float, w: float, r: float, half: float) -> tuple[float, float]:
    """(left, right) wheel speeds, rad/s, of the twist (v, w)."""
    return (v - half * w) / r, (v + half * w) / r


def capped_wheels(v: float, w: float, r: float, half: float, top: float) -> tuple[float, float]:
    """Wheel speeds of (v, w), both scaled by the same factor (keeping the curvature) when one
    would exceed ``top`` rad/s."""
    wl = (v - half * w) / r
    wr = (v + half * w) / r
    peak = max(abs(wl), abs(wr))
    if peak > top:
        wl *= top / peak
        wr *= top / peak
    return wl, wr


def cap_twist(v: float, w: float, r: float, half: float, top: float) -> tuple[float, float]:
    """The twist (v, w) scaled down (keeping the curvature) so no wheel exceeds ``top`` rad/s."""
    peak = max(abs(v - half * w), abs(v + half * w)) / r
    if peak > top:
        k = top / peak
        v *= k
        w *= k
    return v, w


def twist(wl: float, wr: float, r: float, half: float) -> tuple[float, float]:
    """The body twist (v m/s, omega rad/s) of wheel speeds (left, right) rad/s."""
    return 0.5 * r * (wl + wr), r * (wr - wl) / (2.0 * half)


def slew(wl: float, wr: float, wl0: float, wr0: float, dw: float) -> tuple[float, float]:
    """Wheel speeds moved from the last (wl0, wr0) toward (wl, wr) by at most ``dw`` rad/s,
    both wheels by the same fraction, so the body follows the commanded twist instead of
    leaking translation when one wheel's acceleration would be clipped (a spin on the spot)."""
    dl = wl - wl0
    dr = wr - wr0
    step = max(abs(dl), abs(dr))
    if step > dw:
        f = dw / step
        return wl0 + f * dl, wr0 + f * dr
    return wl, wr


def stop_speed(gap_m: float, share: float, a: float, lag: float) -> float:
    """The braking governor: the largest closing speed w (m/s) that still stops within ``share``
    of ``gap_m`` when braking at ``a`` m/s^2 begins only after ``lag`` s at w:
    w lag + w^2 / (2 a) = share gap, i.e. w = a (sqrt(lag^2 + 2 share gap / a) - lag)."""
    return a * (math.sqrt(lag * lag + 2.0 * share * gap_m / a) - lag)


class Drive:
    """Body twist -> feasible twist for a differential drive: wheel cap, closing-speed
    governor (caps toward what ``constrain`` registered this tick), wheel slew limit. One
    instance per robot (it remembers the last wheel set-points)."""

    def __init__(self, geometry, wheel_speed_frac: float = 1.0,
                 governor: bool = True, clearance_m: float = 0.04, share: float = 0.5,
                 brake_accel_mps2: float = 1.5, brake_lag_s: float = 0.15,
                 wheel_accel_rad_s2: float = 25.0) -> None:
        self.r_w = geometry.wheel_radius_m
        self.half_axle = 0.5 * geometry.axle_m
        self.wheel_max = wheel_speed_frac * geometry.max_wheel_speed_rad_s
        self.governor = governor
        self.contact = 2.0 * geometry.body_radius_m + clearance_m
        self.clearance = clearance_m
        self.share = share
        self.brake = max(brake_accel_mps2, 1e-9)
        self.brake_lag = max(brake_lag_s, 0.0)
        self.wheel_acc = wheel_accel_rad_s2
        self.wl = self.wr = 0.0                       # last commanded wheel set-points, rad/s
        self.v_fwd = self.v_back = math.inf           # this tick's governor caps, m/s
        self.lag = 0.0
        self.saturated = self.governed = False

    def begin(self, dt: float) -> None:
        """Start a tick: clear the governor caps."""
        self.v_fwd = self.v_back = math.inf
        self.lag = (dt if dt > 0.0 else 0.0) + self.brake_lag

    def constrain(self, cos_dir: float, gap_m: float) -> None:
        """Something lies in body direction with cosine ``cos_dir`` (to the heading) at ``gap_m``
        (the distance the robot may still close in): cap the speed toward it."""
        if not self.governor or abs(cos_dir) < 1e-9:
            return
        cap = 0.0 if gap_m <= 0.0 else stop_speed(gap_m, self.share, self.brake, self.lag) / abs(cos_dir)
        if cos_dir > 0.0:
            if cap < self.v_fwd:
                self.v_fwd = cap
        elif cap < self.v_back:
            self.v_back = cap

    def constrain_robot(self, range_m: float, cos_dir: float) -> None:
        """A robot body at centre distance range_m: gap = range - 2 body - clearance."""
        self.constrain(cos_dir, range_m - self.contact)

    def finish(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """The twist (v m/s, w rad/s) to command: capped, governed, slewed."""
        r, h = self.r_w, self.half_axle
        top = max(abs(v - h * w), abs(v + h * w)) / r
        self.saturated = top > self.wheel_max
        if self.saturated:
            k = self.wheel_max / top
            v *= k
            w *= k
        self.governed = v > self.v_fwd or -v > self.v_back
        v = self._govern(v)
        if self.wheel_acc > 0.0:
            dw = self.wheel_acc * (dt if dt > 0.0 else 0.0)
            wl, wr = slew(*wheels(v, w, r, h), self.wl, self.wr, dw)
            vs = 0.5 * r * (wl + wr)
            cap = self._govern(vs)
            if abs(cap) < abs(vs) - 1e-9:
                # The slew kept more speed toward something than the governor allows: spend
                # the whole budget on braking, hold the old turn rate.
                w_old = r * (self.wr - self.wl) / (2.0 * h)
                wl, wr = slew(*wheels(cap, w_old, r, h), self.wl, self.wr, dw)
        else:
            wl, wr = wheels(v, w, r, h)
        self.wl, self.wr = wl, wr
        return twist(wl, wr, r, h)

    def _govern(self, v: float) -> float:
        if v > self.v_fwd:
            return self.v_fwd
        if -v > self.v_back:
            return -self.v_back
        return v


DRIVE_ROBOT_PARAMS = {"wheel_accel_rad_s2": "max_wheel_accel_rad_s2"}   # the robot's own: App.ROBOT_PARAMS

DRIVE_RANGES = {"wheel_speed_frac": NON_NEGATIVE, "governor_share": UNIT}   # the drive's own rules

DRIVE_DEFAULTS: dict = {
    "wheel_speed_frac": 1.0,          # 1, wheel speed limit / geometry's maximum
    "governor": True,                 # cap the closing speed toward robots
    "clearance_m": 0.04,              # m, rim-to-rim gap the governor keeps
    "governor_share": 0.5,            # 1, fraction of a gap this robot may use up
    "brake_accel_mps2": 1.5,          # m/s^2, braking the governor assumes (hostsim's
                                      # wheels: 25 rad/s^2 * 0.06 m)
    "brake_lag_s": 0.15,              # s, added to the period before braking counts (motor
                                      # lag 0.05 s and margin; rf-polygon's value)
    "wheel_accel_rad_s2": 25.0,       # rad/s^2, slew limit of the wheel set-points (default:
                                      # the robot's Geometry.max_wheel_accel_rad_s2); 0: off
}


def drive_from_params(p: dict, geometry) -> Drive:
    """A ``Drive`` configured from the DRIVE_DEFAULTS parameters."""
    return Drive(geometry, float(p["wheel_speed_frac"]), bool(p["governor"]),
                 float(p["clearance_m"]), float(p["governor_share"]),
                 float(p["brake_accel_mps2"]), float(p["brake_lag_s"]),
                 float(p["wheel_accel_rad_s2"]))


def unicycle_step(q, dt: float) -> tuple[float, float, float, float, float]:
    """The unicycle state q = (x, y, theta, v, w) dt later at constant v and w (the heading of
    the step's midpoint; theta wrapped)."""
    x, y, th, v, w = q
    mid = th + 0.5 * w * dt
    return (x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), wrap_angle(th + w * dt), v, w)


def govern_gaps(v: float, cs: list, gaps: list, count: int, share: float, a: float,
                lag: float) -> float:
    """The braking governor over ``count`` constraints (cs[q]: the cosine of constraint q's
    direction to the motion ahead, gaps[q]: its gap, m): v capped so that the closing speed
    toward each gap still stops within ``share`` of it (stop_speed, inlined in the loop)."""
    sgn = 1.0 if v > 0.0 else -1.0
    lim = abs(v)
    lag2, sqrt = lag * lag, math.sqrt
    for q in range(count):
        c = cs[q] * sgn                            # closing speed per unit |v|
        if c > 1e-9:
            gap = gaps[q]
            if gap > 0.0:                          # stop_speed, inlined
                allowed = a * (sqrt(lag2 + 2.0 * share * gap / a) - lag) / c
            else:
                allowed = 0.0
            if allowed < lim:
                lim = allowed
    return sgn * lim
