"""shoal's python-can interface (``shoal``) and the hub's binary mode: registration through the
``can.interface`` entry point, frames both ways with socketcand clients and endpoints on the same
channel, batches, the hub going away, and bad input in both directions."""
import logging
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest

can = pytest.importorskip("can")

from bus import messages as m  # noqa: E402
from bus.can_hub import CanHub  # noqa: E402
from bus.can_interface import ShoalCanBus  # noqa: E402
from bus.can_wire import RX, TX, pack_rx, pack_tx, unpack_rx, unpack_tx  # noqa: E402
from bus.robot_link import CanLink  # noqa: E402

logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


def wait_until(pred, timeout: float) -> bool:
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
def buses(hub):
    opened = []

    def open_(channel="robot0", interface="shoal"):
        bus = can.Bus(interface=interface, channel=channel, host=hub.host, port=hub.port)
        opened.append(bus)
        return bus
    yield open_
    for b in opened:
        b.shutdown()


def msg(can_id, data=b"", ext=False):
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=ext)


def test_registered_as_a_python_can_interface(buses):
    assert can.interfaces.BACKENDS["shoal"] == ("bus.can_interface", "ShoalCanBus")
    bus = buses()
    assert isinstance(bus, ShoalCanBus) and bus.channel == "robot0"
    assert bus.protocol == can.CanProtocol.CAN_20


def test_frames_between_shoal_socketcand_and_an_endpoint(hub, buses):
    fast, text = buses(), buses(interface="socketcand")
    dev = hub.attach("robot0", "devices")
    assert hub.wait_clients("robot0", 2, 5)
    t_sent = time.monotonic()
    fast.send(msg(0x02D, bytes(range(1, 9))))
    got = text.recv(5)
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x02D, bytes(range(1, 9)), False)
    assert dev.recv(5).data == bytes(range(1, 9))
    text.send(msg(0x1ABCDE01, b"\xff", ext=True))
    back = fast.recv(5)                            # never its own frame back
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data), back.dlc) == (0x1ABCDE01, True, b"\xff", 1)
    assert back.channel == "robot0" and back.is_rx
    dev.send(0x7FF, b"")
    empty = fast.recv(5)
    assert (empty.arbitration_id, empty.dlc, empty.is_extended_id) == (0x7FF, 0, False)
    # timestamps: the end of the emulated transmission, on the monotonic clock
    assert t_sent < empty.timestamp <= time.monotonic() + 1e-6
    s = hub.stats("robot0")
    assert s["frames"] == 3
    modes = sorted(n.get("mode", "") for n in s["nodes"].values())
    assert modes == ["", "binary", "text"]


def test_batches_in_one_write(hub, buses):
    bus = buses()
    dev = hub.attach("robot0", "devices")
    assert hub.wait_clients("robot0", 1, 5)
    frames = [(0x100 + k, bytes([k]) * (k % 9)) for k in range(20)]
    bus.send_frames(frames)
    assert [(f.can_id, f.data) for f in (dev.recv(5) for _ in frames)] == frames
    dev.send_many(frames)
    got = []
    while len(got) < len(frames):
        batch = bus.recv_frames(5)
        assert batch
        got += batch
    assert [(i, d) for i, d, _ext, _ts in got] == frames
    stamps = [ts for *_, ts in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert bus.recv_frames(0) == []
    with pytest.raises(ValueError):
        bus.send_frames([(0x800, b"")])               # not an 11-bit id
    with pytest.raises(ValueError):
        bus.send_frames([(0x100, bytes(9))])
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=0x100, is_remote_frame=True, is_extended_id=False))


def test_frames_follow_the_ok_at_once():
    """In binary mode the hub does not hold frames for a handshake: a busy channel's frames may
    arrive in the same segment as the last ``< ok >``; the client keeps them."""
    with CanHub() as hub:
        dev = hub.attach("robot0", "devices")
        stop = threading.Event()

        def stream():
            while not stop.is_set():
                dev.send_many([(0x100, bytes(8))] * 4)
                time.sleep(0.0005)
        t = threading.Thread(target=stream)
        t.start()
        try:
            opened = [ShoalCanBus("robot0", hub.host, hub.port) for _ in range(6)]
            for bus in opened:
                assert bus.recv(5) is not None and bus.malformed == 0
            for bus in opened:
                bus.shutdown()
        finally:
            stop.set()
            t.join()


def test_can_link_batches_a_tick(hub, buses):
    """The firmware's CanLink on the shoal interface: a tick's frames in one batch (ending at
    CLOCK_TICK), the frames after it kept for the next; its answer in one write."""
    link = CanLink(buses(), 3)
    stops = []
    dev = hub.attach("robot0", "devices")
    link.open(stops.append)
    assert dev.recv(5).can_id == m.FwHello.CAN_ID
    tick = [m.encode(m.RabReading.from_si(3, 1.0, 0.5, 0, 1)), m.encode(m.ClockTick(7, 700))]
    early = [m.encode(m.RabReading.from_si(4, 2.0, 0.5, 0, 1))]
    dev.send_many(tick + early)
    assert link.recv(5) == tick
    dev.send_many([m.encode(m.ClockTick(8, 800))])
    assert link.recv(5) == early + [m.encode(m.ClockTick(8, 800))]
    dev.send(0x12345, b"", extended=True)              # not for the firmware: counted
    dev.send_many([m.encode(m.RunControl(m.RUN_END))])
    assert link.recv(0.5) is None
    assert stops == ["end of run"] and link.malformed == 1
    answer = [m.encode(m.SetInputVel(1.0, 0.0), 1), m.encode(m.TickDone(8, 0, 0))]
    link.send(answer)
    assert [(f.can_id, f.data) for f in (dev.recv(5) for _ in answer)] == answer


def test_hub_going_away_stops_the_firmware():
    hub = CanHub().start()
    link = CanLink(ShoalCanBus("robot0", hub.host, hub.port), 0)
    stops = []
    link.open(stops.append)
    hub.stop()
    assert link.recv(5) is None
    assert stops and stops[0].startswith("bus closed")
    link.send([m.encode(m.TickDone(1, 0, 0))])          # a closed link sends nothing, raises nothing
    link.close()


def test_handshake_refused():
    with CanHub(channels=["robot0"], allow_new_channels=False) as hub:
        with pytest.raises(can.CanInitializationError):
            ShoalCanBus("robot9", hub.host, hub.port)
        with pytest.raises(can.CanInitializationError):
            ShoalCanBus("robot0", hub.host, 1, connect_timeout=0.2)    # nothing listens there
        assert hub.channels() == ["robot0"]


# ------------------------------------------------------------------------------------ bad input
def _binary_client(hub, channel="robot0"):
    s = socket.create_connection((hub.host, hub.port), timeout=5)
    assert s.recv(256) == b"< hi >"
    s.sendall(f"< open {channel} >".encode())
    assert s.recv(256) == b"< ok >"
    s.sendall(b"< binmode >")
    assert s.recv(256) == b"< ok >"
    return s


def test_malformed_records_are_counted_and_dropped(hub, buses):
    peer = buses(interface="socketcand")
    raw = _binary_client(hub)
    good = pack_tx(0x123, b"\xde\xad\x01")
    bad = [TX.pack(0x123, 3, 0x02, 0, b"\xde\xad\x01" + bytes(5)),     # unknown flag
           TX.pack(0x123, 3, 0, 7, b"\xde\xad\x01" + bytes(5)),        # non-zero padding
           TX.pack(0x123, 9, 0, 0, bytes(8)),                          # DLC 9
           TX.pack(0x800, 0, 0, 0, bytes(8)),                          # 12-bit standard id
           TX.pack(0x20000000, 0, 1, 0, bytes(8)),                     # 30-bit extended id
           TX.pack(0x123, 2, 0, 0, b"\x01\x02\x03" + bytes(5))]        # data past the DLC
    payload = b"".join(bad) + good + pack_tx(0x1FFFFFFF, b"", ext=True)
    raw.sendall(payload[:-5])                                          # a record split in two writes
    time.sleep(0.05)
    raw.sendall(payload[-5:])
    got = peer.recv(5)
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x123, b"\xde\xad\x01", False)
    ext = peer.recv(5)
    assert (ext.arbitration_id, ext.is_extended_id, ext.dlc) == (0x1FFFFFFF, True, 0)
    stats = hub.stats()
    assert stats["malformed"] == {"bad_record": len(bad)}
    assert stats["channels"]["robot0"]["frames"] == 2
    # what the hub writes in binary mode: 24-byte records
    peer.send(msg(0x0AB, b"\x01\xbc"))
    buf = b""
    while len(buf) < RX.size:
        buf += raw.recv(4096)
    (frame,), nbad, used = unpack_rx(buf)
    assert frame[:3] == (0x0AB, b"\x01\xbc", False) and frame[3] > 0 and nbad == 0 and used == RX.size
    # text on a binary connection is records of garbage: counted, nothing crashes
    raw.sendall(b"< send 123 1 00 >" + bytes(15))      # 2 records: "< se..." (DLC 110) and id 0x03E
    assert wait_until(lambda: hub.stats()["malformed_total"] == len(bad) + 1, 5)
    raw.close()
    assert wait_until(lambda: hub.stats()["clients"] == 1, 5)
    peer.send(msg(0x056, b""))
    assert hub.stats("robot0")["frames"] >= 4


def test_client_counts_bad_records_from_a_server():
    """A server that is not a well-behaved hub: the interface drops what is not a frame."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def serve():
        c, _ = srv.accept()
        c.sendall(b"< hi >")
        assert c.recv(256).startswith(b"< open robot0 >")
        c.sendall(b"< ok >")
        assert c.recv(256) == b"< binmode >"
        c.sendall(b"< ok >" + RX.pack(1.0, 0x123, 9, 0, 0, bytes(8)) + RX.pack(1.0, 0x123, 1, 4, 0, bytes(8))
                  + pack_rx(2.0, 0x321, b"\x07") + pack_rx(3.0, 0x1FFFFFFF, b"", ext=True)[:10])
        time.sleep(0.2)
        c.sendall(pack_rx(3.0, 0x1FFFFFFF, b"", ext=True)[10:])
        time.sleep(0.2)
        c.close()
    t = threading.Thread(target=serve)
    t.start()
    bus = ShoalCanBus("robot0", "127.0.0.1", port)
    try:
        first = bus.recv(5)
        assert (first.arbitration_id, bytes(first.data), first.timestamp) == (0x321, b"\x07", 2.0)
        second = bus.recv(5)
        assert (second.arbitration_id, second.is_extended_id) == (0x1FFFFFFF, True)
        assert bus.malformed == 2
        with pytest.raises(can.CanOperationError):
            while True:
                bus.recv(5)                     # the server closed: an error, not silence
    finally:
        bus.shutdown()
        t.join()
        srv.close()


def test_wire_records_round_trip():
    frames = [(0x000, b"", False), (0x7FF, bytes(range(8)), False), (0x1FFFFFFF, b"\x01", True)]
    tx = b"".join(pack_tx(i, d, x) for i, d, x in frames)
    assert unpack_tx(tx + b"\x01\x02") == (frames, 0, len(tx))
    rx = b"".join(pack_rx(0.5 * k, i, d, x) for k, (i, d, x) in enumerate(frames))
    assert unpack_rx(rx) == ([(i, d, x, 0.5 * k) for k, (i, d, x) in enumerate(frames)], 0, len(rx))
    assert struct.calcsize("<IBBH8s") == 16 and struct.calcsize("<dIBBH8s") == 24


def test_can_logger_records_over_the_shoal_interface(hub, tmp_path):
    """A stock python-can tool (can_logger) on the shoal interface."""
    dev = hub.attach("robot0", "devices")
    out = tmp_path / "log.log"
    p = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "shoal", "-c", "robot0",
                          "--bus-kwargs", f"host={hub.host}", f"port={hub.port}", "-f", str(out)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert hub.wait_clients("robot0", 1, 30)
        dev.send_many([(0x123, b"\x01\x02"), (0x456, b"")])
        assert wait_until(lambda: hub.stats("robot0")["nodes"]["devices"]["sent"] == 2, 5)
        time.sleep(0.3)
    finally:
        p.send_signal(2)                           # Ctrl-C: can_logger stops and closes the file
        p.wait(30)
    logged = list(can.LogReader(str(out)))
    assert [(x.arbitration_id, bytes(x.data)) for x in logged] == [(0x123, b"\x01\x02"), (0x456, b"")]
