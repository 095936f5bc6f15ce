"""Tests for hostsim.radio: range, path loss, line of sight, partitions, per-robot specs, order.

Time is driven with numbers; seeds are fixed. Statistical tolerances are ~4 sigma or more.
"""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.impairments import LinkSpec
from hostsim.radio import Partition, PathLoss, RadioChannel
from hostsim.world import Circle, World

EMPTY = World()


def poses(*xy):
    return np.array([[x, y, 0.0] for x, y in xy], dtype=float)


def heard(ch, t_s):
    """{(src, dst)} of the copies delivered by t_s."""
    return {(src, dst) for dst, items in enumerate(ch.deliver(t_s)) for src, _ in items}


def everyone_once(ch, t_s, p, world=EMPTY, alive=None):
    ch.broadcast_many(t_s, [b"m%d" % i for i in range(ch.n)], p, world, alive)
    return heard(ch, t_s)


def all_pairs(n):
    return {(i, j) for i in range(n) for j in range(n) if i != j}


# ------------------------------------------------------------------ range
class TestRange:
    def test_out_of_range_is_not_a_transmission(self):
        ch = RadioChannel(2, 3.0)
        ch.broadcast(0.0, 0, b"hi", poses((0, 0), (5, 0)), EMPTY)
        assert ch.stats.sent == 0 and ch.deliver(1.0) == [[], []]

    def test_in_range_delivered_with_ids(self):
        ch = RadioChannel(3, 3.0)
        p = poses((0, 0), (3.0, 0), (10, 0))             # exactly at range counts (<=)
        ch.broadcast(0.0, 0, b"hi", p, EMPTY)
        assert ch.deliver(0.0) == [[], [(0, b"hi")], []]
        assert ch.stats.as_dict()["sent"] == 1 and ch.stats.delivered == 1
        assert ch.deliver(0.0) == [[], [], []]           # delivered once

    def test_not_due_before_sent(self):
        ch = RadioChannel(2, 3.0)
        ch.broadcast(1.0, 0, b"x", poses((0, 0), (1, 0)), EMPTY)
        assert ch.deliver(0.5) == [[], []]
        assert ch.deliver(1.0) == [[], [(0, b"x")]]

    def test_dead_robots(self):
        ch = RadioChannel(3, 10.0)
        p = poses((0, 0), (1, 0), (2, 0))
        alive = np.array([True, False, True])
        ch.broadcast(0.0, 0, b"x", p, EMPTY, alive)      # dead dst: not sent to
        ch.broadcast(0.0, 1, b"y", p, EMPTY, alive)      # dead src: sends nothing
        assert ch.deliver(0.0) == [[], [], [(0, b"x")]]
        assert ch.stats.sent == 1

    def test_clean_channel_uses_no_links(self):
        ch = RadioChannel(20, 100.0)
        rng = np.random.default_rng(0)
        p = np.c_[rng.uniform(0, 10, (20, 2)), np.zeros(20)]
        assert everyone_once(ch, 0.0, p) == all_pairs(20)
        assert ch.links == {} and ch.in_flight == 0
        d = ch.counters()
        assert d["sent"] == d["delivered"] == 380 and d["latency_p99_ms"] == 0.0


# ------------------------------------------------------------------ path loss
class TestPathLoss:
    def test_model(self):
        pl = PathLoss()
        # Budget 0 - (-80) - 40 = 40 dB over 25 dB/decade: 10 ** 1.6 m.
        assert pl.max_range_m == pytest.approx(10 ** 1.6)
        assert pl.mean_loss_db(10.0) == pytest.approx(65.0)
        assert pl.mean_loss_db(0.0) == pl.mean_loss_db(0.5) == 40.0      # d < d0 counts as d0
        assert pl.margin_db(pl.max_range_m) == pytest.approx(0.0, abs=1e-9)
        assert pl.loss_probability(39.0) == 0.0 and pl.loss_probability(40.5) == 1.0
        soft = PathLoss(shadowing_db=6.0)
        assert soft.loss_probability(soft.max_range_m) == pytest.approx(0.5)
        p = soft.loss_probability(np.array([5.0, 20.0, 39.8, 60.0, 200.0]))
        assert np.all(np.diff(p) > 0) and p[0] < 1e-3 and p[-1] > 0.99
        for kw in ({"exponent": 0}, {"ref_distance_m": 0}, {"shadowing_db": -1},
                   {"tx_power_dbm": math.nan}):
            with pytest.raises(ValueError):
                PathLoss(**kw)

    def test_hard_threshold(self):
        pl = PathLoss()
        ch = RadioChannel(3, math.inf, path_loss=pl)
        p = poses((0, 0), (pl.max_range_m - 0.1, 0), (0, pl.max_range_m + 0.1))
        ch.broadcast(0.0, 0, b"x", p, EMPTY)
        assert ch.deliver(0.0) == [[], [(0, b"x")], []]
        d = ch.counters()
        assert d["sent"] == 2 and d["dropped_by_cause"] == {"range": 1}   # lost, but sent

    def test_geometric_range_still_applies(self):
        ch = RadioChannel(2, 5.0, path_loss=PathLoss())
        ch.broadcast(0.0, 0, b"x", poses((0, 0), (6, 0)), EMPTY)
        assert ch.stats.sent == 0

    def test_soft_edge_matches_loss_probability(self):
        pl = PathLoss(shadowing_db=6.0)
        dists = [0.7 * pl.max_range_m, pl.max_range_m, 1.4 * pl.max_range_m]
        k = 5                                            # receivers per distance, spread in angle
        xy = [(0.0, 0.0)]
        for d in dists:
            for a in range(k):
                ang = 0.3 + a * 2 * math.pi / (3 * k) + dists.index(d) * 2.1
                xy.append((d * math.cos(ang), d * math.sin(ang)))
        p = poses(*xy)
        ch = RadioChannel(len(xy), math.inf, seed=3, path_loss=pl)
        got = np.zeros(len(xy))
        reps = 400
        for r in range(reps):
            ch.broadcast(r * 0.1, 0, b"x", p, EMPTY)
            for dst, items in enumerate(ch.deliver(r * 0.1)):
                got[dst] += len(items)
        for g, d in enumerate(dists):
            lost = 1.0 - got[1 + g * k: 1 + (g + 1) * k].sum() / (k * reps)
            # 2000 copies per distance: sigma <= 0.011; +-0.045 is 4 sigma.
            assert lost == pytest.approx(pl.loss_probability(d), abs=0.045), d
        assert ch.stats.dropped_by_cause.keys() == {"range"}
        assert ch.stats.sent == reps * k * 3


# ------------------------------------------------------------------ line of sight
class TestLineOfSight:
    WORLD = World([Circle((2.0, 0.0), 0.5)])
    P = poses((0, 0), (4, 0), (0, 3))                   # the circle sits between 0 and 1

    def test_circle_blocks(self):
        ch = RadioChannel(3, 10.0, line_of_sight=True)
        got = everyone_once(ch, 0.0, self.P, self.WORLD)
        assert got == all_pairs(3) - {(0, 1), (1, 0)}
        assert ch.counters()["dropped_by_cause"] == {"blocked": 2}
        assert ch.stats.sent == 6

    def test_off_by_default(self):
        ch = RadioChannel(3, 10.0)
        assert everyone_once(ch, 0.0, self.P, self.WORLD) == all_pairs(3)

    def test_needs_world(self):
        ch = RadioChannel(3, 10.0, line_of_sight=True)
        with pytest.raises(ValueError, match="world"):
            ch.broadcast(0.0, 0, b"x", self.P, None)


# ------------------------------------------------------------------ partitions
class TestPartitions:
    P4 = poses((0, 0), (1, 0), (2, 0), (3, 0))

    def test_only_inside_window(self):
        ch = RadioChannel(4, 10.0, partitions=[Partition(1.0, 2.0, frozenset({0}))])
        cut = {(0, j) for j in (1, 2, 3)} | {(j, 0) for j in (1, 2, 3)}
        assert everyone_once(ch, 0.5, self.P4) == all_pairs(4)
        assert everyone_once(ch, 1.0, self.P4) == all_pairs(4) - cut
        assert everyone_once(ch, 1.999, self.P4) == all_pairs(4) - cut
        assert everyone_once(ch, 2.0, self.P4) == all_pairs(4)
        assert ch.stats.dropped_by_cause == {"partition": 12}

    def test_two_groups(self):
        part = Partition(0.0, 10.0, frozenset({0, 1}), frozenset({2}))
        ch = RadioChannel(4, 10.0, partitions=[part])
        cut = {(0, 2), (2, 0), (1, 2), (2, 1)}
        assert everyone_once(ch, 5.0, self.P4) == all_pairs(4) - cut   # 3 hears everyone

    def test_blackout(self):
        ch = RadioChannel(4, 10.0, partitions=[Partition.blackout(1.0, 3.0, {0, 1})])
        assert everyone_once(ch, 2.0, self.P4) == {(2, 3), (3, 2)}
        assert everyone_once(ch, 3.0, self.P4) == all_pairs(4)

    def test_partition_before_line_of_sight(self):
        world = World([Circle((0.5, 0.0), 0.2)])
        ch = RadioChannel(2, 10.0, line_of_sight=True,
                          partitions=[Partition(0.0, 1.0, frozenset({0}))])
        everyone_once(ch, 0.5, poses((0, 0), (1, 0)), world)
        assert ch.stats.dropped_by_cause == {"partition": 2}

    def test_validation(self):
        with pytest.raises(ValueError):
            Partition(0, 1, frozenset())
        with pytest.raises(ValueError, match="overlap"):
            Partition(0, 1, frozenset({1, 2}), frozenset({2, 3}))
        with pytest.raises(ValueError):
            Partition(2, 1, frozenset({1}))
        with pytest.raises(ValueError, match="exist"):
            RadioChannel(3, 1.0, partitions=[Partition(0, 1, frozenset({5}))])

    @settings(max_examples=50, deadline=None)
    @given(a=st.sets(st.integers(0, 5), min_size=1), b=st.sets(st.integers(0, 5)),
           use_b=st.booleans(), isolate=st.booleans(), t=st.floats(0, 3))
    def test_channel_matches_separates(self, a, b, use_b, isolate, t):
        b = (b - a) if use_b else None
        part = Partition(1.0, 2.0, frozenset(a), None if b is None else frozenset(b), isolate)
        ch = RadioChannel(6, 100.0, partitions=[part])
        got = everyone_once(ch, t, poses(*[(i, 0) for i in range(6)]))
        want = {(i, j) for i, j in all_pairs(6) if not part.separates(t, i, j)}
        assert got == want
        assert all(part.separates(t, i, j) == part.separates(t, j, i) for i, j in all_pairs(6))


# ------------------------------------------------------------------ per-robot specs
class TestPerRobot:
    P3 = poses((0, 0), (1, 0), (2, 0))

    def test_override_from_and_to(self):
        ch = RadioChannel(3, 10.0, per_robot={1: LinkSpec(loss=1.0)})
        assert everyone_once(ch, 0.0, self.P3) == {(0, 2), (2, 0)}
        assert ch.stats.dropped_by_cause == {"random": 4}

    def test_sender_wins(self):
        ch = RadioChannel(3, 10.0, LinkSpec(delay_ms=1.0),
                          per_robot={0: LinkSpec(delay_ms=10.0), 1: LinkSpec(delay_ms=50.0)})
        assert ch.spec_for(0, 1).delay_ms == 10.0 and ch.spec_for(1, 0).delay_ms == 50.0
        assert ch.spec_for(2, 1).delay_ms == 50.0 and ch.spec_for(2, 0).delay_ms == 10.0
        ch.broadcast_many(0.0, [b"a", b"b", b"c"], self.P3, EMPTY)
        arrivals = {}
        for t_ms in range(0, 60):
            for dst, items in enumerate(ch.deliver(t_ms / 1000)):
                for src, _ in items:
                    arrivals[(src, dst)] = t_ms
        assert arrivals == {(0, 1): 10, (0, 2): 10, (1, 0): 50, (1, 2): 50,
                            (2, 0): 10, (2, 1): 50}

    def test_clean_override_on_impaired_channel(self):
        ch = RadioChannel(3, 10.0, LinkSpec(loss=1.0), per_robot={0: LinkSpec()})
        assert everyone_once(ch, 0.0, self.P3) == {(0, 1), (0, 2), (1, 0), (2, 0)}

    def test_validation(self):
        with pytest.raises(ValueError):
            RadioChannel(3, 10.0, per_robot={3: LinkSpec()})
        with pytest.raises(TypeError):
            RadioChannel(3, 10.0, per_robot={0: {"loss": 0.1}})
        with pytest.raises(ValueError):
            RadioChannel(3, -1.0)


# ------------------------------------------------------------------ order and determinism
class TestOrder:
    def test_ascending_src_for_same_due_time(self):
        ch = RadioChannel(4, 10.0, LinkSpec(delay_ms=10.0))
        p = poses((0, 0), (1, 0), (0, 1), (1, 1))
        for src in (3, 1, 2, 0):                       # sent out of order at one instant
            ch.broadcast(0.0, src, b"%d" % src, p, EMPTY)
        assert ch.deliver(0.0099) == [[], [], [], []]
        out = ch.deliver(0.01)
        assert out[0] == [(1, b"1"), (2, b"2"), (3, b"3")]
        assert [s for s, _ in out[3]] == [0, 1, 2]

    def test_clean_channel_sorts_too(self):
        ch = RadioChannel(4, 10.0)
        p = poses((0, 0), (1, 0), (0, 1), (1, 1))
        for src in (3, 1, 2, 0):
            ch.broadcast(0.0, src, b"%d" % src, p, EMPTY)
        out = ch.deliver(0.0)
        assert out[0] == [(1, b"1"), (2, b"2"), (3, b"3")]
        assert [s for s, _ in out[3]] == [0, 1, 2]

    def test_clean_batches_at_different_times(self):
        ch = RadioChannel(3, 10.0)
        p = poses((0, 0), (1, 0), (2, 0))
        ch.broadcast(1.0, 2, b"first", p, EMPTY)
        ch.broadcast(2.0, 1, b"second", p, EMPTY)     # before anything was delivered
        assert ch.in_flight == 4
        out = ch.deliver(1.5)
        assert out == [[(2, b"first")], [(2, b"first")], []]
        ch.broadcast(2.0, 0, b"third", p, EMPTY)
        assert ch.deliver(5.0) == [[(1, b"second")], [(0, b"third")],
                                   [(0, b"third"), (1, b"second")]]
        ch.broadcast(6.0, 2, b"a", p, EMPTY)
        ch.broadcast(7.0, 1, b"b", p, EMPTY)
        assert ch.deliver(9.0)[0] == [(2, b"a"), (1, b"b")]     # by due time first
        assert ch.in_flight == 0
        s = ch.counters()
        assert s["sent"] == s["delivered"] == 10

    def test_clean_and_link_pairs_merge(self):
        # Pairs from/to robot 2 go through Links (always duplicated, no delay); the others are
        # direct. One receiver's copies still come out by (due, src, send order).
        ch = RadioChannel(4, 10.0, per_robot={2: LinkSpec(duplicate=1.0)})
        p = poses((0, 0), (1, 0), (0, 1), (1, 1))
        ch.broadcast_many(0.5, [b"0", b"1", b"2", b"3"], p, EMPTY)
        out = ch.deliver(0.5)
        assert out[0] == [(1, b"1"), (2, b"2"), (2, b"2"), (3, b"3")]
        assert out[2] == [(0, b"0"), (0, b"0"), (1, b"1"), (1, b"1"), (3, b"3"), (3, b"3")]
        s = ch.counters()
        assert s["duplicated"] == 6 and s["delivered"] == s["sent"] + 6

    def test_due_time_first_then_src_then_send_order(self):
        ch = RadioChannel(3, 10.0, per_robot={2: LinkSpec(delay_ms=5.0)})
        p = poses((0, 0), (1, 0), (2, 0))
        ch.broadcast(0.000, 2, b"early-but-slow", p, EMPTY)     # due 0.005
        ch.broadcast(0.003, 1, b"late-fast-1", p, EMPTY)        # due 0.003
        ch.broadcast(0.003, 1, b"late-fast-2", p, EMPTY)
        out = ch.deliver(0.01)
        assert out[0] == [(1, b"late-fast-1"), (1, b"late-fast-2"), (2, b"early-but-slow")]

    SPEC = LinkSpec(delay_ms=8, jitter_ms=6, loss=0.2, ge_p=0.05, ge_r=0.3, duplicate=0.1,
                    reorder=0.1)

    def run(self, seed, many=True, senders=range(5)):
        # Five robots on a turning unit circle around an obstacle: the non-adjacent pairs are
        # blocked, the adjacent ones sometimes lost by shadowing (budget 5 dB, sigma 4 dB).
        ch = RadioChannel(5, 3.0, self.SPEC, seed, path_loss=PathLoss(shadowing_db=4.0,
                          ref_loss_db=75.0), line_of_sight=True,
                          partitions=[Partition(0.3, 0.5, frozenset({1}))])
        world = World([Circle((1.0, 1.0), 0.5)])
        trace = []
        for k in range(100):
            t = k * 0.01
            ang = np.linspace(0, 2 * np.pi, 5, endpoint=False) + 0.01 * k
            p = np.c_[1 + np.cos(ang), 1 + np.sin(ang), np.zeros(5)]
            payloads = [b"%d:%d" % (i, k) if i in senders else None for i in range(5)]
            if many:
                ch.broadcast_many(t, payloads, p, world)
            else:
                for i, pl in enumerate(payloads):
                    if pl is not None:
                        ch.broadcast(t, i, pl, p, world)
            trace.append(ch.deliver(t))
        trace.append(ch.deliver(10.0))
        return trace, ch.counters()

    def test_same_seed_same_deliveries(self):
        a, b = self.run(11), self.run(11)
        assert a == b
        counts = a[1]
        assert counts["dropped_by_cause"].keys() >= {"random", "burst", "partition", "blocked", "range"}
        assert counts["delivered"] == counts["sent"] - counts["dropped"] + counts["duplicated"]
        assert json.loads(json.dumps(counts)) == counts

    def test_other_seed_differs(self):
        assert self.run(11)[0] != self.run(12)[0]

    def test_broadcast_many_equals_broadcasts(self):
        assert self.run(11, many=True) == self.run(11, many=False)

    def test_pair_streams_independent_of_other_traffic(self):
        only0, _ = self.run(11, senders={0})
        all5, _ = self.run(11)
        for tick_a, tick_b in zip(only0, all5):
            for dst in range(5):
                assert [x for x in tick_a[dst] if x[0] == 0] == [x for x in tick_b[dst] if x[0] == 0]


def test_radio_delay_and_in_flight():
    ch = RadioChannel(2, 10.0, LinkSpec(delay_ms=30.0))
    p = poses((0, 0), (1, 0))
    t = 0.0
    for _ in range(3):
        t += 0.1                                          # accumulated float time
    ch.broadcast(t, 0, b"x", p, EMPTY)
    assert ch.in_flight == 1 and ch.deliver(t + 0.02) == [[], []]
    t2 = t
    for _ in range(3):
        t2 += 0.01
    assert ch.deliver(t2) == [[], [(0, b"x")]]
    assert ch.in_flight == 0
    assert ch.counters()["latency_mean_ms"] == pytest.approx(30.0)
    assert set(ch.link(0, 1).stats.as_dict()) == set(ch.counters())
    assert ch.link(0, 1).stats is ch.stats


# ------------------------------------------------------------------ against a reference model
SPECS = [LinkSpec(), LinkSpec(delay_ms=7, jitter_ms=6), LinkSpec(loss=0.3, duplicate=0.3),
         LinkSpec(delay_ms=10, reorder=0.4, jitter_ms=3, jitter_dist="normal")]


@settings(max_examples=40, deadline=None)
@given(base=st.integers(0, 3), over=st.dictionaries(st.integers(0, 3), st.integers(0, 3), max_size=3),
       ops=st.lists(st.tuples(st.sampled_from([0.0, 0.0, 0.004, 0.01]), st.integers(-2, 3)),
                    max_size=40),
       seed=st.integers(0, 1000))
def test_channel_matches_one_link_per_pair(base, over, ops, seed):
    """The channel (direct batches, merged per-dst queues) behaves exactly like one plain
    Link per directed pair, polled per dst in ascending src and sorted by due time."""
    from bus.impairments import Link, link_rng
    n = 4
    per_robot = {i: SPECS[k] for i, k in over.items()}
    ch = RadioChannel(n, 10.0, SPECS[base], seed, per_robot=per_robot)
    ref = {(s, d): Link(ch.spec_for(s, d), link_rng(seed, s, d)) for s in range(n)
           for d in range(n) if s != d}
    p = poses((0, 0), (1, 0), (0, 1), (1, 1))
    t = 0.0
    for k, (dt, op) in enumerate(ops + [(1.0, -1)]):
        t += dt
        if op >= 0:
            payload = b"%d:%d" % (op, k)
            ch.broadcast(t, op, payload, p, EMPTY)
            for d in range(n):
                if d != op:
                    ref[(op, d)].send(t, payload)
        else:
            got = ch.deliver(t)
            want = []
            for d in range(n):
                items = [(due, s, x) for s in range(n) if s != d
                         for due, x in ref[(s, d)].poll_timed(t)]
                items.sort(key=lambda e: (e[0], e[1]))
                want.append([(s, x) for _, s, x in items])
            assert got == want
    assert ch.in_flight == sum(lk.in_flight for lk in ref.values()) == 0
    total = {k: sum(lk.stats.as_dict()[k] for lk in ref.values())
             for k in ("sent", "delivered", "dropped", "duplicated")}
    assert {k: ch.counters()[k] for k in total} == total


def test_clean_broadcast_many_equals_broadcasts_on_random_swarms():
    """The clean channel's batch (hostsim/_kernels.c radio_direct) against one ``broadcast`` per
    sender: the same copies to the same inboxes in the same order, the same counts; robots dead,
    silent, at the range exactly, coincident; finite and infinite ranges."""
    rng = np.random.default_rng(9)
    for trial in range(300):
        n = int(rng.integers(1, 25))
        range_m = [2.0, 0.5, math.inf][trial % 3]
        poses = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(-4, 4, n)]
        if trial % 4 == 0 and n > 2:
            poses[1, :2] = poses[0, :2]
            poses[2, :2] = poses[0, :2] + (0.0, 2.0)
        alive = rng.random(n) < 0.85
        payloads = [bytes(rng.bytes(int(rng.integers(0, 9)))) if rng.random() < 0.8 else None for _ in range(n)]
        a, b = RadioChannel(n, range_m, seed=1), RadioChannel(n, range_m, seed=1)
        for t in (0.0, 0.1):
            a.broadcast_many(t, payloads, poses, alive=alive)
            for i, pl in enumerate(payloads):
                if pl is not None:
                    b.broadcast(t, i, pl, poses, alive=alive)
            assert a.deliver(t) == b.deliver(t)
        assert a.counters() == b.counters()


def test_radio_rx_frames_in_c_are_the_python_loops():
    """Simulator._radio_frames (hostsim/_kernels.c radio_frames) against its Python loop
    (_radio_frames_reference): random inboxes with copies heard by many, repeated payloads,
    empty and full-size payloads, dead receivers; the frames and the sequence numbers after."""
    from hostsim.sensors import ProximityRing, RangeBearingSensor
    from hostsim.sim import Simulator
    from hostsim.spec import RobotSpec
    from bus import messages as m
    rng = np.random.default_rng(11)
    for trial in range(300):
        n = int(rng.integers(1, 14))
        sims = [Simulator(n, RobotSpec(), World(), RangeBearingSensor(5.0), ProximityRing(8, 0.5), 5.0,
                          np.column_stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(float), 0.01, seed=1)
                for _ in range(2)]
        alive = rng.random(n) > 0.2
        seq0 = rng.integers(0, 4, n).tolist()
        for s in sims:
            s.alive[:] = alive
            s._rx_seq = list(seq0)
        sent = [(int(rng.integers(0, n)), rng.bytes(int(rng.choice([0, 1, 5, 6, 23, m.MAX_RADIO_PAYLOAD]))))
                for _ in range(int(rng.integers(0, 2 * n + 1)))]
        due = [[sent[j] if rng.random() < 0.7 else (sent[j][0], bytes(sent[j][1]))     # equal, not the same object
                for j in sorted(rng.choice(len(sent), int(rng.integers(0, len(sent) + 1)), replace=False))]
               if sent else [] for _ in range(n)]
        for s in sims:
            s.radio.deliver = lambda t, due=due: [list(items) for items in due]
        got = sims[0]._radio_frames()
        ref = sims[1]._radio_frames_reference(sims[1].radio.deliver(0.0))
        assert got == ref and sims[0]._rx_seq == sims[1]._rx_seq
    with pytest.raises(ValueError, match="exceeds"):
        sims[0].radio.deliver = lambda t: [[(0, bytes(m.MAX_RADIO_PAYLOAD + 1))]] + [[] for _ in range(n - 1)]
        sims[0].alive[0] = True
        sims[0]._radio_frames()
