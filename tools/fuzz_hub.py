"""tools.fuzz's CAN hub targets (hub-text, hub-binary, hub-socket): the hub's connection parser,
both ends' record parsers and a real hub on a real socket (``python -m tools.fuzz``)."""
from __future__ import annotations

import random
import socket

from bus import can_wire

from .fuzz_core import _F32, Outcome, _bug, _rand_data, mutate_bytes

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
