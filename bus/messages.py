"""The message catalogue: every frame on a robot's internal bus, defined once.

Each message is a typed value with a fixed little-endian binary layout that fits one classic CAN
frame (11-bit id, at most 8 data bytes). Data that needs more is split over several frames
(range-and-bearing readings are one frame per neighbour; the proximity ring is four beams a frame).
Every transport carries exactly these frames: on zenoh they travel in bundles (bus.frames), on CAN
one by one. Units are in the field names. Standard library only: the firmware imports this.

CAN id map (lower id wins arbitration):
  0x020-0x03F  left wheel motor controller, ODrive CANSimple node 1 (id = node << 5 | cmd)
  0x040-0x05F  right wheel motor controller, ODrive CANSimple node 2
  0x100        RAB_READING     sensor board -> robot, one frame per neighbour seen
  0x110-0x11F  PROXIMITY       sensor board -> robot, beams 4k..4k+3 at id 0x110 + k
  0x130        GOAL_READING    beacon receiver -> robot, one frame per goal beacon in range
  0x120        POSE_XY         localisation -> robot, world position
  0x121        POSE_THETA      localisation -> robot, world heading (closes a pose reading)
  0x180        RADIO_TX        robot -> radio module, a fragment of a broadcast (up to 40 bytes in all)
  0x181        RADIO_RX        radio module -> robot, a fragment of a received payload
  0x700        CLOCK_TICK      host -> robot  lockstep: the tick's data is in; compute now
  0x701        TICK_DONE       robot -> host  the robot's answer to a tick is complete
  0x702        RUN_CONTROL     host -> robot  end of run (a frame-by-frame transport has no topic for it)
  0x703        FW_HELLO        robot -> host  the firmware joined the bus (id, protocol version)
  0x7E0        TELEMETRY       robot -> host  one value the app publishes (its estimates, its state)

The two lockstep frames close a tick's traffic, so they take the lowest priority (highest ids):
on a real bus, arbitration would otherwise deliver them ahead of the data they close.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar

MAX_DLC = 8


class MalformedFrame(ValueError):
    """A frame whose id is unknown or whose length does not match its layout."""


# --------------------------------------------------------------------------- ODrive CANSimple
ODRIVE_NODE_LEFT = 1
ODRIVE_NODE_RIGHT = 2
WHEEL_NODES = (ODRIVE_NODE_LEFT, ODRIVE_NODE_RIGHT)

AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8
CONTROL_MODE_VELOCITY = 2
INPUT_MODE_PASSTHROUGH = 1
ERROR_WATCHDOG_TIMER_EXPIRED = 0x01000000


def odrive_id(node: int, cmd: int) -> int:
    return (node << 5) | cmd


def odrive_split(can_id: int) -> tuple[int, int]:
    return can_id >> 5, can_id & 0x1F


class Message:
    """Base of every catalogue entry: ``FIELDS`` packed with ``FMT`` into at most 8 bytes."""
    FMT: ClassVar[struct.Struct]
    FIELDS: ClassVar[tuple[str, ...]]
    CMD: ClassVar[int] = -1        # ODrive command id (motor messages only)
    CAN_ID: ClassVar[int] = -1     # fixed id (our own messages)

    def encode(self) -> bytes:
        return self.FMT.pack(*[getattr(self, f) for f in self.FIELDS])

    @classmethod
    def decode(cls, data: bytes):
        if len(data) != cls.FMT.size:
            raise MalformedFrame(f"{cls.__name__}: {len(data)} bytes, expected {cls.FMT.size}")
        return cls(*cls.FMT.unpack(data))


def _layout(fmt: str, *fields: str):
    """Class decorator: attach the struct layout and field order."""
    def apply(cls):
        cls.FMT = struct.Struct("<" + fmt)
        cls.FIELDS = fields
        assert cls.FMT.size <= MAX_DLC, cls
        return cls
    return apply


# ODrive CANSimple messages (motor controller <-> firmware). Layouts from the ODrive docs.
@_layout("IBBB", "axis_error", "axis_state", "procedure_result", "trajectory_done")
@dataclass(slots=True)
class Heartbeat(Message):
    CMD = 0x001
    axis_error: int = 0
    axis_state: int = AXIS_STATE_IDLE
    procedure_result: int = 0
    trajectory_done: int = 0


@_layout("I", "axis_state")
@dataclass(slots=True)
class SetAxisState(Message):
    CMD = 0x007
    axis_state: int = AXIS_STATE_CLOSED_LOOP


@_layout("ff", "pos_rev", "vel_rev_s")
@dataclass(slots=True)
class EncoderEstimates(Message):
    CMD = 0x009
    pos_rev: float = 0.0
    vel_rev_s: float = 0.0


@_layout("ii", "shadow_count", "count_in_cpr")
@dataclass(slots=True)
class EncoderCount(Message):
    CMD = 0x00A
    shadow_count: int = 0
    count_in_cpr: int = 0


@_layout("II", "control_mode", "input_mode")
@dataclass(slots=True)
class SetControllerMode(Message):
    CMD = 0x00B
    control_mode: int = CONTROL_MODE_VELOCITY
    input_mode: int = INPUT_MODE_PASSTHROUGH


@_layout("ff", "input_vel_rev_s", "torque_ff_nm")
@dataclass(slots=True)
class SetInputVel(Message):
    CMD = 0x00D
    input_vel_rev_s: float = 0.0
    torque_ff_nm: float = 0.0


@_layout("", )
@dataclass(slots=True)
class ClearErrors(Message):
    CMD = 0x018

    @classmethod
    def decode(cls, data: bytes):
        # ODrive accepts Clear_Errors with 0 or 1 data byte (an optional identify flag).
        if len(data) > 1:
            raise MalformedFrame(f"ClearErrors: {len(data)} bytes, expected 0 or 1")
        return cls()


MOTOR_MESSAGES: dict[int, type[Message]] = {
    m.CMD: m for m in (Heartbeat, SetAxisState, EncoderEstimates, EncoderCount,
                       SetControllerMode, SetInputVel, ClearErrors)
}


# ---------------------------------------------------------------------------- shoal's own frames
@_layout("II", "tick", "t_ms")
@dataclass(slots=True)
class ClockTick(Message):
    """Lockstep: the host's tick number and sim time; the robot computes one control step."""
    CAN_ID = 0x700
    tick: int = 0
    t_ms: int = 0


@_layout("IHH", "tick", "overruns", "flags")
@dataclass(slots=True)
class TickDone(Message):
    """The robot finished the tick: its set-points and radio frames precede this one."""
    CAN_ID = 0x701
    tick: int = 0
    overruns: int = 0
    flags: int = 0


RUN_END = 1
PROTOCOL_VERSION = 1


@_layout("B", "command")
@dataclass(slots=True)
class RunControl(Message):
    """Host -> robot: ``command`` RUN_END closes the run."""
    CAN_ID = 0x702
    command: int = RUN_END


@_layout("HB", "robot_id", "version")
@dataclass(slots=True)
class FwHello(Message):
    """Robot -> host, once when the firmware joins the bus."""
    CAN_ID = 0x703
    robot_id: int = 0
    version: int = PROTOCOL_VERSION


@_layout("BBHf", "index", "count", "reserved", "value")
@dataclass(slots=True)
class Telemetry(Message):
    """Robot -> host (a debug port, like a flight controller's log stream): value ``index`` of
    ``count`` the app publishes this tick (names in the app's TELEMETRY). Lowest priority but the
    lockstep frames."""
    CAN_ID = 0x7E0
    index: int = 0
    count: int = 0
    reserved: int = 0
    value: float = 0.0


RANGE_SCALE = 1000.0                 # range in millimetres
BEARING_SCALE = 32767.0 / math.pi    # bearing in 1/10430 rad (about 0.1 mrad)
ANONYMOUS_ID = 0xFFFF


@_layout("HHhBB", "robot_id", "range_mm", "bearing", "index", "count")
@dataclass(slots=True)
class RabReading(Message):
    """One neighbour seen by the range-and-bearing board: frame ``index`` of ``count`` this tick.
    ``count == 0`` (with index 0) means the board saw nobody."""
    CAN_ID = 0x100
    robot_id: int = 0
    range_mm: int = 0
    bearing: int = 0
    index: int = 0
    count: int = 0

    @classmethod
    def from_si(cls, robot_id: int, range_m: float, bearing_rad: float, index: int, count: int):
        r = min(max(int(round(range_m * RANGE_SCALE)), 0), 0xFFFF)
        b = min(max(int(round(bearing_rad * BEARING_SCALE)), -32767), 32767)
        return cls(robot_id, r, b, index, count)

    @property
    def range_m(self) -> float:
        return self.range_mm / RANGE_SCALE

    @property
    def bearing_rad(self) -> float:
        return self.bearing / BEARING_SCALE


@_layout("HhBBH", "range_mm", "bearing", "index", "count", "beacon")
@dataclass(slots=True)
class GoalReading(Message):
    """A goal beacon the robot senses (range and bearing in its frame), frame ``index`` of
    ``count`` this tick; ``count == 0`` means no beacon within range."""
    CAN_ID = 0x130
    range_mm: int = 0
    bearing: int = 0
    index: int = 0
    count: int = 0
    beacon: int = 0

    @classmethod
    def from_si(cls, range_m: float, bearing_rad: float, index: int, count: int, beacon: int = 0):
        r = min(max(int(round(range_m * RANGE_SCALE)), 0), 0xFFFF)
        b = min(max(int(round(bearing_rad * BEARING_SCALE)), -32767), 32767)
        return cls(r, b, index, count, beacon)


@_layout("ff", "x_m", "y_m")
@dataclass(slots=True)
class PoseXY(Message):
    """Localisation sensor (motion capture, AMCL): the robot's world position."""
    CAN_ID = 0x120
    x_m: float = 0.0
    y_m: float = 0.0


@_layout("fI", "theta_rad", "seq")
@dataclass(slots=True)
class PoseTheta(Message):
    """Localisation sensor: the robot's world heading; ``seq`` matches it to its POSE_XY."""
    CAN_ID = 0x121
    theta_rad: float = 0.0
    seq: int = 0


PROXIMITY_BASE_ID = 0x110
PROXIMITY_BEAMS_PER_FRAME = 4
PROXIMITY_MAX_FRAMES = 16


@_layout("HHHH", "b0_mm", "b1_mm", "b2_mm", "b3_mm")
@dataclass(slots=True)
class Proximity(Message):
    """Four proximity beams in millimetres from the body rim; frame k carries beams 4k..4k+3."""
    CAN_ID = PROXIMITY_BASE_ID
    b0_mm: int = 0
    b1_mm: int = 0
    b2_mm: int = 0
    b3_mm: int = 0


# Radio payloads of up to MAX_RADIO_PAYLOAD bytes travel in fragments. Every RADIO_TX / RADIO_RX
# frame carries a fragment byte: bits 7-6 message sequence (mod 4), bits 5-3 fragment index,
# bits 2-0 fragment count - 1. The radio module reassembles a robot's fragments into one radio
# packet (the unit the channel delays or loses) and the receiving robot reassembles RADIO_RX.
RADIO_TX_CHUNK = 7
RADIO_RX_CHUNK = 5
RADIO_MAX_FRAGMENTS = 8
MAX_RADIO_PAYLOAD = RADIO_RX_CHUNK * RADIO_MAX_FRAGMENTS      # 40 bytes


def radio_frag(seq: int, index: int, count: int) -> int:
    return (seq & 3) << 6 | (index & 7) << 3 | (count - 1) & 7


def radio_unfrag(frag: int) -> tuple[int, int, int]:
    """fragment byte -> (seq, index, count)"""
    return frag >> 6, (frag >> 3) & 7, (frag & 7) + 1


def fragments(payload: bytes, chunk: int, seq: int) -> list[tuple[int, bytes]]:
    """Split a payload into (fragment byte, chunk) pairs; an empty payload is one empty fragment."""
    if len(payload) > MAX_RADIO_PAYLOAD:
        raise ValueError(f"radio payload of {len(payload)} bytes exceeds {MAX_RADIO_PAYLOAD}")
    parts = [payload[k:k + chunk] for k in range(0, len(payload), chunk)] or [b""]
    return [(radio_frag(seq, k, len(parts)), part) for k, part in enumerate(parts)]


class Reassembler:
    """Collects fragments per source; ``feed`` returns the whole payload when its last fragment
    arrives. A fragment of a new sequence number discards an incomplete message (counted)."""
    __slots__ = ("_parts", "incomplete")

    def __init__(self) -> None:
        self._parts: dict[int, tuple[int, int, list]] = {}
        self.incomplete = 0

    def feed(self, key: int, frag: int, data: bytes) -> bytes | None:
        """Raises MalformedFrame for a fragment byte whose index is not below its count (the
        frame is dropped; a message being reassembled is kept)."""
        count = (frag & 7) + 1                              # radio_unfrag, inlined
        index = (frag >> 3) & 7
        if index >= count:
            raise MalformedFrame(f"radio fragment {index} of {count}")
        if count == 1:
            return bytes(data)
        seq = frag >> 6
        parts = self._parts
        cur = parts.get(key)
        if cur is None or cur[0] != seq or cur[1] != count:
            if cur is not None:
                self.incomplete += 1
            cur = (seq, count, [None] * count)
            parts[key] = cur
        got = cur[2]
        got[index] = bytes(data)
        if None not in got:                                 # every fragment is in (bytes never == None)
            del parts[key]
            return b"".join(got)
        return None

    def forget(self, key: int) -> None:
        """Drop what was collected from ``key`` (its sender restarted)."""
        self._parts.pop(key, None)


@dataclass(slots=True)
class RadioTx(Message):
    """One fragment of a broadcast the robot hands to its radio module: fragment byte, then up
    to 7 payload bytes."""
    CAN_ID = 0x180
    payload: bytes = b""
    frag: int = 0

    def encode(self) -> bytes:
        if len(self.payload) > RADIO_TX_CHUNK:
            raise ValueError(f"radio fragment of {len(self.payload)} bytes exceeds {RADIO_TX_CHUNK}")
        return bytes([self.frag]) + bytes(self.payload)

    @classmethod
    def decode(cls, data: bytes):
        if len(data) < 1:
            raise MalformedFrame("RadioTx: empty, expected a fragment byte")
        return cls(bytes(data[1:]), data[0])


RADIO_RX_MAX_PAYLOAD = RADIO_RX_CHUNK


@dataclass(slots=True)
class RadioRx(Message):
    """One fragment of a payload the radio module received from robot ``src``: u16 source,
    fragment byte, then up to 5 payload bytes."""
    CAN_ID = 0x181
    HEAD = struct.Struct("<HB")          # source, fragment byte; the payload follows
    src: int = 0
    payload: bytes = b""
    frag: int = 0

    def encode(self) -> bytes:
        if len(self.payload) > RADIO_RX_CHUNK:
            raise ValueError(f"radio fragment of {len(self.payload)} bytes exceeds {RADIO_RX_CHUNK}")
        return self.HEAD.pack(self.src, self.frag) + bytes(self.payload)

    @classmethod
    def decode(cls, data: bytes):
        if len(data) < 3:
            raise MalformedFrame(f"RadioRx: {len(data)} bytes, expected at least 3")
        src, frag = cls.HEAD.unpack_from(data)
        return cls(src, bytes(data[3:]), frag)


OWN_MESSAGES: dict[int, type[Message]] = {m.CAN_ID: m for m in (ClockTick, TickDone, RunControl, FwHello, Telemetry,
                                                                 RabReading, GoalReading, PoseXY, PoseTheta, RadioTx, RadioRx)}
OWN_MESSAGES.update({PROXIMITY_BASE_ID + k: Proximity for k in range(PROXIMITY_MAX_FRAMES)})


def encode(msg: Message, node: int | None = None) -> tuple[int, bytes]:
    """Turn a message into a frame ``(can_id, data)``. Motor messages need their node id;
    a Proximity message needs its frame index passed as ``node``."""
    if msg.CMD >= 0:
        if node is None:
            raise ValueError(f"{type(msg).__name__} needs a node id")
        return odrive_id(node, msg.CMD), msg.encode()
    if isinstance(msg, Proximity):
        return PROXIMITY_BASE_ID + (node or 0), msg.encode()
    return msg.CAN_ID, msg.encode()


def decode(can_id: int, data: bytes) -> tuple[int, Message]:
    """Decode one frame into ``(node_or_index, message)``; raises MalformedFrame."""
    own = OWN_MESSAGES.get(can_id)
    if own is not None:
        return can_id - PROXIMITY_BASE_ID if own is Proximity else 0, own.decode(data)
    node, cmd = odrive_split(can_id)
    if node in WHEEL_NODES and cmd in MOTOR_MESSAGES:
        return node, MOTOR_MESSAGES[cmd].decode(data)
    raise MalformedFrame(f"unknown frame id 0x{can_id:03X}")
