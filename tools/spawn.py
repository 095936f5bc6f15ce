"""The launcher's side of ``firmware_py.spawner``: robot processes forked from one process that
has the firmware loaded, each handled through a ``subprocess.Popen``-like object.

Starting a hundred robots with ``python -m firmware_py`` costs each ~90 ms of CPU in imports
before it can join; forked from the spawner each is ready in a few milliseconds (measured in
docs/benchmarks.md), runs the same ``main`` with the same arguments, and is an OS process of
its own. Its name in ``ps``/``top`` (the kernel's comm) is ``robotK``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path


class SpawnError(RuntimeError):
    """The spawner could not start a robot, or is gone."""


class ForkedProcess:
    """A robot forked by the spawner: the parts of ``subprocess.Popen`` the launcher uses."""

    def __init__(self, spawner: "Spawner", pid: int) -> None:
        self._spawner, self.pid = spawner, pid
        self.returncode: int | None = None
        self._done = threading.Event()

    def _exited(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"robot pid {self.pid}", timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:              # never signal a pid that may have been reused
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Spawner:
    """``Spawner(preload=[...])``: start the spawner process; ``spawn(...)`` starts a robot;
    ``close()`` ends the spawner once its robots have exited (their exits are still reported)."""

    def __init__(self, preload: tuple[str, ...] = ()) -> None:
        cmd = [sys.executable, "-m", "firmware_py.spawner", f"--die-with-parent={os.getpid()}"]
        for name in preload:
            cmd += ["--preload", name]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=False)
        self._lock = threading.Lock()
        self._started: dict[int, list] = {}      # robot id -> [event, pid or error]
        self._procs: dict[int, ForkedProcess] = {}   # pid -> its process (a robot id may have had several)
        self._early_exits: dict[int, int] = {}        # pid -> exit code reported before spawn() returned
        self._reader = threading.Thread(target=self._read, name="shoal-spawner", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            rid = msg.get("id")
            with self._lock:
                if "exit" in msg:
                    pid = msg.get("pid")
                    proc = self._procs.get(pid)
                    if proc is not None:
                        proc._exited(int(msg["exit"]))
                    else:
                        self._early_exits[pid] = int(msg["exit"])
                elif rid in self._started:
                    waiter = self._started[rid]
                    waiter[1] = msg.get("pid", msg.get("error", "no pid"))
                    waiter[0].set()
        with self._lock:                           # the spawner is gone: so are its robots
            for proc in self._procs.values():
                if proc.returncode is None:
                    proc._exited(-signal.SIGKILL)
            for waiter in self._started.values():
                waiter[0].set()

    def spawn(self, robot_id: int, argv: list[str], log: Path, nice: int = 0,
              timeout_s: float = 30.0, append: bool = False, batch: bool = False) -> ForkedProcess:
        """Start robot ``robot_id`` running ``python -m firmware_py ARGV``, its output to ``log``
        (after what ``log`` holds, with ``append``), at ``nice``, under SCHED_BATCH with ``batch``."""
        waiter = [threading.Event(), None]
        with self._lock:
            self._started[robot_id] = waiter
        req = {"id": robot_id, "argv": list(argv), "log": str(log), "nice": int(nice), "append": bool(append),
               "batch": bool(batch)}
        try:
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise SpawnError(f"the robot spawner is gone ({exc})") from None
        if not waiter[0].wait(timeout_s) or not isinstance(waiter[1], int):
            raise SpawnError(f"robot {robot_id} was not started: {waiter[1] or 'the spawner did not answer'}")
        proc = ForkedProcess(self, waiter[1])
        with self._lock:
            del self._started[robot_id]
            self._procs[proc.pid] = proc
            if proc.pid in self._early_exits:
                proc._exited(self._early_exits.pop(proc.pid))
        return proc

    def close(self, timeout_s: float = 10.0) -> None:
        """No more robots: the spawner exits once the ones it has are gone."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout_s)


__all__ = ["ForkedProcess", "SpawnError", "Spawner"]
