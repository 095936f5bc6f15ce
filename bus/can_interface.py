"""python-can interface ``shoal``: a bus on shoal's CAN hub (bus.can_hub) in its binary mode.

Registered in pyproject.toml under ``[project.entry-points."can.interface"]``, so once shoal is
installed any python-can program opens it like a stock interface::

    bus = can.Bus(interface="shoal", channel="robot3", host="127.0.0.1", port=29536)
    can_logger -i shoal -c robot3 --bus-kwargs host=127.0.0.1 port=29536

It is the socketcand handshake (``< hi >``, ``< open CH >`` -> ``< ok >``) followed by
``< binmode >`` -> ``< ok >`` and fixed-size binary records (bus.can_wire) instead of one text
message per frame. Same hub, same channel model, same statistics as the ``socketcand``
interface; what changes is the cost of a frame on both ends: no text to format and parse, no
``can.Message`` unless asked, and a batch of frames in one write:

  * ``send_frames([(can_id, data), ...])``: one TCP write for all of them (``send`` writes one);
  * ``recv_frames(timeout)``: every frame received so far as ``(can_id, data, extended,
    timestamp)`` tuples, waiting up to ``timeout`` for the first (``recv`` gives ``can.Message``).

TCP_NODELAY is always on (a lockstep tick is a request and an answer: Nagle's algorithm would
hold the answer's second segment for the first one's delayed ACK, 40 ms). Classic CAN data frames
only (as the socketcand path): no CAN FD, no remote frames. A malformed record from the hub is
counted in ``malformed`` and dropped; the hub closing the connection raises ``CanOperationError``
from ``recv``/``send`` (a socketcand client would just stop receiving).
"""
from __future__ import annotations

import select
import socket
import time
from collections import deque

import can

from .can_wire import BINMODE, FLAG_EXT, TX, unpack_rx

DEFAULT_PORT = 29536
_RECV_SIZE = 1 << 16
_TX_PACK = TX.pack


class ShoalCanBus(can.BusABC):
    """A classic CAN bus on channel ``channel`` of the shoal hub at ``host:port``."""

    def __init__(self, channel: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 connect_timeout: float = 10.0, can_filters=None, **kwargs) -> None:
        if not channel:
            raise can.CanInitializationError("shoal: a channel name is needed (robot0, ...)")
        self.channel = str(channel)
        self.channel_info = f"shoal hub {host}:{port} channel {channel} (binary mode)"
        self.malformed = 0                        # records from the hub that were not frames
        self._rx: deque[tuple[int, bytes, bool, float]] = deque()
        self._buf = bytearray()
        self._sock = self._connect(host, int(port), float(connect_timeout))
        try:
            self._handshake(float(connect_timeout))
        except BaseException:
            self._sock.close()
            raise
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    # -- connection
    @staticmethod
    def _connect(host: str, port: int, timeout: float) -> socket.socket:
        end = time.monotonic() + timeout
        while True:
            try:
                sock = socket.create_connection((host, port), timeout=max(0.1, end - time.monotonic()))
                break
            except OSError as exc:
                if time.monotonic() >= end:
                    raise can.CanInitializationError(f"shoal: cannot connect to {host}:{port}: {exc}") from exc
                time.sleep(0.05)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    def _expect(self, want: bytes, end: float) -> None:
        """Read one ``< ... >`` message (what follows it stays in the buffer) and compare it."""
        buf = self._buf
        while b">" not in buf:
            left = end - time.monotonic()
            if left <= 0:
                raise can.CanInitializationError(f"shoal: no {want!r} from the hub")
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(4096)
            except OSError as exc:
                raise can.CanInitializationError(f"shoal: handshake failed: {exc}") from exc
            if not data:
                raise can.CanInitializationError("shoal: the hub closed the connection during the handshake")
            buf += data
        k = buf.index(b">") + 1
        got = bytes(buf[:k]).strip()
        del buf[:k]
        if got != want:
            raise can.CanInitializationError(f"shoal: expected {want!r}, got {got!r}")

    def _handshake(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        self._expect(b"< hi >", end)
        self._sock.sendall(b"< open %s >" % self.channel.encode("ascii", "replace"))
        self._expect(b"< ok >", end)
        self._sock.sendall(b"< %s >" % BINMODE)
        self._expect(b"< ok >", end)
        self._sock.settimeout(None)
        if self._buf:                              # frames right behind the ok
            data = bytes(self._buf)
            self._buf.clear()
            self._ingest(data)

    # -- receiving
    def _ingest(self, data: bytes) -> None:
        buf = self._buf
        if buf:
            buf += data
            data = buf
        frames, bad, used = unpack_rx(data)
        if data is buf:
            del buf[:used]
        elif used < len(data):
            buf += data[used:]
        self.malformed += bad
        if frames:
            self._rx.extend(frames)

    def _fill(self, timeout: float | None) -> None:
        """Wait up to ``timeout`` s (None: forever) for data and take in all that arrived."""
        sock = self._sock
        try:
            ready, _, _ = select.select([sock], [], [], None if timeout is None else max(0.0, timeout))
            if not ready:
                return
            data = sock.recv(_RECV_SIZE)
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"shoal: receive failed: {exc}") from exc
        if not data:
            raise can.CanOperationError("shoal: the hub closed the connection")
        self._ingest(data)

    def _recv_internal(self, timeout):
        if not self._rx:
            self._fill(timeout)
        if not self._rx:
            return None, False
        can_id, data, ext, ts = self._rx.popleft()
        return can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=ext, data=data,
                           dlc=len(data), channel=self.channel, is_rx=True), False

    def recv_frames(self, timeout: float | None = 0.0) -> list[tuple[int, bytes, bool, float]]:
        """Every frame received so far as ``(can_id, data, extended, timestamp)``, waiting up to
        ``timeout`` s (None: forever) if there is none yet; [] on timeout. Not filtered."""
        if not self._rx:
            self._fill(timeout)
        out = list(self._rx)
        self._rx.clear()
        return out

    # -- sending
    @staticmethod
    def _record(can_id: int, data: bytes, ext: bool) -> bytes:
        if len(data) > 8 or not 0 <= can_id <= (0x1FFFFFFF if ext else 0x7FF):
            raise ValueError(f"not a classic CAN frame: id 0x{can_id:X}, {len(data)} bytes")
        return _TX_PACK(can_id, len(data), FLAG_EXT if ext else 0, 0, data)

    def _write(self, payload: bytes) -> None:
        try:
            self._sock.sendall(payload)
        except OSError as exc:
            raise can.CanOperationError(f"shoal: send failed: {exc}") from exc

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd or msg.is_remote_frame or msg.is_error_frame:
            raise can.CanOperationError("shoal: classic CAN data frames only (no FD, RTR or error frames)")
        self._write(self._record(msg.arbitration_id, bytes(msg.data[:msg.dlc]), msg.is_extended_id))

    def send_frames(self, frames, extended: bool = False) -> None:
        """Send ``(can_id, data)`` frames in order, in one write."""
        record = self._record
        payload = b"".join([record(can_id, data, extended) for can_id, data in frames])
        if payload:
            self._write(payload)

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sock.close()
        except OSError:
            pass
