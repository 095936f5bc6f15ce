"""The hub's in-process side: endpoints (the host simulator's devices on a channel) and captures
(a channel's traffic as a candump ``.log``)."""
from __future__ import annotations

import logging
import queue
import time
from typing import TYPE_CHECKING, Iterable

from .can_model import CanFrame, Channel, Node
from .can_timing import MAX_DLC

if TYPE_CHECKING:
    from .can_hub import CanHub

log = logging.getLogger("bus.can_hub")


class _Recording:
    def __init__(self, channel: Channel, path) -> None:
        import can   # python-can's candump writer (the hub side only)
        self.channel = channel
        self.path = str(path)
        self.writer = can.CanutilsLogWriter(self.path, channel=channel.name)
        self._msg = can.Message
        self.frames = 0

    def write(self, can_id: int, data: bytes, ext: bool, end: float) -> None:
        self.writer.on_message_received(self._msg(
            timestamp=end, arbitration_id=can_id, is_extended_id=ext, data=data,
            channel=self.channel.name, is_rx=True))
        self.frames += 1

    def close(self) -> None:
        self.writer.stop()



class _EndpointNode(Node):
    kind = "endpoint"

    def __init__(self, hub, channel, name, on_frame, q, on_raw=None) -> None:
        super().__init__(hub, channel, name)
        self.on_frame = on_frame
        self.on_raw = on_raw
        self.queue = q

    def deliver(self, can_id: int, data: bytes, ext: bool, end: float, sender: Node) -> None:
        self.received += 1
        if self.on_raw is not None:
            try:
                self.on_raw(can_id, data, ext, end)
            except Exception:                      # a faulty callback never stops the hub
                self.rx_dropped += 1
                log.exception("on_raw callback of %s/%s failed", self.channel.name, self.name)
            return
        frame = CanFrame(can_id, data, end, ext, sender.name, self.channel.name)
        if self.on_frame is not None:
            try:
                self.on_frame(frame)
            except Exception:                      # a faulty callback never stops the hub
                self.rx_dropped += 1
                log.exception("on_frame callback of %s/%s failed", self.channel.name, self.name)
        else:
            self.queue.put(frame)


def _checked(frames: Iterable[tuple[int, bytes]], extended: bool) -> list[tuple[int, bytes, bool]]:
    limit = 0x1FFFFFFF if extended else 0x7FF
    batch = []
    for can_id, data in frames:
        data = bytes(data)
        if len(data) > MAX_DLC or not 0 <= can_id <= limit:
            raise ValueError(f"not a classic CAN frame: id 0x{can_id:X}, {len(data)} bytes")
        batch.append((can_id, data, extended))
    return batch


# ------------------------------------------------------------------------------------ public API
class Endpoint:
    """An in-process node on one channel (the host simulator's devices). Thread-safe.

    ``send`` enters the channel's arbitration like any node (through this endpoint's FIFO transmit
    queue); frames the other nodes send arrive as ``CanFrame`` either through ``on_frame`` (called
    on the hub's thread: keep it short) or in a queue read by ``recv``/``recv_all`` (a shared
    ``queue.SimpleQueue`` can be passed to ``CanHub.attach`` to merge several channels)."""

    def __init__(self, hub: "CanHub", node: _EndpointNode) -> None:
        self._hub = hub
        self._node = node
        self.name = node.name
        self.channel = node.channel.name
        self.queue = node.queue

    def send(self, can_id: int, data: bytes = b"", extended: bool = False, at: float | None = None) -> None:
        self.send_many([(can_id, data)], extended, at)

    def send_many(self, frames: Iterable[tuple[int, bytes]], extended: bool = False,
                  at: float | None = None) -> None:
        """Queue several frames at once, in order (one hop to the hub's thread for all). ``at``:
        on an emulated channel, the instant they are enqueued (if later than this endpoint's
        present); ignored on a wall-clock channel, where they are enqueued now."""
        batch = _checked(frames, extended)
        if batch:
            self._hub._submit([(self._node, batch, at)], time.monotonic())

    def recv(self, timeout: float | None = None) -> CanFrame | None:
        """The next received frame, or None after ``timeout`` seconds (None: wait forever)."""
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def recv_all(self) -> list[CanFrame]:
        """Every frame received so far, without waiting."""
        out = []
        try:
            while True:
                out.append(self.queue.get_nowait())
        except queue.Empty:
            return out

    @property
    def dropped(self) -> int:
        """Frames refused because this endpoint's transmit queue was full."""
        return self._node.dropped

    def close(self) -> None:
        if not self._hub._stopped:
            self._hub._call(lambda: self._node.channel.remove(self._node))


class Recording:
    """A capture in progress; ``stop()`` (or leaving the ``with`` block) closes the file."""

    def __init__(self, hub: "CanHub", rec: _Recording) -> None:
        self._hub = hub
        self._rec = rec
        self.path = rec.path
        self.channel = rec.channel.name

    @property
    def frames(self) -> int:
        return self._rec.frames

    def stop(self) -> None:
        def _stop():
            ch = self._rec.channel
            if self._rec in ch.recordings:
                ch.advance()                     # frames that already ended belong in the file
                ch.recordings.remove(self._rec)
                self._rec.close()
        if not self._hub._stopped:               # stop() of the hub closes every capture
            self._hub._call(_stop)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
