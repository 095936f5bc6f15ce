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
token has been gone for a few seconds (hostsim died; a shorter loss is this robot's own session
being dropped and re-established, after which it carries on), and always closes the bus session (an open zenoh callback
subscriber would hang the interpreter at exit). Standard library only.
"""
from __future__ import annotations

import functools
import math
import threading
import time

from bus import messages as m
from bus.frames import BundleWriter, Frame, unpack
from bus.robot_link import RobotLink

from .app import App, Command, Geometry, Observation
from .control.drive import capped_wheels
from .drivers import ClockDriver, GoalDriver, PoseDriver, ProximityDriver, RabDriver, RadioDriver, WheelDriver

_MALFORMED = m.MalformedFrame
_RAB_ID = m.RabReading.CAN_ID
_RADIO_RX_ID = m.RadioRx.CAN_ID
_TICK_DONE_ID, _TICK_DONE_PACK = m.TickDone.CAN_ID, m.TickDone.FMT.pack
_TELEMETRY_ID, _TELEMETRY_PACK = m.Telemetry.CAN_ID, m.Telemetry.FMT.pack
HOST_JOIN_TIMEOUT_S = 30.0


def twist_to_wheels(v_mps: float, omega_rad_s: float, g: Geometry) -> tuple[float, float]:
    """Body twist -> (left, right) wheel speeds in rad/s, scaled down together (keeping the
    curvature) when one would exceed the wheel's maximum speed."""
    return capped_wheels(v_mps, omega_rad_s, g.wheel_radius_m, 0.5 * g.axle_m, g.max_wheel_speed_rad_s)


def _check_clear_errors(data: bytes) -> None:
    if len(data) > 1:           # ODrive's Clear_Errors: 0 or 1 data byte (messages.ClearErrors.decode)
        raise m.MalformedFrame(f"ClearErrors: {len(data)} bytes, expected 0 or 1")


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
        self._handlers = self._frame_handlers()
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

    def _frame_handlers(self) -> dict:
        """CAN id -> the driver's handler of that frame's data: what ``messages.decode`` then the
        driver's ``ingest`` do, without the message object. A handler raises MalformedFrame where
        decode would (a wrong length); an id missing here is counted as malformed, as the decoding
        path counts an unknown id and a valid frame that is not meant for the firmware (TICK_DONE,
        RUN_CONTROL, FW_HELLO, TELEMETRY, RADIO_TX)."""
        h = {m.ClockTick.CAN_ID: self.clock.ingest_data,
             m.RabReading.CAN_ID: self.rab.ingest_data,
             m.RadioRx.CAN_ID: self.radio.ingest_data,
             m.PoseXY.CAN_ID: self.pose.ingest_xy,
             m.PoseTheta.CAN_ID: self.pose.ingest_theta,
             m.GoalReading.CAN_ID: self.goal.ingest_data}
        prox = self.prox.ingest_data
        for k in range(m.PROXIMITY_MAX_FRAMES):
            h[m.PROXIMITY_BASE_ID + k] = functools.partial(prox, k)
        for node in m.WHEEL_NODES:
            wheel = self.wheels[node - m.ODRIVE_NODE_LEFT]
            for cmd, cls in m.MOTOR_MESSAGES.items():
                if cls is m.EncoderCount:
                    fn = wheel.ingest_encoder_count
                elif cls is m.Heartbeat:
                    fn = wheel.ingest_heartbeat
                elif cls is m.ClearErrors:
                    fn = _check_clear_errors
                else:                            # decoded, then ignored by the driver
                    fn = wheel.check_length(cls.FMT.size)
                h[m.odrive_id(node, cmd)] = fn
        return h

    def ingest_frames(self, frames: list[Frame]) -> None:
        """Hand each frame to its driver, in arrival order; malformed ones are counted and dropped."""
        get = self._handlers.get
        rab_run = self.rab.ingest_run
        rab_id, radio_id = _RAB_ID, _RADIO_RX_ID
        rest = iter(frames)
        for can_id, data in rest:
            if can_id == rab_id:        # this one and the RAB_READING frames after it, in one call
                bad, frame = rab_run(data, rest)
                self.malformed += bad
                if frame is None:
                    break
                can_id, data = frame
            elif can_id == radio_id:    # the same for a run of RADIO_RX frames
                bad, frame = self.radio.ingest_run(data, rest)
                self.malformed += bad
                if frame is None:
                    break
                can_id, data = frame
            handler = get(can_id)
            if handler is None:
                self.malformed += 1     # an unknown id, or a valid frame that is not meant for the firmware
                continue
            try:
                handler(data)
            except _MALFORMED:
                self.malformed += 1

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
            n = self._n_telemetry
            for k, v in enumerate(values[:n]):
                out.frames.append((_TELEMETRY_ID, _TELEMETRY_PACK(k, n, 0, float(v))))   # = out.add(Telemetry(...))
        out.frames.append((_TICK_DONE_ID, _TICK_DONE_PACK(tick & 0xFFFFFFFF, min(self.overruns, 0xFFFF), 0)))
        self.ticks += 1
        frames = list(out.frames)
        out.frames.clear()
        return frames

    # ------------------------------------------------------------------ the loop
    def run(self) -> int:
        link = self.link
        link.open(self.stop)
        if not self._wait_host(HOST_JOIN_TIMEOUT_S) and not self._stop.is_set():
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

    def _wait_host(self, timeout_s: float) -> bool:
        """Wait for the host's hello, in short slices so that a stop (SIGTERM) ends the wait."""
        end = time.monotonic() + timeout_s
        while not self._stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return False
            if self.link.wait_host(min(left, 0.05)):
                return True
        return False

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
