"""The host side of the bus: the clock, in lockstep or real time, and robot liveliness.

``Host.run()`` drives a ``Simulator`` over a ``Bus`` (the launcher's zenoh router session):
  * lockstep - the host is master. Each control tick it publishes every live robot's bundle,
    then waits for every live robot's TICK_DONE; physics advances only when all answered or the
    wall-clock deadline passed (a robot that misses it is counted, and its last command held,
    as its motor controllers would hold it). Answers for a closed tick are stale and dropped.
  * realtime - the host integrates physics against the monotonic clock with deadline sleeps,
    publishes sensor bundles at the control rate and applies set-points as they arrive.
A robot whose liveliness token disappears (its process died) is removed from the wait set at
once; it stays in the world as a body. Ctrl-C ends the run early with the trajectory so far.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .sim import Simulator
from .transport import HostTransport


@dataclass
class HostResult:
    t: np.ndarray                      # (T,) sim time of each recorded snapshot, s
    poses: np.ndarray                  # (T, N, 3)
    deadline_misses: np.ndarray        # (N,) per robot
    joined: list[int]
    died: list[tuple[int, float]]      # (robot, sim time when its token vanished)
    completed: bool                    # reached the scenario's duration
    interrupted: bool = False
    ticks: int = 0
    host_lag_events: int = 0           # realtime: the host fell behind the wall clock and skipped ahead
    wall_s: float = 0.0
    realtime: "RealtimeStats | None" = None   # realtime: how well the wall clock was kept
    robot_overruns: np.ndarray | None = None  # (N,) each robot's overruns, from its last TICK_DONE
    extra: dict = field(default_factory=dict)


class Host:
    def __init__(self, sim: Simulator, transport: HostTransport, *, control_hz: float, duration_s: float, clock: str,
                 deadline_s: float = 2.0, join_timeout_s: float = 30.0, realtime_tolerance_s: float = 0.1,
                 progress: Callable[[float, float], None] | None = None,
                 log: Callable[[str], None] | None = None,
                 on_tick: Callable[[int, Simulator], None] | None = None) -> None:
        self.sim, self.transport = sim, transport
        self.n = sim.n
        self.control_dt = 1.0 / control_hz
        self.ticks_total = int(round(duration_s * control_hz))
        self.duration_s = duration_s
        self.clock, self.deadline_s, self.join_timeout_s = clock, deadline_s, join_timeout_s
        self.progress = progress or (lambda t, d: None)
        self.log = log or (lambda s: None)
        self.on_tick = on_tick         # called after each tick's bundles are out (observers: recorders)
        self._lock = threading.Lock()
        self._joined: set[int] = set()
        self._gone: list[int] = []           # tokens that vanished, not yet handled by the loop
        self.died: list[tuple[int, float]] = []
        self.misses = np.zeros(self.n, dtype=np.int64)
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._telemetry: list[np.ndarray] = []
        self.lag_events = 0
        self._wall0: float | None = None
        self._joined_at_start: list[int] = []
        self.realtime = RealtimeStats(realtime_tolerance_s)
        self._listening = False

    # ------------------------------------------------------------------ liveliness
    def _on_robot(self, rid: int, alive: bool) -> None:
        """A robot joined (alive) or vanished; called on the transport's thread."""
        if not 0 <= rid < self.n:
            return
        with self._lock:
            if alive:
                self._joined.add(rid)
            elif rid in self._joined:
                self._gone.append(rid)
        self.transport.wake()

    def _handle_deaths(self) -> set[int]:
        with self._lock:
            gone, self._gone = self._gone, []
        for rid in gone:
            if self.sim.alive[rid]:
                self.sim.kill(rid)
                self.died.append((rid, self.sim.t_s))
                self.log(f"robot {rid} lost at t = {self.sim.t_s:.2f} s (its liveliness token disappeared)")
        return set(gone)

    def listen(self) -> None:
        """Start hearing robots (their joins, deaths and answers); ``run`` does it if not done.
        Call it before any robot can appear: on CAN a robot's join is a one-shot FW_HELLO frame."""
        if not self._listening:
            self._listening = True
            self.transport.start(self.n, self._on_robot)

    def wait_for_robots(self, expected: set[int]) -> set[int]:
        """Block until every expected robot has joined or the join timeout passed."""
        end = time.monotonic() + self.join_timeout_s
        while time.monotonic() < end:
            with self._lock:
                if expected <= self._joined:
                    break
            self.transport.poll()
            time.sleep(0.01)
        with self._lock:
            joined = set(self._joined)
        for rid in range(self.n):
            if rid not in joined:
                self.sim.kill(rid)
        return joined

    # ------------------------------------------------------------------ run
    def run(self, expected: set[int] | None = None, on_joined: Callable[[set[int]], None] | None = None,
            since: float | None = None) -> HostResult:
        """Wait for the robots (``since``: the monotonic time they were started, for the log),
        then run the clock to the end of the scenario."""
        expected = set(range(self.n)) if expected is None else expected
        t_join = time.monotonic() if since is None else since
        self.listen()
        joined = self.wait_for_robots(expected)
        missing = sorted(set(range(self.n)) - joined)
        self.log(f"{len(joined)} of {self.n} robots joined in {time.monotonic() - t_join:.1f} s"
                 + (f"; never joined: {missing}" if missing else ""))
        if on_joined:
            on_joined(joined)
        self._joined_at_start = sorted(joined)
        self._wall0 = time.monotonic()
        try:
            if self.clock == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        except KeyboardInterrupt:
            return self.partial_result(interrupted=True)
        return self.partial_result(completed=True)

    def partial_result(self, *, completed: bool = False, interrupted: bool = False) -> HostResult:
        """What the run produced so far (all of it, at the end of a completed run)."""
        self._handle_deaths()
        self._record()
        wall = time.monotonic() - self._wall0 if self._wall0 is not None else 0.0
        return HostResult(np.array(self._times), np.array(self._poses).reshape(len(self._times), self.n, 3),
                          self.misses.copy(), list(self._joined_at_start), list(self.died), completed,
                          interrupted, ticks=max(0, len(self._times) - 1), host_lag_events=self.lag_events,
                          wall_s=wall, realtime=self.realtime if self.clock == "realtime" else None,
                          robot_overruns=self.sim.robot_overruns.copy(), extra={"telemetry": np.array(self._telemetry).reshape(
                              len(self._times), self.n, self.sim.telemetry.shape[1])})

    def end_of_run(self) -> None:
        """Tell every robot the run is over (over zenoh they also stop when the host's token goes)."""
        self.transport.end_of_run()

    def _record(self) -> None:
        if not self._times or self._times[-1] != self.sim.t_s:
            self._times.append(self.sim.t_s)
            self._poses.append(self.sim.poses.copy())
            self._telemetry.append(self.sim.telemetry.copy())

    def _publish_tick(self, tick: int) -> set[int]:
        bundles = self.sim.sense(tick)
        live = set(np.flatnonzero(self.sim.alive).tolist())
        for rid in sorted(live):
            self.transport.send(rid, bundles[rid])
        if self.on_tick is not None:
            self.on_tick(tick, self.sim)
        return live

    def _run_lockstep(self) -> None:
        sim, transport = self.sim, self.transport
        for tick in range(self.ticks_total):
            if tick % 5 == 0:
                transport.poll()
            self._handle_deaths()
            self._record()
            pending = self._publish_tick(tick)
            self._stall()
            deadline = time.monotonic() + self.deadline_s
            while pending:
                pending -= self._handle_deaths()
                if not pending:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.misses[list(pending)] += 1
                    break
                item = transport.recv(min(remaining, 0.25))
                if item is None:
                    transport.poll()
                    continue
                rid = item[0]
                if rid in pending and sim.apply(rid, item[1], expect_tick=tick):
                    pending.discard(rid)
            sim.advance(self.control_dt)
            sim.t_s = (tick + 1) * self.control_dt        # no drift from summing substeps
            self.progress(sim.t_s, self.duration_s)

    def _stall(self) -> None:
        """An injected host stall (faults kind "host"): lose that much wall time now."""
        faults = self.sim.faults
        if faults is not None and faults.host_stall_s > 0.0:
            time.sleep(faults.host_stall_s)

    def _run_realtime(self) -> None:
        """Physics in fixed steps against the monotonic clock, robots' frames applied at the step
        in which they arrive, sensor bundles at the control rate. Each step records how far the
        host is behind the wall clock; more than max(0.25 s, 5 control ticks) behind, it slips
        its clock (a lag event) rather than sprint, and the run reports that it did not keep
        real time."""
        sim, transport, rt = self.sim, self.transport, self.realtime
        dt = sim.physics_dt_s
        per_tick = max(1, int(round(self.control_dt / dt)))
        total = int(round(self.duration_s / dt))
        max_lag_s = max(0.25, 5 * self.control_dt)
        t0 = time.monotonic()
        step = tick = 0
        while step < total:
            self._handle_deaths()
            for rid, payload in transport.drain():
                if 0 <= rid < self.n:
                    sim.apply(rid, payload)
            if step % per_tick == 0:
                transport.poll()
                self._record()
                self._publish_tick(tick)
                self._stall()
                tick += 1
                self.progress(sim.t_s, self.duration_s)
            sim.advance(dt)
            step += 1
            sim.t_s = step * dt                            # no drift from summing steps
            behind = (time.monotonic() - t0) - sim.t_s
            rt.observe(behind, dt)
            if behind > max_lag_s:              # overloaded: slip the clock rather than sprint
                self.lag_events += 1
                rt.slipped_s += behind
                t0 += behind
            elif behind < 0:
                time.sleep(-behind)


@dataclass
class RealtimeStats:
    """How well a real-time run kept the wall clock: the largest lag of the simulation behind it,
    the simulated time spent more than ``tolerance_s`` behind, and the wall time slipped."""
    tolerance_s: float = 0.1
    lag_max_s: float = 0.0
    behind_s: float = 0.0
    slipped_s: float = 0.0

    def observe(self, behind_s: float, dt_s: float) -> None:
        if behind_s > self.lag_max_s:
            self.lag_max_s = behind_s
        if behind_s > self.tolerance_s:
            self.behind_s += dt_s
