"""``python -m firmware_py.spawner``: start robot processes by forking one that has the firmware
loaded already.

A robot process spends ~90 ms of CPU importing the firmware, the apps and zenoh before it can
join; a hundred of them starting at once on two cores take seconds. The spawner imports all of it
once and forks each robot from itself: the child is an ordinary OS process of its own (its own
pid, zenoh session and memory, killed by a signal like any other), which runs exactly what
``python -m firmware_py ARGS`` runs, from ``main(ARGS)`` on, with the pages it did not write
shared with its siblings. Nothing here opens a session or starts a thread before forking.

Protocol, one JSON object a line:
  stdin   {"id": K, "argv": [...firmware arguments...], "log": "path", "nice": 0, "append": false,
           "batch": false}
                                       start robot K (its output to log, appended to it if asked)
  stdout  {"id": K, "pid": P}          started (or {"id": K, "error": "..."})
          {"id": K, "pid": P, "exit": CODE}   it exited: CODE as subprocess reports it (-N: signal N)
End of stdin: the spawner waits for its robots to exit, reports them, and exits. It dies with the
launcher (``--die-with-parent``), and each robot dies with the spawner (PR_SET_PDEATHSIG), so
no robot outlives a run however it ends.
"""
from __future__ import annotations

import json
import os
import selectors
import signal
import sys

from . import apps
from .__main__ import PR_SET_PDEATHSIG, batch_policy, die_with_parent
from .__main__ import main as firmware_main

PR_SET_NAME = 15


def _preload(modules: list[str]) -> None:
    """Import what every robot imports (and the extra modules asked for), before any fork."""
    import importlib

    import bus.robot_link      # noqa: F401
    import bus.zenoh_bus       # noqa: F401 - imports zenoh (it starts no thread until a session opens)
    apps.load_all()
    for name in modules:
        importlib.import_module(name)


def _prctl(option: int, arg) -> None:
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(option, arg, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _child(req: dict, spawner_pid: int) -> None:
    """In the forked child: become robot ``req["id"]`` and never return."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        log = os.open(req["log"], os.O_WRONLY | os.O_CREAT | (os.O_APPEND if req.get("append") else os.O_TRUNC), 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(null)
        _prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != spawner_pid:       # the spawner died while we forked
            os._exit(1)
        _prctl(PR_SET_NAME, f"robot{req['id']}".encode())
        if req.get("nice"):
            os.nice(int(req["nice"]))
        if req.get("batch"):
            batch_policy()
        sys.argv = ["python -m firmware_py", *req["argv"]]
        code = firmware_main(list(req["argv"]))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - whatever happens, the child must not return into the spawner
        import traceback
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def serve(stdin, stdout) -> int:
    """Read requests until stdin closes, then wait for the robots; report every start and exit."""
    me = os.getpid()
    children: dict[int, int] = {}            # pid -> robot id
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    sel = selectors.DefaultSelector()
    sel.register(stdin, selectors.EVENT_READ, "in")
    sel.register(wake_r, selectors.EVENT_READ, "wake")
    buf = b""
    open_in = True

    def say(obj: dict) -> None:
        stdout.write((json.dumps(obj) + "\n").encode())
        stdout.flush()

    def reap() -> None:
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            rid = children.pop(pid, None)
            if rid is not None:
                say({"id": rid, "pid": pid, "exit": os.waitstatus_to_exitcode(status)})

    while open_in or children:
        for key, _ in sel.select(None if open_in or children else 0):
            if key.data == "wake":
                try:
                    os.read(wake_r, 4096)
                except BlockingIOError:
                    pass
                reap()
                continue
            chunk = os.read(stdin.fileno(), 65536)
            if not chunk:
                open_in = False
                sel.unregister(stdin)
                continue
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    req = json.loads(line)
                    rid = int(req["id"])
                except (ValueError, KeyError, TypeError) as exc:
                    say({"id": None, "error": f"bad request: {exc}"})
                    continue
                stdout.flush()
                pid = os.fork()
                if pid == 0:
                    _child(req, me)
                children[pid] = rid
                say({"id": rid, "pid": pid})
        reap()
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m firmware_py.spawner", description=__doc__.splitlines()[0])
    p.add_argument("--die-with-parent", type=int, metavar="PID", help="exit when process PID (the launcher) dies")
    p.add_argument("--preload", action="append", default=[], metavar="MODULE", help="also import MODULE before forking")
    a = p.parse_args(argv)
    if a.die_with_parent is not None:
        die_with_parent(a.die_with_parent)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)     # the kernel ends it; the robots follow (PR_SET_PDEATHSIG)
    _preload(a.preload)
    return serve(sys.stdin.buffer, sys.stdout.buffer)


if __name__ == "__main__":
    sys.exit(main())
