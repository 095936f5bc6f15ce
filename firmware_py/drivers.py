"""Device drivers: they turn frames from the robot's bus into readings, and commands into frames.

Each driver knows one device on the robot's internal bus (the two ODrive-style wheel motor
controllers, the range-and-bearing board, the proximity ring, the radio module, the lockstep
clock) and nothing of the simulator. ``ingest(node, msg)`` is called for every decoded frame in
arrival order, so sensor data is latest-wins and radio deliveries accumulate until read.
Standard library only; buffers are preallocated where the size is known.
"""
from __future__ import annotations

import math
import struct
from itertools import chain as _chain

from bus import messages as m
from bus.frames import BundleWriter

from .app import Neighbour
from .control.angles import TWO_PI

REARM_INTERVAL_S = 0.5   # how often the motor driver retries arming an axis that is not in closed loop

# The drivers' fast paths (``ingest_data``): a frame's data straight from the bundle, unpacked with
# the catalogue's own layouts, without building a message object; a length the catalogue's
# ``decode`` rejects raises MalformedFrame (the runtime counts and drops it), as decode would.
_Malformed = m.MalformedFrame
_StructError = struct.error
_CLOCK_UNPACK = m.ClockTick.FMT.unpack
_RAB_ID, _RAB_UNPACK = m.RabReading.CAN_ID, m.RabReading.FMT.unpack
_PROX_UNPACK = m.Proximity.FMT.unpack
_GOAL_UNPACK = m.GoalReading.FMT.unpack
_POSE_XY_UNPACK = m.PoseXY.FMT.unpack
_POSE_THETA_UNPACK = m.PoseTheta.FMT.unpack
_ENC_UNPACK = m.EncoderCount.FMT.unpack
_HB_UNPACK = m.Heartbeat.FMT.unpack
_VEL_PACK = m.SetInputVel.FMT.pack
_RADIO_TX_ID, _TX_CHUNK = m.RadioTx.CAN_ID, m.RADIO_TX_CHUNK
_RADIO_RX_ID = m.RadioRx.CAN_ID
assert m.MAX_RADIO_PAYLOAD <= _TX_CHUNK * m.RADIO_MAX_FRAGMENTS
_RANGE_SCALE, _BEARING_SCALE, _ANONYMOUS_ID = m.RANGE_SCALE, m.BEARING_SCALE, m.ANONYMOUS_ID
assert m.RabReading.FMT.size == m.ClockTick.FMT.size == m.Proximity.FMT.size == m.GoalReading.FMT.size == 8
assert m.PoseXY.FMT.size == m.PoseTheta.FMT.size == m.EncoderCount.FMT.size == 8 and m.Heartbeat.FMT.size == 7


class ClockDriver:
    """Lockstep tick and sim time, as the host's CLOCK_TICK frame gives them."""
    __slots__ = ("tick", "t_s", "fresh")

    def __init__(self) -> None:
        self.tick, self.t_s, self.fresh = -1, 0.0, False

    def ingest(self, msg: m.ClockTick) -> None:
        self.tick, self.t_s, self.fresh = msg.tick, msg.t_ms / 1000.0, True

    def ingest_data(self, data: bytes) -> None:
        """A CLOCK_TICK frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"ClockTick: {len(data)} bytes, expected 8")
        tick, t_ms = _CLOCK_UNPACK(data)
        self.tick, self.t_s, self.fresh = tick, t_ms / 1000.0, True


class WheelDriver:
    """One ODrive CANSimple axis in velocity control: arms it, sends set-points, reads the encoder.
    Encoder frames are latched as they arrive and sampled once per control step (``sample``), so
    the velocity estimate uses the step's own clock whatever order the frames came in."""
    __slots__ = ("node", "cpr", "count", "_prev_count", "_prev_t", "pos_rad", "vel_rad_s", "axis_state",
                 "axis_error", "last_arm_s", "rearms", "_have_count", "_vel_id")

    def __init__(self, node: int, cpr: int) -> None:
        self.node, self.cpr = node, cpr
        self._vel_id = m.odrive_id(node, m.SetInputVel.CMD)
        self.count = self._prev_count = 0
        self._prev_t, self._have_count = 0.0, False
        self.pos_rad = self.vel_rad_s = 0.0
        self.axis_state, self.axis_error = m.AXIS_STATE_IDLE, 0
        self.last_arm_s = -math.inf
        self.rearms = 0

    def ingest(self, msg: m.Message) -> None:
        if isinstance(msg, m.EncoderCount):
            self.count = msg.shadow_count
            if not self._have_count:
                self._prev_count, self._have_count = msg.shadow_count, True
        elif isinstance(msg, m.Heartbeat):
            self.axis_state, self.axis_error = msg.axis_state, msg.axis_error

    def ingest_encoder_count(self, data: bytes) -> None:
        """A Get_Encoder_Count frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"EncoderCount: {len(data)} bytes, expected 8")
        count = _ENC_UNPACK(data)[0]
        self.count = count
        if not self._have_count:
            self._prev_count, self._have_count = count, True

    def ingest_heartbeat(self, data: bytes) -> None:
        """A Heartbeat frame's data (the fast path of ``ingest``)."""
        if len(data) != 7:
            raise _Malformed(f"Heartbeat: {len(data)} bytes, expected 7")
        error, state = _HB_UNPACK(data)[:2]
        self.axis_state, self.axis_error = state, error

    @staticmethod
    def check_length(size: int):
        """A motor message the driver ignores: only its length is checked, as decode does."""
        def ingest(data: bytes) -> None:
            if len(data) != size:
                raise _Malformed(f"motor frame: {len(data)} bytes, expected {size}")
        return ingest

    def sample(self, t_s: float) -> None:
        """Wheel angle and speed from the latest count, at the control step's time."""
        self.pos_rad = self.count * TWO_PI / self.cpr
        if t_s > self._prev_t:
            self.vel_rad_s = (self.count - self._prev_count) * TWO_PI / self.cpr / (t_s - self._prev_t)
            self._prev_count, self._prev_t = self.count, t_s

    def command(self, out: BundleWriter, vel_rad_s: float, t_s: float) -> None:
        if self.axis_state != m.AXIS_STATE_CLOSED_LOOP and t_s - self.last_arm_s >= REARM_INTERVAL_S:
            if self.axis_error:
                out.add(m.ClearErrors(), self.node)
            out.add(m.SetControllerMode(m.CONTROL_MODE_VELOCITY, m.INPUT_MODE_PASSTHROUGH), self.node)
            out.add(m.SetAxisState(m.AXIS_STATE_CLOSED_LOOP), self.node)
            if self.last_arm_s > -math.inf:
                self.rearms += 1
            self.last_arm_s = t_s
        out.frames.append((self._vel_id, _VEL_PACK(vel_rad_s / TWO_PI, 0.0)))   # = out.add(SetInputVel(...))


class RabDriver:
    """Range-and-bearing board: one frame per neighbour, ``index`` of ``count`` per reading set."""
    __slots__ = ("neighbours", "_pool", "_expect", "incomplete")

    def __init__(self, capacity: int = 64) -> None:
        self._pool = [Neighbour(0, 0.0, 0.0) for _ in range(capacity)]
        self.neighbours: list[Neighbour] = []
        self._expect = 0
        self.incomplete = 0     # reading sets that lost a frame

    def ingest(self, msg: m.RabReading) -> None:
        self.ingest_fields(msg.robot_id, msg.range_mm, msg.bearing, msg.index, msg.count)

    def ingest_fields(self, robot_id: int, range_mm: int, bearing: int, index: int, count: int) -> None:
        """One RAB_READING's fields (the runtime unpacks the frame straight into these)."""
        if index == 0:                          # a new reading set replaces the last one
            if len(self.neighbours) != self._expect:
                self.incomplete += 1
            self.neighbours = []
            self._expect = count
        if count == 0:
            return
        k = len(self.neighbours)
        if k >= len(self._pool):
            self._pool.append(Neighbour(0, 0.0, 0.0))
        n = self._pool[k]
        n.id = -1 if robot_id == m.ANONYMOUS_ID else robot_id
        n.range_m = range_mm / m.RANGE_SCALE
        n.bearing_rad = bearing / m.BEARING_SCALE
        self.neighbours.append(n)

    def ingest_data(self, data: bytes) -> None:
        """A RAB_READING frame's data: ``ingest_fields`` of its fields, inlined (the bulk of a big
        swarm's traffic: one frame per neighbour)."""
        if len(data) != 8:
            raise _Malformed(f"RabReading: {len(data)} bytes, expected 8")
        robot_id, range_mm, bearing, index, count = _RAB_UNPACK(data)
        nbs = self.neighbours
        if index == 0:                          # a new reading set replaces the last one
            if len(nbs) != self._expect:
                self.incomplete += 1
            self.neighbours = nbs = []
            self._expect = count
        if count == 0:
            return
        k = len(nbs)
        pool = self._pool
        if k >= len(pool):
            pool.append(Neighbour(0, 0.0, 0.0))
        n = pool[k]
        n.id = -1 if robot_id == _ANONYMOUS_ID else robot_id
        n.range_m = range_mm / _RANGE_SCALE
        n.bearing_rad = bearing / _BEARING_SCALE
        nbs.append(n)


    def ingest_run(self, data: bytes, rest) -> tuple[int, tuple | None]:
        """``ingest_data`` of a RAB_READING frame's data and of the RAB_READING frames that
        follow it in the iterator ``rest`` of (can_id, data) frames, in one loop (the bulk of a
        big swarm's traffic). Returns the number of those frames whose length is wrong (the
        runtime counts them as malformed: dropped) and the first frame of ``rest`` that is not a
        RAB_READING (None at the end). A wrong length is the unpack's struct.error (it accepts
        exactly 8 bytes); ``k`` counts the readings of the set, ``cap`` the pool's size."""
        bad = 0
        nbs = self.neighbours
        pool = self._pool
        k = len(nbs)
        cap = len(pool)
        rab_id = _RAB_ID
        unpack = _RAB_UNPACK
        anonymous, range_scale, bearing_scale = _ANONYMOUS_ID, _RANGE_SCALE, _BEARING_SCALE
        for can_id, data in _chain(((rab_id, data),), rest):
            if can_id != rab_id:
                return bad, (can_id, data)
            try:
                robot_id, range_mm, bearing, index, count = unpack(data)
            except _StructError:
                bad += 1
                continue
            if index == 0:
                if k != self._expect:
                    self.incomplete += 1
                self.neighbours = nbs = []
                k = 0
                self._expect = count
            if count:
                if k >= cap:
                    pool.append(Neighbour(0, 0.0, 0.0))
                    cap += 1
                n = pool[k]
                k += 1
                n.id = -1 if robot_id == anonymous else robot_id
                n.range_m = range_mm / range_scale
                n.bearing_rad = bearing / bearing_scale
                nbs.append(n)
        return bad, None


class ProximityDriver:
    """Proximity ring: K beams, four a frame, millimetres from the body rim."""
    __slots__ = ("ranges_m", "max_m")

    def __init__(self, beams: int, max_m: float) -> None:
        self.max_m = max_m
        self.ranges_m = [max_m] * beams

    def ingest(self, frame_index: int, msg: m.Proximity) -> None:
        base = frame_index * m.PROXIMITY_BEAMS_PER_FRAME
        r = self.ranges_m
        for k, mm in enumerate((msg.b0_mm, msg.b1_mm, msg.b2_mm, msg.b3_mm)):
            if base + k < len(r):
                r[base + k] = mm / 1000.0

    def ingest_data(self, frame_index: int, data: bytes) -> None:
        """A PROXIMITY frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"Proximity: {len(data)} bytes, expected 8")
        base = frame_index * m.PROXIMITY_BEAMS_PER_FRAME
        r = self.ranges_m
        n = len(r) - base
        if n >= 4:
            b0, b1, b2, b3 = _PROX_UNPACK(data)
            r[base] = b0 / 1000.0
            r[base + 1] = b1 / 1000.0
            r[base + 2] = b2 / 1000.0
            r[base + 3] = b3 / 1000.0
        elif n > 0:
            for k, mm in enumerate(_PROX_UNPACK(data)[:n]):
                r[base + k] = mm / 1000.0


class GoalDriver:
    """Goal-beacon receiver: the beacons within its range this tick, as (range m, bearing rad)."""
    __slots__ = ("goals", "_next")

    def __init__(self) -> None:
        self.goals: list[tuple[float, float]] = []
        self._next: list[tuple[float, float]] = []

    def ingest(self, msg: m.GoalReading) -> None:
        if msg.index == 0:
            self._next = []
        if msg.count:
            self._next.append((msg.range_mm / m.RANGE_SCALE, msg.bearing / m.BEARING_SCALE))
        if msg.index + 1 >= msg.count:
            self.goals = self._next

    def ingest_data(self, data: bytes) -> None:
        """A GOAL_READING frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"GoalReading: {len(data)} bytes, expected 8")
        range_mm, bearing, index, count, _beacon = _GOAL_UNPACK(data)
        if index == 0:
            self._next = []
        if count:
            self._next.append((range_mm / _RANGE_SCALE, bearing / _BEARING_SCALE))
        if index + 1 >= count:
            self.goals = self._next


class PoseDriver:
    """Localisation sensor: a reading is POSE_XY then POSE_THETA with the same sequence."""
    __slots__ = ("pose", "_xy")

    def __init__(self) -> None:
        self.pose: tuple[float, float, float] | None = None
        self._xy: tuple[float, float] | None = None

    def ingest(self, msg: m.Message) -> None:
        if isinstance(msg, m.PoseXY):
            self._xy = (msg.x_m, msg.y_m)
        elif self._xy is not None:
            self.pose = (self._xy[0], self._xy[1], msg.theta_rad)
            self._xy = None

    def ingest_xy(self, data: bytes) -> None:
        """A POSE_XY frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"PoseXY: {len(data)} bytes, expected 8")
        self._xy = _POSE_XY_UNPACK(data)

    def ingest_theta(self, data: bytes) -> None:
        """A POSE_THETA frame's data (the fast path of ``ingest``)."""
        if len(data) != 8:
            raise _Malformed(f"PoseTheta: {len(data)} bytes, expected 8")
        if self._xy is not None:
            self.pose = (self._xy[0], self._xy[1], _POSE_THETA_UNPACK(data)[0])
            self._xy = None


class RadioDriver:
    """Radio module: received payloads (reassembled from their fragments) queue up until the app
    reads them; one broadcast a tick, fragmented into RADIO_TX frames."""
    __slots__ = ("inbox", "sent", "received", "oversize", "_rx", "_seq")

    def __init__(self) -> None:
        self.inbox: list[tuple[int, bytes]] = []
        self.sent = self.received = self.oversize = 0
        self._rx = m.Reassembler()
        self._seq = 0

    def ingest(self, msg: m.RadioRx) -> None:
        payload = self._rx.feed(msg.src, msg.frag, msg.payload)
        if payload is not None:
            self.inbox.append((msg.src, payload))
            self.received += 1

    def ingest_data(self, data: bytes) -> None:
        """A RADIO_RX frame's data (the fast path of ``ingest``): u16 source, fragment byte, payload."""
        if len(data) < 3:
            raise _Malformed(f"RadioRx: {len(data)} bytes, expected at least 3")
        src = data[0] | data[1] << 8
        frag = data[2]
        count = (frag & 7) + 1
        index = (frag >> 3) & 7
        if index >= count:                      # as Reassembler.feed: a fragment past the count
            raise _Malformed(f"RadioRx: fragment {index} of {count}")
        if count == 1:
            payload = bytes(data[3:])           # one fragment: what Reassembler.feed returns for it
        else:                                   # self._rx.feed(src, frag, data[3:]), inlined
            rx = self._rx
            parts = rx._parts
            seq = frag >> 6
            cur = parts.get(src)
            if cur is None or cur[0] != seq or cur[1] != count:
                if cur is not None:
                    rx.incomplete += 1
                cur = (seq, count, [None] * count)
                parts[src] = cur
            got = cur[2]
            got[index] = bytes(data[3:])
            if None in got:
                return
            del parts[src]
            payload = b"".join(got)
        self.inbox.append((src, payload))
        self.received += 1

    def ingest_run(self, data: bytes, rest) -> tuple[int, tuple | None]:
        """``ingest_data`` of a RADIO_RX frame's data and of the RADIO_RX frames that follow it
        in the iterator ``rest`` of (can_id, data) frames, in one loop (a swarm's broadcasts
        arrive together). A delivery in one fragment (fragment byte: count 1, index 0, any
        sequence) is queued inline, any other frame goes through ``ingest_data``. Returns the
        number of malformed frames (the runtime counts them: dropped) and the first frame of
        ``rest`` that is not a RADIO_RX (None at the end)."""
        bad = 0
        inbox = self.inbox
        rx_id = _RADIO_RX_ID
        for can_id, data in _chain(((rx_id, data),), rest):
            if can_id != rx_id:
                return bad, (can_id, data)
            if len(data) >= 3 and not data[2] & 0x3F:
                inbox.append((data[0] | data[1] << 8, bytes(data[3:])))
                self.received += 1
            else:
                try:
                    self.ingest_data(data)
                except _Malformed:
                    bad += 1
        return bad, None

    def take(self) -> list[tuple[int, bytes]]:
        inbox, self.inbox = self.inbox, []
        return inbox

    def send(self, out: BundleWriter, payload: bytes | None) -> None:
        if payload is None:
            return
        if len(payload) > m.MAX_RADIO_PAYLOAD:
            self.oversize += 1                 # the app asked too much: nothing is sent
            return
        # = out.add(RadioTx(part, frag)) for each of m.fragments(payload, RADIO_TX_CHUNK, seq)
        seq_bits = (self._seq & 3) << 6
        n = len(payload)
        if n <= _TX_CHUNK:                     # one fragment (an empty payload too)
            out.frames.append((_RADIO_TX_ID, bytes((seq_bits,)) + bytes(payload)))
        else:
            count = -(-n // _TX_CHUNK)
            last = count - 1
            append = out.frames.append
            for k in range(count):
                part = payload[k * _TX_CHUNK:(k + 1) * _TX_CHUNK]
                append((_RADIO_TX_ID, bytes((seq_bits | k << 3 | last,)) + bytes(part)))
        self._seq = (self._seq + 1) & 3
        self.sent += 1
