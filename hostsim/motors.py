"""Emulated ODrive-style wheel motor controllers: two axes per robot, vectorised over N robots.

Every public array has shape (N, 2); column 0 is the left wheel, column 1 the right. Velocities
are in rad/s at the wheel, positions in rad, times in seconds of simulated time.

Each axis behaves like an ODrive in velocity control: it only drives while in closed loop, a
watchdog drops it to IDLE with an error when set-points stop arriving, and it refuses to re-enter
closed loop until the error is cleared. The velocity follows the target with a first-order lag,
rate-limited by the acceleration limit and saturated at the top speed.
"""
from __future__ import annotations

import math

import numpy as np

from hostsim._kernels import motor_run
from hostsim.spec import RobotSpec

AXIS_IDLE = 1
AXIS_CLOSED_LOOP = 8
ERROR_NONE = 0
ERROR_WATCHDOG_TIMER_EXPIRED = 0x01000000

LEFT = 0
RIGHT = 1
N_WHEELS = 2
TWO_PI = 2.0 * math.pi
STOP_EPS_RAD_S = 1e-6     # below this, a wheel commanded to stop is stopped


class WheelMotors:
    """Wheel motor state of N robots.

    Public (N, 2) arrays, writable by fault injection:
      setpoint_rad_s  float64  last commanded velocity, saturated to +-max_wheel_speed_rad_s
      velocity_rad_s  float64  actual wheel velocity
      position_rad    float64  wheel angle, the trapezoid integral of the velocity (never
                               quantised; float64 keeps the rounding far below one count)
      axis_state      int64    AXIS_IDLE or AXIS_CLOSED_LOOP, starts AXIS_IDLE
      axis_error      int64    ERROR_* bit field, starts ERROR_NONE
      last_cmd_s      float64  sim time of the last set-point (watchdog reference)
      gain            float64  fault: the velocity target is gain * setpoint (default 1.0)
      stuck           bool     fault: a stuck wheel holds velocity 0 and its position
    """

    def __init__(self, n_robots: int, spec: RobotSpec):
        if n_robots < 0:
            raise ValueError(f"n_robots must be >= 0, got {n_robots}")
        shape = (n_robots, N_WHEELS)
        self.n_robots = n_robots
        self.spec = spec
        self.setpoint_rad_s = np.zeros(shape)
        self.velocity_rad_s = np.zeros(shape)
        self.position_rad = np.zeros(shape)
        self.axis_state = np.full(shape, AXIS_IDLE, dtype=np.int64)
        self.axis_error = np.full(shape, ERROR_NONE, dtype=np.int64)
        self.last_cmd_s = np.zeros(shape)
        self.gain = np.ones(shape)
        self.stuck = np.zeros(shape, dtype=bool)

    def set_axis_state(self, robot: int, wheel: int, state: int, t_s: float) -> bool:
        """Request an axis state at sim time t_s; returns whether it was accepted.

        IDLE is always accepted. CLOSED_LOOP is refused while axis_error != 0 (the ODrive wants
        Clear_Errors first); when accepted it refreshes the watchdog. The set-point is kept
        as is on either transition, as on the ODrive.
        """
        if state == AXIS_IDLE:
            self.axis_state[robot, wheel] = AXIS_IDLE
            return True
        if state != AXIS_CLOSED_LOOP:
            raise ValueError(f"unsupported axis state {state}; use AXIS_IDLE or AXIS_CLOSED_LOOP")
        if self.axis_error[robot, wheel] != ERROR_NONE:
            return False
        self.axis_state[robot, wheel] = AXIS_CLOSED_LOOP
        self.last_cmd_s[robot, wheel] = t_s
        return True

    def clear_errors(self, robot: int, wheel: int) -> None:
        """Clear the error bits of one axis (its state is unchanged: it stays IDLE)."""
        self.axis_error[robot, wheel] = ERROR_NONE

    def set_velocity(self, robot: int, wheel: int, vel_rad_s: float, t_s: float) -> None:
        """Store a velocity set-point in rad/s at sim time t_s, in any axis state.

        The set-point is saturated to +-max_wheel_speed_rad_s and refreshes the watchdog; it
        only moves the wheel in closed loop. NaN is refused: it would poison the state.
        """
        if math.isnan(vel_rad_s):
            raise ValueError("velocity set-point is NaN")
        vmax = self.spec.max_wheel_speed_rad_s
        self.setpoint_rad_s[robot, wheel] = min(max(vel_rad_s, -vmax), vmax)
        self.last_cmd_s[robot, wheel] = t_s

    def step(self, dt_s: float, t_s: float) -> None:
        """Advance all axes by dt_s seconds; t_s is the sim time at the end of the step."""
        if dt_s < 0.0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        self._check_watchdog(t_s)
        self._integrate(dt_s)

    def run(self, dt_s: float, times) -> np.ndarray:
        """``step(dt_s, t)`` for each t in ``times`` (sim time at the end of each substep), in one
        call; returns the wheel velocities after each substep, (S, N, 2) rad/s.

        Bit for bit what the calls to ``step`` give (a test checks): when no watchdog expires
        within the substeps, every axis follows a constant target, so the targets, the velocity
        recurrence and the trapezoid positions run per axis in compiled code (hostsim/_kernels.c
        ``motor_run``), with ``_integrate``'s operations in the same order. Otherwise it calls
        ``step`` for each substep. The state arrays stay C-contiguous (N, 2) (views of them
        stay live: they are updated in place).
        """
        if dt_s < 0.0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        n_steps = len(times)
        out = np.empty((n_steps + 1,) + self.velocity_rad_s.shape)
        spec = self.spec
        tau = spec.motor_time_constant_s
        alpha = -math.expm1(-dt_s / tau) if tau > 0.0 else 1.0
        if motor_run(out, self.setpoint_rad_s, self.gain, self.axis_state, self.last_cmd_s, self.stuck,
                     self.position_rad, self.velocity_rad_s, AXIS_CLOSED_LOOP, times[-1] if n_steps else 0.0,
                     spec.watchdog_s, alpha, spec.max_wheel_accel_rad_s2 * dt_s, spec.max_wheel_speed_rad_s,
                     STOP_EPS_RAD_S, dt_s, n_steps, self.velocity_rad_s.size):
            return out[1:]
        out[0] = self.velocity_rad_s          # a watchdog expires within the substeps
        for k, t in enumerate(times):
            self.step(dt_s, t)
            out[k + 1] = self.velocity_rad_s
        return out[1:]

    def encoder_counts(self) -> np.ndarray:
        """Incremental encoder counts (N, 2) int64: floor(position / 2 pi * cpr), < 0 backwards."""
        counts = np.floor(self.position_rad / TWO_PI * self.spec.encoder_cpr)
        return counts.astype(np.int64)

    def _check_watchdog(self, t_s: float) -> None:
        """Drop closed-loop axes whose last set-point is older than spec.watchdog_s."""
        expired = ((self.axis_state == AXIS_CLOSED_LOOP)
                   & (t_s - self.last_cmd_s > self.spec.watchdog_s))
        self.axis_state[expired] = AXIS_IDLE
        self.axis_error[expired] = ERROR_WATCHDOG_TIMER_EXPIRED
        self.setpoint_rad_s[expired] = 0.0

    def _integrate(self, dt_s: float) -> None:
        """First-order velocity response, rate-limited and saturated; trapezoid position."""
        spec = self.spec
        # An idle axis brakes to a stop with the same dynamics (a simplification: a real idle
        # ODrive coasts, but the robot's wheels are geared and stop about as fast).
        closed = self.axis_state == AXIS_CLOSED_LOOP
        target = np.where(closed, self.gain * self.setpoint_rad_s, 0.0)
        v_old = self.velocity_rad_s
        tau = spec.motor_time_constant_s
        # Exact discretisation of dv/dt = (target - v) / tau over dt; tau <= 0 means no lag.
        alpha = -math.expm1(-dt_s / tau) if tau > 0.0 else 1.0
        dv_max = spec.max_wheel_accel_rad_s2 * dt_s
        dv = np.clip((target - v_old) * alpha, -dv_max, dv_max)
        vmax = spec.max_wheel_speed_rad_s
        v_new = np.clip(v_old + dv, -vmax, vmax)
        # A first-order decay never reaches zero; a real wheel does (static friction).
        v_new[(target == 0.0) & (np.abs(v_new) < STOP_EPS_RAD_S)] = 0.0
        v_new[self.stuck] = 0.0
        advance = 0.5 * (v_old + v_new) * dt_s
        advance[self.stuck] = 0.0
        # In place, so views the orchestrator holds stay live.
        self.position_rad += advance
        self.velocity_rad_s[...] = v_new
