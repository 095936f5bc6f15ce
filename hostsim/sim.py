"""The world the firmware cannot see: robots' bodies, wheel motors, sensors and the radio.

``Simulator`` steps in fixed phases on one consistent snapshot (IR-SIM, Robotarium):
  sense (all robots, from the same poses) -> robots compute (outside, over the bus) ->
  apply their frames -> physics substeps (motors, kinematics, collisions).
It owns every random source: one numpy Generator per robot and per sensor, derived from the run
seed and the robot id, so a lockstep run is bit-identical for the same seed.
"""
from __future__ import annotations

import math
from operator import itemgetter

from dataclasses import dataclass

import numpy as np

from bus import messages as m
from bus.frames import pack
from bus.impairments import Link, LinkSpec, LinkStats, link_rng

from ._kernels import apply_plain, assemble_bundles, free_path, goal_frames, radio_frames
from .faults import FaultPlan
from .devices import (HEARTBEAT_PERIOD_S, MotorBoard, decode_tx, encode_goal_all, encode_proximity_all,
                      encode_radio_rx, encode_rab, encode_rab_all)
from .kinematics import diff_drive_steps, integrate_diff_drive
from .motors import WheelMotors
from .radio import RadioChannel
from .sensors import ProximityRing, RangeBearingSensor
from .spec import RobotSpec
from .world import CollisionCounter, World

STREAM_RAB, STREAM_PROX, STREAM_START, STREAM_POSE = 1, 2, 3, 4
LINK_MOTOR, LINK_SENSOR = 1, 2      # link classes inside a robot, for their RNG streams


_first = itemgetter(0)

# Simulator._apply_plain (hostsim/_kernels.c apply_plain): the frame ids of a robot's usual tx
# bundle and the controllers' velocity mode
_PLAIN_IDS = (m.odrive_id(m.ODRIVE_NODE_LEFT, m.SetInputVel.CMD), m.odrive_id(m.ODRIVE_NODE_RIGHT, m.SetInputVel.CMD),
              m.RadioTx.CAN_ID, m.Telemetry.CAN_ID, m.TickDone.CAN_ID, m.CONTROL_MODE_VELOCITY)
assert m.SetInputVel.FMT.size == m.Telemetry.FMT.size == m.TickDone.FMT.size == 8


def robot_rngs(seed: int, n: int, stream: int) -> list[np.random.Generator]:
    """One generator per robot for one random source, from (run seed, robot id, stream)."""
    return [np.random.default_rng([seed, i, stream]) for i in range(n)]


@dataclass
class TickReadings:
    """What the robots' devices reported at one control tick (``Simulator.last``, replaced every
    ``sense``; for observers such as recorders: read it, never keep or change it). RAB readings
    of all robots in one piece: robot i's are [start[i], start[i] + rab_counts[i]) of rab_ids,
    rab_ranges_m, rab_bearings_rad (after injected faults); proximity_m (N, beams);
    radio[dst]: the (src, payload) copies delivered to each robot this tick; pose (N, 3) the
    localisation readings [x m, y m, theta rad] (NaN for a robot not sensed), None when no
    localisation sensor is fitted."""
    tick: int
    t_s: float
    rab_ids: np.ndarray
    rab_ranges_m: np.ndarray
    rab_bearings_rad: np.ndarray
    rab_counts: np.ndarray
    proximity_m: np.ndarray
    radio: list
    pose: np.ndarray | None = None

    @property
    def rab_starts(self) -> np.ndarray:
        return np.cumsum(self.rab_counts) - self.rab_counts


def _flatten_rab(per_robot: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-robot (ids, ranges, bearings) readings as read_flat's four arrays."""
    counts = np.array([len(ids) for ids, _, _ in per_robot], dtype=np.int64)
    if not per_robot or not counts.sum():
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0), counts
    return (np.concatenate([np.asarray(x[0], np.int64) for x in per_robot]),
            np.concatenate([np.asarray(x[1], float) for x in per_robot]),
            np.concatenate([np.asarray(x[2], float) for x in per_robot]), counts)


@dataclass
class Counters:
    radio_broadcasts: int = 0    # broadcasts handed to radio modules (copies: RadioChannel.stats)
    malformed: int = 0           # robot frames that failed to decode, dropped
    bundles_out: int = 0
    bundles_in: int = 0
    stale: int = 0               # lockstep answers that arrived after their tick was closed


class Simulator:
    def __init__(self, n: int, spec: RobotSpec, world: World, rab: RangeBearingSensor,
                 prox: ProximityRing, radio_range_m: float, start_poses: np.ndarray,
                 physics_dt_s: float, seed: int, anonymous_rab: bool = False,
                 radio: RadioChannel | None = None, faults: FaultPlan | None = None,
                 motor_link: LinkSpec = LinkSpec(), sensor_link: LinkSpec = LinkSpec(),
                 pose_noise: tuple[float, float] | None = None,
                 goals: list[dict] | None = None, goal_range_m: float = 5.0) -> None:
        self.n, self.spec, self.world = n, spec, world
        self.rab, self.prox, self.radio_range_m = rab, prox, radio_range_m
        self.anonymous_rab = anonymous_rab
        self.poses = np.array(start_poses, dtype=np.float64).reshape(n, 3)
        self.poses, _ = world.resolve_collisions(self.poses, spec.body_radius_m)
        self.physics_dt_s = physics_dt_s
        self.t_s = 0.0
        self.motors = WheelMotors(n, spec)
        self.board = MotorBoard(self.motors)
        self.collisions = CollisionCounter()
        self.alive = np.ones(n, dtype=bool)
        self.rab_rngs = robot_rngs(seed, n, STREAM_RAB)
        self.prox_rngs = robot_rngs(seed, n, STREAM_PROX)
        self.radio = radio or RadioChannel(n, radio_range_m, seed=seed)
        self.faults = faults
        self.pose_noise = pose_noise       # localisation sensor fitted: (position sigma m, heading sigma rad)
        self.pose_rngs = robot_rngs(seed, n, STREAM_POSE) if pose_noise is not None else None
        self._pose_seq = 0
        # Goal beacons: position and constant velocity (m, m/s); sensed within goal_range_m.
        self.goals = [dict(g) for g in (goals or [])]
        self.goal_range_m = goal_range_m
        self._tx_reassembly = m.Reassembler()
        self._rx_seq = [0] * n
        # The links inside each robot: firmware -> motor controllers, sensor boards -> firmware.
        self._link_stats = {"motor": LinkStats("motor"), "sensor": LinkStats("sensor")}
        self._wheels_pending = 0                    # motor frames a clean link delivered, not yet counted
        self.motor_links = [Link(motor_link, link_rng(seed, LINK_MOTOR, i), self._link_stats["motor"]) for i in range(n)]
        self.sensor_links = [Link(sensor_link, link_rng(seed, LINK_SENSOR, i), self._link_stats["sensor"]) for i in range(n)]
        self._sensor_clean = sensor_link.is_clean   # no impairment: items pass the link at once
        self._motor_clean = motor_link.is_clean
        self._outbox: list[tuple[int, bytes]] = []  # radio packets handed over, not yet on air
        self._last_delivered: list = [[] for _ in range(n)]
        self.last: TickReadings | None = None       # the last sense's readings, for observers
        self.counters = Counters()
        self.robot_overruns = np.zeros(n, dtype=np.int64)   # as each robot's last TICK_DONE reported
        self.overruns_banked = np.zeros(n, dtype=np.int64)  # earlier processes' counts (restarted robots)
        self.last_done_tick = [-1] * n                      # the tick of each robot's last TICK_DONE
        self.telemetry = np.full((n, 0), np.nan)   # latest value of each app telemetry channel (set_telemetry)
        self._last_heartbeat_s = -np.inf

    # ------------------------------------------------------------------ sense
    def sense(self, tick: int) -> list[bytes]:
        """Every live robot's rx bundle for this tick, from one snapshot of the world."""
        self.flush_radio()
        faults = self.faults
        if faults is not None:
            faults.update(self.t_s, self)
        n, t, alive = self.n, self.t_s, self.alive
        if faults is None:
            readings = self.rab.read_flat(self.poses, self.world, self.rab_rngs, alive=alive)
            rab_data, rab_off = encode_rab_all(*readings, anonymous=self.anonymous_rab)
            rab = None                              # robot i's: rab_data[rab_off[i]:rab_off[i + 1]]
        else:
            per_robot = faults.rab(self.rab.read(self.poses, self.world, self.rab_rngs, alive=alive))
            rab = [encode_rab(ids, ranges, bearings, self.anonymous_rab) for ids, ranges, bearings in per_robot]
            readings = _flatten_rab(per_robot)
        prox = self.prox.read(self.poses, self.world, self.spec.body_radius_m, self.prox_rngs)
        radio = self._radio_frames()
        self.last = TickReadings(tick, self.t_s, *readings, prox, self._last_delivered,
                                 None if self.pose_noise is None else np.full((n, 3), np.nan))
        heartbeat = self.t_s - self._last_heartbeat_s >= HEARTBEAT_PERIOD_S - 1e-9
        if heartbeat:
            self._last_heartbeat_s = self.t_s
        clock = pack([m.encode(m.ClockTick(tick & 0xFFFFFFFF, int(round(self.t_s * 1000.0))))])
        counts = self.motors.encoder_counts()
        if faults is not None:
            counts = faults.encoder_counts(counts)
        flat = self.board.status_all(heartbeat, counts)
        pose, goals = self.pose_noise is not None, bool(self.goals)
        goal_frames = self._goal_frames_all() if goals else None
        clean = self._sensor_clean
        if clean and faults is None and flat is not None:
            # The usual tick in one C call (hostsim/_kernels.c assemble_bundles); _assemble is its reference.
            extras = []
            if pose:
                extras.append([self._pose_frames(i) if alive[i] else b"" for i in range(n)])
            if goals:
                extras.append(goal_frames)
            bundles = assemble_bundles(alive.tobytes(), flat[0], flat[1], rab_data,
                                       rab_off, np.ascontiguousarray(prox),
                                       prox.shape[1], m.PROXIMITY_BASE_ID, m.PROXIMITY_BEAMS_PER_FRAME,
                                       extras, radio, clock, n)
        else:
            if rab is None:
                rab = [rab_data[rab_off[i]:rab_off[i + 1]] for i in range(n)]
            if flat is None:
                status = self.board.status_bundles(heartbeat, counts)
            else:
                data, size = flat
                status = [data[i * size:(i + 1) * size] for i in range(n)]
            bundles = self._assemble(t, status, rab, prox, goal_frames, radio, clock)
        live = int(alive.sum())
        if clean and live:      # a clean link delivers every item at once: count them as its Link would
            stats = self._link_stats["sensor"]
            k = live * (3 + pose + goals)
            stats.sent += k
            stats.record_latency(0.0, k)
        self.counters.bundles_out += live
        return bundles

    def _assemble(self, t: float, status: list, rab: list, prox: np.ndarray, goal_frames: list | None,
                  radio: list[bytes], clock: bytes) -> list[bytes]:
        """Every robot's rx bundle from its devices' parts, through its sensor link: sense's
        general path, and the reference of assemble_bundles (tests/test_sim.py compares)."""
        prox_data, prox_size = encode_proximity_all(prox)
        pose, clean, alive = self.pose_noise is not None, self._sensor_clean, self.alive
        bundles = []
        for i in range(self.n):
            if not alive[i]:
                bundles.append(b"")
                continue
            # Each device's frames of this tick travel the robot's sensor link as one item;
            # CLOCK_TICK goes last: on a frame-by-frame transport it says "the tick's data is in".
            items = [status[i], rab[i], prox_data[i * prox_size:(i + 1) * prox_size]]
            if pose:
                items.append(self._pose_frames(i))
            if goal_frames is not None:
                items.append(goal_frames[i])
            if not clean:
                link = self.sensor_links[i]
                for item in items:
                    link.send(t, item)
                items = link.poll(t)
            items.append(radio[i])
            items.append(clock)
            bundles.append(b"".join(items))
        return bundles

    def goal_positions(self, t_s: float | None = None) -> np.ndarray:
        """(G, 2) goal positions at time t (goals move at constant velocity)."""
        t = self.t_s if t_s is None else t_s
        return np.array([np.add(g["position"], np.multiply(g.get("velocity", (0.0, 0.0)), t)) for g in self.goals])

    def _goal_frames_all(self) -> list[bytes]:
        """Each robot's beacon receiver: every goal within goal_range_m, as range and bearing
        (GOAL_READING frames), all robots at once in C (hostsim/_kernels.c goal_frames), byte for
        byte ``_goal_frames_reference`` (a test compares)."""
        gp = np.ascontiguousarray(self.goal_positions(), dtype=np.float64)
        return goal_frames(np.ascontiguousarray(self.poses), gp, self.n, len(gp), float(self.goal_range_m),
                           m.GoalReading.CAN_ID, m.RANGE_SCALE, m.BEARING_SCALE)

    def _goal_frames_reference(self) -> list[bytes]:
        """_goal_frames_all in numpy (``devices.encode_goal_all``): the geometry of all robots at
        once, element by element the arithmetic of one robot's (a test compares)."""
        gp = self.goal_positions()
        poses = self.poses
        dx = gp[:, 0] - poses[:, 0:1]                  # (n, G): goal minus robot
        dy = gp[:, 1] - poses[:, 1:2]
        r = np.hypot(dx, dy)
        b = np.arctan2(dy, dx) - poses[:, 2:3]
        b = np.arctan2(np.sin(b), np.cos(b))
        return encode_goal_all(r, b, r <= self.goal_range_m)

    def _pose_frames(self, i: int) -> bytes:
        """Robot i's localisation reading: the true pose plus Gaussian noise."""
        x, y, th = self.poses[i]
        sp, sh = self.pose_noise
        if sp > 0 or sh > 0:
            dx, dy, dth = self.pose_rngs[i].normal(0.0, 1.0, 3) * (sp, sp, sh)
            x, y, th = x + dx, y + dy, math.atan2(math.sin(th + dth), math.cos(th + dth))
        self._pose_seq = (self._pose_seq + 1) & 0xFFFFFFFF
        self.last.pose[i] = (x, y, th)          # for observers (TickReadings.pose)
        return pack([m.encode(m.PoseXY(float(x), float(y))), m.encode(m.PoseTheta(float(th), self._pose_seq))])

    def _radio_frames(self) -> list[bytes]:
        """Each robot's RADIO_RX frames: the copies the radio channel has due by now (in range
        when sent, through the channel's impairments), ids preserved, in a deterministic order."""
        due = self._last_delivered = self.radio.deliver(self.t_s)
        # in C (hostsim/_kernels.c radio_frames); _radio_frames_reference is its reference
        return radio_frames(due, self.alive.tobytes(), self._rx_seq, m.RadioRx.CAN_ID, m.RADIO_RX_CHUNK,
                            m.MAX_RADIO_PAYLOAD)

    def _radio_frames_reference(self, due: list) -> list[bytes]:
        """_radio_frames' loop in Python (devices.encode_radio_rx), the reference of the C kernel
        (tests/test_radio.py compares)."""
        cache: dict[tuple[int, bytes], bytes] = {}
        get, rx_seq = cache.get, self._rx_seq
        out = []
        for items, alive in zip(due, self.alive.tolist()):
            if not items or not alive:
                out.append(b"")
                continue
            frames = []
            for item in items:
                frame = get(item)
                if frame is None:                  # encoded once, heard by many
                    src, payload = item
                    seq = rx_seq[src]
                    rx_seq[src] = (seq + 1) & 3
                    frame = cache[item] = encode_radio_rx(src, payload, seq)
                frames.append(frame)
            out.append(b"".join(frames))
        return out

    # ------------------------------------------------------------------ robots' answers
    def apply(self, i: int, payload: bytes, expect_tick: int | None = None) -> bool:
        """Apply robot i's tx bundle. In lockstep (``expect_tick`` given) a bundle whose TICK_DONE
        is for another tick is stale: it is not applied and False is returned. Radio packets
        go on air at the next ``sense`` or ``advance`` (``flush_radio``), all of a tick's
        together: the poses have not moved in between, so that is when they were sent."""
        self.counters.bundles_in += 1
        if self._motor_clean:
            done = self._apply_plain(i, payload, expect_tick)
            if done is not None:
                return done
        msgs, bad = decode_tx(payload)
        self.counters.malformed += bad
        if expect_tick is not None:
            ticks = [msg.tick for _, msg in msgs if isinstance(msg, m.TickDone)]
            if ticks != [expect_tick & 0xFFFFFFFF]:
                self.counters.stale += 1
                return False
        motor = None if self._motor_clean else self.motor_links[i]
        wheels = 0
        for node, msg in msgs:
            if node in m.WHEEL_NODES:
                if motor is None:                    # a clean link delivers at once, in order
                    self.board.apply(i, node, msg, self.t_s)
                    wheels += 1
                else:
                    motor.send(self.t_s, (node, msg))
            elif isinstance(msg, m.RadioTx):
                self._radio_fragment(i, msg.frag, msg.payload)
            elif isinstance(msg, m.Telemetry):
                if msg.index < self.telemetry.shape[1]:
                    self.telemetry[i, msg.index] = msg.value
            elif isinstance(msg, m.TickDone):
                self._tick_done(i, msg.tick, msg.overruns)
            else:
                self.counters.malformed += 1   # decodable, but not a frame a robot sends
        if motor is None:
            if wheels:
                self._wheels_delivered(wheels)
        else:
            self._apply_motor_frames(i)
        return True

    # apply's effects of each frame, shared by its general path and its fast path
    def _radio_fragment(self, i: int, frag: int, part: bytes) -> None:
        """A RADIO_TX fragment handed to robot i's radio module; a whole packet goes in the outbox."""
        try:
            packet = self._tx_reassembly.feed(i, frag, part)
        except m.MalformedFrame:             # a fragment index past its count
            self.counters.malformed += 1
            return
        if packet is None:
            return
        if len(packet) > m.MAX_RADIO_PAYLOAD:    # 8 fragments of 7 bytes: more than a
            self.counters.malformed += 1         # radio packet holds (the firmware never
            return                               # sends it; the channel could not carry it)
        self.counters.radio_broadcasts += 1      # the radio module sends whole packets
        self._outbox.append((i, packet))

    def _tick_done(self, i: int, tick: int, overruns: int) -> None:
        if overruns < self.robot_overruns[i]:     # a fresh process counts from 0 again
            self.overruns_banked[i] += self.robot_overruns[i]
        self.robot_overruns[i] = overruns         # the firmware's own count so far
        self.last_done_tick[i] = tick

    def _wheels_delivered(self, wheels: int) -> None:
        """Count ``wheels`` motor frames delivered at once by a clean motor link, as its Link would
        (summed over the tick's answers, then counted at once: ``link_stats``)."""
        self._wheels_pending += wheels

    @property
    def link_stats(self) -> dict[str, LinkStats]:
        """The robots' internal links' statistics ("motor", "sensor"), up to date. The motor
        frames a clean link delivered since the last look are counted here in one go: their
        latencies are all 0.0, so the summary is the same as counting them answer by answer."""
        pending = self._wheels_pending
        if pending:
            self._wheels_pending = 0
            stats = self._link_stats["motor"]
            stats.sent += pending
            stats.record_latency(0.0, pending)
        return self._link_stats

    def _apply_plain(self, i: int, payload: bytes, expect_tick: int | None) -> bool | None:
        """``apply``'s fast path for the bundle every robot sends every tick: its two wheels'
        velocity set-points, radio fragments, telemetry and one TICK_DONE, each of its catalogue
        length, on a clean motor link, both of its controllers alive. The same effects as the
        general path below, written in C (hostsim/_kernels.c ``apply_plain``: set-points and
        telemetry; the radio fragments and TICK_DONE come back for the shared rules); None
        (nothing done) for any other bundle, which the general path then handles."""
        board, mot = self.board, self.motors
        out = apply_plain(payload, i, -1 if expect_tick is None else expect_tick, self.t_s,
                          mot.setpoint_rad_s, mot.last_cmd_s, board.control_mode, board.dead,
                          mot.spec.max_wheel_speed_rad_s, self.telemetry, self.telemetry.shape[1], self.n,
                          _PLAIN_IDS)
        if out is None:
            return None
        if out is False:
            self.counters.stale += 1
            return False
        wheels, rejected, tick, overruns, radio = out
        if rejected:
            board.rejected += rejected
        if radio is not None:
            for frag, part in radio:
                self._radio_fragment(i, frag, part)
        self._tick_done(i, tick, overruns)
        if wheels:
            self._wheels_delivered(wheels)
        return True

    def flush_radio(self) -> None:
        """Put the packets robots handed their radio modules since the last call on air, in
        ascending robot id (each robot's in the order it sent them): the channel's outcome
        does not depend on the order robots answered in."""
        box = self._outbox
        if not box:
            return
        self._outbox = []
        box.sort(key=_first)                         # stable: a robot's packets keep their order
        srcs = [src for src, _ in box]
        if len(set(srcs)) == len(srcs):
            payloads: list[bytes | None] = [None] * self.n
            for src, payload in box:
                payloads[src] = payload
            self.radio.broadcast_many(self.t_s, payloads, self.poses, self.world, self.alive)
        else:
            for src, payload in box:
                self.radio.broadcast(self.t_s, src, payload, self.poses, self.world, self.alive)

    def _apply_motor_frames(self, i: int) -> None:
        """Hand robot i's motor frames that have crossed its motor link to the controllers."""
        for node, msg in self.motor_links[i].poll(self.t_s):
            self.board.apply(i, node, msg, self.t_s)

    # ------------------------------------------------------------------ physics
    def advance(self, duration_s: float) -> None:
        """Integrate physics over ``duration_s`` in fixed substeps.

        Each substep: moving obstacles placed, due motor frames applied, motors stepped, the
        robots moved along their arcs, collisions resolved. Motors never depend on poses and
        collisions never change headings, so without motor frames in flight (a delayed motor
        link) the substeps are computed together: motors and arcs for all of them, then
        ``World.first_touch`` finds the first substep at which collision resolution could act;
        the substeps before it are free motion, that one is resolved as usual, and the search
        goes on from there. Bit for bit the substep-by-substep result (golden hashes)."""
        self.flush_radio()
        steps = max(1, int(round(duration_s / self.physics_dt_s)))
        dt = duration_s / steps
        delayed = [] if self._motor_clean else [i for i, link in enumerate(self.motor_links) if link.in_flight]
        if delayed:
            self._advance_stepwise(steps, dt, delayed)
            return
        times = []
        t = self.t_s
        for _ in range(steps):
            t += dt
            times.append(t)
        spec = self.spec
        vel = self.motors.run(dt, times)
        dx, dy, theta = diff_drive_steps(self.poses[:, 2], vel, spec.wheel_radius_m, spec.axle_m, dt)
        self._move(dx, dy, theta, times)
        self.t_s = t

    def _move(self, dx: np.ndarray, dy: np.ndarray, theta: np.ndarray, times: list[float]) -> None:
        """Apply the substeps' displacements (S, N), resolving collisions where they may act."""
        world, r = self.world, self.spec.body_radius_m
        n_steps = len(times)
        x, y = np.ascontiguousarray(self.poses[:, 0]), np.ascontiguousarray(self.poses[:, 1])
        # The free path from here and the travel bound (hostsim/_kernels.c free_path: numpy's
        # np.add.accumulate down the rows, as below, and np.hypot(dx, dy).sum(axis=0)).
        xs, ys, travel = np.empty(dx.shape), np.empty(dy.shape), np.empty(self.n)
        free_path(x, y, np.ascontiguousarray(dx), np.ascontiguousarray(dy), xs, ys, travel, n_steps, self.n)
        if self.n == 1 and n_steps > 1:        # numpy sums one contiguous column pairwise, not row by row
            travel = np.hypot(dx, dy).sum(axis=0)
        k = 0
        while k < n_steps:
            if k:                                          # after a contact: the free path from there
                xs = np.add.accumulate(np.concatenate([x[None], dx[k:]]), axis=0)[1:]
                ys = np.add.accumulate(np.concatenate([y[None], dy[k:]]), axis=0)[1:]
            j = world.first_touch(xs, ys, r, times[k:], travel)
            if j is None:
                self.collisions.update(())
                x, y = xs[-1], ys[-1]
                break
            if j > 0:
                self.collisions.update(())
                x, y = xs[j - 1], ys[j - 1]
            k += j
            world.set_time(times[k])
            poses = np.column_stack([x + dx[k], y + dy[k], theta[k]])
            poses, contacts = world.resolve_collisions(poses, r)
            self.collisions.update(contacts)
            x, y = poses[:, 0], poses[:, 1]
            k += 1
        world.set_time(times[-1])
        self.poses = np.column_stack([x, y, theta[-1]])

    def _advance_stepwise(self, steps: int, dt: float, delayed: list[int]) -> None:
        """One substep at a time (motor frames in flight land between substeps)."""
        spec = self.spec
        for _ in range(steps):
            self.t_s += dt
            self.world.set_time(self.t_s)      # moving obstacles step with the physics
            for i in delayed:
                self._apply_motor_frames(i)
            self.motors.step(dt, self.t_s)
            poses = integrate_diff_drive(self.poses, self.motors.velocity_rad_s, spec.wheel_radius_m, spec.axle_m, dt)
            self.poses, contacts = self.world.resolve_collisions(poses, spec.body_radius_m)
            self.collisions.update(contacts)

    def set_telemetry(self, channels: int) -> None:
        """Keep ``channels`` telemetry values per robot (the app's TELEMETRY names, in order)."""
        self.telemetry = np.full((self.n, channels), np.nan)

    def kill(self, i: int) -> None:
        """Robot i's firmware died: it no longer senses or is sensed; its body stays, and its
        wheels stop when the motor watchdog expires."""
        self.alive[i] = False

    def revive(self, i: int) -> None:
        """Robot i's firmware is back (a fresh process, or a hung one that resumed): it senses and
        is sensed again from the next tick. A radio packet it was half-way through sending is lost."""
        self.alive[i] = True
        self._tx_reassembly.forget(i)
