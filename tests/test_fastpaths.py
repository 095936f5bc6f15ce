"""The firmware's fast paths against the straightforward code they replace: the bundle codec, the
runtime's frame dispatch (decode + driver ``ingest``), the radio reassembler and fragmenter, the
outgoing set-points. Each reference below is the code as it was before the fast path; on random
(and malformed) input both must give the same frames, the same driver state, the same counts and
the same exceptions."""
from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import given, settings, strategies as st

from bus import frames
from bus import messages as m
from firmware_py.app import App, Command, Geometry
from firmware_py.drivers import RadioDriver, WheelDriver
from firmware_py.runtime import Runtime


# ------------------------------------------------------------------------------ references
def ref_pack(fr):
    out = bytearray()
    for can_id, data in fr:
        if not 0 <= can_id <= 0x7FF or len(data) > m.MAX_DLC:
            raise ValueError(f"not a classic CAN frame: id 0x{can_id:X}, {len(data)} bytes")
        out += struct.pack("<HB", can_id, len(data))
        out += data
    return bytes(out)


def ref_unpack(payload):
    out = []
    view = memoryview(payload)
    pos, end = 0, len(payload)
    while pos < end:
        if end - pos < 3:
            raise m.MalformedFrame("truncated")
        can_id, dlc = struct.unpack_from("<HB", view, pos)
        pos += 3
        if dlc > m.MAX_DLC or can_id > 0x7FF or pos + dlc > end:
            raise m.MalformedFrame("bad header")
        out.append((can_id, bytes(view[pos:pos + dlc])))
        pos += dlc
    return out


class RefReassembler:
    def __init__(self):
        self._parts = {}
        self.incomplete = 0

    def feed(self, key, frag, data):
        seq, index, count = m.radio_unfrag(frag)
        if index >= count:                  # a fragment past its count: malformed, dropped
            raise m.MalformedFrame(frag)
        if count == 1:
            return bytes(data)
        cur = self._parts.get(key)
        if cur is None or cur[0] != seq or cur[1] != count:
            if cur is not None:
                self.incomplete += 1
            cur = (seq, count, [None] * count)
            self._parts[key] = cur
        cur[2][index] = bytes(data)
        if all(p is not None for p in cur[2]):
            del self._parts[key]
            return b"".join(cur[2])
        return None


def ref_ingest_frames(rt, fr):
    """Runtime.ingest_frames before the dispatch table: decode, then the driver's ingest."""
    for can_id, data in fr:
        try:
            node, msg = m.decode(can_id, data)
        except m.MalformedFrame:
            rt.malformed += 1
            continue
        if isinstance(msg, m.ClockTick):
            rt.clock.ingest(msg)
        elif isinstance(msg, m.RabReading):
            rt.rab.ingest(msg)
        elif isinstance(msg, m.Proximity):
            rt.prox.ingest(node, msg)
        elif isinstance(msg, m.RadioRx):
            try:
                rt.radio.ingest(msg)
            except m.MalformedFrame:
                rt.malformed += 1
        elif isinstance(msg, (m.PoseXY, m.PoseTheta)):
            rt.pose.ingest(msg)
        elif isinstance(msg, m.GoalReading):
            rt.goal.ingest(msg)
        elif node in m.WHEEL_NODES:
            rt.wheels[node - m.ODRIVE_NODE_LEFT].ingest(msg)
        else:
            rt.malformed += 1


def ref_radio_send(drv, out, payload):
    if payload is None:
        return
    if len(payload) > m.MAX_RADIO_PAYLOAD:
        drv.oversize += 1
        return
    for frag, part in m.fragments(payload, m.RADIO_TX_CHUNK, drv._seq):
        out.add(m.RadioTx(part, frag))
    drv._seq = (drv._seq + 1) & 3
    drv.sent += 1


# ------------------------------------------------------------------------------ the codec
frame_st = st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8))


@settings(max_examples=300, deadline=None)
@given(st.lists(frame_st, max_size=60))
def test_pack_and_unpack_equal_the_reference(fr):
    assert frames.pack(fr) == ref_pack(fr)
    blob = ref_pack(fr)
    for payload in (blob, bytearray(blob), memoryview(blob)):
        got = frames.unpack(payload)
        assert got == fr and all(type(d) is bytes for _, d in got)


def outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except Exception as exc:  # noqa: BLE001 - the type is what is compared
        return "raises", type(exc)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=80))
def test_unpack_of_garbage_equals_the_reference(blob):
    assert outcome(frames.unpack, blob) == outcome(ref_unpack, blob)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(frame_st, max_size=20), min_size=1, max_size=6), st.data())
def test_unpack_from_remembered_layouts_equals_the_reference(bundles, data):
    """unpack remembers a layout per payload length: bundles of one length with other layouts
    (a byte moved from one frame to the next), corrupted ones (a byte changed: an id over 11
    bits, a dlc), in any order and twice over, still give exactly what the walk gives."""
    frames._LAYOUTS.clear()
    blobs = []
    for fr in bundles:
        blob = ref_pack(fr)
        blobs.append(blob)
        if len(fr) >= 2 and fr[0][1] and len(fr[1][1]) < 8:
            (i0, d0), (i1, d1) = fr[0], fr[1]
            blobs.append(ref_pack([(i0, d0[:-1]), (i1, d0[-1:] + d1)] + fr[2:]))
        if blob:
            k = data.draw(st.integers(0, len(blob) - 1))
            blobs.append(blob[:k] + bytes([data.draw(st.integers(0, 255))]) + blob[k + 1:])
    order = data.draw(st.permutations(blobs))
    for blob in order + order:
        got = outcome(frames.unpack, blob)
        assert got == outcome(ref_unpack, blob)
        assert got[0] == "raises" or all(type(d) is bytes for _, d in got[1])


def test_unpack_layouts_stay_bounded():
    frames._LAYOUTS.clear()
    for k in range(1, 400):
        blob = ref_pack([(0x100, bytes(8))] * (k // 8) + [(0x181, bytes(k % 8))])
        assert frames.unpack(blob) == ref_unpack(blob)
    assert 0 < len(frames._LAYOUTS) <= frames._LAYOUTS_MAX


@pytest.mark.parametrize("bad", [[(0x800, b"")], [(-1, b"")], [(0x100, bytes(9))]])
def test_pack_rejects_what_the_reference_rejects(bad):
    with pytest.raises(ValueError):
        ref_pack(bad)
    with pytest.raises(ValueError):
        frames.pack(bad)


# ------------------------------------------------------------------------- radio fragments
fragment_st = st.tuples(st.integers(0, 3), st.integers(0, 255), st.binary(max_size=7))


@settings(max_examples=300, deadline=None)
@given(st.lists(fragment_st, max_size=40))
def test_reassembler_equals_the_reference(feeds):
    fast, ref = m.Reassembler(), RefReassembler()
    for key, frag, data in feeds:
        a, b = outcome(fast.feed, key, frag, data), outcome(ref.feed, key, frag, data)
        assert a == b
        assert fast._parts == ref._parts and fast.incomplete == ref.incomplete


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.none(), st.binary(max_size=45)), max_size=12))
def test_radio_send_equals_the_reference(payloads):
    fast, ref = RadioDriver(), RadioDriver()
    out_fast, out_ref = frames.BundleWriter(), frames.BundleWriter()
    for p in payloads:
        fast.send(out_fast, p)
        ref_radio_send(ref, out_ref, p)
    assert out_fast.frames == out_ref.frames
    assert (fast.sent, fast.oversize, fast._seq) == (ref.sent, ref.oversize, ref._seq)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=False, width=32), st.floats(-5, 5)),
                max_size=8), st.integers(0, 10))
def test_wheel_command_equals_the_catalogue(cmds, state):
    for node in m.WHEEL_NODES:
        fast, ref = WheelDriver(node, 2048), WheelDriver(node, 2048)
        fast.axis_state = ref.axis_state = state
        out_fast, out_ref = frames.BundleWriter(), frames.BundleWriter()
        for vel, t in cmds:
            fast.command(out_fast, vel, t)
            # the reference: the same arming logic, then out.add(SetInputVel(...)) (as before)
            if ref.axis_state != m.AXIS_STATE_CLOSED_LOOP and t - ref.last_arm_s >= 0.5:
                if ref.axis_error:
                    out_ref.add(m.ClearErrors(), node)
                out_ref.add(m.SetControllerMode(m.CONTROL_MODE_VELOCITY, m.INPUT_MODE_PASSTHROUGH), node)
                out_ref.add(m.SetAxisState(m.AXIS_STATE_CLOSED_LOOP), node)
                if ref.last_arm_s > -math.inf:
                    ref.rearms += 1
                ref.last_arm_s = t
            out_ref.add(m.SetInputVel(vel / (2.0 * math.pi), 0.0), node)
        assert [(i, d) for i, d in out_fast.frames] == out_ref.frames
        assert fast.rearms == ref.rearms


# ------------------------------------------------------------------ the runtime's dispatch
class Echo(App):
    name = "test-echo"
    TELEMETRY = ("a", "b")

    def step(self, obs):
        return Command(0.05, -0.2, b"x" * (obs.tick % 20))

    def telemetry(self):
        return (1.5, float("nan"))


class _NoLink:
    malformed = 0

    def wake(self):
        pass


def runtime(beams=8):
    g = Geometry()
    return Runtime(0, _NoLink(), Echo(0, 2, {}, g, random.Random(1)), g, proximity_beams=beams)


def snapshot(rt):
    r = rt.radio._rx
    return repr((rt.malformed, rt.clock.tick, rt.clock.t_s, rt.clock.fresh,
                 [(w.count, w._prev_count, w._have_count, w.axis_state, w.axis_error) for w in rt.wheels],
                 [(n.id, n.range_m, n.bearing_rad) for n in rt.rab.neighbours], rt.rab._expect, rt.rab.incomplete,
                 rt.prox.ranges_m, rt.radio.inbox, rt.radio.received, r._parts, r.incomplete,
                 rt.pose.pose, rt.pose._xy, rt.goal.goals, rt.goal._next))


SIZES = {m.ClockTick.CAN_ID: 8, m.RabReading.CAN_ID: 8, m.RadioRx.CAN_ID: 5, m.PoseXY.CAN_ID: 8,
         m.PoseTheta.CAN_ID: 8, m.GoalReading.CAN_ID: 8, m.TickDone.CAN_ID: 8, m.RunControl.CAN_ID: 1,
         m.FwHello.CAN_ID: 3, m.Telemetry.CAN_ID: 8, m.RadioTx.CAN_ID: 4}
SIZES.update({m.PROXIMITY_BASE_ID + k: 8 for k in range(m.PROXIMITY_MAX_FRAMES)})
for _node in (0, 1, 2, 3):
    for _cmd, _cls in m.MOTOR_MESSAGES.items():
        SIZES[m.odrive_id(_node, _cmd)] = _cls.FMT.size


_MOTOR_IDS = [m.odrive_id(n, c) for n in m.WHEEL_NODES for c in m.MOTOR_MESSAGES]
_PROX_IDS = [m.PROXIMITY_BASE_ID + k for k in range(m.PROXIMITY_MAX_FRAMES)]
id_st = st.one_of(                                   # weighted toward what the firmware handles
    st.just(m.RabReading.CAN_ID), st.just(m.RabReading.CAN_ID), st.just(m.RabReading.CAN_ID),
    st.just(m.RadioRx.CAN_ID), st.just(m.RadioRx.CAN_ID), st.sampled_from(_MOTOR_IDS), st.sampled_from(_MOTOR_IDS),
    st.sampled_from(_PROX_IDS), st.sampled_from([m.PoseXY.CAN_ID, m.PoseTheta.CAN_ID, m.GoalReading.CAN_ID]),
    st.just(m.ClockTick.CAN_ID), st.sampled_from(sorted(SIZES)), st.integers(0, 0x7FF))


@st.composite
def frame_of(draw):
    can_id = draw(id_st)
    size = SIZES.get(can_id, draw(st.integers(0, 8)))
    if draw(st.integers(0, 4)) == 0:                 # now and then a wrong length
        size = draw(st.integers(0, 8))
    data = bytearray(draw(st.binary(min_size=size, max_size=size)))
    if can_id in (m.RabReading.CAN_ID, m.GoalReading.CAN_ID) and len(data) == 8:
        off = 6 if can_id == m.RabReading.CAN_ID else 4
        data[off] = draw(st.integers(0, 4))          # index and count small: reading sets open and close
        data[off + 1] = draw(st.integers(0, 4))
    if can_id == m.RadioRx.CAN_ID and len(data) >= 3:
        data[0], data[1] = draw(st.integers(0, 3)), draw(st.sampled_from([0, 0, 0, 1, 255]))
        if draw(st.booleans()):                      # mostly well-formed fragment bytes
            count = draw(st.integers(1, 4))
            data[2] = draw(st.integers(0, 3)) << 6 | draw(st.integers(0, count - 1)) << 3 | (count - 1)
    return can_id, bytes(data)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(frame_of(), max_size=30), min_size=1, max_size=4), st.sampled_from([4, 8, 10, 16]))
def test_ingest_frames_equals_decode_then_driver_ingest(batches, beams):
    fast, ref = runtime(beams), runtime(beams)
    for fr in batches:
        a = outcome(fast.ingest_frames, fr)
        b = outcome(ref_ingest_frames, ref, fr)
        assert a == b
        assert snapshot(fast) == snapshot(ref)


def test_malformed_frames_are_counted_and_dropped():
    rt = runtime()
    bad = [(m.ClockTick.CAN_ID, bytes(7)), (m.RabReading.CAN_ID, bytes(9)[:7]), (m.RadioRx.CAN_ID, b"\x01"),
           (0x7F0, b"\x00"), (m.TickDone.CAN_ID, bytes(8)), (m.odrive_id(1, 0x018), b"\x00\x00"),
           (m.odrive_id(3, 0x00A), bytes(8)), (m.odrive_id(1, 0x007), bytes(3))]
    rt.ingest_frames(bad)
    assert rt.malformed == len(bad) and not rt.clock.fresh and rt.rab.neighbours == []
    rt.ingest_frames([(m.odrive_id(2, 0x018), b""), (m.odrive_id(1, 0x018), b"\x01"),     # valid, ignored
                      (m.odrive_id(2, 0x007), bytes(4)), (m.odrive_id(1, 0x00D), bytes(8))])
    assert rt.malformed == len(bad)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 + 5), st.integers(0, 70000))
def test_step_answer_equals_the_catalogue(tick, overruns):
    rt = runtime()
    rt.overruns = overruns
    got = rt.step(tick, 0.1 * (tick % 1000))
    assert got[-1] == m.encode(m.TickDone(tick & 0xFFFFFFFF, min(overruns, 0xFFFF), 0))
    tel = [f for f in got if f[0] == m.Telemetry.CAN_ID]
    assert [d[:4] for _, d in tel] == [m.encode(m.Telemetry(k, 2, 0, 0.0))[1][:4] for k in range(2)]
    assert tel[0] == m.encode(m.Telemetry(0, 2, 0, 1.5))
