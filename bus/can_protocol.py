"""The hub's TCP side: one node per client connection, speaking socketcand's raw mode or shoal's
binary mode of it (bus.can_hub has the hub; bus.can_wire the encodings).

Protocol (server side of socketcand's raw mode, matching python-can 4.6's client exactly):
  * on connect the hub sends ``< hi >``; the client sends ``< open CH >`` -> ``< ok >`` and
    ``< rawmode >`` -> ``< ok >``. The client reads each reply with one ``recv`` and compares it
    exactly, so every reply is written on its own and **no frame is written to a client until its
    handshake is over**: frames heard meanwhile are held and written once the client sends its first
    message, or ``handshake_grace_s`` after its ``rawmode`` (a frame glued behind the last ``< ok >``
    would fail the client's comparison).
  * client -> hub: ``< send ID DLC B0 B1 ... >`` (hex id: 8 digits = extended, otherwise standard
    and at most 0x7FF; DLC 0..8, decimal as socketcand reads it; each byte 1-2 hex digits).
    ``< echo >`` is answered ``< echo >``.
  * hub -> client: ``< frame ID SEC.USEC HEXDATA >``, id as 3 hex digits (standard) or 8
    (extended), data contiguous upper-case hex (empty for DLC 0), exactly as socketcand prints it.
  * ``< binmode >`` instead of ``< rawmode >`` (shoal's, not socketcand's) -> ``< ok >``, then
    fixed-size binary records both ways, many per write (bus.can_wire); frames may follow the
    ``< ok >`` at once. Same channel, same model, same statistics: only the encoding differs.
  * Like socketcand over a SocketCAN raw socket (CAN_RAW_RECV_OWN_MSGS off), a node does not
    receive its own frames back; every other node on the channel (other clients, endpoints) does.
  * Anything else (unknown or out-of-state command, bad hex, bad id, DLC > 8, byte count not
    matching DLC, text outside ``< >``, an unterminated message over 4 KiB; in binary mode a
    record with bad flags, id, DLC or padding) is counted in ``stats()["malformed"]`` and
    ignored. Nothing is answered in raw mode (socketcand answers an unknown command with
    ``< error unknown command >``, which python-can's client cannot parse and turns into a
    CanError). A client that disconnects, even abruptly, only loses its own queue.
  * Timestamps differ from a real socketcand's, which are the kernel's receive time in epoch
    seconds (SO_TIMESTAMP): here they are the emulated end of transmission, on the monotonic
    clock or in emulated seconds (bus.can_hub's timing model). Firmware should use them for
    intervals only.

**Classic CAN only**: python-can's socketcand client has no CAN FD (and no RTR flag), so neither
travels this path; ODrive Get_* RTR requests cannot be carried (the catalogue streams cyclic
frames instead).
"""
from __future__ import annotations

import asyncio
import logging
import select
import selectors
import socket
from typing import TYPE_CHECKING

from .can_model import EMULATED, Node
from .can_wire import BINMODE, FLAG_EXT, MAX_MESSAGE, RX, format_frame, parse_send, unpack_tx

if TYPE_CHECKING:
    from .can_hub import CanHub

log = logging.getLogger("bus.can_hub")

_CLIENT_WRITE_LIMIT = 1 << 20            # a client not reading: frames past 1 MiB of backlog dropped
_HELD_LIMIT = 4096                       # frames held for a client during its handshake
_RX_PACK = RX.pack


class _PreciseEpollSelector(selectors.EpollSelector):
    """epoll with microsecond timeouts: epoll_wait rounds a timeout up to whole milliseconds, which
    would deliver a 270 us frame up to 1 ms late. Waiting on the epoll fd itself with select()
    (microsecond resolution) and then collecting events with a zero timeout keeps epoll's
    scalability and makes timers precise. Falls back to plain epoll if the fd is not select-able."""

    def select(self, timeout=None):
        if timeout is not None and timeout > 0:
            try:
                select.select([self.fileno()], [], [], timeout)
                timeout = 0
            except (ValueError, OSError):       # fd >= FD_SETSIZE: keep epoll's own (ms) timeout
                pass
        return super().select(timeout)


def _reduce_timer_slack() -> None:
    """Linux: let this thread's timers fire within 1 us instead of the default 50 us slack
    (prctl PR_SET_TIMERSLACK, per thread; halves the hub's delivery lateness). Best effort."""
    try:
        import ctypes
        ctypes.CDLL(None).prctl(29, 1000, 0, 0, 0)
    except (OSError, AttributeError):
        pass



_HELLO, _OPEN, _RAW, _BIN = "hello", "open", "raw", "bin"


class _TcpNode(Node, asyncio.BufferedProtocol):
    """One client connection (a node once it has opened a channel): socketcand's text raw mode,
    or shoal's binary mode. A buffered protocol: asyncio reads into one buffer per connection
    (a plain Protocol costs a fresh 256 KiB bytes object per read)."""
    kind = "tcp"
    _READ_SIZE = 1 << 16

    def __init__(self, hub: "CanHub") -> None:   # noqa: super().__init__ deferred until open
        self.hub = hub
        self.channel = None
        self.name = ""
        self.state = _HELLO
        self.transport: asyncio.Transport | None = None
        self.buf = bytearray()
        self.out: list[tuple] = []          # (end, can_id, data, ext) to write
        self.held: list[tuple] | None = None     # text mode: frames heard during the handshake
        self.arm_timer: asyncio.TimerHandle | None = None
        self.malformed = 0
        self.connected = True
        self.peer = "?"
        self._rbuf = bytearray(self._READ_SIZE)
        self._rview = memoryview(self._rbuf)

    # asyncio.BufferedProtocol
    def connection_made(self, transport) -> None:
        self.transport = transport
        sock = transport.get_extra_info("socket")
        peer = transport.get_extra_info("peername") or ("?", 0)
        self.peer = f"{peer[0]}:{peer[1]}"
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass
        self.hub._clients.add(self)
        transport.write(b"< hi >")

    def connection_lost(self, exc) -> None:
        self.hub._clients.discard(self)
        if self.arm_timer is not None:
            self.arm_timer.cancel()
        if self.channel is not None:
            self.channel.remove(self)
        self.connected = False
        self.transport = None

    def get_buffer(self, sizehint: int) -> memoryview:
        return self._rview

    def buffer_updated(self, nbytes: int) -> None:
        self.data_received(bytes(self._rview[:nbytes]))

    def data_received(self, data: bytes) -> None:
        now = None if self.hub.clock == EMULATED else self.hub._loop.time()
        if self.state == _BIN:
            self._binary(data, now)
            return
        buf = self.buf
        buf += data
        pos = 0
        n = len(buf)
        sends: list = []
        while pos < n:
            start = buf.find(b"<", pos)
            if start < 0:
                if buf[pos:].strip():
                    self._bad("garbage")
                pos = n
                break
            if start > pos and buf[pos:start].strip():
                self._bad("garbage")
            end = buf.find(b">", start)
            if end < 0:
                if n - start > MAX_MESSAGE:
                    self._bad("overlong")
                    pos = n
                else:
                    pos = start
                break
            self._command(bytes(buf[start + 1:end]).split(), sends)
            pos = end + 1
            if self.state == _BIN:               # what follows ``< binmode >`` is binary
                break
        rest = bytes(buf[pos:])
        buf.clear()
        if sends:
            self.submit_many(sends, now)
        if self.state == _BIN:
            if rest:
                self._binary(rest, now)
        elif rest:
            buf += rest

    def _binary(self, data: bytes, now: float | None) -> None:
        buf = self.buf
        if buf:
            buf += data
            data = buf
        frames, bad, used = unpack_tx(data)
        if data is buf:
            del buf[:used]
        elif used < len(data):
            buf += data[used:]
        if bad:
            self._bad("bad_record", bad)
        if frames:
            self.submit_many(frames, now)

    # protocol
    def _bad(self, what: str, k: int = 1) -> None:
        self.malformed += k
        self.hub._count_malformed(what, k)

    def _command(self, words: list[bytes], sends: list) -> None:
        if not words:
            self._bad("bad_command")
            return
        cmd = words[0]
        if self.state == _RAW:
            if self.held is not None:
                self._arm()                          # the client is past its handshake
            if cmd == b"send":
                frame = parse_send(words)
                if isinstance(frame, str):
                    self._bad(frame)
                else:
                    sends.append(frame)
            elif cmd == b"echo" and len(words) == 1:
                self.transport.write(b"< echo >")
            else:
                self._bad("bad_command")
            return
        if cmd == b"echo" and len(words) == 1:
            self.transport.write(b"< echo >")
        elif cmd == b"open" and len(words) == 2 and self.state == _HELLO:
            name = words[1].decode("ascii", "replace")
            ch = self.hub._channel_for(name)
            if ch is None:
                self._bad("bad_channel")
                self.transport.write(b"< error could not open bus >")
                return
            Node.__init__(self, self.hub, ch, self.hub._unique_name(ch, f"tcp:{self.peer}"))
            self.state = _OPEN
            self.transport.write(b"< ok >")
        elif cmd == b"rawmode" and len(words) == 1 and self.state == _OPEN:
            self.state = _RAW
            self.held = []
            self.channel.add(self)
            self.transport.write(b"< ok >")
            self.arm_timer = self.hub._loop.call_later(self.hub.handshake_grace_s, self._arm)
            self.hub._notify_idle()
        elif cmd == BINMODE and len(words) == 1 and self.state == _OPEN:
            self.state = _BIN                        # our own client: frames may follow the ok
            self.channel.add(self)
            self.transport.write(b"< ok >")
            self.hub._notify_idle()
        else:
            self._bad("bad_command")

    def _arm(self) -> None:
        if self.arm_timer is not None:
            self.arm_timer.cancel()
            self.arm_timer = None
        held, self.held = self.held, None
        if held and self.transport is not None:
            self.transport.write(b"".join([format_frame(i, d, x, e) for e, i, d, x in held]))
        self.hub._notify_idle()

    # node
    def deliver(self, can_id: int, data: bytes, ext: bool, end: float, sender: Node) -> None:
        if self.held is not None:
            if len(self.held) >= _HELD_LIMIT:
                self.rx_dropped += 1
                return
            self.held.append((end, can_id, data, ext))
            self.received += 1
            return
        out = self.out
        if not out:
            self.hub._touched.append(self)
        out.append((end, can_id, data, ext))

    def flush(self) -> None:
        """Write what was delivered since the last flush, in one write; a client that does not
        read (over 1 MiB of backlog) loses it, counted in ``rx_dropped``."""
        out = self.out
        if out:
            t = self.transport
            if t is None or t.get_write_buffer_size() > _CLIENT_WRITE_LIMIT:
                self.rx_dropped += len(out)
            else:
                if self.state == _BIN:
                    t.write(b"".join([_RX_PACK(e, i, len(d), FLAG_EXT if x else 0, 0, d) for e, i, d, x in out]))
                else:
                    t.write(b"".join([format_frame(i, d, x, e) for e, i, d, x in out]))
                self.received += len(out)
            out.clear()

    def armed(self) -> bool:
        return (self.state == _BIN or (self.state == _RAW and self.held is None)) and self.connected

    def stats(self) -> dict:
        d = super().stats()
        d["malformed"] = self.malformed
        d["mode"] = "binary" if self.state == _BIN else "text"
        return d
