"""The timing and arbitration model of a classic CAN channel (the core of bus.can_hub).

One ``Channel`` per bus; its ``Node``s (a socket client, an in-process endpoint) each have a FIFO
transmit queue. The rules, the same in both clocks:

  * a frame holds the bus ``can_timing.frame_bits(dlc, extended, stuffing) / bitrate`` seconds;
  * a node's queue holds at most ``tx_queue_len`` frames waiting to start; a frame offered to a
    full queue is dropped and counted for that node. A node's frames leave in the order it sent
    them (a SocketCAN interface with its FIFO queue discipline);
  * when the bus goes idle, arbitration picks among the nodes' head frames the lowest identifier
    (``arbitration_key``); equal ids go first come, first served. Transmission is not preemptive;
  * a frame is delivered to every other node at the end of its transmission, stamped with that
    instant; its queueing delay is end - enqueue.

The clock is what differs:

  * ``"wall"`` (real-time runs): the monotonic clock of the hub's asyncio loop. A frame is
    enqueued when it reaches the hub; the channel waits for the wall clock (one asyncio timer for
    the frame on the wire) and delivers a frame no earlier than its end. If the loop wakes late,
    the frames that ended meanwhile are delivered at once with their exact timestamps (the
    schedule is kept in emulated time, so a late loop costs no capacity).
  * ``"emulated"`` (lockstep): a discrete-event schedule in emulated seconds, with no waiting.
    Each node has a *present*: the end of the last frame delivered to it, or the instant its
    submitter names (``at``: the host's devices name the tick's sim time), whichever is later;
    a frame it sends is enqueued at its present (a node reacts to what it heard in zero time).
    What a node submits at once (one write of a socket client, one ``send_many`` of an
    endpoint) is scheduled as soon as it reaches the hub, by the same rules, and delivered
    immediately with its emulated end-of-transmission timestamps; a frame some node queues
    while that is going on (an endpoint answering from its delivery callback) contends in
    arbitration with the frames still waiting. A queue's fill at an enqueue instant counts the
    node's frames scheduled to start after it, so drops at a full queue mean what they mean in
    wall time. What the schedule cannot do is revise the past: frames that reach the hub after
    others were already scheduled are fitted in after those (a real bus would have arbitrated
    them against frames queued at the same instant). Lockstep traffic never meets that case:
    the host's frames of a tick are all queued before a robot can answer, and a robot answers
    only after the tick's last frame (CLOCK_TICK) ended. So the lockstep schedule is the one a
    full discrete-event simulation gives: bit-deterministic, whatever the batching of the
    frames on the sockets, with statistics (bus load = busy time over emulated elapsed time,
    queueing delays, drops) that describe the bus at the scenario's control rate, whatever the
    wall-clock speed of the run.

Standard library only.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import NamedTuple

from .can_timing import frame_bits

WALL, EMULATED = "wall", "emulated"
CLOCKS = (WALL, EMULATED)
_INF = math.inf
_log = math.log



def _arbitrate(nodes, t: float):
    """Arbitration at instant ``t``: the head frame queued by then that wins (lowest order:
    id, then arrival), and the earliest enqueue time of a head frame still to come."""
    best = None
    earliest = _INF
    for node in nodes:
        if node.txq:
            f = node.txq[0]
            if f.enq <= t:
                if best is None or f.order < best.order:
                    best = f
            elif f.enq < earliest:
                earliest = f.enq
    return best, earliest

class CanFrame(NamedTuple):
    """A frame as an endpoint receives it. ``timestamp``: end of its transmission (monotonic
    seconds on a wall-clock hub, emulated seconds on an emulated one)."""
    can_id: int
    data: bytes
    timestamp: float
    is_extended_id: bool = False
    sender: str = ""
    channel: str = ""


def arbitration_key(can_id: int, extended: bool) -> int:
    """A number ordering frames as CAN arbitration does (smaller wins): the 11 base-id bits, then
    SRR/RTR and IDE (a standard data frame beats an extended frame of the same base id), then the
    18 extension bits."""
    if extended:
        return ((can_id >> 18) << 19) | (1 << 18) | (can_id & 0x3FFFF)
    return can_id << 19


def id_key(can_id: int, ext: bool) -> str:
    return f"0x{can_id:08X}" if ext else f"0x{can_id:03X}"


class Pending:
    """A frame waiting in a transmit queue, on the wire, or just transmitted."""
    __slots__ = ("order", "can_id", "data", "ext", "enq", "node", "bits", "dur", "start", "end")

    def __init__(self, order, can_id, data, ext, enq, node, bits, dur):
        self.order = order
        self.can_id = can_id
        self.data = data
        self.ext = ext
        self.enq = enq
        self.node = node
        self.bits = bits
        self.dur = dur
        self.start = 0.0
        self.end = 0.0


class DelayHistogram:
    """Mean, max and p99 of delays: geometric bins 2 % wide from 1 us."""
    __slots__ = ("n", "total", "max", "bins")
    _LOG = math.log(1.02)

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0
        self.max = 0.0
        self.bins: dict[int, int] = {}

    def add(self, d: float) -> None:
        self.n += 1
        self.total += d
        if d > self.max:
            self.max = d
        b = 0 if d < 1e-6 else int(math.log(d * 1e6) / self._LOG) + 1
        self.bins[b] = self.bins.get(b, 0) + 1

    @classmethod
    def merged(cls, parts) -> "DelayHistogram":
        out = cls()
        for h in parts:
            out.n += h.n
            out.total += h.total
            out.max = max(out.max, h.max)
            for b, k in h.bins.items():
                out.bins[b] = out.bins.get(b, 0) + k
        return out

    def quantile(self, q: float) -> float:
        if not self.n:
            return 0.0
        target, acc = q * self.n, 0
        for b in sorted(self.bins):
            acc += self.bins[b]
            if acc >= target:
                return min(self.max, 1e-6 * math.exp(b * self._LOG)) if b else 1e-6
        return self.max

    def as_dict(self) -> dict:
        return {"mean": self.total / self.n if self.n else 0.0, "p99": self.quantile(0.99),
                "max": self.max, "n": self.n}


_LOG_BIN = DelayHistogram._LOG


class Node:
    """A station on a channel: it transmits through its FIFO queue and hears the others' frames.
    ``hub`` provides ``tx_queue_len``, ``stuffing``, ``_order`` (the global enqueue sequence),
    ``_loop`` (time, call_soon, call_at), ``_touched`` (nodes with output to flush),
    ``_notify_idle()`` and ``_flush()``."""
    kind = "node"

    def __init__(self, hub, channel: "Channel", name: str) -> None:
        self.hub = hub
        self.channel = channel
        self.name = name
        self.txq: deque[Pending] = deque()
        self.starts: deque[float] = deque()   # emulated: start times of its scheduled frames
        self.present = channel.enow           # emulated: the instant its next frame is enqueued
        self.enqueued = 0        # frames accepted into the transmit queue (sent: delay.n)
        self.dropped = 0         # frames refused: transmit queue full
        self.first_drop: float | None = None
        self.discarded = 0       # frames still queued when the node left
        self.received = 0        # frames delivered to it
        self.rx_dropped = 0      # frames it could not take (slow reader, full queue)
        self.delay = DelayHistogram()
        self.connected = True
        self._others: list[Node] | None = None   # the channel's other nodes, cached ...
        self._others_of = None                   # ... for this membership (Channel.nodes_version)

    def submit(self, can_id: int, data: bytes, ext: bool, now: float) -> bool:
        return self.submit_many(((can_id, data, ext),), now) == 1

    def submit_many(self, frames, now: float | None = None, at: float | None = None) -> int:
        """Queue ``frames`` (``(can_id, data, extended)``, valid classic frames) in order; returns
        how many were accepted. ``now``: the wall-clock arrival (wall channels); ``at``: the
        emulated instant the sender names (emulated channels; the node's present if later)."""
        ch = self.channel
        if not self.connected:
            return 0
        hub = self.hub
        limit = hub.tx_queue_len
        txq = self.txq
        if ch.emulated:
            enq = self.present
            if at is not None and at > enq:
                enq = self.present = at
            if enq > ch.enow:
                ch.enow = enq
            starts = self.starts
            while starts and starts[0] <= enq:
                starts.popleft()
            backlog = len(starts)
        else:
            enq = hub._loop.time() if now is None else now
            backlog = 0
        if ch.emulated and not ch._running and not txq and not ch.recordings and ch.queues_empty():
            return self._transmit(frames, enq, limit - backlog)
        exact = ch.exact
        table = ch.bits_table
        rate = ch.bitrate
        accepted = 0
        order = hub._order
        append = txq.append
        room = limit - backlog - len(txq)
        for can_id, data, ext in frames:
            if room <= 0:
                self.dropped += 1
                if self.first_drop is None:
                    self.first_drop = enq
                continue
            room -= 1
            if exact:
                bits = frame_bits(len(data), ext, "exact", can_id=can_id, data=data)
            else:
                bits = table[len(data) + 9 * ext]
            order += 1
            if ext:
                append(Pending((arbitration_key(can_id, True) << 40) | order, can_id, data, True, enq,
                               self, bits, bits / rate))
            else:
                append(Pending((can_id << 59) | order, can_id, data, False, enq, self, bits, bits / rate))
            accepted += 1
        hub._order = order
        if accepted:
            self.enqueued += accepted
            ch.kick()
        return accepted

    def _transmit(self, frames, enq: float, room: int) -> int:
        """Emulated channel, nothing else queued: ``frames`` go on the bus at once, back to back
        from ``enq`` in their order (what arbitration does with one node's queue), without
        passing through the queue. If a delivery makes a node queue a frame (an endpoint
        answering from its callback), the rest of ``frames`` join this node's queue, in order
        and numbered before the newcomer, and arbitration takes over (``Channel._run_emulated``)."""
        ch = self.channel
        hub = self.hub
        exact = ch.exact
        table = ch.bits_table
        rate = ch.bitrate
        others = self._others
        if others is None or self._others_of is not ch.nodes_version:
            others = self._others = [n for n in ch.nodes if n is not self]
            self._others_of = ch.nodes_version
        starts = self.starts
        h = self.delay
        bins = h.bins
        by_id = ch.by_id
        base = hub._order
        frames = list(frames)
        hub._order = mark = base + len(frames)    # their arbitration numbers, reserved
        bus_free = ch.bus_free
        sent = bits_sum = 0
        dmax = h.max
        rest = None
        ch._running = True
        try:
            for j, (can_id, data, ext) in enumerate(frames):
                if room <= 0:
                    self.dropped += 1
                    if self.first_drop is None:
                        self.first_drop = enq
                    continue
                room -= 1
                if exact:
                    bits = frame_bits(len(data), ext, "exact", can_id=can_id, data=data)
                else:
                    bits = table[len(data) + 9 * ext]
                dur = bits / rate
                t = bus_free if bus_free >= enq else enq
                end = bus_free = t + dur
                starts.append(t)
                sent += 1
                bits_sum += bits
                k = can_id | (1 << 32) if ext else can_id
                by_id[k] = by_id.get(k, 0) + 1
                d = end - enq
                h.total += d                       # summed frame by frame: the same floats
                if d > dmax:                       # whatever the batches (bit-deterministic)
                    dmax = d
                b = 0 if d < 1e-6 else int(_log(d * 1e6) / _LOG_BIN) + 1
                bins[b] = bins.get(b, 0) + 1
                for node in others:
                    if node.present < end:
                        node.present = end
                    node.deliver(can_id, data, ext, end, self)
                if hub._order != mark:             # someone queued a frame: arbitration decides
                    rest = (j, frames)
                    break
        finally:
            ch.bus_free = bus_free
            h.n += sent
            h.max = dmax
            ch.bits += bits_sum
            self.enqueued += sent
            ch._running = False
        if rest is not None:
            j, frames = rest
            queued = []
            for k2 in range(j + 1, len(frames)):
                can_id, data, ext = frames[k2]
                if room <= 0:
                    self.dropped += 1
                    if self.first_drop is None:
                        self.first_drop = enq
                    continue
                room -= 1
                bits = (frame_bits(len(data), ext, "exact", can_id=can_id, data=data) if exact
                        else table[len(data) + 9 * ext])
                key = arbitration_key(can_id, True) if ext else can_id << 19
                queued.append(Pending((key << 40) | (base + k2 + 1), can_id, data, ext, enq, self,
                                      bits, bits / rate))
            self.enqueued += len(queued)
            self.txq.extendleft(reversed(queued))   # ahead of anything it queued meanwhile
            ch._run_emulated()
            return sent + len(queued)
        if bus_free > ch.enow:
            ch.enow = bus_free
        hub._notify_idle()
        hub._flush()
        return sent

    def deliver(self, can_id: int, data: bytes, ext: bool, end: float, sender: "Node") -> None:
        """A frame another node sent, transmitted until ``end``."""
        raise NotImplementedError

    def flush(self) -> None:
        pass

    @property
    def sent(self) -> int:
        """Frames transmitted (each has a queueing delay)."""
        return self.delay.n

    def stats(self) -> dict:
        return {"kind": self.kind, "connected": self.connected, "enqueued": self.enqueued,
                "sent": self.sent, "dropped": self.dropped, "first_drop_s": self.first_drop,
                "discarded": self.discarded,
                "received": self.received, "rx_dropped": self.rx_dropped,
                "queued": len(self.txq), "delay_s": self.delay.as_dict()}


DEPARTED_KEPT = 32     # nodes that left a channel reported one by one; the older ones only summed


class _Departed:
    """The nodes that left a channel longer ago than its last DEPARTED_KEPT, summed: their
    counters and one merged delay histogram (bounded: its bins are geometric)."""
    __slots__ = ("nodes", "enqueued", "sent", "dropped", "discarded", "received", "rx_dropped", "delay")

    def __init__(self) -> None:
        self.nodes = self.enqueued = self.sent = self.dropped = 0
        self.discarded = self.received = self.rx_dropped = 0
        self.delay = DelayHistogram()

    def fold(self, node: "Node") -> None:
        self.nodes += 1
        self.enqueued += node.enqueued
        self.sent += node.sent
        self.dropped += node.dropped
        self.discarded += node.discarded
        self.received += node.received
        self.rx_dropped += node.rx_dropped
        self.delay = DelayHistogram.merged((self.delay, node.delay))

    def stats(self) -> dict:
        return {"nodes": self.nodes, "enqueued": self.enqueued, "sent": self.sent, "dropped": self.dropped,
                "discarded": self.discarded, "received": self.received, "rx_dropped": self.rx_dropped,
                "delay_s": self.delay.as_dict()}


class Channel:
    """One emulated bus. ``clock``: ``"wall"`` or ``"emulated"`` (see the module's docstring)."""

    def __init__(self, hub, name: str, bitrate: int, clock: str = WALL) -> None:
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
        self.hub = hub
        self.name = name
        self.bitrate = bitrate
        self.clock = clock
        self.emulated = clock == EMULATED
        self.enow = 0.0                     # emulated: the latest instant the channel reached
        self.nodes: list[Node] = []
        self.nodes_version = object()           # replaced at every change of membership
        self.departed: list[Node] = []          # the latest DEPARTED_KEPT nodes that left, each by name
        self.folded = _Departed()               # older ones, summed: a hub that runs for days stays bounded
        self.current: Pending | None = None
        self.bus_free = 0.0
        self.timer = None
        self.kicked = False
        self._running = False
        self.recordings: list = []
        self._bits_table: list[int] | None = None
        self._bits_stuffing = None
        self.reset_stats()

    @property
    def bitrate(self) -> int:
        return self._bitrate

    @bitrate.setter
    def bitrate(self, value: int) -> None:
        if getattr(self, "_bitrate", None) not in (None, value):
            self._busy_folded = self.busy
            self._bits_folded = self.bits
        self._bitrate = int(value)

    @property
    def busy(self) -> float:
        """Seconds the bus was busy: bits sent over the bitrate (exact, whatever the order in
        which frames were accounted)."""
        return self._busy_folded + (self.bits - self._bits_folded) / self._bitrate

    @property
    def frames(self) -> int:
        """Frames transmitted since the statistics were reset."""
        return sum(self.by_id.values())

    def now(self) -> float:
        """The channel's present: emulated, or the hub loop's monotonic clock."""
        if self.emulated:
            return self.enow
        loop = self.hub._loop
        return loop.time() if loop is not None else time.monotonic()

    def reset_stats(self) -> None:
        self.t0 = self.now()
        self.bits = 0
        self._busy_folded = 0.0             # busy time of bits sent at an earlier bitrate
        self._bits_folded = 0
        self.by_id: dict[int, int] = {}
        self.late = DelayHistogram()        # wall: how long after its end a frame was delivered
        for n in self.nodes:
            n.enqueued = n.dropped = n.discarded = n.received = n.rx_dropped = 0
            n.first_drop = None
            n.delay = DelayHistogram()
        self.departed.clear()
        self.folded = _Departed()

    @property
    def exact(self) -> bool:
        return self.hub.stuffing == "exact"

    @property
    def bits_table(self) -> list[int]:
        """Bits of a frame by ``dlc + 9 * extended`` (stuffing "none" or "worst")."""
        t = self._bits_table
        if t is None or self._bits_stuffing != self.hub.stuffing:
            stuffing = self._bits_stuffing = self.hub.stuffing
            mode = "worst" if stuffing == "exact" else stuffing     # unused in exact mode
            t = self._bits_table = [frame_bits(n, ext, mode) for ext in (False, True) for n in range(9)]
        return t

    def frame_bits(self, can_id: int, data: bytes, ext: bool) -> int:
        if self.hub.stuffing == "exact":
            return frame_bits(len(data), ext, "exact", can_id=can_id, data=data)
        return self.bits_table[len(data) + 9 * ext]

    # -- scheduling
    def kick(self) -> None:
        if self.emulated:
            self.advance()                  # nothing to wait for: schedule it now
        elif self.current is None and not self.kicked:
            self.kicked = True
            self.hub._loop.call_soon(self.advance)

    def advance(self) -> None:
        """Bring the channel up to the present: finish every transmission that ended, run
        arbitration at each idle instant, and (wall clock) set a timer for the frame now on the
        wire. On an emulated channel the present is "everything queued": it runs to idle."""
        if self.emulated:
            self._run_emulated()
            return
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        self.kicked = False
        loop = self.hub._loop
        now = loop.time()
        nodes = self.nodes
        while True:
            cur = self.current
            if cur is not None:
                if cur.end > now:
                    self.timer = loop.call_at(cur.end, self.advance)
                    break
                self.current = None
                self.bus_free = cur.end
                self._complete(cur, now)
            t = self.bus_free
            best, earliest = _arbitrate(nodes, t)
            if best is None:
                if earliest == _INF:
                    self.hub._notify_idle()
                    break
                t = earliest                   # the bus was idle: the next frame starts on arrival
                for node in nodes:
                    if node.txq:
                        f = node.txq[0]
                        if f.enq <= t and (best is None or f.order < best.order):
                            best = f
            best.node.txq.popleft()
            best.start = t
            best.end = t + best.dur
            self.current = best
        self.hub._flush()

    def _run_emulated(self) -> None:
        """The emulated schedule: transmit everything queued, in arbitration order, each frame
        from max(bus free, its enqueue instant), delivering it at its end. Frames a delivery
        causes (an endpoint answering from its callback) join the queues and the arbitration
        (re-entrant calls leave them to the loop already running)."""
        if self._running:
            return
        self._running = True
        hub = self.hub
        nodes = self.nodes
        complete = self._complete
        try:
            while True:
                busy = None
                contenders = 0
                for node in nodes:
                    if node.txq:
                        contenders += 1
                        busy = node
                if not contenders:
                    break
                if contenders == 1:
                    # one node has frames: they leave in its FIFO order, back to back from the
                    # instant each is enqueued, until a delivery makes someone queue a frame
                    # (then arbitration decides again). _complete, inlined: the hot loop.
                    if self.recordings:
                        others = None
                    else:
                        others = [n for n in nodes if n is not busy]
                    q = busy.txq
                    starts = busy.starts
                    h = busy.delay
                    bins = h.bins
                    by_id = self.by_id
                    mark = hub._order
                    bus_free = self.bus_free
                    n_sent = 0
                    bits = 0
                    dmax = h.max
                    while q:
                        f = q.popleft()
                        t = bus_free if bus_free >= f.enq else f.enq
                        f.start = t
                        f.end = end = bus_free = t + f.dur
                        starts.append(t)
                        if others is None:
                            self.bus_free = bus_free
                            complete(f, _INF)
                        else:
                            n_sent += 1
                            bits += f.bits
                            k = f.can_id | (1 << 32) if f.ext else f.can_id
                            by_id[k] = by_id.get(k, 0) + 1
                            d = end - f.enq
                            h.total += d
                            if d > dmax:
                                dmax = d
                            b = 0 if d < 1e-6 else int(_log(d * 1e6) / _LOG_BIN) + 1
                            bins[b] = bins.get(b, 0) + 1
                            for node in others:
                                if node.present < end:
                                    node.present = end
                                node.deliver(f.can_id, f.data, f.ext, end, busy)
                        if hub._order != mark:
                            break
                    self.bus_free = bus_free
                    if n_sent:
                        h.n += n_sent
                        h.max = dmax
                        self.bits += bits
                    continue
                t = self.bus_free                  # several: the lowest id among the head frames
                best, earliest = _arbitrate(nodes, t)
                if best is None:
                    t = earliest
                    for node in nodes:
                        if node.txq:
                            f = node.txq[0]
                            if f.enq <= t and (best is None or f.order < best.order):
                                best = f
                node = best.node
                node.txq.popleft()
                best.start = t
                best.end = self.bus_free = t + best.dur
                node.starts.append(t)
                complete(best, _INF)
        finally:
            self._running = False
        if self.bus_free > self.enow:
            self.enow = self.bus_free
        hub._notify_idle()
        hub._flush()

    def _complete(self, f: Pending, now: float) -> None:
        """Account for a transmission that ended and deliver the frame to the other nodes."""
        self.bits += f.bits
        k = f.can_id | (1 << 32) if f.ext else f.can_id
        by_id = self.by_id
        by_id[k] = by_id.get(k, 0) + 1
        end = f.end
        sender = f.node
        h = sender.delay                          # DelayHistogram.add, inlined (every frame)
        d = end - f.enq
        h.n += 1                                  # (the sender's frames sent)
        h.total += d
        if d > h.max:
            h.max = d
        b = 0 if d < 1e-6 else int(_log(d * 1e6) / _LOG_BIN) + 1
        bins = h.bins
        bins[b] = bins.get(b, 0) + 1
        if self.emulated:
            for node in self.nodes:
                if node is not sender:
                    if node.present < end:
                        node.present = end
                    node.deliver(f.can_id, f.data, f.ext, end, sender)
        else:
            h = self.late                         # delivery lateness, DelayHistogram.add inlined
            d = now - end if now > end else 0.0
            h.n += 1
            h.total += d
            if d > h.max:
                h.max = d
            b = 0 if d < 1e-6 else int(_log(d * 1e6) / _LOG_BIN) + 1
            bins = h.bins
            bins[b] = bins.get(b, 0) + 1
            for node in self.nodes:
                if node is not sender:
                    node.deliver(f.can_id, f.data, f.ext, end, sender)
        if self.recordings:
            for rec in self.recordings:
                rec.write(f.can_id, f.data, f.ext, end)

    # -- membership
    def add(self, node: Node) -> None:
        node.present = max(node.present, self.enow)
        self.nodes.append(node)
        self.nodes_version = object()

    def remove(self, node: Node) -> None:
        if node in self.nodes:
            self.nodes.remove(node)
            self.nodes_version = object()
            node.discarded += len(node.txq)
            node.txq.clear()
            node.connected = False
            self.departed.append(node)
            if len(self.departed) > DEPARTED_KEPT:
                self.folded.fold(self.departed.pop(0))

    def queues_empty(self) -> bool:
        for n in self.nodes:
            if n.txq:
                return False
        return True

    def idle(self) -> bool:
        return self.current is None and self.queues_empty()

    def stats(self) -> dict:
        self.advance()
        now = self.now()
        busy = self.busy
        if self.current is not None and self.current.start < now:
            busy += min(now, self.current.end) - self.current.start
        elapsed = max(now - self.t0, 1e-9)
        everyone = self.departed + self.nodes
        nodes = {n.name: n.stats() for n in everyone}
        out = {
            "bitrate": self.bitrate, "clock": self.clock, "elapsed_s": elapsed, "frames": self.frames,
            "bits": self.bits, "busy_s": busy, "load": min(1.0, busy / elapsed),
            "delay_s": DelayHistogram.merged([self.folded.delay] + [n.delay for n in everyone]).as_dict(),
            "dropped": self.folded.dropped + sum(n["dropped"] for n in nodes.values()),
            "drops": {k: v["dropped"] for k, v in nodes.items() if v["dropped"]},
            "queued": sum(len(n.txq) for n in self.nodes) + (self.current is not None),
            "frames_by_id": {id_key(k & 0xFFFFFFFF, k >> 32): v for k, v in sorted(
                self.by_id.items(), key=lambda kv: id_key(kv[0] & 0xFFFFFFFF, kv[0] >> 32))},
            "nodes": nodes,
            "departed_folded": self.folded.stats(),
        }
        if not self.emulated:
            out["late_s"] = self.late.as_dict()
        return out
