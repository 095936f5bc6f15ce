"""Robot processes as the host sees them: scheduled reboots and hangs, restarts on failure.

The host never touches a process itself (it does not know how robots are started: forked by the
launcher's spawner, started by hand, a board on a bench). The launcher hands it a
``RobotControl`` for the robots it manages; the host decides *when*, from the scenario's
``[[faults.events]]`` of kind ``reboot`` and ``hang`` and from ``run.restart``:

  reboot  at at_s the process is killed (SIGKILL: no goodbye, as a power cut) and a fresh one is
          started down_s later; its firmware starts from scratch.
  hang    at at_s the process is stopped (SIGSTOP: a driver stuck in a busy loop), at until_s it
          resumes (SIGCONT) where it was.
  kill    at at_s the process is killed (SIGKILL, as ``kill -9`` from outside); nothing starts it
          again but run.restart (a supervisor's job).
  restart run.restart = "on-failure": a managed robot whose process exits on its own (any exit
          status but a clean end of the run) is started again after restart_backoff_s of sim
          time, doubled at each restart of the same robot, at most restart_limit times.

While a robot is down it neither senses nor is sensed, its body stays in the world and its motor
controllers stop the wheels when their watchdog expires. In lockstep every action happens at a
control tick and the clock waits for it (a fresh process's join, a resumed one's reconnection),
so the run stays bit-deterministic; in real time they happen on the wall clock and the host
learns of them as it would of any robot: from its liveliness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

PROCESS_KINDS = ("reboot", "hang", "kill")


class RobotControl(Protocol):
    """What the host may do to the process of a robot it manages."""

    def managed(self, rid: int) -> bool: ...

    def kill(self, rid: int) -> int:
        """SIGKILL the robot's process, wait until it is gone; its exit status."""

    def start(self, rid: int) -> None:
        """Start a fresh process for the robot (its old one is gone)."""

    def stop(self, rid: int) -> None:
        """SIGSTOP the robot's process."""

    def resume(self, rid: int) -> None:
        """SIGCONT the robot's process."""

    def exit_status(self, rid: int, wait_s: float) -> int | None:
        """The robot's process's exit status, waiting up to ``wait_s`` for it; None while it runs."""


@dataclass(frozen=True, order=True)
class Action:
    t_s: float
    order: int            # ties at one instant: in the order the events were listed
    what: str             # "kill" | "start" | "stop" | "resume"
    robot: int
    cause: str            # "reboot" | "hang" | "restart"


def scheduled_actions(events: list[dict], n: int) -> list[Action]:
    """The process actions of the scenario's reboot and hang events, in time order."""
    out: list[Action] = []
    for k, ev in enumerate(events):
        if ev["kind"] not in PROCESS_KINDS:
            continue
        robots = list(ev.get("robots", range(n)))
        t1 = float(ev["at_s"])
        if ev["kind"] == "reboot":
            t2, down, up = t1 + float(ev["down_s"]), "kill", "start"
        elif ev["kind"] == "kill":
            t2, down, up = math.inf, "kill", ""
        else:
            t2, down, up = float(ev.get("until_s", math.inf)), "stop", "resume"
        for rid in robots:
            out.append(Action(t1, 2 * k, down, rid, ev["kind"]))
            if math.isfinite(t2):
                out.append(Action(t2, 2 * k + 1, up, rid, ev["kind"]))
    return sorted(out)


@dataclass(frozen=True)
class RestartPolicy:
    """``run.restart``: restart a robot whose process exits on its own."""
    mode: str = "no"                  # "no" | "on-failure"
    backoff_s: float = 1.0            # sim time before the first restart; doubled after each
    limit: int = 3                    # restarts per robot at most

    def delay_s(self, restarts_so_far: int) -> float | None:
        """When the next restart is due after a failure, or None: no (more) restarts."""
        if self.mode != "on-failure" or restarts_so_far >= self.limit:
            return None
        return self.backoff_s * (2 ** restarts_so_far)
