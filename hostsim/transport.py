"""The host's side of every robot's internal bus: the seam between the clock and the transport.

  * ``BundleTransport`` - on a pub/sub ``Bus`` (the launcher's zenoh router session): one bundle
    a tick each way per robot, liveliness tokens for join and death, the end-of-run bundle on
    each robot's rx for the end.
  * ``CanTransport``    - on the CAN hub: one channel per robot, the simulator's devices attached
    as an in-process node on each. The host's frames enter arbitration like any node's; a robot's
    answer is the frames it sent up to its TICK_DONE (in real time, each frame as it arrives, as
    a device would act on it); FW_HELLO is its join, its socket connection closing is its
    death, RUN_CONTROL the end of the run.

Both deliver answers as ``(robot_id, bundle_bytes)`` so the clock code is one.
"""
from __future__ import annotations

import queue
import threading
from typing import Callable

from bus import messages as m
from bus import topics
from bus.base import FIFO, Bus
from bus.frames import pack, unpack
from bus.robot_link import END_OF_RUN_BUNDLE

RobotCallback = Callable[[int, bool], None]     # (robot id, alive)
_WAKE = (-1, b"")
_CLOCK_TICK_ID, _CLOCK_TICK = m.ClockTick.CAN_ID, m.ClockTick.FMT


class HostTransport:
    """The clock's view of the robots' buses: ``start`` (robots join and die through
    ``on_robot``), ``send`` a robot its bundle, ``recv`` / ``drain`` the answers as
    ``(robot_id, bundle)``, ``wake`` a blocked ``recv``, ``end_of_run``, ``poll`` now and then.

    A template (as python-can's ``BusABC``): ``recv``, ``drain`` and ``end_of_run`` are written
    here once; an implementation fills the transport's hooks ``_pull`` (one received item or
    None on timeout), ``_pull_all`` (every item queued now) and ``_end_of_run``, and maps an
    item to an answer in ``_answer`` (None drops it: a malformed item counts in ``malformed``,
    a wake-up does not). ``end_of_run`` is idempotent."""
    malformed = 0                              # received items that were no robot's answer
    _ended = False

    def start(self, n: int, on_robot: RobotCallback) -> None:
        raise NotImplementedError

    def send(self, rid: int, bundle: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout_s: float) -> tuple[int, bytes] | None:
        """One answer; None on timeout, on ``wake`` or for an item that was dropped."""
        item = self._pull(timeout_s)
        return None if item is None else self._answer(item)

    def drain(self) -> list[tuple[int, bytes]]:
        """Every answer queued now (never blocks)."""
        return [a for a in map(self._answer, self._pull_all()) if a is not None]

    def wake(self) -> None:
        """Make a blocked ``recv`` return None (a transport whose recv never blocks: nothing)."""

    def end_of_run(self) -> None:
        """Tell every robot the run is over (once)."""
        if not self._ended:
            self._ended = True
            self._end_of_run()

    def poll(self) -> None:
        """Called by the clock loop now and then (transports that must look for deaths)."""

    # --- for implementations -------------------------------------------------------------
    def _pull(self, timeout_s: float):
        raise NotImplementedError

    def _pull_all(self) -> list:
        raise NotImplementedError

    def _answer(self, item) -> tuple[int, bytes] | None:
        return item

    def _end_of_run(self) -> None:
        raise NotImplementedError


class BundleTransport(HostTransport):
    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.lease_s = getattr(bus, "lease_s", None)   # a silent robot is dropped after this long
        self.sub = None
        self.n = 0
        self.bytes_out = self.bytes_in = 0       # bundle payload bytes sent to / received from robots
        self._rid: dict[str, int] = {}           # tx topic -> robot id

    def start(self, n: int, on_robot: RobotCallback) -> None:
        self.n = n
        self._rid = {topics.robot_tx(rid): rid for rid in range(n)}
        self.sub = self.bus.subscribe(topics.ALL_ROBOT_TX, FIFO, depth=max(256, 16 * n))

        def on_token(topic: str, alive: bool) -> None:
            try:
                rid = topics.robot_id_of(topic)
            except (ValueError, IndexError):
                return
            on_robot(rid, alive)
        self.bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, on_token)

    def send(self, rid: int, bundle: bytes) -> None:
        self.bytes_out += len(bundle)
        self.bus.publish(topics.robot_rx(rid), bundle)

    def _answer(self, item):
        """(topic, payload) -> (robot id, bundle); a topic that names no robot is dropped."""
        rid = self._rid.get(item[0])
        if rid is None:
            try:
                rid = topics.robot_id_of(item[0])
            except (ValueError, IndexError):
                self.malformed += 1
                return None
        self.bytes_in += len(item[1])
        return rid, item[1]

    def _pull(self, timeout_s: float):
        return self.sub.recv(timeout_s)

    def _pull_all(self) -> list:
        return self.sub.drain()

    def wake(self) -> None:
        if self.sub is not None:
            self.sub.wake()

    def _end_of_run(self) -> None:
        for rid in range(self.n):
            self.bus.publish(topics.robot_rx(rid), END_OF_RUN_BUNDLE)


def channel_name(rid: int) -> str:
    return f"robot{rid}"


class CanTransport(HostTransport):
    """``CanTransport(hub)``: the simulator's devices on every robot's channel of ``hub``.

    In lockstep the devices name each tick's instant (the CLOCK_TICK's sim time) as the frames'
    enqueue time, which an emulated hub (bus.can_model) uses as its clock: bus load and queueing
    delays then describe the bus at the scenario's control rate. The tick's frames for every
    robot go to the hub in one hop, once every joined robot has its bundle (or when the host
    starts waiting for the answers, if fewer are alive than joined)."""

    def __init__(self, hub, lockstep: bool = True) -> None:
        self.hub, self.lockstep = hub, lockstep
        self.endpoints: list = []
        self.answers: queue.SimpleQueue = queue.SimpleQueue()
        self._joined: set[int] = set()
        self._lock = threading.Lock()
        self._outbox: list = []            # lockstep: (endpoint, frames, at) not yet handed over

    def start(self, n: int, on_robot: RobotCallback) -> None:
        self._on_robot = on_robot
        for rid in range(n):
            self.hub.add_channel(channel_name(rid))
            self.endpoints.append(self.hub.attach(channel_name(rid), "devices",
                                                  on_raw=self._receiver(rid)))

    def _receiver(self, rid: int):
        """Robot ``rid``'s frames, on the hub's thread: collected until its TICK_DONE closes an
        answer (in real time, each frame as it arrives, as a device would act on it)."""
        buf: list[tuple[int, bytes]] = []
        put = self.answers.put
        hello, done = m.FwHello.CAN_ID, m.TickDone.CAN_ID

        def on_raw(can_id: int, data: bytes, ext: bool, _ts: float) -> None:
            if ext:
                self.malformed += 1
            elif can_id == hello:
                with self._lock:
                    self._joined.add(rid)
                self._on_robot(rid, True)
            elif not self.lockstep:
                put((rid, pack([(can_id, data)])))
            else:
                buf.append((can_id, data))
                if can_id == done:
                    put((rid, pack(buf)))
                    buf.clear()
        return on_raw

    def poll(self) -> None:
        """A robot whose socket connection closed has died."""
        self._flush()
        with self._lock:
            joined = sorted(self._joined)
        if not joined:
            return
        counts = self.hub.client_counts([channel_name(rid) for rid in joined])
        for rid in joined:
            if counts.get(channel_name(rid), 0) == 0:
                with self._lock:
                    self._joined.discard(rid)
                self._on_robot(rid, False)

    @staticmethod
    def _frames(bundle: bytes) -> tuple[list[tuple[int, bytes, bool]], float | None]:
        """A bundle (bus.frames' layout: u16 id, u8 dlc, data) as the hub's ``(can_id, data,
        extended)`` frames, checked as ``bus.frames.unpack`` checks them, and the sim time of its
        CLOCK_TICK if it has one."""
        out = []
        at = None
        pos, end = 0, len(bundle)
        while pos < end:
            if end - pos < 3:
                raise m.MalformedFrame(f"bundle truncated at byte {pos}")
            can_id = bundle[pos] | bundle[pos + 1] << 8
            dlc = bundle[pos + 2]
            pos += 3
            if dlc > m.MAX_DLC or can_id > 0x7FF or pos + dlc > end:
                raise m.MalformedFrame(f"bad frame header at byte {pos - 3}: id 0x{can_id:X} dlc {dlc}")
            data = bundle[pos:pos + dlc]
            pos += dlc
            if can_id == _CLOCK_TICK_ID and dlc == _CLOCK_TICK.size:
                at = _CLOCK_TICK.unpack(data)[1] / 1000.0
            out.append((can_id, data, False))
        return out, at

    def send(self, rid: int, bundle: bytes) -> None:
        if not self.lockstep:
            self.endpoints[rid].send_many(unpack(bundle))
            return
        frames, at = self._frames(bundle)
        self._outbox.append((self.endpoints[rid], frames, at))
        if len(self._outbox) >= len(self._joined):     # every robot's bundle: hand them over now
            self._flush()                                # (else at the first recv/drain/poll)

    def _flush(self) -> None:
        if self._outbox:
            items, self._outbox = self._outbox, []
            self.hub.send_batch(items, validate=False)

    def _pull(self, timeout_s: float):
        self._flush()
        try:
            return self.answers.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def _pull_all(self) -> list:
        self._flush()
        out = []
        while True:
            try:
                out.append(self.answers.get_nowait())
            except queue.Empty:
                return out

    @staticmethod
    def _answer(item):
        return None if item is _WAKE else item

    def wake(self) -> None:
        self.answers.put(_WAKE)

    def _end_of_run(self) -> None:
        self._flush()
        frame = m.encode(m.RunControl(m.RUN_END))
        self.hub.send_batch([(ep, [frame], None) for ep in self.endpoints])
