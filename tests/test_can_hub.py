"""The virtual CAN hub, driven by python-can's stock socketcand client (and raw sockets for the
protocol's edges): delivery, isolation, timing and arbitration, overload, capture, bad input."""
import json
import logging
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

from bus import messages as m  # noqa: E402
from bus.can_hub import CanHub  # noqa: E402
from bus.can_timing import frame_bits, frame_time_s  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


def wait_until(pred, timeout: float) -> bool:
    """Poll a condition of the hub (not a sleep standing in for logic)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def hub():
    with CanHub() as h:
        yield h


@pytest.fixture
def clients(hub):
    opened = []

    def open_(channel, h=None):
        h = h or hub
        bus = can.Bus(interface="socketcand", channel=channel, host=h.host, port=h.port)
        opened.append(bus)
        return bus
    yield open_
    for b in opened:
        b.shutdown()


def msg(can_id, data=b"", ext=False):
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=ext)


# ------------------------------------------------------------------------------------ delivery
def test_two_socketcand_clients_exchange_frames(hub, clients):
    a, b = clients("robot0"), clients("robot0")
    t_sent = time.monotonic()
    a.send(msg(0x02D, b"\x01\x02\x03\x04\x05\x06\x07\x08"))
    got = b.recv(5)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x02D, bytes(range(1, 9)), False)
    assert got.channel == "robot0" and got.dlc == 8
    # the timestamp is the end of the emulated transmission, on the monotonic clock
    assert t_sent + frame_time_s(8) <= got.timestamp + 1e-6 <= time.monotonic() + 1e-6
    b.send(msg(0x1ABCDE01, b"\xff", ext=True))
    b.send(msg(0x7FF, b""))
    back = a.recv(5)       # a never hears its own frame: the first thing it gets is b's
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data)) == (0x1ABCDE01, True, b"\xff")
    empty = a.recv(5)
    assert (empty.arbitration_id, empty.dlc, empty.is_extended_id) == (0x7FF, 0, False)
    assert hub.stats("robot0")["frames"] == 3


def test_channels_are_isolated(hub, clients):
    a, b = clients("robot0"), clients("robot0")
    c, d = clients("robot1"), clients("robot1")
    for k in range(5):
        a.send(msg(0x100 + k, bytes([k])))
    assert [b.recv(5).arbitration_id for _ in range(5)] == [0x100 + k for k in range(5)]
    c.send(msg(0x123, b"robot1"))
    first = d.recv(5)                      # robot0's five frames never reached robot1
    assert (first.arbitration_id, bytes(first.data)) == (0x123, b"robot1")
    s = hub.stats()
    assert s["channels"]["robot0"]["frames"] == 5 and s["channels"]["robot1"]["frames"] == 1
    assert sum(n["received"] for n in s["channels"]["robot1"]["nodes"].values()) == 1


def test_firmware_in_another_process(hub):
    """A separate process with its own python-can socketcand bus (as a robot's firmware)."""
    ep = hub.attach("robot2", "devices")
    child = subprocess.Popen([sys.executable, "-c", f"""
import can
bus = can.Bus(interface="socketcand", channel="robot2", host="127.0.0.1", port={hub.port})
bus.send(can.Message(arbitration_id=0x7FE, data=b"hello", is_extended_id=False))
m = bus.recv(10)
bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data[::-1], is_extended_id=False))
bus.shutdown()
"""], cwd=ROOT)
    try:
        hello = ep.recv(15)
        assert (hello.can_id, hello.data, hello.channel) == (0x7FE, b"hello", "robot2")
        ep.send(0x300, b"\x01\x02\x03")
        answer = ep.recv(10)
        assert (answer.can_id, answer.data) == (0x301, b"\x03\x02\x01")
    finally:
        assert child.wait(20) == 0


def test_endpoints_hear_each_other_and_keep_their_order(hub, clients):
    fw = clients("robot0")
    dev = hub.attach("robot0", "devices")
    other = hub.attach("robot0", "logger")
    # one node's frames leave in the order it queued them, whatever their ids
    bundle = [(m.RadioRx.CAN_ID, b"\x01\x00ab"), (m.RabReading.CAN_ID, bytes(8)),
              (m.PROXIMITY_BASE_ID, bytes(8)), (m.ClockTick.CAN_ID, bytes(8))]
    dev.send_many(bundle)
    assert [fw.recv(5).arbitration_id for _ in bundle] == [i for i, _ in bundle]
    assert [other.recv(5).can_id for _ in bundle] == [i for i, _ in bundle]
    assert dev.recv_all() == []                       # no echo of its own frames
    fw.send(msg(m.TickDone.CAN_ID, bytes(8)))
    assert dev.recv(5).can_id == m.TickDone.CAN_ID and other.recv(5).sender.startswith("tcp:")


def test_emulated_timing_and_lowest_id_wins(hub):
    """Back-to-back frames are one frame time apart; while the bus is busy, the lowest pending id
    wins arbitration (deterministic: the contenders are queued from the hub's own thread)."""
    hub.add_channel("slow", bitrate=5_000)        # 27 ms per 8-byte frame
    seen = []
    x, y, z = hub.attach("slow", "x"), hub.attach("slow", "y"), hub.attach("slow", "z")

    def on_frame(f):
        seen.append((time.monotonic(), f))
        if f.can_id == 0x600 and f.data[0] == 0:      # first frame of x's burst: y, then z, queue
            y.send(0x300, bytes(8))
            z.send(0x200, bytes(8))
    hub.attach("slow", "listener", on_frame=on_frame)
    x.send_many([(0x600, bytes([k]) + bytes(7)) for k in range(4)])
    assert wait_until(lambda: len(seen) == 6, 10)
    order = [(f.can_id, f.data[0]) for _, f in seen]
    assert order[0] == (0x600, 0) and order.index((0x200, 0)) < order.index((0x300, 0))
    assert [d for i, d in order if i == 0x600] == [0, 1, 2, 3]         # x's FIFO kept
    assert order[-1] == (0x600, 3)                                        # x waits for both
    stamps = [f.timestamp for _, f in seen]
    dt = frame_time_s(8, 5_000)
    assert all(abs((b - a) - dt) < 1e-6 for a, b in zip(stamps, stamps[1:]))  # back to back
    assert all(wall >= f.timestamp - 1e-4 for wall, f in seen)          # never delivered early
    s = hub.stats("slow")
    assert s["frames"] == 6 and s["bits"] == 6 * frame_bits(8)
    assert s["nodes"]["x"]["delay_s"]["max"] == pytest.approx(6 * dt, rel=0.05)


# ------------------------------------------------------------------------------------ overload
def _blaster(bus, can_id, per_period, period, duration, offered, go):
    """Send ``per_period`` frames every ``period`` s for ``duration`` s (no catch-up bursts)."""
    frame = msg(can_id, bytes(8))
    go.wait(10)
    t_end = time.monotonic() + duration
    nxt = time.monotonic()
    while nxt < t_end:
        for _ in range(per_period):
            bus.send(frame)
            offered[can_id] += 1
        nxt = max(nxt + period, time.monotonic())
        time.sleep(max(0.0, nxt - time.monotonic()))


def test_overload_latency_load_and_priority_drops():
    """125 kbit/s carries 926 8-byte frames/s; three senders offer 600 each (1.9x). The lowest id
    keeps its 600/s and loses nothing, the middle one gets what is left, the highest starves:
    drops follow id priority, queueing delay rises, the bus load approaches 1."""
    with CanHub(bitrate=125_000, tx_queue_len=64) as hub:
        sink = hub.attach("robot0", "sink")
        ids = {"low": 0x010, "mid": 0x020, "high": 0x030}
        buses = {k: can.Bus(interface="socketcand", channel="robot0", host=hub.host, port=hub.port)
                 for k in ids}
        # the hub names a client node after its address: tcp:127.0.0.1:<client port>
        names = {k: "tcp:%s:%d" % b._SocketCanDaemonBus__socket.getsockname() for k, b in buses.items()}
        try:
            offered = {i: 0 for i in ids.values()}
            go = threading.Barrier(len(ids))
            threads = [threading.Thread(target=_blaster, args=(buses[k], i, 6, 0.01, 1.2, offered, go))
                       for k, i in ids.items()]
            for t in threads:
                t.start()

            def saturated():                 # all three sending and transmit queues overflowing
                s = hub.stats("robot0")
                return s["drops"] and all(s["nodes"].get(n, {}).get("enqueued") for n in names.values())
            assert wait_until(saturated, 5)
            s1 = hub.stats("robot0")
            for t in threads:
                t.join(10)
            s2 = hub.stats("robot0")
            assert hub.wait_idle("robot0", 10)
            final = hub.stats("robot0")
        finally:
            for b in buses.values():
                b.shutdown()
        got = {}
        for f in sink.recv_all():
            got[f.can_id] = got.get(f.can_id, 0) + 1
    load = (s2["busy_s"] - s1["busy_s"]) / (s2["elapsed_s"] - s1["elapsed_s"])
    node_for = {k: final["nodes"][names[k]] for k in ids}
    low, mid, high = node_for["low"], node_for["mid"], node_for["high"]
    print(f"\noverload 125 kbit/s: offered {offered}, delivered {got}, drops low/mid/high "
          f"{low['dropped']}/{mid['dropped']}/{high['dropped']}, load {load:.3f}, mean delay "
          f"low {low['delay_s']['mean'] * 1e3:.1f} ms mid {mid['delay_s']['mean'] * 1e3:.1f} ms, "
          f"channel p99 {final['delay_s']['p99'] * 1e3:.1f} ms max {final['delay_s']['max'] * 1e3:.1f} ms")
    for k, i in ids.items():                         # every frame offered is delivered or counted
        assert offered[i] == got.get(i, 0) + node_for[k]["dropped"]
    assert low["dropped"] == 0 and got[ids["low"]] == offered[ids["low"]]
    assert high["dropped"] > mid["dropped"] > 0
    assert high["first_drop_s"] < mid["first_drop_s"]
    assert got.get(ids["high"], 0) < got[ids["mid"]] < got[ids["low"]]
    assert load > 0.95
    assert low["delay_s"]["mean"] < 0.01                              # a frame or a few
    assert mid["delay_s"]["mean"] > 0.05                              # a full queue ahead of it
    assert final["delay_s"]["p99"] > 0.05
    assert final["frames"] == sum(got.values())
    rate = final["frames"] / final["elapsed_s"]
    assert rate <= 125_000 / frame_bits(8) * 1.01                        # never beyond the bus


# ------------------------------------------------------------------------------------ capture
def test_capture_decodes_with_cantools(hub, clients, tmp_path):
    pytest.importorskip("cantools")
    fw = clients("robot0")
    dev = hub.attach("robot0", "devices")
    log_path = tmp_path / "capture.log"
    frames = [m.encode(m.SetInputVel(1.5, -0.25), m.ODRIVE_NODE_LEFT),
              m.encode(m.SetInputVel(-2.0, 0.0), m.ODRIVE_NODE_RIGHT),
              m.encode(m.TickDone(42, 0, 0))]
    with hub.record("robot0", log_path) as rec:
        dev.send_many([m.encode(m.RabReading.from_si(3, 1.25, 0.5, 0, 1)), m.encode(m.ClockTick(42, 840))])
        assert [fw.recv(5).arbitration_id for _ in range(2)] == [m.RabReading.CAN_ID, m.ClockTick.CAN_ID]
        for can_id, data in frames:
            fw.send(msg(can_id, data))
        assert [dev.recv(5).can_id for _ in frames] == [i for i, _ in frames]
    assert rec.frames == 5
    logged = list(can.LogReader(str(log_path)))
    assert [(x.arbitration_id, bytes(x.data)) for x in logged][2:] == frames
    assert all(x.channel == "robot0" for x in logged)
    assert all(a.timestamp < b.timestamp for a, b in zip(logged, logged[1:]))
    # The real CLI. cantools imports matplotlib at start-up for its `plot` command (1-10 s on a
    # loaded machine); `decode` never uses it, so a stub on PYTHONPATH hides it (cantools handles
    # the ImportError) to keep the test fast.
    stub = tmp_path / "hide" / "matplotlib"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text("raise ImportError('hidden by test_can_hub')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(stub.parent),
                                                                     os.environ.get("PYTHONPATH")]))}
    with open(log_path) as f:
        out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "bus" / "shoal.dbc")],
                             stdin=f, capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "Axis1_Set_Input_Vel(" in text and "Input_Vel: 1.5 rev/s" in text and "Torque_FF: -0.25 Nm" in text
    assert "Axis2_Set_Input_Vel(" in text and "Input_Vel: -2.0 rev/s" in text
    assert "RAB_READING(" in text and "Range: 1.25 m" in text
    bearing = re.search(r"Bearing: ([-0-9.e]+) rad", text)
    assert bearing and float(bearing.group(1)) == pytest.approx(0.5, abs=1e-4)
    assert "CLOCK_TICK(" in text and "TICK_DONE(" in text and "Tick: 42" in text


# ------------------------------------------------------------------------------------ bad input
def _raw_client(hub, channel="robot0"):
    s = socket.create_connection((hub.host, hub.port), timeout=5)
    assert s.recv(256) == b"< hi >"
    s.sendall(f"< open {channel} >".encode())
    assert s.recv(256) == b"< ok >"
    s.sendall(b"< rawmode >")
    assert s.recv(256) == b"< ok >"
    return s


def _read_messages(sock, n, timeout=5):
    buf, out = b"", []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        sock.settimeout(max(0.01, end - time.monotonic()))
        buf += sock.recv(4096)
        while b">" in buf:
            one, buf = buf.split(b">", 1)
            out.append(one[one.index(b"<"):] + b">")
    return out


def test_malformed_input_is_counted_and_ignored(hub, clients):
    peer = clients("robot0")
    raw = _raw_client(hub)
    bad = [b"< bogus >", b"< send 12G 1 0 >", b"< send 123 9 1 2 3 4 5 6 7 8 9 >",
           b"< send 800 0 >", b"< send 123 2 1 >", b"junk ", b"< send 123 1 100 >",
           b"< send 123 1 -1 >", b"< send 123 >", b"<>", b"< open robot5 >"]
    raw.sendall(b"".join(bad) + b"< send 123 3 de ad 1 >" + b"< send 1FFFFFFF 0 >")
    got = peer.recv(5)
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x123, b"\xde\xad\x01", False)
    ext = peer.recv(5)
    assert (ext.arbitration_id, ext.is_extended_id, ext.dlc) == (0x1FFFFFFF, True, 0)
    stats = hub.stats()
    assert stats["malformed_total"] == len(bad), stats["malformed"]
    assert stats["channels"]["robot0"]["frames"] == 2
    # the hub's own messages are socketcand's: 3-digit / 8-digit ids, contiguous upper-case hex
    peer.send(msg(0x0AB, b"\x01\xbc"))
    peer.send(msg(0x00012345, b"", ext=True))
    first, second = _read_messages(raw, 2)
    head, stamp, data = first[8:-2].split(b" ")
    assert first.startswith(b"< frame ") and (head, data) == (b"0AB", b"01BC")
    assert float(stamp) > 0 and len(stamp.split(b".")[1]) == 6
    assert second.startswith(b"< frame 00012345 ") and second.endswith(b"  >")   # empty data
    # an overlong unterminated message is dropped without harm
    raw.sendall(b"< send " + b"1" * 5000)
    peer.send(msg(0x055, b"\x55"))
    assert _read_messages(raw, 1)[0].startswith(b"< frame 055 ")
    assert hub.stats()["malformed"].get("overlong") == 1
    raw.close()


def test_unknown_channel_refused_when_channels_are_fixed():
    with CanHub(channels=["robot0"], allow_new_channels=False) as hub:
        with pytest.raises(can.CanError):
            can.Bus(interface="socketcand", channel="robot9", host=hub.host, port=hub.port)
        ok = can.Bus(interface="socketcand", channel="robot0", host=hub.host, port=hub.port)
        ok.shutdown()
        assert hub.channels() == ["robot0"]


def test_abrupt_disconnect_does_not_affect_the_others(hub, clients):
    a, b = clients("robot0"), clients("robot0")
    raw = _raw_client(hub)
    raw.sendall(b"".join(b"< send 7F0 8 1 2 3 4 5 6 7 8 >" for _ in range(50)))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    raw.close()                                       # RST, with frames still queued
    assert wait_until(lambda: hub.stats()["clients"] == 2, 5)
    a.send(msg(0x010, b"ok"))
    while True:                                       # b hears the dead client's sent frames, then a's
        f = b.recv(5)
        assert f is not None
        if f.arbitration_id == 0x010:
            break
    nodes = hub.stats("robot0")["nodes"]
    dead = [n for n in nodes.values() if not n["connected"]]
    assert len(dead) == 1 and 0 < dead[0]["enqueued"] <= 50
    assert dead[0]["sent"] + dead[0]["discarded"] == dead[0]["enqueued"]


def test_clients_joining_a_busy_channel_complete_their_handshake(hub, clients):
    """Frames written right behind the last ``< ok >`` would break python-can's handshake: the hub
    holds a new client's frames until its handshake is over."""
    dev = hub.attach("robot0", "devices")
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            dev.send_many([(0x100, bytes(8))] * 2)
            time.sleep(0.001)
    t = threading.Thread(target=stream)
    t.start()
    try:
        joined = [clients("robot0") for _ in range(6)]    # each would raise CanError if glued
        for bus in joined:
            assert bus.recv(5) is not None
    finally:
        stop.set()
        t.join()
    assert hub.wait_clients("robot0", 6, 5)


def test_tx_queue_overflow_is_counted_not_raised(hub):
    hub.add_channel("tiny", bitrate=10_000)
    ep = hub.attach("tiny", "burst")
    hub.attach("tiny", "sink")
    ep.send_many([(0x100, bytes(8))] * 100)
    assert wait_until(lambda: hub.stats("tiny")["dropped"] == 100 - 64, 5)
    s = hub.stats()
    json.dumps(s)                                     # JSON-safe
    assert s["channels"]["tiny"]["drops"] == {"burst": 36} and ep.dropped == 36
    assert s["channels"]["tiny"]["queued"] == 64


def test_nodes_that_left_long_ago_are_summed_not_kept():
    """A hub that outlives many connections (a bench left running, a chaos run's reboots) keeps
    the latest DEPARTED_KEPT departed nodes by name and only sums the older ones: its statistics
    stay bounded and lose no count."""
    from bus.can_model import DEPARTED_KEPT
    hub = CanHub()
    hub.add_channel("churn")
    hub.start()
    try:
        sink = hub.attach("churn", "sink")
        k = DEPARTED_KEPT + 40
        for i in range(k):
            ep = hub.attach("churn", f"n{i}")
            ep.send_many([(0x100 + i, bytes(2))] * (1 + i % 3))
            assert wait_until(lambda: hub.stats("churn")["queued"] == 0, 5)
            ep.close()
        st = hub.stats("churn")
        json.dumps(st)
        gone = [name for name, n in st["nodes"].items() if not n["connected"]]
        assert len(gone) == DEPARTED_KEPT and gone[-1] == f"n{k - 1}" and f"n{k - DEPARTED_KEPT}" in gone
        folded = st["departed_folded"]
        assert folded["nodes"] == k - DEPARTED_KEPT
        sent = sum(1 + i % 3 for i in range(k))
        assert folded["sent"] + sum(n["sent"] for n in st["nodes"].values()) == sent == st["frames"]
        assert st["delay_s"]["n"] == sent
        assert st["nodes"]["sink"]["received"] == sent
    finally:
        hub.stop()
