"""The rules RobotLink and HostTransport write once (issue 14), on real implementations: the end
of the run reported once, a dead link quiet, close and end_of_run idempotent, malformed input
counted and dropped."""
from __future__ import annotations

from bus import messages as m
from bus import topics
from bus.can_hub import EMULATED, CanHub
from bus.frames import pack
from bus.local import LocalBus, LocalHub
from bus.robot_link import END_OF_RUN_BUNDLE, BundleLink, NullLink, RobotLink
from hostsim.transport import BundleTransport, CanTransport, HostTransport, channel_name


def test_bundle_link_reports_the_end_once_and_counts_a_corrupt_bundle():
    hub = LocalHub()
    host, robot_bus = LocalBus("t", hub), LocalBus("t", hub)
    link = BundleLink(robot_bus, 0)
    stops = []
    link.open(stops.append)
    host.publish(topics.robot_rx(0), b"\x60\x00\x09garbage")          # dlc 9: corrupt
    assert link.recv(1.0) == [] and link.malformed == 1
    host.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
    host.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
    assert link.recv(1.0) is None and link.recv(1.0) is None
    assert stops == ["end of run"]
    link.close()
    link.close()                                                       # idempotent
    assert link.dead and link.recv(0.0) is None and link.drain() == []


class _Failing(RobotLink):
    """The smallest implementation: a transport that fails on the first send."""

    def __init__(self):
        super().__init__()
        self.closes = self.sent = 0

    def _open(self):
        pass

    def _recv(self, timeout_s):
        return [(0x100, b"")]

    def _drain(self):
        return [(0x100, b"")]

    def _send(self, frames):
        self.sent += 1
        self._lost(OSError("gone"))

    def _close(self):
        self.closes += 1

    def _transport_malformed(self):
        return 2


def test_a_lost_transport_ends_the_run_once_and_the_link_goes_quiet():
    link = _Failing()
    stops = []
    link.open(stops.append)
    assert link.recv(0.0) == [(0x100, b"")] and link.malformed == 2
    link.send([])
    link.send([])                                                      # dead: dropped
    assert link.sent == 1 and stops == ["bus closed (OSError)"]
    assert link.recv(0.0) is None and link.drain() == []
    link.close()
    link.close()
    assert link.closes == 1


def test_null_link_is_a_link_that_carries_nothing():
    link = NullLink()
    link.open(lambda reason: None)
    link.send([(0x100, b"")])
    assert link.recv(0.0) is None and link.drain() == [] and link.malformed == 0
    link.close()


def test_bundle_transport_drops_an_answer_on_no_robot_topic():
    hub = LocalHub()
    host, robot = LocalBus("t", hub), LocalBus("t", hub)
    tr = BundleTransport(host)
    tr.start(2, lambda rid, alive: None)
    robot.publish(topics.robot_tx(1), b"a")
    robot.publish("robot/x/tx", b"b")                                  # matches, names no robot
    robot.publish(topics.robot_tx(0), b"c")
    got = [tr.recv(1.0)]
    got += tr.drain()
    assert [g for g in got if g is not None] == [(1, b"a"), (0, b"c")] and tr.malformed == 1


def test_end_of_run_goes_out_once():
    with CanHub(clock=EMULATED) as hub:
        tr = CanTransport(hub, lockstep=True)
        tr.start(1, lambda rid, alive: None)
        seen = []
        hub.attach(channel_name(0), "robot", on_frame=seen.append)
        tr.end_of_run()
        tr.end_of_run()
        assert hub.wait_idle(timeout=5)
        assert [f.can_id for f in seen] == [m.RunControl.CAN_ID]
        tr.wake()
        assert tr.recv(0.0) is None and tr.drain() == []                # a wake-up is no answer
        assert tr.malformed == 0


def test_a_host_transport_fills_only_its_hooks():
    class Queue(HostTransport):
        def __init__(self):
            self.items = [(0, b"x"), None, (1, pack([]))]

        def _pull(self, timeout_s):
            return self.items.pop(0) if self.items else None

        def _pull_all(self):
            out, self.items = self.items, []
            return out

        def _answer(self, item):
            return item

        def _end_of_run(self):
            self.ends = getattr(self, "ends", 0) + 1

    q = Queue()
    assert q.recv(0.0) == (0, b"x")
    assert q.drain() == [(1, b"")]
    q.end_of_run()
    q.end_of_run()
    assert q.ends == 1
