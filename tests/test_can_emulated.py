"""The CAN hub in emulated time (lockstep): the same bit timing, arbitration, FIFO queues, drops
and statistics as in wall-clock time, scheduled without waiting, in emulated seconds."""
import subprocess
import sys
import threading
from pathlib import Path

import pytest

can = pytest.importorskip("can")

from bus import messages as m  # noqa: E402
from bus.can_hub import EMULATED, CanHub  # noqa: E402
from bus.can_timing import frame_bits, frame_time_s  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DT = frame_time_s(8)                               # 270 us at 500 kbit/s, worst-case stuffing


@pytest.fixture
def hub():
    with CanHub(clock=EMULATED) as h:
        yield h


def collector(hub, channel, name="listener", react=None):
    """An endpoint whose callback records (frame, the hub's emulated present) and may react."""
    seen = []
    done = threading.Event()

    def on_frame(f):
        seen.append(f)
        if react is not None:
            react(f)
        done.set()
    return hub.attach(channel, name, on_frame=on_frame), seen


def settle(hub, channel="robot0"):
    """The hub has scheduled and delivered everything (emulated: no waiting involved)."""
    assert hub.wait_idle(channel, 5)
    hub.stats(channel)                               # a round trip to the hub's thread


def test_back_to_back_from_the_named_instant(hub):
    x = hub.attach("robot0", "x")
    _, seen = collector(hub, "robot0")
    x.send_many([(0x100 + k, bytes(8)) for k in range(5)], at=1.0)
    settle(hub)
    assert [f.can_id for f in seen] == [0x100 + k for k in range(5)]
    assert [f.timestamp for f in seen] == pytest.approx([1.0 + (k + 1) * DT for k in range(5)], abs=1e-12)
    s = hub.stats("robot0")
    assert s["clock"] == "emulated" and s["frames"] == 5 and s["bits"] == 5 * frame_bits(8)
    # queueing delay: each frame waited for the ones before it (FIFO), from the same instant
    assert s["delay_s"]["max"] == pytest.approx(5 * DT, rel=0.03)
    assert s["delay_s"]["mean"] == pytest.approx(3 * DT, rel=1e-9)


def test_lowest_id_wins_when_an_answer_meets_a_queue(hub):
    """The listener answers the first frame of x's burst from its callback (at that frame's end):
    y's and z's frames then contend with x's queued frames; the lowest id goes first, x keeps
    its FIFO order; everything is back to back in emulated time."""
    x, y, z = hub.attach("robot0", "x"), hub.attach("robot0", "y"), hub.attach("robot0", "z")

    def react(f):
        if f.can_id == 0x600 and f.data[0] == 0:
            y.send(0x300, bytes(8))
            z.send(0x200, bytes(8))
    _, seen = collector(hub, "robot0", react=react)
    x.send_many([(0x600, bytes([k]) + bytes(7)) for k in range(4)], at=0.0)
    settle(hub)
    order = [(f.can_id, f.data[0]) for f in seen]
    assert order == [(0x600, 0), (0x200, 0), (0x300, 0), (0x600, 1), (0x600, 2), (0x600, 3)]
    assert [f.timestamp for f in seen] == pytest.approx([(k + 1) * DT for k in range(6)], abs=1e-12)
    s = hub.stats("robot0")
    assert s["nodes"]["x"]["delay_s"]["max"] == pytest.approx(6 * DT, rel=0.03)
    assert s["nodes"]["z"]["delay_s"]["max"] == pytest.approx(DT, rel=0.03)      # won at once
    assert s["nodes"]["y"]["delay_s"]["max"] == pytest.approx(2 * DT, rel=0.03)  # behind z


def test_extended_loses_to_standard_of_the_same_base_id(hub):
    a, b = hub.attach("robot0", "a"), hub.attach("robot0", "b")

    def react(f):
        if f.can_id == 0x7FF:                              # both queue at the same instant
            b.send(0x123 << 18, bytes(2), extended=True)
            a.send(0x123, bytes(2))
    _, seen = collector(hub, "robot0", react=react)
    hub.attach("robot0", "c").send(0x7FF, b"", at=0.0)
    settle(hub)
    assert [(f.can_id, f.is_extended_id) for f in seen] == [(0x7FF, False), (0x123, False), (0x123 << 18, True)]


def test_a_node_sends_from_what_it_heard(hub):
    """A node's present is the end of the last frame it heard: an answer starts there."""
    host = hub.attach("robot0", "host")

    def react(f):
        if f.can_id == m.ClockTick.CAN_ID:
            robot.send(m.TickDone.CAN_ID, bytes(8))
    robot, _ = collector(hub, "robot0", "robot", react=react)
    got = []
    hub.attach("robot0", "sniffer", on_frame=got.append)
    host.send_many([(0x100, bytes(8)), (m.ClockTick.CAN_ID, bytes(8))], at=2.0)
    settle(hub)
    assert [f.can_id for f in got] == [0x100, m.ClockTick.CAN_ID, m.TickDone.CAN_ID]
    assert got[2].timestamp == pytest.approx(2.0 + 3 * DT, abs=1e-12)
    assert got[2].sender == "robot"
    # a later instant named by the host: the bus was idle in between
    host.send(0x100, bytes(8), at=3.0)
    settle(hub)
    assert got[3].timestamp == pytest.approx(3.0 + DT, abs=1e-12)
    s = hub.stats("robot0")
    assert s["elapsed_s"] == pytest.approx(3.0 + DT, abs=1e-9)
    assert s["load"] == pytest.approx(4 * DT / (3.0 + DT), rel=1e-9)


def test_full_queue_drops_at_the_enqueue_instant():
    """The queue's fill at an enqueue instant counts the node's frames not yet started: 100 at
    once into 64 places drops 36; at the same instant, when the first is on the wire and 63
    wait, there is one place; at 10.5 frame times 11 of the 65 have started: 10 places."""
    with CanHub(clock=EMULATED, tx_queue_len=64) as hub:
        burst = hub.attach("robot0", "burst")
        hub.attach("robot0", "sink")
        burst.send_many([(0x100, bytes(8))] * 100, at=0.0)
        settle(hub)
        assert burst.dropped == 36
        burst.send_many([(0x100, bytes(8))] * 5, at=0.0)
        settle(hub)
        assert burst.dropped == 36 + 4
        burst.send_many([(0x100, bytes(8))] * 20, at=10.5 * DT)
        settle(hub)
        assert burst.dropped == 40 + 10
        s = hub.stats("robot0")
        assert s["frames"] == 64 + 1 + 10 and s["drops"] == {"burst": 50}
        assert s["nodes"]["burst"]["first_drop_s"] == 0.0


def test_statistics_at_the_control_rate(hub):
    """A lockstep-like pattern, 20 frames a tick every 100 ms of emulated time: the bus load is
    the share of each 100 ms the frames take, whatever the wall-clock speed of the run."""
    dev = hub.attach("robot0", "devices")
    hub.attach("robot0", "robot")
    for tick in range(50):
        dev.send_many([(0x100 + k, bytes(8)) for k in range(20)], at=tick * 0.1)
    settle(hub)
    s = hub.stats("robot0")
    assert s["frames"] == 1000 and s["dropped"] == 0
    assert s["busy_s"] == pytest.approx(1000 * DT, rel=1e-9)
    assert s["elapsed_s"] == pytest.approx(4.9 + 20 * DT, rel=1e-9)
    assert s["load"] == pytest.approx(1000 * DT / (4.9 + 20 * DT), rel=1e-9)
    assert s["delay_s"]["mean"] == pytest.approx(10.5 * DT, rel=1e-9)
    assert "late_s" not in s                          # nothing waits for the wall clock


def _echo_script(interface, port, n):
    return f"""
import can
bus = can.Bus(interface={interface!r}, channel="robot0", host="127.0.0.1", port={port})
bus.send(can.Message(arbitration_id=0x7FE, data=b"", is_extended_id=False))
for _ in range({n}):
    msg = bus.recv(20)
    if msg.arbitration_id == 0x700:
        for k in range(3):
            bus.send(can.Message(arbitration_id=0x020 + k, data=msg.data, is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x701, data=msg.data, is_extended_id=False))
bus.shutdown()
"""


@pytest.mark.parametrize("interface", ["shoal", "socketcand"])
def test_lockstep_over_sockets_is_deterministic(interface):
    """A robot process answers each tick over a real socket; what it is answered with, and every
    timestamp and statistic, are the same on every run (and for both interfaces: a frame-by-frame
    answer is scheduled as a batched one)."""
    def one_run():
        with CanHub(clock=EMULATED) as hub:
            ticks = 20
            got, tick_done = [], threading.Semaphore(0)

            def on_frame(f):
                got.append((f.can_id, f.timestamp, f.data))
                if f.can_id in (0x7FE, 0x701):
                    tick_done.release()
            dev = hub.attach("robot0", "devices", on_frame=on_frame)
            child = subprocess.Popen([sys.executable, "-c", _echo_script(interface, hub.port, 11 * ticks)], cwd=ROOT)
            try:
                assert tick_done.acquire(timeout=30)                       # its hello
                for t in range(ticks):
                    frames = [(0x100 + k, bytes([t, k]) + bytes(6)) for k in range(10)]
                    dev.send_many(frames + [(0x700, t.to_bytes(4, "little") + bytes(4))], at=0.1 * t)
                    assert tick_done.acquire(timeout=10)
            finally:
                assert child.wait(30) == 0
            s = hub.stats("robot0")
            nodes = sorted(s["nodes"].values(), key=lambda n: n["kind"])
            return got, (s["frames"], s["busy_s"], s["load"], s["delay_s"], [n["delay_s"] for n in nodes])
    a, b = one_run(), one_run()
    assert a == b
    got, (frames, _, _, _, _) = a
    assert frames == 1 + 20 * 15
    hello, answers = got[0], got[1:]
    assert hello[1] == pytest.approx(frame_time_s(0))                          # at 0, on an idle bus
    first_tick = [ts for cid, ts, _ in answers[:4]]
    assert first_tick == pytest.approx([frame_time_s(0) + DT * (11 + k) for k in range(1, 5)], abs=1e-12)


def test_socketcand_client_on_an_emulated_hub(hub):
    """Stock python-can socketcand against an emulated hub: emulated timestamps in < frame >."""
    dev = hub.attach("robot0", "devices")
    bus = can.Bus(interface="socketcand", channel="robot0", host=hub.host, port=hub.port)
    try:
        assert hub.wait_clients("robot0", 1, 5)
        dev.send_many([(0x123, b"\x01\x02")], at=5.0)
        msg = bus.recv(5)
        assert (msg.arbitration_id, bytes(msg.data)) == (0x123, b"\x01\x02")
        assert msg.timestamp == pytest.approx(5.0 + frame_time_s(2), abs=1e-6)   # 6 decimals
    finally:
        bus.shutdown()


def test_record_in_emulated_time(hub, tmp_path):
    dev = hub.attach("robot0", "devices")
    hub.attach("robot0", "robot")
    path = tmp_path / "c.log"
    with hub.record("robot0", path):
        dev.send_many([(0x100, bytes(8)), (0x700, bytes(8))], at=0.5)
        settle(hub)
    logged = list(can.LogReader(str(path)))
    assert [x.arbitration_id for x in logged] == [0x100, 0x700]
    assert [x.timestamp for x in logged] == pytest.approx([0.5 + DT, 0.5 + 2 * DT], abs=1e-6)
