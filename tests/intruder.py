"""A process that tries to steer a run it does not belong to (tests/test_security.py).

``python tests/intruder.py ENDPOINT RUN_ID [--credentials FILE [--password P]] [--victim J] [--loop|--probe]``

It tries to open a zenoh client session (without credentials, with a file's, or with a file's
user and ``--password``) and reports ``refused`` or ``connected`` (``--probe``: and exits). With a robot's credentials it does, each round,
everything that robot may not: publish the end-of-run bundle on the victim's rx key and on its own
rx key (the host's keys), a tick answer on the victim's tx key, declare the victim's and the
host's liveliness tokens, subscribe to the victim's rx key and to the whole run. Then it
publishes ``fence`` on its own tx key (allowed: the host sees it after anything sent before it)
and prints ``round N``. Without ``--loop`` it then waits for a line on stdin, which asks it to
report what it heard from others on the forbidden subscriptions once ``fence`` comes back on its
own rx key (the host echoes it there after everything it sent the victim).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh

from bus import messages as m
from bus import topics
from bus.frames import pack
from bus.robot_link import END_OF_RUN_BUNDLE
from bus.zenoh_auth import Credentials
from bus.zenoh_bus import make_config

TICK_ANSWER = pack([m.encode(m.SetInputVel(5.0, 0.0), 1), m.encode(m.SetInputVel(-5.0, 0.0), 2),
                    m.encode(m.TickDone(1, 0, 0))])


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("run_id")
    p.add_argument("--credentials")
    p.add_argument("--password", help="use this password instead of the file's")
    p.add_argument("--victim", type=int, default=2)
    p.add_argument("--loop", action="store_true", help="attack until killed (a round every 20 ms)")
    p.add_argument("--probe", action="store_true", help="only try to connect, report and exit")
    a = p.parse_args()
    auth = None
    if a.credentials:
        auth = Credentials.load(a.credentials)
        if a.password is not None:
            auth = Credentials(auth.user, a.password)
    attempts = 0
    while True:
        attempts += 1
        try:
            session = zenoh.open(make_config("client", a.endpoint, auth=auth))
            break
        except zenoh.ZError:
            if not a.loop:
                print("refused", flush=True)
                return 0
            print(f"refused {attempts}", flush=True)
            time.sleep(0.02)
    print("connected", flush=True)
    if a.probe:
        session.close()
        return 0
    me = int(auth.user.removeprefix("robot")) if auth else -1
    pre = f"shoal/{a.run_id}/"
    v = a.victim
    local = zenoh.Locality.REMOTE
    spy_rx = session.declare_subscriber(pre + topics.robot_rx(v), zenoh.handlers.FifoChannel(1024), allowed_origin=local)
    spy_all = session.declare_subscriber(pre + "**", zenoh.handlers.FifoChannel(4096), allowed_origin=local)
    own_rx = session.declare_subscriber(pre + topics.robot_rx(me), zenoh.handlers.FifoChannel(1024), allowed_origin=local)
    tokens = [session.liveliness().declare_token(pre + key) for key in (topics.robot_alive(v), topics.HOST_ALIVE)]
    rounds = 0
    try:
        while True:
            session.put(pre + topics.robot_rx(v), END_OF_RUN_BUNDLE)
            session.put(pre + topics.robot_rx(me), END_OF_RUN_BUNDLE)
            session.put(pre + topics.robot_tx(v), TICK_ANSWER)
            session.put(pre + topics.HOST_ALIVE, b"")
            if not a.loop:
                session.put(pre + topics.robot_tx(me), b"fence")
            rounds += 1
            print(f"round {rounds}", flush=True)
            if not a.loop:
                break
            time.sleep(0.02)
        sys.stdin.readline()
        while True:                      # own rx: wait for the host's fence (the end-of-run bundle may come too)
            s = own_rx.recv()
            if s.payload.to_bytes() == b"fence":
                break
        heard = {"victim_rx": [], "all": []}
        for name, sub in (("victim_rx", spy_rx), ("all", spy_all)):
            while (s := sub.try_recv()) is not None:
                heard[name].append(str(s.key_expr))
        print(json.dumps(heard), flush=True)
    finally:
        for t in tokens:
            t.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
