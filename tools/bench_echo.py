"""The bare floor of the transport: a robot process that does nothing but answer each tick.

``python -m tools.bench_echo --robot-id K --run-id R --connect EP [--credentials FILE]`` opens a
client session with the firmware's own bus code and configuration (``bus.open_bus("zenoh")``,
with the robot's credentials as a run's robot has them, the robot's rx subscription and tx
publisher as ``bus.robot_link.BundleLink`` declares them) and answers every
bundle with a fixed tx bundle of a real robot's size, without decoding it. ``shoal bench``
measures the lockstep loop over these to get the floor the real lockstep is compared with.
"""
from __future__ import annotations

import argparse
import signal
import sys

from bus import FIFO, open_bus, topics
from bus import messages as m
from bus.zenoh_bus import lease_ms_for
from bus.frames import pack
from bus.robot_link import END_OF_RUN_BUNDLE
from bus.zenoh_auth import Credentials
from firmware_py.__main__ import batch_policy

TX = pack([m.encode(m.SetInputVel(0.0, 0.0), 1), m.encode(m.SetInputVel(0.0, 0.0), 2),
           m.encode(m.RadioTx(b"\0\0\0\0")), m.encode(m.TickDone(0, 0, 0))])


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robot-id", type=int, required=True)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--credentials", metavar="FILE", help="the robot's zenoh credentials file")
    p.add_argument("--batch", action="store_true", help="SCHED_BATCH, as the launcher's lockstep robots")
    a = p.parse_args()
    if a.batch:
        batch_policy()
    stop = []
    auth = Credentials.load(a.credentials) if a.credentials else None
    with open_bus("zenoh", a.run_id, mode="client", endpoint=a.connect, auth=auth,
                  lease_ms=lease_ms_for("lockstep")) as bus:
        rx = bus.subscribe(topics.robot_rx(a.robot_id), FIFO, depth=64)
        signal.signal(signal.SIGTERM, lambda *_: (stop.append(1), rx.wake()))
        bus.declare_token(topics.robot_alive(a.robot_id))
        tx = topics.robot_tx(a.robot_id)
        while not stop:
            item = rx.recv(None)
            if item is None:
                continue
            if item[1] == END_OF_RUN_BUNDLE:
                break
            bus.publish(tx, TX)
    return 0


if __name__ == "__main__":
    sys.exit(main())
