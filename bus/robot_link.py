"""A robot's side of its internal bus, whatever carries it: the seam the firmware runtime uses.

``RobotLink`` hands the runtime batches of frames and sends its frames, and tells it when the
host is gone or the run is over. Two implementations, one contract:

  * ``BundleLink`` - on a pub/sub ``Bus`` (zenoh; the in-process bus in tests): the robot's
    frames travel bundled, one publication a tick each way, on ``shoal/<run>/robot/K/{rx,tx}``;
    a bundle of one RUN_CONTROL end frame, or the host's liveliness token going, ends the run.
  * ``CanLink``   - the frames travel on a python-can bus (the hub's channel through shoal's
    binary interface, a batch per write, or through socketcand frame by frame, or a real adapter:
    a configuration change). A batch ends at CLOCK_TICK (lockstep's
    "the tick's data is in", the lowest-priority frame, so it arrives last); RUN_CONTROL ends the
    run; a bus error (the hub or adapter went away) stops the firmware.

Standard library only, except the transport each backend needs (zenoh, python-can), imported
lazily by its own constructor's caller.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable

from . import messages as m
from . import topics
from .base import FIFO, Bus
from .frames import Frame, pack, unpack

StopCallback = Callable[[str], None]


class RobotLink:
    """The runtime's view of the bus. ``recv`` returns one batch (a list of frames, possibly
    empty if what arrived was corrupt) or None on timeout; malformed input is counted in
    ``malformed`` and dropped. The lockstep loop waits in ``recv(recv_timeout_s)``: None blocks
    until a batch arrives or ``wake`` is called (every way the run ends calls it).

    A template (as python-can's ``BusABC``): the public methods and the shared rules are written
    here once; an implementation fills only the transport's hooks ``_open``, ``_recv``,
    ``_drain``, ``_send``, ``_close`` (and ``wait_host``, ``wake`` if it can). The rules:

      * the end of the run (``_end``: the host's end, the host gone) is reported to the runtime
        once, whichever way comes first; the link keeps working (a last answer may still go);
      * a failed transport (``_lost``: the hub or adapter went away) ends the run and makes the
        link dead: ``recv`` returns None, ``drain`` nothing, ``send`` drops, nothing raises;
      * ``close`` is idempotent and leaves the link dead;
      * ``malformed`` is what the link dropped (``self._malformed``, counted where it is found)
        plus what the transport below dropped (``_transport_malformed``).
    """
    recv_timeout_s: float | None = 0.2

    def __init__(self) -> None:
        self._malformed = 0
        self._on_stop: StopCallback | None = None
        self.ended = False                 # the end of the run was reported
        self.dead = False                  # the transport failed or the link was closed
        self.closed = False

    @property
    def malformed(self) -> int:
        return self._malformed + self._transport_malformed()

    def open(self, on_stop: StopCallback) -> None:
        self._on_stop = on_stop
        self._open()

    def wait_host(self, timeout_s: float) -> bool:
        return True

    def recv(self, timeout_s: float | None) -> list[Frame] | None:
        return None if self.dead else self._recv(timeout_s)

    def drain(self) -> list[Frame]:
        return [] if self.dead else self._drain()

    def send(self, frames: list[Frame]) -> None:
        if not self.dead:
            self._send(frames)

    def wake(self) -> None:
        """Make a blocked ``recv`` return (a link that cannot be woken is polled instead)."""

    def close(self) -> None:
        if self.closed:
            return
        self.closed = self.dead = True
        self._close()

    # --- for implementations -------------------------------------------------------------
    def _end(self, reason: str) -> None:
        """The run is over (reported to the runtime once; safe from any thread)."""
        if not self.ended:
            self.ended = True
            if self._on_stop is not None:
                self._on_stop(reason)

    def _lost(self, exc: BaseException) -> None:
        """The transport failed: the run is over and the link is dead."""
        self._end(f"bus closed ({exc.__class__.__name__})")
        self.dead = True

    def _transport_malformed(self) -> int:
        return 0

    def _open(self) -> None:
        raise NotImplementedError

    def _recv(self, timeout_s: float | None) -> list[Frame] | None:
        raise NotImplementedError

    def _drain(self) -> list[Frame]:
        raise NotImplementedError

    def _send(self, frames: list[Frame]) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError


class NullLink(RobotLink):
    """No transport: the link of a runtime driven directly (tools.inprocess, tools.fuzz), which
    receives and sends nothing through it."""

    def _open(self) -> None:
        pass

    def _recv(self, timeout_s: float | None) -> None:
        return None

    def _drain(self) -> list[Frame]:
        return []

    def _send(self, frames: list[Frame]) -> None:
        pass

    def _close(self) -> None:
        pass


END_OF_RUN_BUNDLE = pack([m.encode(m.RunControl(m.RUN_END))])   # the host's last word on a robot's rx


HOST_LOST_GRACE_S = 3.0     # the host's liveliness gone this long: it is gone (not a reconnection)


class BundleLink(RobotLink):
    """On a pub/sub Bus: one bundle a tick each way on ``robot/K/{rx,tx}``. The run ends with a
    bundle holding only RUN_CONTROL end (as on CAN), or when the host's liveliness token has been
    gone for ``HOST_LOST_GRACE_S``: a robot whose session was dropped (it hung past its lease, the
    machine was starved) sees the host vanish, and zenoh reconnects it, token, subscriptions and
    all, well within that; the host then admits it again."""

    recv_timeout_s = None

    def __init__(self, bus: Bus, robot_id: int) -> None:
        super().__init__()
        self.bus, self.robot_id = bus, robot_id
        self.host_seen = threading.Event()
        self.rx = None
        self._tx_topic = topics.robot_tx(robot_id)
        self._host_lost: threading.Timer | None = None
        self.host_losses = 0

    def _open(self) -> None:
        self.rx = self.bus.subscribe(topics.robot_rx(self.robot_id), FIFO, depth=64)

        def on_host(_topic: str, alive: bool) -> None:      # on the bus's thread, one at a time
            lost, self._host_lost = self._host_lost, None
            if lost is not None:
                lost.cancel()
            if alive:
                self.host_seen.set()
            else:
                self.host_losses += 1
                self._host_lost = threading.Timer(HOST_LOST_GRACE_S, self._end, ("host disappeared",))
                self._host_lost.daemon = True
                self._host_lost.start()
        self.bus.watch_tokens(topics.HOST_ALIVE, on_host)
        self.bus.declare_token(topics.robot_alive(self.robot_id))   # last: the host may start at once

    def wait_host(self, timeout_s: float) -> bool:
        return self.host_seen.wait(timeout_s)

    def _frames(self, payload: bytes) -> list[Frame] | None:
        if payload == END_OF_RUN_BUNDLE:
            self._end("end of run")
            return None
        try:
            return unpack(payload)
        except m.MalformedFrame:
            self._malformed += 1
            return []

    def _recv(self, timeout_s: float | None) -> list[Frame] | None:
        """One bundle's frames; None on timeout, on ``wake`` or at the end of the run
        (``timeout_s`` None: block until one of those)."""
        item = self.rx.recv(timeout_s)
        return None if item is None else self._frames(item[1])

    def _drain(self) -> list[Frame]:
        out: list[Frame] = []
        for _topic, payload in self.rx.drain():
            frames = self._frames(payload)
            if frames:
                out += frames
        return out

    def _send(self, frames: list[Frame]) -> None:
        self.bus.publish(self._tx_topic, pack(frames))

    def wake(self) -> None:
        if self.rx is not None:
            self.rx.wake()

    def _close(self) -> None:
        if self._host_lost is not None:
            self._host_lost.cancel()
        self.bus.close()


class CanLink(RobotLink):
    """Over a python-can ``BusABC`` (``can.Bus(interface="shoal", channel="robot3", ...)``, or
    ``"socketcand"``, or a real adapter). A bus with ``send_frames`` / ``recv_frames`` (shoal's
    interface, bus.can_interface) gets a tick's frames in one write and reads what arrived in
    one go; any other bus goes frame by frame through ``send`` / ``recv``. Same frames, same
    batches either way."""

    def __init__(self, can_bus, robot_id: int) -> None:
        import can
        super().__init__()
        self.can, self.bus, self.robot_id = can, can_bus, robot_id
        self._batch: list[Frame] = []
        self._fast = callable(getattr(can_bus, "send_frames", None)) and callable(getattr(can_bus, "recv_frames", None))
        self._rxq: deque = deque()          # fast path: frames read but not yet taken

    def _transport_malformed(self) -> int:
        """Records the interface dropped (the frames not for the firmware are the link's own)."""
        extra = getattr(self.bus, "malformed", 0)
        return extra if isinstance(extra, int) else 0

    def _open(self) -> None:
        self.send([m.encode(m.FwHello(self.robot_id))])

    def _read(self, timeout_s: float):
        try:
            return self.bus.recv(timeout_s)
        except (self.can.CanError, OSError) as exc:
            self._lost(exc)
            return None

    def _read_many(self, timeout_s: float) -> list:
        try:
            return self.bus.recv_frames(timeout_s)
        except (self.can.CanError, OSError) as exc:
            self._lost(exc)
            return []

    def _take_frame(self, can_id: int, data: bytes, ext: bool) -> bool:
        """Add one received frame to the batch; True when it closes a batch."""
        if ext or len(data) > m.MAX_DLC:
            self._malformed += 1
            return False
        if can_id == m.RunControl.CAN_ID:
            if data[:1] == bytes([m.RUN_END]):
                self._end("end of run")
            return False
        self._batch.append((can_id, data))
        return can_id == m.ClockTick.CAN_ID

    def _take(self, msg) -> bool:
        if msg.is_remote_frame or msg.is_error_frame:
            self._malformed += 1
            return False
        return self._take_frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)

    def _close_batch(self) -> list[Frame]:
        batch, self._batch = self._batch, []
        return batch

    def _recv(self, timeout_s: float | None) -> list[Frame] | None:
        """One batch, closed by CLOCK_TICK; None on timeout (``timeout_s`` None: wait for one) or
        once the bus closed. It cannot be woken: the runtime polls with ``recv_timeout_s``."""
        end = time.monotonic() + (1e9 if timeout_s is None else timeout_s)
        if self._fast:
            q = self._rxq
            while not self.dead:
                while q:
                    can_id, data, ext, _ts = q.popleft()
                    if self._take_frame(can_id, data, ext):
                        return self._close_batch()
                left = end - time.monotonic()
                got = self._read_many(max(0.0, left))
                if got:
                    q.extend(got)
                elif left <= 0 or time.monotonic() >= end:
                    return None
            return None
        while not self.dead:
            msg = self._read(max(0.0, end - time.monotonic()))
            if msg is None:
                return None
            if self._take(msg):
                return self._close_batch()
        return None

    def _drain(self) -> list[Frame]:
        if self._fast:
            q = self._rxq
            while not self.dead:
                while q:
                    can_id, data, ext, _ts = q.popleft()
                    self._take_frame(can_id, data, ext)
                got = self._read_many(0.0)
                if not got:
                    break
                q.extend(got)
            return self._close_batch()
        while not self.dead:
            msg = self._read(0.0)
            if msg is None:
                break
            self._take(msg)
        return self._close_batch()

    def _send(self, frames: list[Frame]) -> None:
        try:
            if self._fast:
                self.bus.send_frames(frames)
                return
            for can_id, data in frames:
                self.bus.send(self.can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except (self.can.CanError, OSError) as exc:
            self._lost(exc)

    def _close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001 - teardown must go on
            pass
