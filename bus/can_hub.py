"""A virtual CAN hub: N independent classic CAN channels, timed like real buses, reached through
the socketcand protocol (so python-can's stock ``socketcand`` interface connects to it) or through
shoal's binary mode of it (python-can interface ``shoal``, bus.can_interface).

One channel per robot (``robot0``, ``robot1``, ...). A firmware process opens its robot's bus with::

    can.Bus(interface="shoal", channel="robot3", host="127.0.0.1", port=hub.port)       # or
    can.Bus(interface="socketcand", channel="robot3", host="127.0.0.1", port=hub.port)

and pointing it at a real socketcand daemon serving a real ``can0`` is a configuration change.
The host simulator, which lives in the hub's process, emulates the devices of every channel through
in-process endpoints (``hub.attach("robot3")``) instead of a TCP socket each.

Modules: bus.can_model (the timing and arbitration model, wall-clock or emulated time),
bus.can_wire (the text and binary wire formats), bus.can_protocol (the TCP clients: socketcand's
raw mode and shoal's binary mode, the protocol described there), bus.can_endpoint (in-process
endpoints and captures), bus.can_interface (the python-can interface ``shoal``), bus.can_bench
(benchmarks); this one holds the hub and the command line.

Timing model (per channel, at its bitrate; bus.can_model has the rules):
  * a frame holds the bus ``can_timing.frame_bits(dlc, extended, stuffing) / bitrate`` seconds
    (``stuffing`` "worst" by default: 270 us for 8 bytes at 500 kbit/s);
  * each node (a TCP client or an endpoint) has a FIFO transmit queue of ``tx_queue_len`` frames;
    a frame arriving at a full queue is dropped and counted for that node (never an error). A node's
    frames leave in the order it sent them (like a SocketCAN interface with its FIFO queue
    discipline): a robot's TICK_DONE never overtakes the set-points it sent before it;
  * when the bus goes idle, arbitration picks among the nodes' head frames the one with the
    lowest identifier (CAN arbitration order: base id, then standard before extended, then the
    extension bits); equal ids go first come, first served. Transmission is not preemptive;
  * a frame is delivered to the other nodes when its transmission ends; the timestamp in
    ``< frame ... >`` (and in endpoints' ``CanFrame.timestamp`` and in captures) is that instant.
  * ``clock="wall"`` (the default; real-time runs): the hub's clock is ``time.monotonic()`` (the
    asyncio loop's clock), so timestamps are comparable with ``time.monotonic()`` in any process
    on this machine, not with the epoch. Transmissions are scheduled with asyncio timers (no busy
    waiting); the loop uses an epoll selector whose waits are made microsecond-precise (epoll
    alone rounds up to 1 ms), and the hub's thread asks Linux for a 1 us timer slack (default
    50 us). The schedule is kept in emulated time: if the loop wakes late, the frames that ended
    meanwhile are delivered at once with their exact end-of-transmission timestamps, so a late
    loop does not cost capacity. ``stats()["late_s"]`` says how late deliveries were.
  * ``clock="emulated"`` (lockstep): the same schedule as a discrete-event simulation in emulated
    seconds, delivered without waiting for the wall clock; a node's frames are enqueued at its
    present (the end of the last frame it heard, or the instant an endpoint names with ``at``).

Statistics per channel (``stats()``, JSON-safe): frames, bits, busy time, bus load (busy time /
elapsed), queueing delay from enqueue to end of transmission (mean, p99 to within 2 %, max), frames
by id, and per node: sent, dropped, received, queue depth and delay. ``record(channel, path)``
writes a channel's traffic as a candump ``.log`` (``(timestamp) robot0 02D#...``), readable by
``can.LogReader``, ``can.Player`` and ``cantools decode bus/shoal.dbc``.

Run standalone: ``python -m bus.can_hub --port 29536`` (serves until Ctrl-C), or
``python -m bus.can_hub --bench`` (latency and aggregate throughput through the hub).
"""
from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import logging
import queue
import re
import selectors
import signal
import threading
import time
from typing import Callable, Iterable

from .can_endpoint import Endpoint, Recording, _checked, _EndpointNode, _Recording
from .can_model import CLOCKS, EMULATED, WALL, CanFrame, Channel, Node, Pending, arbitration_key
from .can_protocol import _PreciseEpollSelector, _reduce_timer_slack, _TcpNode
from .can_timing import STUFFING_MODES

__all__ = ["CanHub", "CanFrame", "Endpoint", "Recording", "arbitration_key", "bench",
           "bench_throughput", "DEFAULT_PORT", "WALL", "EMULATED"]

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536                     # socketcand's default port
_CHANNEL_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,31}$")


class CanHub:
    """N emulated classic CAN channels served over the socketcand protocol on ``host:port``.

    ``channels``: names to create up front (None: a channel is created when first opened or
    attached; names are a letter then up to 31 of ``[A-Za-z0-9_.-]``). ``bitrate`` applies to every
    channel unless ``add_channel`` gives another. ``stuffing``: "none" | "worst" | "exact"
    (see bus.can_timing). ``clock``: "wall" (real time) or "emulated" (lockstep; bus.can_model).
    ``allow_new_channels=False`` refuses ``open`` of unknown names (the client then gets
    ``< error ... >`` and python-can raises CanError)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, bitrate: int = 500_000,
                 tx_queue_len: int = 64, stuffing: str = "worst", *,
                 channels: Iterable[str] | None = None, allow_new_channels: bool = True,
                 handshake_grace_s: float = 0.1, precise_timers: bool = True,
                 clock: str = WALL) -> None:
        if stuffing not in STUFFING_MODES:
            raise ValueError(f"stuffing must be one of {STUFFING_MODES}, got {stuffing!r}")
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
        if bitrate <= 0 or tx_queue_len < 1:
            raise ValueError("bitrate and tx_queue_len must be positive")
        self.host = host
        self._port = port
        self.bitrate = int(bitrate)
        self.tx_queue_len = int(tx_queue_len)
        self.stuffing = stuffing
        self.clock = clock
        self.allow_new_channels = allow_new_channels
        self.handshake_grace_s = handshake_grace_s
        self.precise_timers = precise_timers
        self._initial = list(channels or ())
        self._channels: dict[str, Channel] = {}
        self._clients: set[_TcpNode] = set()
        self._touched: list[Node] = []
        self._order = 0
        self._malformed: dict[str, int] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._waiting = 0
        self._gen = 0
        self._started = False
        self._stopped = False

    # -- lifecycle
    def start(self) -> "CanHub":
        if self._started:
            return self
        ready = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="can-hub", daemon=True)
        self._thread.start()
        ready.result(timeout=10)            # re-raises a bind error
        self._started = True
        return self

    def _run(self, ready: concurrent.futures.Future) -> None:
        precise = self.precise_timers and self.clock == WALL    # emulated: no timers to wait for
        if precise:
            _reduce_timer_slack()
        sel = _PreciseEpollSelector() if precise else selectors.DefaultSelector()
        loop = asyncio.SelectorEventLoop(sel)
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            for name in self._initial:
                self.add_channel(name)
            self._server = loop.run_until_complete(loop.create_server(
                lambda: _TcpNode(self), self.host, self._port, reuse_address=True))
            self._port = self._server.sockets[0].getsockname()[1]
        except BaseException as e:          # noqa: report any start failure to start()
            ready.set_exception(e)
            loop.close()
            return
        ready.set_result(None)
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    def stop(self) -> None:
        if not self._started or self._stopped:
            return
        self._stopped = True

        def _shutdown():
            self._server.close()
            for c in list(self._clients):
                if c.transport is not None:
                    c.transport.abort()
            for ch in self._channels.values():
                if ch.timer is not None:
                    ch.timer.cancel()
                for rec in ch.recordings:
                    rec.close()
                ch.recordings.clear()
            self._loop.call_soon(self._loop.stop)
        self._loop.call_soon_threadsafe(_shutdown)
        self._thread.join(timeout=10)
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> "CanHub":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        if not self._started:
            raise RuntimeError("the hub is not started")
        return self._port

    def bus_kwargs(self, channel: str, interface: str = "socketcand") -> dict:
        """Keyword arguments for ``can.Bus(**hub.bus_kwargs("robot3"))`` in a client process
        (``interface="shoal"`` for the binary mode)."""
        return {"interface": interface, "channel": channel, "host": self.host, "port": self.port}

    # -- channels and endpoints
    def add_channel(self, name: str, bitrate: int | None = None) -> None:
        """Create channel ``name`` (idempotent; ``bitrate`` overrides the hub's for it)."""
        if not _CHANNEL_RE.match(name):
            raise ValueError(f"bad channel name {name!r}")

        def _add():
            ch = self._channels.get(name)
            if ch is None:
                self._channels[name] = Channel(self, name, int(bitrate or self.bitrate), self.clock)
            elif bitrate:
                ch.bitrate = int(bitrate)
        self._call(_add) if self._started else _add()

    def channels(self) -> list[str]:
        return self._call(lambda: sorted(self._channels))

    def attach(self, channel: str, name: str = "devices", *,
               on_frame: Callable[[CanFrame], None] | None = None,
               queue: "queue.SimpleQueue | queue.Queue | None" = None,
               on_raw: Callable[[int, bytes, bool, float], None] | None = None) -> Endpoint:
        """An in-process node on ``channel`` (created if needed). Received frames go to
        ``on_raw(can_id, data, extended, timestamp)`` if given (hub thread, no ``CanFrame``
        made: the host's devices), else to ``on_frame`` (hub thread), else to ``queue`` (a new
        SimpleQueue by default)."""
        if not _CHANNEL_RE.match(channel):
            raise ValueError(f"bad channel name {channel!r}")
        q = queue if queue is not None else _new_queue()

        def _attach():
            ch = self._channel_for(channel, force=True)
            node = _EndpointNode(self, ch, self._unique_name(ch, name), on_frame, q, on_raw)
            ch.add(node)
            return node
        return Endpoint(self, self._call(_attach))

    def send_batch(self, items: Iterable[tuple[Endpoint, Iterable[tuple[int, bytes]], float | None]],
                   extended: bool = False, *, validate: bool = True) -> None:
        """``Endpoint.send_many`` for several endpoints (of any channels) in one hop to the hub's
        thread: ``items`` are ``(endpoint, frames, at)``; each endpoint's frames keep their order.
        ``validate=False``: the caller guarantees classic frames ``(can_id, data, extended)``
        with ``bytes`` data (bus.frames-checked bundles), and they are queued as they are."""
        batch = []
        for ep, frames, at in items:
            checked = _checked(frames, extended) if validate else frames
            if checked:
                batch.append((ep._node, checked, at))
        if batch:
            self._submit(batch, time.monotonic())

    def record(self, channel: str, path) -> Recording:
        """Capture ``channel``'s traffic (every frame, at its end-of-transmission time) to a candump
        ``.log`` file until ``stop()``."""
        def _record():
            ch = self._channel_for(channel, force=True)
            ch.advance()
            rec = _Recording(ch, path)
            ch.recordings.append(rec)
            return rec
        return Recording(self, self._call(_record))

    # -- observation
    def stats(self, channel: str | None = None, reset: bool = False) -> dict:
        """JSON-safe statistics of one channel, or of the hub (all channels) if None; ``reset``
        zeroes the counters afterwards (the next load is measured from now)."""
        def _stats():
            chans = [self._channels[channel]] if channel is not None else list(self._channels.values())
            out = {c.name: c.stats() for c in chans}
            if reset:
                for c in chans:
                    c.reset_stats()
            return out
        per = self._call(_stats)
        if channel is not None:
            return per[channel]
        return {"bitrate": self.bitrate, "stuffing": self.stuffing, "tx_queue_len": self.tx_queue_len,
                "clock": self.clock, "clients": len(self._clients), "malformed": dict(self._malformed),
                "malformed_total": sum(self._malformed.values()), "channels": per}

    def reset_stats(self, channel: str | None = None) -> None:
        self.stats(channel, reset=True)

    @property
    def malformed(self) -> int:
        return sum(self._malformed.values())

    def clients(self, channel: str) -> int:
        """Socket clients on ``channel`` that finished their handshake and are connected."""
        def count():
            ch = self._channels.get(channel)
            return 0 if ch is None else sum(1 for x in list(ch.nodes) if isinstance(x, _TcpNode) and x.armed())
        return self._call(count)

    def client_counts(self, channels: Iterable[str]) -> dict[str, int]:
        """``clients`` of several channels in one hop to the hub's thread."""
        names = list(channels)

        def count():
            out = {}
            for name in names:
                ch = self._channels.get(name)
                out[name] = 0 if ch is None else sum(
                    1 for x in ch.nodes if isinstance(x, _TcpNode) and x.armed())
            return out
        return self._call(count)

    def wait_clients(self, channel: str, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until ``n`` socket clients on ``channel`` have finished their handshake."""
        def armed():
            ch = self._channels.get(channel)
            return ch is not None and sum(
                1 for x in list(ch.nodes) if isinstance(x, _TcpNode) and x.armed()) >= n
        return self._wait(armed, timeout)

    def wait_idle(self, channel: str | None = None, timeout: float = 10.0) -> bool:
        """Wait until ``channel`` (or every channel) has nothing queued and nothing on the wire."""
        def idle():
            chans = [self._channels.get(channel)] if channel else list(self._channels.values())
            return all(c is not None and c.idle() for c in chans)
        return self._wait(idle, timeout)

    # -- internals
    def _wait(self, pred, timeout: float) -> bool:
        """Wait for ``pred`` (evaluated on the hub's thread) to hold; woken by the hub when a
        channel goes idle or a client finishes its handshake, so no polling loop stands in."""
        end = time.monotonic() + timeout
        with self._cond:
            self._waiting += 1
        try:
            while True:
                with self._cond:
                    gen = self._gen
                if self._call(pred):
                    return True
                left = end - time.monotonic()
                if left <= 0 or self._stopped:
                    return False
                with self._cond:
                    if self._gen == gen:
                        self._cond.wait(min(left, 0.5))
        finally:
            with self._cond:
                self._waiting -= 1

    def _notify_idle(self) -> None:
        if self._waiting:
            with self._cond:
                self._gen += 1
                self._cond.notify_all()

    def _call(self, fn):
        """Run ``fn`` on the hub's loop thread and return its result."""
        if threading.current_thread() is self._thread:
            return fn()
        if not self._started:
            raise RuntimeError("the hub is not started")
        if self._stopped:
            raise RuntimeError("the hub is stopped")
        fut = concurrent.futures.Future()

        def run():
            try:
                fut.set_result(fn())
            except BaseException as e:     # noqa: hand it to the caller
                fut.set_exception(e)
        self._loop.call_soon_threadsafe(run)
        return fut.result(timeout=10)

    def _submit(self, batch: list, t: float) -> None:
        def run():
            for node, frames, at in batch:
                node.submit_many(frames, t, at)
        if threading.current_thread() is self._thread:
            run()
        elif not self._stopped:
            self._loop.call_soon_threadsafe(run)

    def _channel_for(self, name: str, force: bool = False) -> Channel | None:
        ch = self._channels.get(name)
        if ch is None and (force or self.allow_new_channels) and _CHANNEL_RE.match(name):
            ch = self._channels[name] = Channel(self, name, self.bitrate, self.clock)
        return ch

    @staticmethod
    def _unique_name(ch: Channel, name: str) -> str:
        taken = {n.name for n in ch.nodes + ch.departed}
        if name not in taken:
            return name
        k = 2
        while f"{name}#{k}" in taken:
            k += 1
        return f"{name}#{k}"

    def _count_malformed(self, what: str, k: int = 1) -> None:
        self._malformed[what] = self._malformed.get(what, 0) + k

    def _flush(self) -> None:
        touched = self._touched
        if touched:
            for node in touched:
                node.flush()
            touched.clear()


def _new_queue():
    return queue.SimpleQueue()


# ------------------------------------------------------------------------------------ CLI, bench
def bench(*args, **kwargs) -> dict:
    """Round-trip latency and one client's throughput (bus.can_bench.bench)."""
    from .can_bench import bench as _bench
    return _bench(*args, **kwargs)


def bench_throughput(*args, **kwargs) -> dict:
    """Aggregate frames/s through the hub, N channels in parallel with the timing model on
    (bus.can_bench.bench_throughput)."""
    from .can_bench import bench_throughput as _bt
    return _bt(*args, **kwargs)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bus.can_hub", description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    p.add_argument("--bitrate", type=int, default=500_000)
    p.add_argument("--tx-queue-len", type=int, default=64)
    p.add_argument("--stuffing", choices=STUFFING_MODES, default="worst")
    p.add_argument("--clock", choices=CLOCKS, default=WALL,
                   help="wall: real time; emulated: no waiting, timestamps in emulated seconds")
    p.add_argument("--channels", default="", help="comma-separated names to create up front")
    p.add_argument("--stats-every", type=float, default=0.0, help="print stats JSON every N s")
    p.add_argument("--bench", action="store_true",
                   help="measure latency and aggregate throughput (bus.can_bench), print JSON")
    p.add_argument("--bench-channels", type=int, default=8, help="--bench: channels in parallel")
    p.add_argument("--bench-seconds", type=float, default=3.0, help="--bench: seconds per measurement")
    a = p.parse_args(argv)
    if a.bench:
        from .can_bench import bench_all
        print(json.dumps(bench_all(bitrate=a.bitrate, channels=a.bench_channels,
                                   seconds=a.bench_seconds), indent=2))
        return
    chans = [c for c in a.channels.split(",") if c]

    def _terminate(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _terminate)
    with CanHub(a.host, a.port, a.bitrate, a.tx_queue_len, a.stuffing, channels=chans,
                clock=a.clock) as hub:
        print(f"can hub on {a.host}:{hub.port}, {a.bitrate} bit/s, stuffing {a.stuffing}, "
              f"clock {a.clock}", flush=True)
        try:
            while True:
                time.sleep(a.stats_every or 3600)
                if a.stats_every:
                    print(json.dumps(hub.stats()), flush=True)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()