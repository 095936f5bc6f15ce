"""Differential-drive kinematics, vectorised over N robots.

Poses are (N, 3) float64 arrays ``[x_m, y_m, theta_rad]`` in the world frame; wheel velocities
are (N, 2) float64 arrays ``[left, right]`` in rad/s (positive drives the robot forward).
Angles are wrapped to the half-open interval (-pi, pi].
"""
from __future__ import annotations

import math

import numpy as np

from hostsim._kernels import diff_drive_substeps

TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """Wrap angle(s) in rad to (-pi, pi]. A scalar in gives a float out, an array an array."""
    arr = np.asarray(a, dtype=np.float64)
    # mod lands in [0, 2 pi), so w is in [-pi, pi); -pi itself belongs to the other end.
    w = np.mod(arr + math.pi, TWO_PI) - math.pi
    w = np.where(w <= -math.pi, w + TWO_PI, w)
    return float(w) if w.ndim == 0 else w


def body_twist(wheel_vel: np.ndarray, wheel_radius_m: float,
               axle_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Body twist from wheel speeds.

    wheel_vel: (N, 2) [left, right] rad/s. Returns v (N,) forward speed in m/s and omega (N,)
    turn rate in rad/s, counter-clockwise positive.
    """
    wv = np.asarray(wheel_vel, dtype=np.float64)
    left = wv[:, 0] * wheel_radius_m
    right = wv[:, 1] * wheel_radius_m
    return 0.5 * (left + right), (right - left) / axle_m


def integrate_diff_drive(poses: np.ndarray, wheel_vel: np.ndarray, wheel_radius_m: float,
                         axle_m: float, dt_s: float) -> np.ndarray:
    """Advance poses (N, 3) by dt_s seconds at constant wheel speeds (N, 2) rad/s.

    Exact for constant wheel speeds: the robot moves along a circular arc. The displacement is
    the chord of that arc, length v*dt*sinc(dtheta/2), along the mean heading theta + dtheta/2;
    numpy's sinc is exactly 1 at 0, so the straight-line limit needs no special case and never
    divides by a small omega. Returns a new (N, 3) array with theta wrapped to (-pi, pi].
    """
    p = np.asarray(poses, dtype=np.float64)
    v, omega = body_twist(wheel_vel, wheel_radius_m, axle_m)
    dtheta = omega * dt_s
    # np.sinc(x) = sin(pi x) / (pi x), hence the 1/(2 pi) scaling of the half angle.
    chord = v * dt_s * np.sinc(dtheta / TWO_PI)
    mid = p[:, 2] + 0.5 * dtheta
    out = np.empty_like(p)
    out[:, 0] = p[:, 0] + chord * np.cos(mid)
    out[:, 1] = p[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angle(p[:, 2] + dtheta)
    return out


def diff_drive_steps(theta_rad: np.ndarray, wheel_vel: np.ndarray, wheel_radius_m: float,
                     axle_m: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``integrate_diff_drive`` over S substeps at once, as increments.

    theta_rad (N,) heading at the start; wheel_vel (S, N, 2) the wheel speeds of each substep.
    Returns dx, dy (S, N) m, the displacement of each substep, and theta (S, N) rad, the heading
    after each. Collisions move positions, never headings, so the headings and the displacements
    do not depend on them: substep k moves a robot from wherever it was to there + (dx, dy)[k].
    Bit for bit the arithmetic of ``integrate_diff_drive`` called S times (a test checks), in
    compiled code (hostsim/_kernels.c).
    """
    vel = np.ascontiguousarray(wheel_vel, dtype=np.float64)
    shape = vel.shape[:2]
    dx, dy, theta = np.empty(shape), np.empty(shape), np.empty(shape)
    diff_drive_substeps(np.ascontiguousarray(theta_rad, dtype=np.float64), vel, float(wheel_radius_m),
                        float(axle_m), float(dt_s), dx, dy, theta, shape[0], shape[1])
    return dx, dy, theta
