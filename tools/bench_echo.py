"""The bare floor of the transport: a robot process that does nothing but answer each tick.

``python -m tools.bench_echo --robot-id K --run-id R --connect EP`` opens the robot's link the
way the firmware does (``bus.robot_link.BundleLink`` on the same zenoh configuration) and
answers every bundle with a fixed tx bundle of a real robot's size. ``shoal bench`` measures the
lockstep loop over these to get the floor the real lockstep is compared with.
"""
from __future__ import annotations

import argparse
import signal
import sys

from bus import messages as m
from bus import open_bus
from bus.robot_link import BundleLink

TX = [m.encode(m.SetInputVel(0.0, 0.0), 1), m.encode(m.SetInputVel(0.0, 0.0), 2),
      m.encode(m.RadioTx(b"\0\0\0\0")), m.encode(m.TickDone(0, 0, 0))]


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robot-id", type=int, required=True)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", required=True)
    a = p.parse_args()
    stop = []
    link = BundleLink(open_bus("zenoh", a.run_id, mode="client", endpoint=a.connect), a.robot_id)

    def on_stop(_reason: str) -> None:
        stop.append(1)
        link.wake()
    signal.signal(signal.SIGTERM, lambda *_: on_stop("SIGTERM"))
    try:
        link.open(on_stop)
        while not stop:
            if link.recv(link.recv_timeout_s):
                link.send(TX)
    finally:
        link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
