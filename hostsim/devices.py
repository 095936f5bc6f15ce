"""Emulated devices on each robot's internal bus, speaking the catalogue's frames.

The host simulator publishes exactly what the hardware would (PX4's simulation modules): the
ODrive-style wheel controllers' encoder counts and heartbeats, the range-and-bearing board's
readings, the proximity ring and the radio module's receptions; and it consumes exactly what the
firmware sends a real robot's devices (CANSimple set-points and axis requests, radio broadcasts).

Encoding of the bulky sensor frames is vectorised with numpy structured arrays laid out exactly
as ``bus.messages`` defines them (a test checks byte equality with the catalogue's own encoder),
so a hundred robots seeing each other cost no Python loop per reading.
"""
from __future__ import annotations

import math

import numpy as np

from bus import messages as m
from bus.frames import frame_header, pack, unpack

from ._kernels import encode_rab_frames, encode_status_frames

# Bundle frame header (u16 can_id, u8 dlc) followed by RabReading's layout "HHhBB".
RAB_DTYPE = np.dtype([("can_id", "<u2"), ("dlc", "u1"), ("robot_id", "<u2"), ("range_mm", "<u2"),
                      ("bearing", "<i2"), ("index", "u1"), ("count", "u1")])
PROX_DTYPE = np.dtype([("can_id", "<u2"), ("dlc", "u1"), ("beams", "<u2", (m.PROXIMITY_BEAMS_PER_FRAME,))])
HEARTBEAT_PERIOD_S = 0.1      # ODrive's cyclic heartbeat
TWO_PI = 2.0 * math.pi


_RX_HDR = {k: frame_header(m.RadioRx.CAN_ID, m.RadioRx.HEAD.size + k) for k in range(m.RADIO_RX_CHUNK + 1)}  # by chunk
_RX_SRC_FRAG = m.RadioRx.HEAD.pack
_GOAL_HDR, _GOAL_PACK = frame_header(m.GoalReading.CAN_ID, m.GoalReading.FMT.size), m.GoalReading.FMT.pack
_NO_GOAL_FRAME = pack([m.encode(m.GoalReading(0, 0, 0, 0))])   # a beacon receiver that sees no goal


def encode_goal_all(ranges_m: np.ndarray, bearings_rad: np.ndarray, seen: np.ndarray) -> list[bytes]:
    """Every robot's GOAL_READING frames: ranges, bearings, seen (N, G), goal g of robot i
    reported when seen[i, g], in goal order (index k of the count seen, beacon g); one frame
    with count 0 for a robot that sees none. Byte for byte ``pack`` of ``m.GoalReading.from_si``
    (its quantisation, round half to even then clipped, for all at once; a test compares)."""
    r_mm = np.clip(np.rint(ranges_m * m.RANGE_SCALE), 0, 0xFFFF).astype(np.int64).tolist()
    b_q = np.clip(np.rint(bearings_rad * m.BEARING_SCALE), -32767, 32767).astype(np.int64).tolist()
    hdr, fmt = _GOAL_HDR, _GOAL_PACK
    out = []
    for i, row in enumerate(seen.tolist()):
        idx = [g for g, s in enumerate(row) if s]
        if not idx:
            out.append(_NO_GOAL_FRAME)
            continue
        ri, bi, k_seen = r_mm[i], b_q[i], len(idx)
        out.append(b"".join([hdr + fmt(ri[g], bi[g], k, k_seen, g) for k, g in enumerate(idx)]))
    return out


def encode_radio_rx(src: int, payload: bytes, seq: int) -> bytes:
    """A received radio packet as the radio module hands it to a robot: its RADIO_RX frames
    (``m.fragments`` of RADIO_RX_CHUNK bytes with sequence number seq, each ``m.RadioRx(src,
    part, frag)``), bundled, byte for byte as ``pack`` of the catalogue's encoder (a test
    compares) without a message object per fragment."""
    n = len(payload)
    if n > m.MAX_RADIO_PAYLOAD:
        raise ValueError(f"radio payload of {n} bytes exceeds {m.MAX_RADIO_PAYLOAD}")
    chunk = m.RADIO_RX_CHUNK
    if n <= chunk:                                       # one fragment (an empty payload too)
        return _RX_HDR[n] + _RX_SRC_FRAG(src, (seq & 3) << 6) + payload
    count = -(-n // chunk)
    head = (seq & 3) << 6 | (count - 1)
    return b"".join([_RX_HDR[len(part)] + _RX_SRC_FRAG(src, head | k << 3) + part
                     for k, part in enumerate([payload[j:j + chunk] for j in range(0, n, chunk)])])


def encode_rab(ids: np.ndarray, ranges_m: np.ndarray, bearings_rad: np.ndarray, anonymous: bool = False) -> bytes:
    """All readings of one robot this tick as bundle frames (one RAB_READING a neighbour).
    An empty set is one frame with count 0, so the firmware knows it saw nobody."""
    k = len(ids)
    if k == 0:
        return pack([m.encode(m.RabReading(0, 0, 0, 0, 0))])
    if k > 255:
        raise ValueError("a range-and-bearing set holds at most 255 readings")
    rec = np.empty(k, RAB_DTYPE)
    rec["can_id"] = m.RabReading.CAN_ID
    rec["dlc"] = m.RabReading.FMT.size
    rec["robot_id"] = m.ANONYMOUS_ID if anonymous else ids
    rec["range_mm"] = np.clip(np.rint(ranges_m * m.RANGE_SCALE), 0, 0xFFFF)
    rec["bearing"] = np.clip(np.rint(bearings_rad * m.BEARING_SCALE), -32767, 32767)
    rec["index"] = np.arange(k)
    rec["count"] = k
    return rec.tobytes()


def encode_proximity(ranges_m: np.ndarray) -> bytes:
    """One robot's K beams (metres from the rim) as ceil(K/4) PROXIMITY frames."""
    per = m.PROXIMITY_BEAMS_PER_FRAME
    nf = -(-len(ranges_m) // per)
    rec = np.zeros(nf, PROX_DTYPE)
    rec["can_id"] = m.PROXIMITY_BASE_ID + np.arange(nf)
    rec["dlc"] = 2 * per
    mm = np.zeros(nf * per)
    mm[:len(ranges_m)] = np.rint(np.asarray(ranges_m) * 1000.0)
    rec["beams"] = np.clip(mm, 0, 0xFFFF).reshape(nf, per)
    return rec.tobytes()


def encode_rab_all(ids: np.ndarray, ranges_m: np.ndarray, bearings_rad: np.ndarray, counts: np.ndarray,
                   anonymous: bool = False) -> tuple[bytes, np.ndarray]:
    """``encode_rab`` for every robot at once. ids, ranges_m, bearings_rad (K,): all readings,
    robot by robot; counts (N,): readings of each robot. Returns one byte string and (N + 1,)
    int64 offsets: robot i's frames are ``data[off[i]:off[i + 1]]``, byte for byte ``encode_rab``'s
    (written in C, hostsim/_kernels.c; a test compares the two)."""
    counts = np.ascontiguousarray(counts, dtype=np.int64)
    if counts.size and counts.max() > 255:
        raise ValueError("a range-and-bearing set holds at most 255 readings")
    k = len(ids)
    data = encode_rab_frames(np.ascontiguousarray(ids, dtype=np.int64), np.ascontiguousarray(ranges_m, dtype=np.float64),
                             np.ascontiguousarray(bearings_rad, dtype=np.float64), counts, k, len(counts),
                             m.ANONYMOUS_ID if anonymous else -1, m.RabReading.CAN_ID, m.RANGE_SCALE, m.BEARING_SCALE)
    off = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(np.maximum(counts, 1) * RAB_DTYPE.itemsize, out=off[1:])
    return data, off


def encode_proximity_all(ranges_m: np.ndarray) -> tuple[bytes, int]:
    """``encode_proximity`` for every robot: ranges_m (N, K). Returns one byte string and the
    length of each robot's part (robot i's frames are ``data[i * size:(i + 1) * size]``)."""
    n, k = ranges_m.shape
    per = m.PROXIMITY_BEAMS_PER_FRAME
    nf = -(-k // per)
    rec = np.zeros((n, nf), PROX_DTYPE)
    rec["can_id"] = m.PROXIMITY_BASE_ID + np.arange(nf)
    rec["dlc"] = 2 * per
    mm = np.zeros((n, nf * per))
    mm[:, :k] = np.rint(ranges_m * 1000.0)
    rec["beams"] = np.clip(mm, 0, 0xFFFF).reshape(n, nf, per)
    return rec.tobytes(), nf * PROX_DTYPE.itemsize


# encode_status_frames (hostsim/_kernels.c): one robot's motor-controller frames, as the bundle
# carries them, per wheel ENCODER_COUNT, ENCODER_ESTIMATES and (when due) HEARTBEAT, each with its
# 3-byte header; the part's length in bytes with and without the heartbeat, and the frames' ids.
_STATUS_SIZE = {hb: len(m.WHEEL_NODES) * sum(3 + cls.FMT.size for cls in
                                              (m.EncoderCount, m.EncoderEstimates) + ((m.Heartbeat,) if hb else ()))
                for hb in (False, True)}
_STATUS_IDS = tuple(m.odrive_id(node, cls.CMD) for node in m.WHEEL_NODES
                    for cls in (m.EncoderCount, m.EncoderEstimates, m.Heartbeat))


class MotorBoard:
    """The two wheel controllers of every robot, on top of ``hostsim.motors.WheelMotors``."""

    def __init__(self, motors) -> None:
        self.motors = motors
        self.cpr = motors.spec.encoder_cpr
        self.control_mode = np.full(motors.setpoint_rad_s.shape, m.CONTROL_MODE_VELOCITY)
        self.dead = np.zeros(motors.setpoint_rad_s.shape, dtype=bool)   # fault: controller silent, unpowered
        self.last_heartbeat_s = -math.inf
        self.rejected = 0      # requests the controller refused (closed loop while in error, bad mode)

    def status_bundles(self, heartbeat: bool, counts: np.ndarray | None = None) -> list[bytes]:
        """Every robot's motor-controller frames this tick: encoder counts and estimates (position
        from the reported count, so faults apply to both; cyclic, every tick) and, every HEARTBEAT_PERIOD_S, the heartbeat with axis state and error. A dead
        controller sends nothing."""
        counts = (self.motors.encoder_counts() if counts is None else counts).tolist()
        vel_rev_s = (self.motors.velocity_rad_s / TWO_PI).tolist()
        dead = self.dead.tolist() if self.dead.any() else None
        errors = self.motors.axis_error.tolist()
        states = self.motors.axis_state.tolist()
        out = []
        for i, row in enumerate(counts):
            frames = []
            for w, node in enumerate(m.WHEEL_NODES):
                if dead is not None and dead[i][w]:
                    continue
                frames.append(m.encode(m.EncoderCount(row[w], row[w] % self.cpr), node))
                frames.append(m.encode(m.EncoderEstimates(row[w] / self.cpr, vel_rev_s[i][w]), node))
                if heartbeat:
                    frames.append(m.encode(m.Heartbeat(errors[i][w], states[i][w], 0, 0), node))
            out.append(pack(frames))
        return out

    def status_all(self, heartbeat: bool, counts: np.ndarray | None = None) -> tuple[bytes, int] | None:
        """``status_bundles`` for every robot as one byte string and the length of each robot's
        part, byte for byte the same (written in C, hostsim/_kernels.c ``encode_status_frames``;
        a test compares them); None when a controller is dead (it sends
        nothing, so the parts differ in length: use ``status_bundles``)."""
        if self.dead.any():
            return None
        counts = self.motors.encoder_counts() if counts is None else counts
        mot = self.motors
        data = encode_status_frames(np.ascontiguousarray(counts, dtype=np.int64), mot.velocity_rad_s / TWO_PI,
                                    np.ascontiguousarray(mot.axis_error, dtype=np.int64),
                                    np.ascontiguousarray(mot.axis_state, dtype=np.int64), len(counts), int(self.cpr),
                                    bool(heartbeat), _STATUS_IDS)
        return data, _STATUS_SIZE[bool(heartbeat)]

    def set_input_vel(self, i: int, node: int, input_vel_rev_s: float, t_s: float) -> None:
        """A Set_Input_Vel frame's velocity field (``apply``'s): a dead controller hears nothing
        and idles; outside velocity control or not finite, refused. The simulator's fast path
        (hostsim/_kernels.c ``apply_plain``) applies the same rules to a live controller in C;
        tests/test_sim.py holds the two to the same effects."""
        w = node - m.ODRIVE_NODE_LEFT
        if self.dead[i, w]:
            self.motors.set_axis_state(i, w, m.AXIS_STATE_IDLE, t_s)     # unpowered: it hears nothing
        elif self.control_mode[i, w] != m.CONTROL_MODE_VELOCITY or not math.isfinite(input_vel_rev_s):
            self.rejected += 1
        else:
            self.motors.set_velocity(i, w, input_vel_rev_s * TWO_PI, t_s)

    def apply(self, i: int, node: int, msg: m.Message, t_s: float) -> None:
        if isinstance(msg, m.SetInputVel):
            self.set_input_vel(i, node, msg.input_vel_rev_s, t_s)
            return
        w = node - m.ODRIVE_NODE_LEFT
        mot = self.motors
        if self.dead[i, w]:
            mot.set_axis_state(i, w, m.AXIS_STATE_IDLE, t_s)     # unpowered: it hears nothing
            return
        if isinstance(msg, m.SetAxisState):
            if msg.axis_state not in (m.AXIS_STATE_IDLE, m.AXIS_STATE_CLOSED_LOOP) or \
                    not mot.set_axis_state(i, w, msg.axis_state, t_s):
                self.rejected += 1
        elif isinstance(msg, m.ClearErrors):
            mot.clear_errors(i, w)
        elif isinstance(msg, m.SetControllerMode):
            self.control_mode[i, w] = msg.control_mode
        else:
            self.rejected += 1     # a frame a controller only sends, never receives


def decode_tx(payload: bytes) -> tuple[list[tuple[int, m.Message]], int]:
    """Decode a robot's tx bundle into (node, message) pairs; returns them and the count of
    malformed frames dropped (a wholly corrupt bundle counts as one)."""
    try:
        frames = unpack(payload)
    except m.MalformedFrame:
        return [], 1
    out, bad = [], 0
    for can_id, data in frames:
        try:
            out.append(m.decode(can_id, data))
        except m.MalformedFrame:
            bad += 1
    return out, bad
