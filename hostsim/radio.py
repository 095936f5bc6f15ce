"""The radio channel between robots, built on bus.impairments.

``RadioChannel`` replaces "hand last tick's broadcasts to every robot in range" with a channel
that can delay, lose, duplicate and reorder, lose by distance (log-distance path loss with
shadowing), by obstacles (line of sight) and by partitions in time windows. Every copy is
counted in one ``LinkStats`` ("radio").

One broadcast from src, for every live dst != src, in this order:
  1. farther than ``range_m`` (centre to centre, as ``sensors.radio_links``): not a
     transmission at all, not counted;
  2. counted as sent, then dropped with cause
       "partition"  a Partition active at t_s separates src and dst,
       "blocked"    ``line_of_sight`` is on and ``world.segment_blocked`` says an obstacle is in
                    the way (one vectorised call per broadcast),
       "range"      the path-loss model says the signal is below the receiver's sensitivity;
  3. otherwise handed to the directed Link (src, dst), which applies its LinkSpec.
Drops in step 2 do not advance the link's Gilbert-Elliott chain (the message never reached
that channel); shadowing draws come from the link's own RNG, before the link's draws.

Each directed pair (src, dst) has its own Link and ``random.Random`` from
``link_rng(seed, src, dst)``, created lazily: the draws of one pair never depend on traffic on
another, nor on the order pairs were first used. The links decide each message's fate
(``Link.decide``: loss, duplicates, due times under their FIFO rule); the channel keeps one
queue per receiver, so ``deliver`` pops what is due without visiting every link. Pairs whose
spec is clean and that need no shadowing draw skip the Link object altogether (same
behaviour, same counters, no draws).

Observers: with ``drop_log`` set to a list, every dropped copy is appended to it as
(t_s, src, dsts, cause) (recorders read it; the channel's behaviour and draws are unchanged).

Spec per pair: ``per_robot[i]`` overrides ``spec`` for links from or to robot i; when both ends
have an override, the sender's wins (``spec_for(src, dst)``).

Robots are discs centred on their poses (N, 3) ``[x_m, y_m, theta_rad]``; times are seconds on
the caller's clock.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from operator import itemgetter
from typing import Sequence

import numpy as np

from bus.impairments import CAUSE_BURST, CAUSE_RANDOM, DUE_EPS_S, Link, LinkSpec, LinkStats, Window, link_rng

from ._kernels import radio_direct

CAUSE_RANGE = "range"
CAUSE_BLOCKED = "blocked"
CAUSE_PARTITION = "partition"
_due_src = itemgetter(0, 1)
_src = itemgetter(0)


@dataclass(frozen=True)
class PathLoss:
    """Log-distance path loss: PL(d) = PL0 + 10 n log10(d / d0) + X, X ~ N(0, shadowing_db).

    exponent n (2 free space, 2.5-4 indoors), ref_distance_m d0, ref_loss_db PL0 at d0 (dB),
    tx_power_dbm, sensitivity_dbm, shadowing_db (sigma of the log-normal shadowing, dB).
    A copy is lost when tx_power - PL(d) < sensitivity. Distances below d0 count as d0.
    With shadowing 0 this is a hard range threshold at ``max_range_m``; with shadowing > 0 a
    soft edge: P(lost) = Q(margin(d) / sigma), 0.5 exactly at ``max_range_m``.
    """
    exponent: float = 2.5
    ref_distance_m: float = 1.0
    ref_loss_db: float = 40.0
    tx_power_dbm: float = 0.0
    sensitivity_dbm: float = -80.0
    shadowing_db: float = 0.0

    def __post_init__(self):
        for name in ("exponent", "ref_distance_m", "ref_loss_db", "tx_power_dbm",
                     "sensitivity_dbm", "shadowing_db"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"PathLoss.{name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        if self.exponent <= 0.0:
            raise ValueError(f"PathLoss.exponent must be > 0, got {self.exponent}")
        if self.ref_distance_m <= 0.0:
            raise ValueError(f"PathLoss.ref_distance_m must be > 0, got {self.ref_distance_m}")
        if self.shadowing_db < 0.0:
            raise ValueError(f"PathLoss.shadowing_db must be >= 0, got {self.shadowing_db}")

    def mean_loss_db(self, d_m):
        """PL0 + 10 n log10(d / d0), in dB (no shadowing); d clamped to >= d0. Scalar or array."""
        d = np.maximum(np.asarray(d_m, dtype=np.float64), self.ref_distance_m)
        out = self.ref_loss_db + 10.0 * self.exponent * np.log10(d / self.ref_distance_m)
        return float(out) if np.ndim(out) == 0 else out

    def margin_db(self, d_m):
        """Link margin without shadowing: tx_power - PL(d) - sensitivity, dB (>= 0 heard)."""
        m = self.tx_power_dbm - self.sensitivity_dbm - np.asarray(self.mean_loss_db(d_m))
        return float(m) if np.ndim(m) == 0 else m

    @property
    def max_range_m(self) -> float:
        """Distance where the mean margin is 0 (the hard edge when shadowing is 0)."""
        budget = self.tx_power_dbm - self.sensitivity_dbm - self.ref_loss_db
        if budget < 0.0:
            return 0.0
        return self.ref_distance_m * 10.0 ** (budget / (10.0 * self.exponent))

    def loss_probability(self, d_m):
        """P(copy lost at distance d): step at max_range_m without shadowing, else
        Q(margin / sigma) = erfc(margin / (sigma sqrt 2)) / 2. Scalar or array."""
        m = np.asarray(self.margin_db(d_m), dtype=np.float64)
        if self.shadowing_db == 0.0:
            p = (m < 0.0).astype(np.float64)
        else:
            erfc = np.vectorize(math.erfc, otypes=[np.float64])
            p = 0.5 * erfc(m / (self.shadowing_db * math.sqrt(2.0)))
        return float(p) if np.ndim(p) == 0 else p


@dataclass(frozen=True)
class Partition:
    """From t_start_s to t_end_s (half-open, as Window) robots in group_a cannot hear those in
    group_b and vice versa; group_b None means everybody else. With ``isolate_a`` robots in
    group_a cannot hear each other either (``Partition.blackout``)."""
    t_start_s: float
    t_end_s: float
    group_a: frozenset[int]
    group_b: frozenset[int] | None = None
    isolate_a: bool = False

    def __post_init__(self):
        w = Window(self.t_start_s, self.t_end_s)          # validates the times
        object.__setattr__(self, "t_start_s", w.t_start_s)
        object.__setattr__(self, "t_end_s", w.t_end_s)
        a = frozenset(int(i) for i in self.group_a)
        if not a:
            raise ValueError("Partition.group_a must not be empty")
        object.__setattr__(self, "group_a", a)
        if self.group_b is not None:
            b = frozenset(int(i) for i in self.group_b)
            if a & b:
                raise ValueError(f"Partition groups overlap: {sorted(a & b)}")
            object.__setattr__(self, "group_b", b)
        object.__setattr__(self, "isolate_a", bool(self.isolate_a))

    @classmethod
    def blackout(cls, t_start_s: float, t_end_s: float, robots) -> "Partition":
        """Those robots hear nobody and nobody hears them, from t_start_s to t_end_s."""
        return cls(t_start_s, t_end_s, frozenset(robots), None, isolate_a=True)

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s < self.t_end_s

    def separates(self, t_s: float, i: int, j: int) -> bool:
        """Whether this partition stops i and j hearing each other at t_s (symmetric)."""
        if i == j or not self.active(t_s):
            return False
        a = self.group_a
        if self.isolate_a and i in a and j in a:
            return True
        b_i = (i not in a) if self.group_b is None else (i in self.group_b)
        b_j = (j not in a) if self.group_b is None else (j in self.group_b)
        return (i in a and b_j) or (j in a and b_i)

    def masks(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(in_a (n,), in_b (n,)) bool membership of robots 0..n-1."""
        in_a = np.zeros(n, dtype=bool)
        in_a[[i for i in self.group_a if 0 <= i < n]] = True
        if self.group_b is None:
            in_b = ~in_a
        else:
            in_b = np.zeros(n, dtype=bool)
            in_b[[i for i in self.group_b if 0 <= i < n]] = True
        return in_a, in_b


class RadioChannel:
    """Directed radio links between n_robots robots (see the module docstring).

    ``broadcast`` (or ``broadcast_many`` for a whole tick's outbox) puts copies in flight;
    ``deliver(t_s)`` hands out, per dst, the (src, payload) copies due by t_s, ordered by due
    time, then ascending src, then send order. ``stats`` counts everything ("radio").
    """

    def __init__(self, n_robots: int, range_m: float, spec: LinkSpec = LinkSpec(), seed: int = 0,
                 *, per_robot: dict[int, LinkSpec] | None = None, path_loss: PathLoss | None = None,
                 line_of_sight: bool = False, partitions: Sequence[Partition] = ()) -> None:
        self.n = int(n_robots)
        if self.n < 0:
            raise ValueError(f"n_robots must be >= 0, got {n_robots!r}")
        self.range_m = float(range_m)
        if not (self.range_m >= 0.0):
            raise ValueError(f"range_m must be >= 0 (math.inf for none), got {range_m!r}")
        if not isinstance(spec, LinkSpec):
            raise TypeError(f"spec must be a LinkSpec, got {type(spec).__name__}")
        self.spec = spec
        self.seed = int(seed)
        self.per_robot: dict[int, LinkSpec] = {}
        for i, s in (per_robot or {}).items():
            if not 0 <= int(i) < self.n:
                raise ValueError(f"per_robot id {i} is not a robot (0..{self.n - 1})")
            if not isinstance(s, LinkSpec):
                raise TypeError(f"per_robot[{i}] must be a LinkSpec, got {type(s).__name__}")
            self.per_robot[int(i)] = s
        self.path_loss = path_loss
        self.line_of_sight = bool(line_of_sight)
        self.partitions: tuple[Partition, ...] = tuple(partitions)
        for p in self.partitions:
            bad = [i for i in p.group_a | (p.group_b or frozenset()) if not 0 <= i < self.n]
            if bad:
                raise ValueError(f"partition names robots that do not exist: {sorted(bad)}")
        self._part_masks = [p.masks(self.n) for p in self.partitions]
        self.stats = LinkStats("radio")
        self.links: dict[tuple[int, int], Link] = {}
        self._shadowing = path_loss is not None and path_loss.shadowing_db > 0.0
        # Fast path: per pair, whether it goes through a Link (False: clean, no draws needed).
        needs = (not spec.is_clean) or self._shadowing
        self._needs_link = np.full((self.n, self.n), needs, dtype=bool)
        for i, s in self.per_robot.items():           # receiver's override first, sender's last
            self._needs_link[:, i] = (not s.is_clean) or self._shadowing
        for i, s in self.per_robot.items():
            self._needs_link[i, :] = (not s.is_clean) or self._shadowing
        self._plain = not self._needs_link.any() and path_loss is None and not self.line_of_sight
        # Copies in flight, per dst. Through Links: a heap of (due_s, src, seq, latency_ms,
        # payload); the links decide (Link.decide), the channel queues, so one receiver's
        # copies from all senders come out of one place. Clean pairs' copies (due at once):
        # one batch sent at _direct_t, as (src, payload) lists per dst, handed out as they
        # are; a send at another time first spills the batch into the heaps.
        self._queue: list[list[tuple[float, int, int, float, bytes]]] = [[] for _ in range(self.n)]
        self._seq = 0
        self._direct: list[list[tuple[int, bytes]]] = [[] for _ in range(self.n)]
        self._direct_t: float | None = None
        self._direct_count = 0
        self._direct_sorted = True       # batch appended in ascending src order
        self._direct_src = -1
        # Observers (recorders): when a list, every dropped copy is appended as
        # (t_s, src, dsts (ndarray), cause); None (the default) records nothing.
        self.drop_log: list | None = None

    # ------------------------------------------------------------------ links
    def spec_for(self, src: int, dst: int) -> LinkSpec:
        """The spec of link src -> dst: per_robot[src], else per_robot[dst], else spec."""
        s = self.per_robot.get(src)
        if s is None:
            s = self.per_robot.get(dst, self.spec)
        return s

    def link(self, src: int, dst: int) -> Link:
        """The Link src -> dst (created on first use): its spec, rng and Gilbert-Elliott state.
        The channel queues the copies itself (``Link.decide``), and pairs on the clean direct
        path never consult their Link."""
        key = (src, dst)
        lk = self.links.get(key)
        if lk is None:
            lk = Link(self.spec_for(src, dst), link_rng(self.seed, src, dst), self.stats)
            self.links[key] = lk
        return lk

    @property
    def in_flight(self) -> int:
        """Copies scheduled and not yet delivered."""
        return self._direct_count + sum(len(q) for q in self._queue)

    def _direct_open(self, t_s: float, src: int) -> list[list[tuple[int, bytes]]]:
        """The per-dst lists of the direct batch at t_s, about to receive copies from src."""
        if self._direct_t != t_s:
            if self._direct_t is not None and self._direct_count:
                self._spill()
            self._direct_t = t_s
            self._direct_sorted, self._direct_src = True, -1
        if src < self._direct_src:
            self._direct_sorted = False
        self._direct_src = src
        return self._direct

    def _spill(self) -> None:
        """Move the pending direct batch into the per-dst heaps (due at its send time)."""
        t, seq = self._direct_t, self._seq
        for dst, items in enumerate(self._direct):
            q = self._queue[dst]
            for src, payload in items:
                heapq.heappush(q, (t, src, seq, 0.0, payload))
                seq += 1
        self._seq = seq
        self._direct = [[] for _ in range(self.n)]
        self._direct_count = 0
        self._direct_t = None

    # ------------------------------------------------------------------ sending
    def _check(self, poses, alive) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(poses, dtype=np.float64).reshape(self.n, -1)[:, :2]
        if alive is None:
            ok = np.ones(self.n, dtype=bool)
        else:
            ok = np.asarray(alive, dtype=bool).reshape(-1)
            if len(ok) != self.n:
                raise ValueError(f"alive mask has {len(ok)} entries for {self.n} robots")
        return xy, ok

    def _separated(self, t_s: float, src: int) -> np.ndarray | None:
        """(n,) bool: dsts a partition active at t_s separates from src; None if none active."""
        out = None
        for p, (in_a, in_b) in zip(self.partitions, self._part_masks):
            if not p.active(t_s):
                continue
            m = np.zeros(self.n, dtype=bool)
            if in_a[src]:
                m |= in_b
                if p.isolate_a:
                    m |= in_a
            if in_b[src]:
                m |= in_a
            out = m if out is None else (out | m)
        return out

    def broadcast(self, t_s: float, src: int, payload: bytes, poses: np.ndarray,
                  world=None, alive=None) -> None:
        """src transmits payload at t_s to every live robot in range (see the module docstring).
        A dead src sends nothing. ``world`` is needed only with line_of_sight."""
        src = int(src)
        if not 0 <= src < self.n:
            raise ValueError(f"src {src} is not a robot (0..{self.n - 1})")
        xy, ok = self._check(poses, alive)
        if not ok[src]:
            return
        d = np.hypot(xy[:, 0] - xy[src, 0], xy[:, 1] - xy[src, 1])
        cand = ok & (d <= self.range_m)
        cand[src] = False
        dsts = np.flatnonzero(cand)
        self._transmit(t_s, src, payload, dsts, d[dsts], xy, world)

    def broadcast_many(self, t_s: float, payloads: Sequence[bytes | None], poses: np.ndarray,
                       world=None, alive=None) -> None:
        """Every robot i with payloads[i] not None broadcasts at t_s, in ascending i: the same
        result as calling ``broadcast`` for each, with the geometry computed once."""
        if len(payloads) != self.n:
            raise ValueError(f"{len(payloads)} payloads for {self.n} robots")
        xy, ok = self._check(poses, alive)
        srcs = [i for i, (p, live) in enumerate(zip(payloads, ok.tolist())) if p is not None and live]
        if not srcs:
            return
        if self._plain and not any(p.active(t_s) for p in self.partitions):
            # Clean everywhere, no geometry beyond range: straight to the inboxes, in C
            # (hostsim/_kernels.c radio_direct: the range test below, sender by sender).
            direct = self._direct_open(t_s, srcs[0])
            self._direct_src = srcs[-1]
            k = radio_direct(np.ascontiguousarray(poses, dtype=np.float64).reshape(self.n, 3), ok, srcs,
                             self.range_m, self.n, [(src, payloads[src]) for src in srcs], direct)
            self.stats.sent += k
            self._direct_count += k
            return
        dx = xy[None, :, 0] - xy[srcs, None, 0]
        dy = xy[None, :, 1] - xy[srcs, None, 1]
        d = np.hypot(dx, dy)                                   # (S, n)
        cand = ok[None, :] & (d <= self.range_m)
        cand[np.arange(len(srcs)), srcs] = False
        for row, src in enumerate(srcs):
            dsts = np.flatnonzero(cand[row])
            self._transmit(t_s, src, payloads[src], dsts, d[row, dsts], xy, world)

    def _transmit(self, t_s: float, src: int, payload: bytes, dsts: np.ndarray,
                  dist: np.ndarray, xy: np.ndarray, world) -> None:
        """Copies to in-range live dsts (ascending): count, drop by cause, or hand to links."""
        if len(dsts) == 0:
            return
        stats = self.stats
        keep = np.ones(len(dsts), dtype=bool)
        sep = self._separated(t_s, src)
        if sep is not None:
            cut = sep[dsts]
            if cut.any():
                k = int(cut.sum())
                stats.sent += k
                stats.count_drop(CAUSE_PARTITION, k)
                keep &= ~cut
                if self.drop_log is not None:
                    self.drop_log.append((t_s, src, dsts[cut], CAUSE_PARTITION))
        if self.line_of_sight and keep.any():
            if world is None:
                raise ValueError("line_of_sight needs the world")
            idx = np.flatnonzero(keep)
            q = xy[dsts[idx]]
            p = np.broadcast_to(xy[src], q.shape)
            hit = np.asarray(world.segment_blocked(p, q), dtype=bool)
            if hit.any():
                k = int(hit.sum())
                stats.sent += k
                stats.count_drop(CAUSE_BLOCKED, k)
                keep[idx[hit]] = False
                if self.drop_log is not None:
                    self.drop_log.append((t_s, src, dsts[idx[hit]], CAUSE_BLOCKED))
        pl = self.path_loss
        margin = None
        if pl is not None and keep.any():
            margin = np.asarray(pl.margin_db(dist), dtype=np.float64).reshape(-1)
            if not self._shadowing:
                far = keep & (margin < 0.0)
                if far.any():
                    k = int(far.sum())
                    stats.sent += k
                    stats.count_drop(CAUSE_RANGE, k)
                    keep &= ~far
                    if self.drop_log is not None:
                        self.drop_log.append((t_s, src, dsts[far], CAUSE_RANGE))
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return
        needs = self._needs_link[src, dsts[idx]]
        if not needs.all():
            direct = self._direct_open(t_s, src)
        if not needs.any():                             # all clean: straight to the inboxes
            stats.sent += len(idx)
            self._direct_count += len(idx)
            item = (src, payload)
            for dst in dsts[idx].tolist():
                direct[dst].append(item)
            return
        links, queue, seq = self.links, self._queue, self._seq
        sigma = pl.shadowing_db if self._shadowing else 0.0
        margins = margin[idx].tolist() if margin is not None else None
        for n_i, (dst, via_link) in enumerate(zip(dsts[idx].tolist(), needs.tolist())):
            if not via_link:
                stats.sent += 1
                self._direct_count += 1
                direct[dst].append((src, payload))
                continue
            lk = links.get((src, dst)) or self.link(src, dst)
            if sigma > 0.0 and lk.rng.gauss(0.0, sigma) > margins[n_i]:
                lk.drop(payload, CAUSE_RANGE)
                if self.drop_log is not None:
                    self.drop_log.append((t_s, src, np.array([dst]), CAUSE_RANGE))
                continue
            if self.drop_log is None:
                fates = lk.decide(t_s)
            else:
                bursts = stats.dropped_by_cause.get(CAUSE_BURST, 0)
                fates = lk.decide(t_s)
                if not fates:                        # lost by its Link: a burst or at random
                    cause = CAUSE_BURST if stats.dropped_by_cause.get(CAUSE_BURST, 0) != bursts else CAUSE_RANDOM
                    self.drop_log.append((t_s, src, np.array([dst]), cause))
            for due, lat_ms in fates:
                heapq.heappush(queue[dst], (due, src, seq, lat_ms, payload))
                seq += 1
        self._seq = seq

    # ------------------------------------------------------------------ receiving
    def deliver(self, t_s: float) -> list[list[tuple[int, bytes]]]:
        """Per dst (list of n lists), the (src, payload) copies due by t_s: by due time, then
        ascending src, then send order. Copies for robots that died since are still returned
        (the caller decides what a dead robot's inbox means)."""
        out: list[list[tuple[int, bytes]]] = [[] for _ in range(self.n)]
        limit = t_s + DUE_EPS_S
        stats = self.stats
        pop = heapq.heappop
        t_direct = self._direct_t
        direct = self._direct if (t_direct is not None and t_direct <= limit) else None
        if direct is not None:
            if self._direct_count:
                stats.record_latency(0.0, self._direct_count)
            presorted = self._direct_sorted
        for dst, q in enumerate(self._queue):
            d = direct[dst] if direct is not None else None
            if not (q and q[0][0] <= limit):
                if d:
                    if not presorted:
                        d.sort(key=_src)        # stable: send order kept within a src
                    out[dst] = d
                continue
            items = [(t_direct, src, payload) for src, payload in d] if d else []
            lats = []
            while q and q[0][0] <= limit:
                due, src, _, lat_ms, payload = pop(q)
                items.append((due, src, payload))
                lats.append(lat_ms)
            stats.record_latencies(lats)
            if len(items) > 1:
                items.sort(key=_due_src)        # stable: send order kept within (due, src)
            out[dst] = [(src, payload) for _, src, payload in items]
        if direct is not None:
            self._direct = [[] for _ in range(self.n)]
            self._direct_count = 0
            self._direct_t = None
        return out

    def counters(self) -> dict:
        """``stats.as_dict()`` (JSON-safe)."""
        return self.stats.as_dict()


__all__ = ["CAUSE_BLOCKED", "CAUSE_PARTITION", "CAUSE_RANGE", "Partition", "PathLoss",
           "RadioChannel"]
