"""Robots on other machines: the run's side (``shoal run --listen ADDR --remote IDS``) and the
robots' side (``shoal robots --connect tcp/HOST:PORT``), both on zenoh's own router mesh.
With ``tls/`` on both sides the link between the machines is mutual TLS with the run's own
certificates (``bus.zenoh_tls``; the robot-host credentials file carries the client side).

The run's router listens on loopback as always and, given ``--listen``, on that address too. It
answers one zenoh query, ``shoal/<run>/host/assign``: which of the remote robots an asker is to
start, and with which firmware arguments. ``shoal robots`` on another machine asks, hosts a zenoh
router of its own that links to the run's, and forks the robots it was given from a robot spawner;
they connect to its router, so everything between the machines is zenoh routing (one link,
router to router). It relays nothing itself and exits when its robots have (at the end of the run,
or when the run's host is gone). A robot host that dies takes its robots with it; started again,
it is given the robots that are down and they rejoin, as any robot does.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

ASSIGN_TOPIC = "host/assign"
CLAIM_HOLD_S = 15.0      # a robot handed to an asker is not handed to another for this long


def parse_ids(text: str, n: int | None = None) -> frozenset[int]:
    """``"60-119"``, ``"3,5,7"``, ``"1-3,7"`` -> robot ids (checked against ``n`` robots)."""
    out: set[int] = set()
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.update(range(a, b + 1))
            else:
                out.add(int(part))
    except ValueError:
        raise ValueError(f"robot ids: {text!r} is not a list like 3,5,7 or 60-119") from None
    if n is not None:
        bad = sorted(k for k in out if not 0 <= k < n)
        if bad:
            raise ValueError(f"robot ids: {bad[0]} is not a robot of this run (0..{n - 1})")
    return frozenset(out)


class Assigner:
    """The run's answer to ``shoal robots``: the remote robots that are down (never joined, or
    gone), or those of them it asks for. A robot handed out is not handed to another asker until
    it has joined or CLAIM_HOLD_S passed; once it joined and is gone again, it is free."""

    def __init__(self, remote: frozenset[int], argv_of, present, joins, info: dict, log) -> None:
        self.remote, self.argv_of, self.present, self.joins = remote, argv_of, present, joins
        self.info, self.log = info, log
        self._claimed: dict[int, tuple[float, int]] = {}      # robot -> (when, its join count then)
        self._lock = threading.Lock()

    def _held(self, k: int, now: float, joins: list[int]) -> bool:
        claim = self._claimed.get(k)
        return claim is not None and joins[k] == claim[1] and now - claim[0] < CLAIM_HOLD_S

    def __call__(self, payload: bytes) -> bytes:
        try:
            req = json.loads(payload or b"{}")
            want = req.get("robots")
            who = str(req.get("host", "?"))[:80]
        except (ValueError, AttributeError):
            return json.dumps({"error": "bad request"}).encode()
        now = time.monotonic()
        with self._lock:
            up, joins = self.present(), self.joins()
            pool = sorted(k for k in self.remote if k not in up and not self._held(k, now, joins))
            if want is not None:
                try:
                    pool = [k for k in pool if k in set(int(x) for x in want)]
                except (TypeError, ValueError):
                    return json.dumps({"error": "robots must be a list of ids"}).encode()
            for k in pool:
                self._claimed[k] = (now, joins[k])
        if pool:
            self.log(f"robots {_ids_text(pool)} handed to {who}")
        return json.dumps({**self.info, "robots": pool, "argv": {str(k): self.argv_of(k) for k in pool}}).encode()


def _ids_text(ids) -> str:
    ids = sorted(ids)
    runs, start = [], None
    for i, k in enumerate(ids):
        if start is None:
            start = k
        if i + 1 == len(ids) or ids[i + 1] != k + 1:
            runs.append(str(start) if start == k else f"{start}-{k}")
            start = None
    return ",".join(runs)


def ask(connect: str, want: list[int] | None, timeout_s: float = 10.0, auth=None) -> dict:
    """Ask the run behind ``connect`` (its router) for robots to start (``auth``: the robot
    host's ``zenoh_auth.Credentials``)."""
    import socket

    import zenoh

    from bus.zenoh_bus import make_config
    conf = make_config("client", connect, auth=auth)
    end = time.monotonic() + timeout_s
    while True:
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError as exc:
            if time.monotonic() > end:
                raise ConnectionError(f"no zenoh router at {connect} ({exc})") from None
            time.sleep(0.5)
    try:
        req = json.dumps({"robots": want, "host": socket.gethostname()}).encode()
        while True:
            for reply in session.get(f"shoal/*/{ASSIGN_TOPIC}", payload=req, timeout=2.0):
                if reply.ok is not None:
                    ans = json.loads(reply.ok.payload.to_bytes())
                    if "error" in ans:
                        raise ValueError(f"the run refused: {ans['error']}")
                    return ans
            if time.monotonic() > end:
                raise ConnectionError(f"no run answered at {connect}")
            time.sleep(0.5)
    finally:
        session.close()


class _LocalAuth:
    """The robot host's router: it authenticates to the run's router with the robot-host
    credentials (and, over ``tls/``, the run's client certificate: ``tls``), and admits its own
    robots with the same user and password (a dictionary of that one user)."""

    def __init__(self, creds) -> None:
        import os
        import tempfile
        self.creds, self.tls = creds, creds.tls
        self.directory = Path(tempfile.mkdtemp(prefix="shoal-robots-"))     # 0700
        self.dictionary = self.directory / "users.txt"
        fd = os.open(self.dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(f"{creds.user}:{creds.password}\n")

    def apply(self, conf) -> None:
        self.creds.apply(conf)
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.dictionary)))

    def close(self) -> None:
        import shutil
        shutil.rmtree(self.directory, ignore_errors=True)


def robots_main(argv: list[str] | None = None) -> int:
    """``shoal robots``: start this machine's share of a run's robots."""
    p = argparse.ArgumentParser(prog="shoal robots", description="Run robots of a shoal run hosted on another machine.")
    add_robots_args(p)
    return cmd_robots(p.parse_args(argv))


def add_robots_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="tcp/HOST:PORT",
                   help="the run's router (its --listen address; tls/HOST:PORT for TLS)")
    p.add_argument("--robots", metavar="IDS", help="only these of the run's remote robots (e.g. 60-89)")
    p.add_argument("--credentials", type=Path, metavar="FILE",
                   help="the robot-host credentials the run printed (a copy of its robothost.json; "
                        "over tls/ it carries the run's TLS client certificate too)")
    p.add_argument("--logs", type=Path, help="where the robots' logs go (default shoal-robots-RUNID/)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the run to answer")


def cmd_robots(args: argparse.Namespace) -> int:
    from bus.zenoh_bus import ZenohBus, free_tcp_endpoint, lease_ms_for

    from .launcher import ROBOT_NICE, precompile_firmware
    from .spawn import Spawner
    from bus.zenoh_auth import Credentials
    try:
        auth = Credentials.load(args.credentials) if args.credentials else None
        want = sorted(parse_ids(args.robots)) if args.robots else None
        ans = ask(args.connect, want, args.timeout, auth)
    except (ValueError, ConnectionError) as exc:
        print(f"shoal robots: {exc}", file=sys.stderr)
        return 2
    ids = [int(k) for k in ans["robots"]]
    if not ids:
        print(f"shoal robots: run {ans['run_id']} has no robot for this machine (all are up or handed out)",
              file=sys.stderr)
        return 1
    logs = args.logs or Path(f"shoal-robots-{ans['run_id']}")
    logs.mkdir(parents=True, exist_ok=True)
    local = free_tcp_endpoint()
    print(f"shoal robots: run {ans['run_id']} ({ans['clock']}): robots {_ids_text(ids)}; "
          f"router {local} linked to {args.connect}; logs in {logs}/", file=sys.stderr, flush=True)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    router_auth = _LocalAuth(auth) if auth is not None else None
    with ZenohBus(ans["run_id"], mode="router", endpoint=local, connect=(args.connect,),
                  lease_ms=lease_ms_for(ans["clock"]), auth=router_auth):
        precompile_firmware()
        spawner = Spawner(preload=())
        procs = {}
        try:
            for k in ids:
                argv = list(ans["argv"][str(k)])
                argv[argv.index("--connect") + 1] = local
                if auth is not None:                     # this machine's router asks them too
                    argv += ["--credentials", str(args.credentials)]
                procs[k] = spawner.spawn(k, argv, logs / f"robot_{k}.log", ROBOT_NICE if ans["clock"] == "realtime" else 0)
            while not stop.is_set() and any(p.poll() is None for p in procs.values()):
                stop.wait(0.2)
        finally:
            for p in procs.values():
                p.terminate()
            end = time.monotonic() + 5.0
            while time.monotonic() < end and any(p.poll() is None for p in procs.values()):
                time.sleep(0.05)
            for p in procs.values():
                p.kill()
            spawner.close()
            for s, h in previous.items():
                signal.signal(s, h)
            if router_auth is not None:
                router_auth.close()
    codes = {k: p.poll() for k, p in procs.items()}
    bad = {k: c for k, c in codes.items() if c not in (0, None)}
    print(f"shoal robots: {len(codes)} robots ended" + (f"; with errors: {bad}" if bad else ""), file=sys.stderr)
    return 130 if stop.is_set() else (1 if bad else 0)


if __name__ == "__main__":
    sys.exit(robots_main())
