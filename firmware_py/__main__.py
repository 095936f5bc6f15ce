"""``python -m firmware_py --robot-id K ...``: start one robot's firmware.

The launcher starts one of these per robot; a user can start one by hand (a board on the bench,
a firmware under a debugger) with the command the launcher prints.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import random
import signal
import sys
import threading

from bus import messages as m
from bus.zenoh_auth import Credentials, CredentialsError

from .app import App, Geometry, get_app
from .runtime import Runtime

PR_SET_PDEATHSIG = 1


def batch_policy() -> bool:
    """Linux: SCHED_BATCH for this process (no privilege needed): its share of the CPU is as a
    normal process's, but when it wakes it does not preempt the running one (the launcher
    starts lockstep robots so). False where the OS has no such policy or refuses it."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        return False
    return True


def die_with_parent(parent_pid: int = 0) -> None:
    """Linux: have the kernel send SIGTERM to this process when its parent (the launcher) dies,
    even by SIGKILL, so a killed launcher never leaves robots behind. The request only covers
    a parent alive when it is made: if ``parent_pid`` (the launcher's pid) is given and is no
    longer our parent, the launcher died while we were starting, and we exit now."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if parent_pid and os.getppid() != parent_pid:
        print(f"robot: launcher {parent_pid} died before this robot started; exiting", file=sys.stderr)
        raise SystemExit(1)


STOP_SIGNALS = {signal.SIGTERM, signal.SIGINT}
STOP_DEADLINE_S = 5.0


def _stop_on_signal(rt: Runtime) -> None:
    """The first SIGTERM / SIGINT asks the loop to stop (it reports and closes the bus). The
    process then has STOP_DEADLINE_S to end by itself; past that, or at a second signal, it
    ends at once: a robot told to stop never outlives its run, whatever the bus is doing."""
    sig = signal.sigwait(STOP_SIGNALS)
    rt.stop(signal.Signals(sig).name)
    again = signal.sigtimedwait(STOP_SIGNALS, STOP_DEADLINE_S)
    print(f"robot {rt.robot_id}: {'second signal' if again else 'stop took too long'}; exiting now",
          file=sys.stderr, flush=True)
    os._exit(128 + (again.si_signo if again else sig))


def robot_seed(run_seed: int, robot_id: int) -> int:
    """The firmware's RNG seed, derived from the run seed and the robot id (stable across runs)."""
    return (run_seed * 1_000_003 + robot_id * 7_919 + 17) & 0xFFFFFFFF


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m firmware_py", description="Run one shoal robot's firmware.")
    p.add_argument("--robot-id", type=int, required=True)
    p.add_argument("--run-id", required=True, help="the run's id: keys live under shoal/<run-id>/")
    p.add_argument("--bus", default="zenoh", choices=["zenoh", "can"])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="zenoh: the router endpoint")
    p.add_argument("--credentials", metavar="FILE",
                   help="zenoh: this robot's credentials file (written by the launcher for each run, mode 0600; "
                        "the password never goes on a command line)")
    p.add_argument("--channel", help="can: the robot's CAN channel (default robot<ID>)")
    p.add_argument("--can-interface", default="shoal",
                   help="can: python-can interface (shoal: shoal's hub, binary; socketcand: the hub or a real "
                        "socketcand; socketcan: a real adapter)")
    p.add_argument("--can-host", default="127.0.0.1", help="can/socketcand: host of the hub or daemon")
    p.add_argument("--can-port", type=int, default=29536, help="can/socketcand: its port")
    p.add_argument("--clock", default="lockstep", choices=["lockstep", "realtime"])
    p.add_argument("--rate", type=float, default=10.0, help="control rate in Hz")
    p.add_argument("--app", default="rf-polygon")
    p.add_argument("--params", default="{}", help="app parameters as JSON")
    p.add_argument("--n-robots", type=int, required=True)
    p.add_argument("--seed", type=int, default=1, help="the run seed")
    p.add_argument("--geometry", default="{}", help="robot geometry as JSON (Geometry fields)")
    p.add_argument("--proximity-beams", type=int, default=8)
    p.add_argument("--proximity-range", type=float, default=0.5)
    p.add_argument("--die-with-parent", nargs="?", type=int, const=0, default=None, metavar="PID",
                   help="exit when the launcher (process PID, if given) dies")
    return p.parse_args(argv)


def configure(args: argparse.Namespace) -> tuple[Geometry, App]:
    """The robot's Geometry and its app from the command line; a bad value exits 2 with what is
    wrong (a firmware started by hand gets the message, not a traceback)."""
    def bad(msg: str):
        print(f"python -m firmware_py: error: {msg}", file=sys.stderr, flush=True)
        raise SystemExit(2)
    if args.n_robots < 1 or not 0 <= args.robot_id < args.n_robots:
        bad(f"--robot-id {args.robot_id} must be in 0..--n-robots - 1 ({args.n_robots - 1})")
    if not (math.isfinite(args.rate) and args.rate > 0):
        bad(f"--rate must be a finite number > 0, got {args.rate!r}")
    if not 0 <= args.proximity_beams <= 4 * m.PROXIMITY_MAX_FRAMES:
        bad(f"--proximity-beams must be in 0..{4 * m.PROXIMITY_MAX_FRAMES}, got {args.proximity_beams}")
    if not (math.isfinite(args.proximity_range) and args.proximity_range > 0):
        bad(f"--proximity-range must be a finite number > 0, got {args.proximity_range!r}")
    try:
        geometry = Geometry(**_json_table(args.geometry))
    except (ValueError, TypeError) as exc:
        bad(f"--geometry: {exc}")
    try:
        app_cls = get_app(args.app)
    except KeyError as exc:
        bad(f"--app: {exc.args[0]}")
    try:
        params = _json_table(args.params)
        app = app_cls(args.robot_id, args.n_robots, params, geometry,
                      random.Random(robot_seed(args.seed, args.robot_id)))
    except ValueError as exc:
        bad(f"--params: {exc}")
    return geometry, app


def _json_table(text: str) -> dict:
    try:
        v = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"not JSON: {exc}") from None
    if not isinstance(v, dict):
        raise ValueError(f"expected a JSON object, got {text!r}")
    return v


def open_link(args: argparse.Namespace):
    """The robot's internal bus: bundles over zenoh, or frames on a python-can bus."""
    if args.bus == "zenoh":
        from bus import open_bus
        from bus.robot_link import BundleLink
        from bus.zenoh_bus import lease_ms_for
        auth = Credentials.load(args.credentials) if args.credentials else None
        return BundleLink(open_bus("zenoh", args.run_id, mode="client", endpoint=args.connect,
                                   lease_ms=lease_ms_for(args.clock), auth=auth), args.robot_id)
    import logging

    import can

    from bus.robot_link import CanLink
    logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)   # "incomplete message" noise
    channel = args.channel or f"robot{args.robot_id}"
    kwargs = {"host": args.can_host, "port": args.can_port} if args.can_interface in ("shoal", "socketcand") else {}
    if args.can_interface == "socketcand":
        kwargs["tcp_tune"] = True    # TCP_NODELAY: else Nagle holds a tick's 2nd frame for a 40 ms delayed ACK
    return CanLink(can.Bus(interface=args.can_interface, channel=channel, **kwargs), args.robot_id)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.die_with_parent is not None:
        die_with_parent(args.die_with_parent)
    geometry, app = configure(args)
    # SIGTERM / SIGINT are taken by a thread of their own: the loop spends its idle time blocked
    # in the bus's native recv, where a Python signal handler would not run until a message came
    # (a robot whose host died would ignore SIGTERM forever). Blocked before the bus starts its
    # threads, so they inherit the mask and the kernel hands the signal to sigwait.
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        link = open_link(args)
    except (ConnectionError, CredentialsError) as exc:     # refused by the router, or unreadable credentials
        print(f"robot {args.robot_id}: {exc}", file=sys.stderr, flush=True)
        return 1
    rt = Runtime(args.robot_id, link, app, geometry, clock=args.clock, rate_hz=args.rate,
                 proximity_beams=args.proximity_beams, proximity_max_m=args.proximity_range,
                 log=lambda s: print(s, file=sys.stderr, flush=True))
    print(f"robot {args.robot_id}: app {args.app}, clock {args.clock} at {args.rate:g} Hz, "
          f"bus {args.bus} via {args.connect}, run {args.run_id}", flush=True)
    threading.Thread(target=_stop_on_signal, args=(rt,), name="signals", daemon=True).start()
    try:
        code = rt.run()
    finally:
        link.close()
    print(rt.summary(), flush=True)
    return code


def exit_now(code: int) -> None:
    """Leave the process with ``code`` once the firmware has closed its bus, without the
    interpreter's finalisation: there a zenoh thread that calls into Python (a liveliness or
    sample callback) finds the interpreter going and CPython ends that thread with
    pthread_exit, whose unwinding through zenoh's Rust frames aborts the process ("FATAL:
    exception not rethrown", exit -6; seen in test_runtime's host-closes case). The forked
    robots of the spawner leave the same way."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    exit_now(main())
