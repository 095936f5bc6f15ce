"""The firmware runtime: owns the fixed-rate observe -> compute -> move loop.

Two clocks, one loop body:
  * ``lockstep``: the host is the master. Each CLOCK_TICK bundle is one control step; the robot
    answers with its set-points and a TICK_DONE. No wall-clock time enters the computation, so
    runs are deterministic.
  * ``realtime``: the host's clock leads and the loop runs on the arrival of each sensor
    bundle (a data-ready interrupt, as PX4's loop runs on its gyro's): it computes at once with
    the host's tick and time, and the world does not wait for it. A bundle that arrives while
    the previous step still runs is merged into the next step; each tick skipped that way is an
    overrun, counted and reported in TICK_DONE.

The runtime stops on SIGTERM/SIGINT, on the host's END message, and when the host's liveliness
token disappears (hostsim died), and always closes the bus session (an open zenoh callback
subscriber would hang the interpreter at exit). Standard library only.
"""
from __future__ import annotations

import math
import threading
import time

from bus import messages as m
from bus.frames import BundleWriter, Frame, unpack
from bus.robot_link import RobotLink

from .app import App, Command, Geometry, Observation
from .drivers import ClockDriver, GoalDriver, PoseDriver, ProximityDriver, RabDriver, RadioDriver, WheelDriver

_RAB_ID, _RAB_SIZE, _RAB_UNPACK = m.RabReading.CAN_ID, m.RabReading.FMT.size, m.RabReading.FMT.unpack
HOST_JOIN_TIMEOUT_S = 30.0


def twist_to_wheels(v_mps: float, omega_rad_s: float, g: Geometry) -> tuple[float, float]:
    """Body twist -> (left, right) wheel speeds in rad/s, scaled down together (keeping the
    curvature) when one would exceed the wheel's maximum speed."""
    half = 0.5 * g.axle_m * omega_rad_s
    left = (v_mps - half) / g.wheel_radius_m
    right = (v_mps + half) / g.wheel_radius_m
    peak = max(abs(left), abs(right))
    if peak > g.max_wheel_speed_rad_s:
        scale = g.max_wheel_speed_rad_s / peak
        left, right = left * scale, right * scale
    return left, right


class Runtime:
    def __init__(self, robot_id: int, link: RobotLink, app: App, geometry: Geometry, *, clock: str = "lockstep",
                 rate_hz: float = 10.0, proximity_beams: int = 8, proximity_max_m: float = 0.5,
                 log=print) -> None:
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {clock!r}")
        self.robot_id, self.link, self.app, self.geometry = robot_id, link, app, geometry
        self.clock_mode, self.period_s, self.log = clock, 1.0 / rate_hz, log
        self.clock = ClockDriver()
        self.wheels = (WheelDriver(m.ODRIVE_NODE_LEFT, geometry.encoder_cpr),
                       WheelDriver(m.ODRIVE_NODE_RIGHT, geometry.encoder_cpr))
        self.rab = RabDriver()
        self.prox = ProximityDriver(proximity_beams, proximity_max_m)
        self.radio = RadioDriver()
        self.pose = PoseDriver()
        self.goal = GoalDriver()
        self.out = BundleWriter()
        self.obs = Observation(dt_s=self.period_s, proximity_m=self.prox.ranges_m,
                               proximity_max_m=proximity_max_m)
        self.stop_reason = ""
        self._stop = threading.Event()
        self.ticks = self.overruns = self.malformed = 0
        self._n_telemetry = min(len(getattr(app, "TELEMETRY", ())), 255)
        self.compute_s_total = self.compute_s_max = 0.0

    # ------------------------------------------------------------------ control
    def stop(self, reason: str) -> None:
        """Ask the loop to end; safe from a signal handler or a bus thread."""
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()
            self.link.wake()

    # ------------------------------------------------------------------ frames in
    def ingest(self, payload: bytes) -> None:
        """Decode one rx bundle (zenoh's framing) and ingest its frames."""
        try:
            frames = unpack(payload)
        except m.MalformedFrame:
            self.malformed += 1
            return
        self.ingest_frames(frames)

    def ingest_frames(self, frames: list[Frame]) -> None:
        """Hand each frame to its driver, in arrival order; malformed ones are counted and dropped."""
        rab = self.rab
        for can_id, data in frames:
            if can_id == _RAB_ID and len(data) == _RAB_SIZE:     # the bulk of a big swarm's traffic
                rab.ingest_fields(*_RAB_UNPACK(data))
                continue
            try:
                node, msg = m.decode(can_id, data)
            except m.MalformedFrame:
                self.malformed += 1
                continue
            if isinstance(msg, m.ClockTick):
                self.clock.ingest(msg)
            elif isinstance(msg, m.RabReading):
                self.rab.ingest(msg)
            elif isinstance(msg, m.Proximity):
                self.prox.ingest(node, msg)
            elif isinstance(msg, m.RadioRx):
                self.radio.ingest(msg)
            elif isinstance(msg, (m.PoseXY, m.PoseTheta)):
                self.pose.ingest(msg)
            elif isinstance(msg, m.GoalReading):
                self.goal.ingest(msg)
            elif node in m.WHEEL_NODES:
                self.wheels[node - m.ODRIVE_NODE_LEFT].ingest(msg)
            else:
                self.malformed += 1     # a frame that is valid but not meant for the firmware

    # ------------------------------------------------------------------ one control step
    def step(self, tick: int, t_s: float) -> list[Frame]:
        """observe -> compute -> move for one tick; returns the frames to send (TICK_DONE last)."""
        obs = self.obs
        obs.tick, obs.t_s = tick, t_s
        obs.neighbours = self.rab.neighbours
        left, right = self.wheels
        left.sample(t_s)
        right.sample(t_s)
        obs.wheel_pos_rad = (left.pos_rad, right.pos_rad)
        obs.wheel_vel_rad_s = (left.vel_rad_s, right.vel_rad_s)
        obs.radio = self.radio.take()
        obs.pose = self.pose.pose
        obs.goals = self.goal.goals
        c0 = time.perf_counter()
        try:
            cmd = self.app.step(obs)
        except Exception as exc:  # noqa: BLE001 - an app bug stops the wheels, not the process
            self.log(f"robot {self.robot_id}: app error at tick {tick}: {exc!r}")
            cmd = Command()
        dt = time.perf_counter() - c0
        self.compute_s_total += dt
        self.compute_s_max = max(self.compute_s_max, dt)
        v, w = cmd.v_mps, cmd.omega_rad_s
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
        wl, wr = twist_to_wheels(v, w, self.geometry)
        out = self.out
        left.command(out, wl, t_s)
        right.command(out, wr, t_s)
        self.radio.send(out, cmd.radio)
        if self._n_telemetry:
            try:
                values = self.app.telemetry()
            except Exception:  # noqa: BLE001 - telemetry must never stop the robot
                values = ()
            for k, v in enumerate(values[:self._n_telemetry]):
                out.add(m.Telemetry(k, self._n_telemetry, 0, float(v)))
        out.add(m.TickDone(tick & 0xFFFFFFFF, min(self.overruns, 0xFFFF), 0))
        self.ticks += 1
        frames = list(out.frames)
        out.frames.clear()
        return frames

    # ------------------------------------------------------------------ the loop
    def run(self) -> int:
        link = self.link
        link.open(self.stop)
        if not link.wait_host(HOST_JOIN_TIMEOUT_S) and not self._stop.is_set():
            self.stop("no host")
            link.close()
            return 3
        try:
            if self.clock_mode == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            link.close()
        return 0

    def _run_lockstep(self) -> None:
        link = self.link
        while not self._stop.is_set():
            frames = link.recv(link.recv_timeout_s)      # a stop wakes it (stop -> link.wake)
            if not frames:
                continue
            self.clock.fresh = False
            self.ingest_frames(frames)
            if self.clock.fresh and not self._stop.is_set():
                link.send(self.step(self.clock.tick, self.clock.t_s))

    def _run_realtime(self) -> None:
        """The host's clock leads: each sensor bundle (closed by CLOCK_TICK with the host's tick
        and time) starts a control step at once, as a firmware whose loop runs on its sensor
        board's data-ready. Bundles that arrived while the last step ran are taken together
        (drivers keep the latest reading); the ticks skipped that way are overruns."""
        link = self.link
        last = None
        while not self._stop.is_set():
            frames = link.recv(link.recv_timeout_s)
            if not frames:
                continue
            self.clock.fresh = False
            self.ingest_frames(frames)
            late = link.drain()
            if late:
                self.ingest_frames(late)
            if not self.clock.fresh or self._stop.is_set():
                continue
            tick = self.clock.tick
            if last is not None and tick > last + 1:
                self.overruns += tick - last - 1
            last = tick
            link.send(self.step(tick, self.clock.t_s))

    def summary(self) -> str:
        mean_ms = 1000.0 * self.compute_s_total / self.ticks if self.ticks else 0.0
        return (f"robot {self.robot_id}: stopped ({self.stop_reason or 'done'}); ticks={self.ticks} "
                f"overruns={self.overruns} malformed={self.malformed + self.link.malformed} rab_incomplete={self.rab.incomplete} "
                f"rearms={self.wheels[0].rearms + self.wheels[1].rearms} radio_sent={self.radio.sent} "
                f"radio_received={self.radio.received} compute_ms_mean={mean_ms:.3f} "
                f"compute_ms_max={1000.0 * self.compute_s_max:.3f}")
