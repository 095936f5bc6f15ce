"""The host's CanTransport on an emulated hub, without robot processes: bundles become the
hub's frames exactly as bus.frames reads them, each tick is enqueued at its sim time, and the
benchmarks' entry points run (their figures are printed by the benchmarks, never asserted)."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import messages as m
from bus.can_hub import EMULATED, CanHub
from bus.can_timing import frame_time_s
from bus.frames import pack, unpack
from hostsim.transport import CanTransport, channel_name

frames_st = st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)), max_size=30)


@settings(max_examples=300, deadline=None)
@given(frames_st)
def test_bundle_frames_match_bus_frames(frames):
    bundle = pack(frames)
    got, at = CanTransport._frames(bundle)
    assert [(i, d) for i, d, _ in got] == unpack(bundle) == frames
    assert all(ext is False and type(d) is bytes for _, d, ext in got)
    ticks = [m.ClockTick.FMT.unpack(d)[1] / 1000.0 for i, d in frames
             if i == m.ClockTick.CAN_ID and len(d) == m.ClockTick.FMT.size]
    assert at == (ticks[-1] if ticks else None)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=40))
def test_bundle_frames_reject_what_bus_frames_rejects(payload):
    try:
        expected = unpack(payload)
    except m.MalformedFrame:
        with pytest.raises(m.MalformedFrame):
            CanTransport._frames(payload)
    else:
        assert [(i, d) for i, d, _ in CanTransport._frames(payload)[0]] == expected


def test_ticks_are_enqueued_at_their_sim_time():
    with CanHub(clock=EMULATED) as hub:
        tr = CanTransport(hub, lockstep=True)
        tr.start(2, lambda rid, alive: None)
        seen = {0: [], 1: []}
        for rid in (0, 1):
            hub.attach(channel_name(rid), "robot", on_frame=seen[rid].append)
        for tick in (0, 1, 5):
            for rid in (0, 1):
                tr.send(rid, pack([(0x100, bytes(8)), m.encode(m.ClockTick(tick, tick * 100))]))
            assert tr.recv(0.01) is None                  # the tick's frames go in one hop
        tr.end_of_run()
        assert hub.wait_idle(timeout=5)
        for rid in (0, 1):
            stamps = [f.timestamp for f in seen[rid]]
            ends = [t + k * frame_time_s(8) for t in (0.0, 0.1, 0.5) for k in (1, 2)]
            assert stamps[:6] == pytest.approx(ends, abs=1e-12)
            assert seen[rid][-1].can_id == m.RunControl.CAN_ID
        s = hub.stats(channel_name(0))
        assert s["frames"] == 7 and s["clock"] == "emulated"


def test_answers_close_at_tick_done():
    with CanHub(clock=EMULATED) as hub:
        tr = CanTransport(hub, lockstep=True)
        joined = []
        tr.start(1, lambda rid, alive: joined.append((rid, alive)))
        robot = hub.attach(channel_name(0), "robot")
        robot.send_many([m.encode(m.FwHello(0))])
        assert hub.wait_idle(timeout=5) and joined == [(0, True)]
        answer = [m.encode(m.SetInputVel(1.0, 0.0), 1), m.encode(m.TickDone(3, 0, 0))]
        robot.send_many(answer[:1])
        assert tr.recv(0.05) is None
        robot.send_many(answer[1:])
        rid, bundle = tr.recv(5)
        assert rid == 0 and unpack(bundle) == answer


def test_bench_entry_points_run():
    from bus.can_hub import bench_throughput
    from bus.can_bench import bench_lockstep
    out = bench_throughput(channels=2, seconds=0.3, clock=EMULATED, warmup_s=0.2)
    assert out["channels"] == 2 and out["frames"] > 0 and out["dropped"] == 0 and out["malformed"] == 0
    out = bench_throughput(channels=1, seconds=0.3, interface="socketcand", warmup_s=0.2)
    assert out["frames"] > 0 and "late_p99_us" in out and out["bus_limit_frames_per_s"] > 0
    out = bench_lockstep(robots=2, ticks=20)
    assert out["robots"] == 2 and out["frames_per_tick_per_channel"] == pytest.approx(23, abs=0.5)
