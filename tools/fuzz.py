"""Fuzzing: generated inputs thrown at everything that parses bytes or text from outside.

  python -m tools.fuzz [--target T ...] [--n 100000] [--seed S] [--json]

Each target is a seeded, bounded loop: a generator builds an input (well-formed most of the
time, so that the parser gets past its first check, then mutated at the byte or value level:
bit flips, truncation, duplication, splices, out-of-range fields, wrong types) and hands it to
the product's own entry point. An input the product rejects in its documented way (a counter it
keeps, e.g. a ``malformed`` count, or its rejection error, e.g. ScenarioError) is counted as
rejected; any other exception is a bug and is reported with the input that raised it (the run
stops at the first one: ``--keep-going`` collects them all).

Targets (``--target``; default all):

  fw-bundle    the firmware's ``Runtime.ingest`` (bundle unpacking, the drivers' fast paths,
               radio reassembly), then a control step; checked against ``messages.decode``
  host-tx      the host's ``Simulation.apply`` of a robot's tx bundle (bundle unpacking,
               ``messages.decode``, the radio module's reassembly), then sense/advance
  hub-text     the CAN hub's connection parser (socketcand text mode and the switch to shoal's
               binary mode) fed streams in random chunks; ``parse_send`` directly
  hub-binary   ``can_wire.unpack_tx`` / ``unpack_rx`` (both ends' record parsers), the hub's
               binary-mode stream and the shoal python-can interface's reader
  hub-socket   a real hub on a real TCP socket: a short stream per connection, then the hub must
               still answer a good client (slow: a few hundred inputs a second)
  scenario     ``validate_scenario`` of random TOML trees (built-in scenarios mutated) and
               ``load_scenario`` of random TOML text
  set          ``parse_set`` and ``load_scenario`` with random ``--set`` overrides

Bugs it found (fixed in the product, docs/reliability.md): see the ``## Fuzzing`` section.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import socket
import struct
import sys
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from typing import Callable

from bus import can_wire
from bus import frames as bundles
from bus import messages as m
from bus.robot_link import NullLink as _NullLink   # a runtime driven directly (tests use the name)

# ------------------------------------------------------------------------------ generic mutators

_INTERESTING_U8 = (0, 1, 2, 7, 8, 9, 0x3F, 0x40, 0x7F, 0x80, 0xC0, 0xFE, 0xFF)


def mutate_bytes(rng: random.Random, data: bytes, max_len: int = 4096) -> bytes:
    """A few byte-level mutations of ``data`` (AFL's havoc, in small)."""
    b = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 3, 5))):
        op = rng.randrange(9)
        if op == 0 and b:                                   # flip a bit
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:                                 # an interesting byte
            b[rng.randrange(len(b))] = rng.choice(_INTERESTING_U8)
        elif op == 2 and b:                                 # a random byte
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 3 and b:                                 # truncate
            del b[rng.randrange(len(b)):]
        elif op == 4 and b:                                 # delete a run
            i = rng.randrange(len(b))
            del b[i:i + rng.randint(1, 8)]
        elif op == 5:                                       # insert random bytes
            i = rng.randint(0, len(b))
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 6 and b:                                 # duplicate a run
            i = rng.randrange(len(b))
            j = min(len(b), i + rng.randint(1, 16))
            b[i:i] = b[i:j]
        elif op == 7 and len(b) >= 2:                       # swap two bytes
            i, j = rng.randrange(len(b)), rng.randrange(len(b))
            b[i], b[j] = b[j], b[i]
        elif op == 8 and b:                                 # an extreme u16/u32 in place
            i = rng.randrange(len(b))
            w = rng.choice((b"\xff\xff", b"\x00\x00", b"\xff\xff\xff\xff", b"\x00\x00\x80\x7f",
                            b"\x00\x00\xc0\x7f", b"\xff\xff\x7f\x7f"))   # (+inf, nan, max f32)
            b[i:i + len(w)] = w
    return bytes(b[:max_len])


def _rand_data(rng: random.Random, n: int | None = None) -> bytes:
    n = rng.randint(0, m.MAX_DLC) if n is None else n
    return bytes(rng.randrange(256) for _ in range(n))


# ------------------------------------------------------------------------------ frames a robot gets

_RX_IDS = ([m.ClockTick.CAN_ID, m.RabReading.CAN_ID, m.RadioRx.CAN_ID, m.PoseXY.CAN_ID,
            m.PoseTheta.CAN_ID, m.GoalReading.CAN_ID]
           + [m.PROXIMITY_BASE_ID + k for k in range(m.PROXIMITY_MAX_FRAMES)]
           + [m.odrive_id(node, cmd) for node in m.WHEEL_NODES for cmd in m.MOTOR_MESSAGES])
_ALL_IDS = sorted(set(_RX_IDS) | set(m.OWN_MESSAGES))
_F32 = (0.0, -0.0, 1.5, -3.25, 1e30, -1e30, 3.4e38, float("inf"), float("-inf"), float("nan"), 1e-40)


def _radio_rx_frames(rng: random.Random) -> list[tuple[int, bytes]]:
    """RADIO_RX fragments of one message (sometimes with a bad fragment byte)."""
    src = rng.choice((0, 1, 2, 3, 0xFFFF, rng.randrange(65536)))
    payload = _rand_data(rng, rng.randint(0, m.MAX_RADIO_PAYLOAD))
    seq = rng.randrange(4)
    frags = m.fragments(payload, m.RADIO_RX_CHUNK, seq)
    if rng.random() < 0.3:
        rng.shuffle(frags)
    if rng.random() < 0.3 and len(frags) > 1:
        del frags[rng.randrange(len(frags))]
    out = []
    for frag, part in frags:
        if rng.random() < 0.15:
            frag = rng.randrange(256)                       # any fragment byte, e.g. index >= count
        out.append((m.RadioRx.CAN_ID, struct.pack("<HB", src, frag) + part))
    return out


def _fw_frame(rng: random.Random) -> list[tuple[int, bytes]]:
    """One well-formed-ish frame (or a few) a robot's bus could carry."""
    kind = rng.randrange(10)
    if kind == 0:
        return [(m.ClockTick.CAN_ID, m.ClockTick.FMT.pack(rng.randrange(1 << 32), rng.randrange(1 << 32)))]
    if kind == 1:                                           # a RAB reading set
        count = rng.randint(0, 6)
        out = []
        for k in range(max(count, 1)):
            idx = k if rng.random() < 0.9 else rng.randrange(256)
            out.append((m.RabReading.CAN_ID, m.RabReading.FMT.pack(
                rng.choice((0, 1, 2, m.ANONYMOUS_ID, rng.randrange(65536))), rng.randrange(65536),
                rng.randint(-32768, 32767), idx, count if rng.random() < 0.9 else rng.randrange(256))))
        return out
    if kind == 2:
        return _radio_rx_frames(rng)
    if kind == 3:
        return [(m.PoseXY.CAN_ID, m.PoseXY.FMT.pack(rng.choice(_F32), rng.choice(_F32))),
                (m.PoseTheta.CAN_ID, m.PoseTheta.FMT.pack(rng.choice(_F32), rng.randrange(1 << 32)))]
    if kind == 4:
        count = rng.randint(0, 4)
        return [(m.GoalReading.CAN_ID, m.GoalReading.FMT.pack(rng.randrange(65536), rng.randint(-32768, 32767),
                                                              k, count, rng.randrange(65536)))
                for k in range(max(count, 1))]
    if kind == 5:
        k = rng.randrange(m.PROXIMITY_MAX_FRAMES)
        return [(m.PROXIMITY_BASE_ID + k, m.Proximity.FMT.pack(*(rng.randrange(65536) for _ in range(4))))]
    if kind == 6:
        node = rng.choice(m.WHEEL_NODES)
        return [(m.odrive_id(node, m.EncoderCount.CMD),
                 m.EncoderCount.FMT.pack(rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1))),
                (m.odrive_id(node, m.Heartbeat.CMD),
                 m.Heartbeat.FMT.pack(rng.randrange(1 << 32), rng.randrange(256), rng.randrange(256), rng.randrange(256)))]
    if kind == 7:                                           # any known id, any length
        return [(rng.choice(_ALL_IDS), _rand_data(rng))]
    if kind == 8:                                           # any 11-bit id
        return [(rng.randrange(0x800), _rand_data(rng))]
    return [(m.RunControl.CAN_ID, _rand_data(rng, rng.choice((1, 1, 0, 2))))]


def fw_bundle_input(rng: random.Random) -> bytes:
    frames: list[tuple[int, bytes]] = []
    for _ in range(rng.randint(0, 12)):
        frames += _fw_frame(rng)
    if rng.random() < 0.7:
        frames.append((m.ClockTick.CAN_ID, m.ClockTick.FMT.pack(rng.randrange(1000), rng.randrange(100000))))
    payload = bundles.pack(frames[:200])
    return mutate_bytes(rng, payload) if rng.random() < 0.5 else payload


# ------------------------------------------------------------------------------ targets

@dataclass
class Outcome:
    """What a target did with its inputs."""
    target: str
    inputs: int = 0
    rejected: int = 0                  # inputs (or parts of them) the product rejected, as it counts them
    counters: dict = field(default_factory=dict)
    bugs: list = field(default_factory=list)     # (exception text, input repr)
    seconds: float = 0.0


def _walk_reference(payload: bytes):
    """bus.frames' frame-by-frame walk: the fast path must give the same frames or reject."""
    try:
        return bundles._walk(payload)
    except m.MalformedFrame:
        return None


def target_fw_bundle(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from firmware_py.app import App, Command, Geometry
    from firmware_py.runtime import Runtime

    class Echo(App):
        """An app that reads everything the drivers decoded and answers with a radio payload."""
        name = "fuzz-echo"

        def step(self, obs):
            s = sum(nb.range_m + nb.bearing_rad + nb.id for nb in obs.neighbours)
            s += sum(obs.proximity_m) + sum(len(p) for _, p in obs.radio) + sum(g[0] for g in obs.goals)
            return Command(v_mps=s % 1.0, omega_rad_s=0.1, radio=bytes(obs.radio[-1][1]) if obs.radio else None)

    geometry = Geometry()
    rt = Runtime(0, _NullLink(), Echo(0, 4, {}, geometry, random.Random(0)), geometry, proximity_beams=rng.choice((0, 5, 8, 13)))
    malformed = incomplete = 0
    for k in range(n):
        payload = fw_bundle_input(rng)
        out.inputs += 1
        before = rt.malformed
        try:
            ref = _walk_reference(payload)
            try:
                got = bundles.unpack(payload)
            except m.MalformedFrame:
                got = None
            if got != ref:
                raise AssertionError(f"frames.unpack's fast path gives {got!r}, the walk {ref!r}")
            rt.ingest(payload)
            if rt.clock.fresh:
                rt.clock.fresh = False
                rt.step(rt.clock.tick, rt.clock.t_s)
        except Exception as exc:  # noqa: BLE001 - a fuzzer's catch-all: this is what it looks for
            _bug(out, exc, payload, keep_going)
        if rt.malformed != before:
            out.rejected += 1
        if k % 5000 == 4999:       # a fresh runtime now and then: states from the start again
            malformed, incomplete = malformed + rt.malformed, incomplete + rt.radio._rx.incomplete
            rt = Runtime(0, _NullLink(), Echo(0, 4, {}, geometry, random.Random(k)), geometry,
                         proximity_beams=rng.choice((0, 5, 8, 13)))
    out.counters.update(malformed_frames=malformed + rt.malformed,
                        radio_incomplete=incomplete + rt.radio._rx.incomplete)


def _tx_frame(rng: random.Random) -> list[tuple[int, bytes]]:
    """Frames a robot sends: set-points, arming, radio fragments, telemetry, TICK_DONE."""
    kind = rng.randrange(7)
    node = rng.choice(m.WHEEL_NODES + (0, 3, 31))
    if kind == 0:
        return [(m.odrive_id(node, m.SetInputVel.CMD), m.SetInputVel.FMT.pack(rng.choice(_F32), rng.choice(_F32)))]
    if kind == 1:
        cls = rng.choice(list(m.MOTOR_MESSAGES.values()))
        return [(m.odrive_id(node, cls.CMD), _rand_data(rng, cls.FMT.size if rng.random() < 0.8 else None))]
    if kind == 2:                                           # a radio broadcast, fragmented
        payload = _rand_data(rng, rng.randint(0, 60))
        seq = rng.randrange(4)
        chunk = m.RADIO_TX_CHUNK
        parts = [payload[i:i + chunk] for i in range(0, len(payload), chunk)] or [b""]
        out = []
        for k, part in enumerate(parts[:8]):
            frag = m.radio_frag(seq, k, min(len(parts), 8))
            if rng.random() < 0.15:
                frag = rng.randrange(256)
            out.append((m.RadioTx.CAN_ID, bytes((frag,)) + part))
        return out
    if kind == 3:
        return [(m.Telemetry.CAN_ID, _rand_data(rng, m.Telemetry.FMT.size if rng.random() < 0.8 else None))]
    if kind == 4:
        return [(rng.choice(_ALL_IDS), _rand_data(rng))]
    if kind == 5:
        return [(m.FwHello.CAN_ID, _rand_data(rng))]
    return [(m.TickDone.CAN_ID, m.TickDone.FMT.pack(rng.randrange(4), rng.randrange(65536), rng.randrange(65536)))]


def target_host_tx(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.launcher import build_simulator
    from tools.scenario import load_scenario
    sc = load_scenario("polygon", ["run.robots=4", "sensors.pose.enabled=true"])
    sim = build_simulator(sc)
    sim.set_telemetry(2)
    tick = malformed = stale = 0
    for k in range(n):
        frames: list[tuple[int, bytes]] = []
        for _ in range(rng.randint(0, 8)):
            frames += _tx_frame(rng)
        if rng.random() < 0.8:
            frames.append((m.TickDone.CAN_ID, m.TickDone.FMT.pack(tick, 0, 0)))
        payload = bundles.pack(frames[:200])
        if rng.random() < 0.5:
            payload = mutate_bytes(rng, payload)
        out.inputs += 1
        before = sim.counters.malformed
        try:
            sim.apply(rng.randrange(sim.n), payload, expect_tick=tick if rng.random() < 0.5 else None)
            if k % 4 == 3:
                sim.sense(tick)
                sim.advance(0.1)
                tick += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, payload, keep_going)
        if sim.counters.malformed != before:
            out.rejected += 1
        if k % 2000 == 1999 or k == n - 1:      # the robots drive off or wedge; start over
            malformed, stale = malformed + sim.counters.malformed, stale + sim.counters.stale
            sim = build_simulator(sc)
            sim.set_telemetry(2)
    out.counters.update(malformed_frames=malformed, stale_bundles=stale)


# ------------------------------------------------------------------------------ the CAN hub

class _FakeTransport:
    """What the hub's protocol writes to, without a socket (a peer port of its own: the hub names
    a connection by its peer and keeps departed ones' statistics)."""
    _ports = iter(range(1, 1 << 62))

    def __init__(self) -> None:
        self.written = 0
        self.closed = False
        self.port = next(self._ports)

    def write(self, data: bytes) -> None:
        self.written += len(data)

    def get_extra_info(self, name, default=None):
        return ("fuzz", self.port) if name == "peername" else default

    def close(self) -> None:
        self.closed = True

    def is_closing(self) -> bool:
        return self.closed


_WORDS = (b"open", b"rawmode", b"binmode", b"send", b"echo", b"hi", b"ok", b"frame", b"error",
          b"robot0", b"nosuch", b"123", b"7FF", b"800", b"1FFFFFFF", b"20000000", b"0", b"8", b"9",
          b"ff", b"FF", b"g", b"-1", b"", b"00000123")


def _text_message(rng: random.Random) -> bytes:
    r = rng.random()
    if r < 0.4:
        can_id = rng.randrange(0x800)
        data = _rand_data(rng)
        return can_wire.format_send(can_id, data, ext=rng.random() < 0.2)
    if r < 0.8:
        words = [rng.choice(_WORDS) for _ in range(rng.randint(0, 12))]
        return b"< " + b" ".join(words) + b" >"
    return bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))


def hub_stream(rng: random.Random, binary: bool | None = None) -> bytes:
    """A client's byte stream: the handshake, then text or binary traffic, mutated."""
    parts = [b"< open robot0 >" if rng.random() < 0.9 else b"< open " + rng.choice(_WORDS) + b" >"]
    binary = rng.random() < 0.4 if binary is None else binary
    parts.append(b"< binmode >" if binary else b"< rawmode >")
    if binary:
        recs = []
        for _ in range(rng.randint(0, 20)):
            ext = rng.random() < 0.2
            can_id = rng.randrange(0x20000000 if ext else 0x800)
            recs.append(can_wire.pack_tx(can_id, _rand_data(rng), ext))
        body = b"".join(recs)
        parts.append(mutate_bytes(rng, body, 8192) if rng.random() < 0.6 else body)
    else:
        parts += [_text_message(rng) for _ in range(rng.randint(0, 12))]
    stream = b" ".join(parts) if rng.random() < 0.5 else b"".join(parts)
    return mutate_bytes(rng, stream, 8192) if rng.random() < 0.3 else stream


def _chunks(rng: random.Random, data: bytes) -> list[bytes]:
    out, pos = [], 0
    while pos < len(data):
        step = rng.choice((1, 2, 3, 7, 16, 64, 4096))
        out.append(data[pos:pos + step])
        pos += step
    return out


def _hub_feed(rng: random.Random, n: int, out: Outcome, keep_going: bool, binary: bool | None) -> None:
    """Feed ``n`` streams to fresh connection objects, inside the hub's loop (as asyncio would);
    a fresh hub every 5000 (a channel keeps every departed node's statistics, and naming a new
    connection looks through them all)."""
    from bus.can_hub import _TcpNode
    for start in range(0, n, 5000):
        hub = _new_hub()
        try:
            _hub_feed_one(hub, _TcpNode, rng, min(5000, n - start), out, keep_going, binary)
            for k, v in hub.stats()["malformed"].items():
                out.counters[k] = out.counters.get(k, 0) + v
        finally:
            hub.stop()


def _hub_feed_one(hub, _TcpNode, rng: random.Random, n: int, out: Outcome, keep_going: bool,
                  binary: bool | None) -> None:

    def batch(items):
        for stream, chunks in items:
            node = _TcpNode(hub)
            node.connection_made(_FakeTransport())
            try:
                for c in chunks:
                    node.data_received(c)
            except Exception as exc:  # noqa: BLE001
                _bug(out, exc, stream, keep_going)
            finally:
                node.connection_lost(None)
            out.rejected += node.malformed > 0
    todo = n
    while todo > 0:
        k = min(todo, 500)
        items = []
        for _ in range(k):
            s = hub_stream(rng, binary)
            items.append((s, _chunks(rng, s)))
        hub._call(lambda items=items: batch(items))
        out.inputs += k
        todo -= k


def _new_hub():
    from bus.can_hub import CanHub
    hub = CanHub(clock="emulated").start()
    hub.add_channel("robot0")
    hub.attach("robot0", "devices", on_raw=lambda *frame: None)   # something on the channel to deliver to
    return hub


def target_hub_text(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    direct = n // 2
    for _ in range(direct):                             # parse_send on its own
        words = _text_message(rng).strip(b"<> ").split()
        if rng.random() < 0.5:
            words = [b"send"] + words[1:]
        out.inputs += 1
        try:
            r = can_wire.parse_send(words)
            if isinstance(r, str):
                out.rejected += 1
            else:
                can_id, data, ext = r
                assert 0 <= can_id <= can_wire.id_limit(ext) and len(data) <= 8, r
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, words, keep_going)
    _hub_feed(rng, n - direct, out, keep_going, binary=False)


def target_hub_binary(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from bus.can_interface import ShoalCanBus
    third = n // 3
    for k in range(third):                              # the record parsers on their own
        size = can_wire.TX_SIZE if k % 2 else can_wire.RX_SIZE
        recs = []
        for _ in range(rng.randint(0, 12)):
            ext = rng.random() < 0.2
            can_id = rng.randrange(0x20000000 if ext else 0x800)
            data = _rand_data(rng)
            recs.append(can_wire.pack_tx(can_id, data, ext) if size == can_wire.TX_SIZE
                        else can_wire.pack_rx(rng.choice(_F32), can_id, data, ext))
        buf = mutate_bytes(rng, b"".join(recs), 8192)
        out.inputs += 1
        try:
            frames, bad, used = (can_wire.unpack_tx if size == can_wire.TX_SIZE else can_wire.unpack_rx)(buf)
            assert used % size == 0 and used <= len(buf) and len(buf) - used < size
            assert len(frames) + bad == used // size
            out.rejected += bad > 0
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, buf, keep_going)
    reader = ShoalCanBus.__new__(ShoalCanBus)           # the interface's reader, without a socket
    reader.malformed, reader._buf = 0, bytearray()
    reader._rx = __import__("collections").deque()
    for _ in range(third):
        recs = [can_wire.pack_rx(rng.random(), rng.randrange(0x800), _rand_data(rng)) for _ in range(rng.randint(0, 8))]
        stream = mutate_bytes(rng, b"".join(recs), 8192)
        out.inputs += 1
        before = reader.malformed
        try:
            for c in _chunks(rng, stream):
                reader._ingest(c)
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, stream, keep_going)
        out.rejected += reader.malformed != before
    _hub_feed(rng, n - 2 * third, out, keep_going, binary=True)
    out.counters["interface_malformed"] = reader.malformed


def target_hub_socket(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    """Streams through real sockets; after each batch a good client must still be served."""
    hub = _new_hub()
    try:
        for k in range(n):
            stream = hub_stream(rng)
            out.inputs += 1
            before = hub.malformed
            try:
                with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
                    for c in _chunks(rng, stream)[:64]:
                        s.sendall(c)
                    s.shutdown(socket.SHUT_WR)
                    s.settimeout(2)
                    while s.recv(65536):
                        pass
            except OSError:
                pass                                     # the hub may close on us: allowed
            if k % 50 == 49 or k == n - 1:
                _check_hub_serves(hub)
            out.rejected += hub.malformed != before
        out.counters.update(hub.stats()["malformed"])
    except Exception as exc:  # noqa: BLE001
        _bug(out, exc, b"", keep_going)
    finally:
        hub.stop()


def _check_hub_serves(hub) -> None:
    with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
        s.settimeout(5)
        s.sendall(b"< open robot0 >< rawmode >< echo >")
        got = b""
        while b"< echo >" not in got:
            chunk = s.recv(4096)
            if not chunk:
                raise AssertionError(f"the hub stopped answering: {got!r}")
            got += chunk


# ------------------------------------------------------------------------------ scenarios and --set

_LEAVES = (0, 1, -1, 2, 0.5, -0.5, 1e9, -1e9, 1e308, float("inf"), float("-inf"), float("nan"), True, False,
           "", "none", "circle", "polygon", "random", "poses", "grid", "lockstep", "realtime", "can", "zenoh",
           "vector", "x" * 50, [], [0], [0, 0], [0, 0, 0], [1, 2, 3, 4], [-1, -1, 1, 1], [[0, 0], [1, 0], [0, 1]],
           [[0, 0, 0]], ["a"], [True], {}, {"type": "circle"}, {"type": "circle", "center": [0, 0], "radius": 1},
           {"kind": "rab", "at_s": 1.0, "mode": "blind", "sector_rad": [0, 1]}, {"type": "waypoints", "points": [[0, 0, 0]]})
_NEW_KEYS = ("robots", "seed", "x", "mode", "type", "params", "motion", "kind", "at_s", "range_m", "edge_m",
             "name", "poses", "center", "area", "interface", "events", "radio", "app", "robtos")


def _mutate_tree(rng: random.Random, tree, depth: int = 0):
    """A copy of a TOML tree with a few changes: a leaf replaced, a key dropped or added, a table
    or array swapped for a leaf."""
    if isinstance(tree, dict):
        out = dict(tree)
        if out and rng.random() < 0.7:
            k = rng.choice(list(out))
            r = rng.random()
            if r < 0.15:
                del out[k]
            elif r < 0.25:
                out[k] = rng.choice(_LEAVES)
            else:
                out[k] = _mutate_tree(rng, out[k], depth + 1)
        if rng.random() < 0.1:
            out[rng.choice(_NEW_KEYS)] = rng.choice(_LEAVES)
        return out
    if isinstance(tree, list):
        out = list(tree)
        if out and rng.random() < 0.7:
            i = rng.randrange(len(out))
            out[i] = _mutate_tree(rng, out[i], depth + 1)
        elif rng.random() < 0.3:
            out.append(rng.choice(_LEAVES))
        elif out:
            del out[rng.randrange(len(out))]
        return out
    if rng.random() < 0.5 and isinstance(tree, (int, float)) and not isinstance(tree, bool):
        return rng.choice((tree * -1, tree * 1000, tree + 1, 0, tree / 3 if tree else 1e-9))
    return rng.choice(_LEAVES)


def _scenario_trees() -> list[dict]:
    from tools.scenario import BUILTIN_DIR, builtin_scenarios
    return [tomllib.loads((BUILTIN_DIR / f"{name}.toml").read_text()) for name in builtin_scenarios()]


def target_scenario(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.scenario import ScenarioError, validate_scenario
    trees = _scenario_trees()
    accepted = 0
    for k in range(n):
        tree = rng.choice(trees)
        for _ in range(rng.choice((1, 1, 2, 3, 6))):
            tree = _mutate_tree(rng, tree)
        out.inputs += 1
        try:
            sc = validate_scenario(tree, label="fuzz.toml")
            accepted += 1
            if k % 20 == 0:                                # its resolved TOML loads back the same
                again = validate_scenario(tomllib.loads(sc.to_toml()), label="fuzz.toml")
                if again != sc:
                    raise AssertionError("a scenario's resolved TOML loads back different")
        except ScenarioError:
            out.rejected += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, tree, keep_going)
    out.counters["accepted"] = accepted


def _set_text(rng: random.Random) -> str:
    from tools.scenario import _value as toml_value
    keys = ("run.robots", "run.clock", "run.duration_s", "app.params.heading_mode", "app.params.edge_m",
            "app.params.avoidance", "app.params.nosuch", "app.name", "faults.radio.loss", "faults.events",
            "start.mode", "start.area", "world.arena", "world.obstacles", "sensors.rab.range_m", "can.interface",
            "formation.shape", "run", "run.robots.x", "a..b", "", ".", "app.params", "robot.axle_m")
    if rng.random() < 0.3:                      # a good override, perhaps with a value at an edge
        return rng.choice(("run.robots=3", "run.robots=1000", "run.clock=realtime", "run.duration_s=0.1",
                           "app.params.avoidance=false", "faults.radio.loss=1", "faults.radio.loss=0.0",
                           "sensors.rab.range_m=1e-9", "world.arena=\"none\"", "start.mode=\"circle\"",
                           "run.seed=0", "run.bus=can", "can.interface=socketcand", "formation.shape=\"none\"",
                           "robot.axle_m=0.5", "app.params.edge_m=1e6", "app.params.leader_id=2"))
    key = rng.choice(keys)
    r = rng.random()
    if r < 0.5:
        value = toml_value(rng.choice(_LEAVES))
    elif r < 0.8:
        value = rng.choice(("realtime", "vectr", "[1,", "{a=1}", "'x'", '"x"', "1e999", "nan", "0x10", "true",
                            "[[1,2],[3,4]]", "1,2", "=", "\\", '"\\u0000"'))
    else:
        value = "".join(chr(rng.choice((rng.randrange(32, 127), rng.randrange(0, 0x3000)))) for _ in range(rng.randint(0, 12)))
    sep = rng.choice(("=", "=", "=", " = ", "", "=="))
    text = f"{key}{sep}{value}"
    return mutate_bytes(rng, text.encode(), 200).decode("utf-8", "replace") if rng.random() < 0.2 else text


def target_set(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.scenario import ScenarioError, load_scenario, parse_set
    for k in range(n):
        texts = [_set_text(rng) for _ in range(rng.choice((1, 1, 2, 3)))]
        out.inputs += 1
        try:
            for t in texts:
                try:
                    parse_set(t)
                except ScenarioError:
                    pass
            load_scenario(rng.choice(("polygon", "lft-figure-eight", "fish-passage")), texts)
        except ScenarioError:
            out.rejected += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, texts, keep_going)


def target_scenario_text(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    """TOML text mutated at the byte level, through the file loader (tomllib and validation)."""
    import tempfile
    from pathlib import Path

    from tools.scenario import BUILTIN_DIR, ScenarioError, builtin_scenarios, load_scenario
    texts = [(BUILTIN_DIR / f"{s}.toml").read_bytes() for s in builtin_scenarios()]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.toml"
        for _ in range(n):
            data = mutate_bytes(rng, rng.choice(texts), 1 << 16)
            path.write_bytes(data)
            out.inputs += 1
            try:
                load_scenario(str(path))
            except ScenarioError:
                out.rejected += 1
            except Exception as exc:  # noqa: BLE001
                _bug(out, exc, data[:200], keep_going)


# ------------------------------------------------------------------------------ driver

class FuzzBug(Exception):
    pass


def _bug(out: Outcome, exc: BaseException, data, keep_going: bool) -> None:
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    out.bugs.append({"error": f"{type(exc).__name__}: {exc}", "input": repr(data)[:400], "where": tb[-2].strip()[:300]})
    if not keep_going:
        raise FuzzBug(out.bugs[-1])


TARGETS: dict[str, tuple[Callable, float]] = {        # name -> (function, share of --n for it)
    "fw-bundle": (target_fw_bundle, 1.0),
    "host-tx": (target_host_tx, 1.0),
    "hub-text": (target_hub_text, 1.0),
    "hub-binary": (target_hub_binary, 1.0),
    "hub-socket": (target_hub_socket, 0.01),          # a real socket each: 1 % of --n
    "scenario": (target_scenario, 1.0),
    "scenario-text": (target_scenario_text, 0.1),     # a file write each: 10 % of --n
    "set": (target_set, 1.0),
}


def run_target(name: str, n: int, seed: int, keep_going: bool = False) -> Outcome:
    fn, share = TARGETS[name]
    out = Outcome(name)
    rng = random.Random(f"{seed}:{name}")
    t0 = time.perf_counter()
    try:
        fn(rng, max(1, int(n * share)), out, keep_going)
    except FuzzBug:
        pass
    out.seconds = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("--target", action="append", choices=list(TARGETS), help="(repeatable; default all)")
    p.add_argument("--n", type=int, default=100_000, help="inputs per target (hub-socket: 1 %%, scenario-text: 10 %%)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--keep-going", action="store_true", help="collect every bug instead of stopping at the first")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error("--n must be >= 1")
    results = []
    for name in args.target or list(TARGETS):
        o = run_target(name, args.n, args.seed, args.keep_going)
        results.append(o)
        if not args.json:
            print(f"{o.target:<14} {o.inputs:>8} inputs  {o.rejected:>8} rejected  {o.seconds:7.1f} s  "
                  f"{len(o.bugs)} bug(s)  {json.dumps(o.counters)}", flush=True)
            for b in o.bugs[:5]:
                print(f"    BUG {b['error']}\n        at {b['where']}\n        input {b['input']}", flush=True)
    if args.json:
        print(json.dumps([o.__dict__ for o in results], indent=1))
    return 1 if any(o.bugs for o in results) else 0


if __name__ == "__main__":
    sys.exit(main())
