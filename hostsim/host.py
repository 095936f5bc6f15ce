"""The host side of the bus: the clock, in lockstep or real time, and robot liveliness.

``Host.run()`` drives a ``Simulator`` over a ``Bus`` (the launcher's zenoh router session):
  * lockstep - the host is master. Each control tick it publishes every live robot's bundle,
    then waits for every live robot's TICK_DONE; physics advances only when all answered or the
    wall-clock deadline passed (a robot that misses it is counted, and its last command held,
    as its motor controllers would hold it). Answers for a closed tick are stale and dropped.
  * realtime - the host integrates physics against the monotonic clock with deadline sleeps,
    publishes sensor bundles at the control rate and applies set-points as they arrive.
A robot whose liveliness token disappears (its process died) is removed from the wait set at
once; it stays in the world as a body. A robot that reappears (a process restarted, or started by
hand with the same id; a hung one that resumed and reconnected) is admitted again at the next
control tick. Scheduled reboots and hangs, and restarts on failure, are run here through the
launcher's ``RobotControl`` (hostsim.processes). Ctrl-C ends the run early with the trajectory
so far.
"""
from __future__ import annotations

import threading
import time
from array import array
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .processes import Action, RestartPolicy, RobotControl, scheduled_actions
from .sim import Simulator
from .transport import HostTransport

_NONE_GONE: frozenset[int] = frozenset()   # Host._handle_deaths when nothing changed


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
    robot_overruns: np.ndarray | None = None  # (N,) each robot's overruns (all its processes')
    extra: dict = field(default_factory=dict)
    deaths: list[dict] = field(default_factory=list)        # {robot, t_s, cause} for every death
    rejoined: list[tuple[int, float]] = field(default_factory=list)   # (robot, sim time back)
    downtime_s: np.ndarray | None = None     # (N,) sim time each robot spent down after joining
    events: list[dict] = field(default_factory=list)        # deaths, rejoins and process faults
    overruns_injected: np.ndarray | None = None   # (N,) overruns a scheduled hang caused (real time)
    rtt_s: list | None = None   # per robot, array('d'): sensor bundle out -> its answer in, wall s


class Host:
    def __init__(self, sim: Simulator, transport: HostTransport, *, control_hz: float, duration_s: float, clock: str,
                 deadline_s: float = 2.0, join_timeout_s: float = 30.0, realtime_tolerance_s: float = 0.1,
                 progress: Callable[[float, float], None] | None = None,
                 log: Callable[[str], None] | None = None,
                 on_tick: Callable[[int, Simulator], None] | None = None,
                 control: RobotControl | None = None, process_events: list[dict] | None = None,
                 restart: RestartPolicy | None = None) -> None:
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
        # Robot processes coming and going (hostsim.processes).
        self.control = control
        self.actions: list[Action] = scheduled_actions(process_events or [], self.n)
        self.restart = restart or RestartPolicy()
        self.lease_s: float | None = getattr(transport, "lease_s", None)   # None: no liveliness lease (CAN)
        self._present: set[int] = set()      # robots whose liveliness is there now
        self.joins = [0] * self.n            # how often each robot's liveliness appeared
        self._appeared: list[int] = []       # robots that (re)appeared while running, not yet handled
        self._running = False
        self._held: dict[int, str] = {}      # robots the host keeps down itself, and why
        self._stopped_at: dict[int, float] = {}   # hung robots: wall time of their SIGSTOP
        self._restart_at: dict[int, float] = {}   # robots to start again, at this sim time
        self._suspects: dict[int, float] = {}     # real time: lost robots whose exit is awaited (wall deadline)
        self._hung: dict[int, float] = {}         # real time: robots in a scheduled hang (until this sim time)
        self._ov_before: dict[int, int] = {}      # real time: a hung robot's overrun count at its SIGSTOP
        self._settle: dict[int, int] = {}         # ... and the first tick whose answer carries every tick it skipped
        self.overruns_injected = np.zeros(self.n, dtype=np.int64)
        self._tick_wall = [0.0] * RTT_RING      # when each recent tick's bundles went out
        self._tick_no = [-1] * RTT_RING
        self.rtt_s = [array("d") for _ in range(self.n)]   # 8 bytes a sample (a 30 min, 50-robot run: 7 MB)
        self._restarts = [0] * self.n
        self._down_since: dict[int, float] = {}
        self.downtime_s = np.zeros(self.n)
        self.deaths: list[dict] = []
        self.rejoined: list[tuple[int, float]] = []
        self.events: list[dict] = []

    # ------------------------------------------------------------------ liveliness
    def _on_robot(self, rid: int, alive: bool) -> None:
        """A robot joined (alive) or vanished; called on the transport's thread."""
        if not 0 <= rid < self.n:
            return
        with self._lock:
            if alive:
                self._joined.add(rid)
                self._present.add(rid)
                self.joins[rid] += 1
                if self._running:
                    self._appeared.append(rid)
            else:
                self._present.discard(rid)
                if rid in self._joined:
                    self._gone.append(rid)
        self.transport.wake()

    def present_robots(self) -> set[int]:
        """Robots whose liveliness is there now (any thread)."""
        with self._lock:
            return set(self._present)

    def _handle_deaths(self) -> set[int]:
        """Robots whose liveliness went (down now) or came back (admitted now); returns the gone."""
        if not (self._gone or self._appeared or self._suspects):
            return _NONE_GONE       # the usual case, read without the lock: the transport's thread
                                    # appends under it and then wakes recv, so the next call sees it
        with self._lock:
            gone, self._gone = self._gone, []
            back, self._appeared = self._appeared, []
        for rid in gone:
            if rid in self._held or not self.sim.alive[rid]:
                continue                    # the host took it down itself: expected
            hung = self._hung.get(rid, -1.0) >= self.sim.t_s
            self._take_down(rid, "hang" if hung else "lost")
            self.log(f"robot {rid} lost at t = {self.sim.t_s:.2f} s (its liveliness token disappeared"
                     + ("; it was hung on purpose)" if hung else ")"))
            if not hung:
                self._after_failure(rid)
        for rid in back:
            if rid in self._held or self.sim.alive[rid]:
                continue
            with self._lock:
                present = rid in self._present
            if present:
                self._bring_back(rid, "rejoined")
        if self._suspects:
            self._check_suspects()
        return set(gone)

    # ------------------------------------------------------------------ robots down and back
    def _event(self, what: str, rid: int, cause: str, **more) -> None:
        self.events.append({"t_s": self.sim.t_s, "event": what, "robot": rid, "cause": cause, **more})

    def _take_down(self, rid: int, cause: str) -> None:
        t = self.sim.t_s
        self.sim.kill(rid)
        self.died.append((rid, t))
        self.deaths.append({"robot": rid, "t_s": t, "cause": cause})
        self._down_since[rid] = t
        self._event("down", rid, cause)

    def _bring_back(self, rid: int, cause: str) -> None:
        t = self.sim.t_s
        self.sim.revive(rid)
        self.rejoined.append((rid, t))
        since = self._down_since.pop(rid, None)
        if since is not None:
            self.downtime_s[rid] += t - since
        self._event("up", rid, cause)
        self.log(f"robot {rid} back at t = {t:.2f} s ({cause})")
        if rid in self._ov_before:
            self._settle[rid] = max(self._settle.get(rid, 0), self._next_tick())

    def _next_tick(self) -> int:
        """The control tick the host publishes next (called at a control tick, before it goes out)."""
        return int(round(self.sim.t_s / self.control_dt))

    def _overruns(self, rid: int) -> int:
        return int(self.sim.robot_overruns[rid] + self.sim.overruns_banked[rid])

    def _settle_overruns(self) -> None:
        """Real time: the ticks a hung robot skipped are in its count once it has answered a
        tick sent after its resume (however long its session took to reconnect): they are the
        fault's, not the run's."""
        for rid, after in list(self._settle.items()):
            if self.sim.last_done_tick[rid] >= after:
                del self._settle[rid]
                self.overruns_injected[rid] += max(0, self._overruns(rid) - self._ov_before.pop(rid))

    def _after_failure(self, rid: int) -> None:
        """A managed robot was lost: if its process exited, restart it as ``run.restart`` says.
        (A process still running lost its liveliness, e.g. hung: it comes back by itself.)"""
        if self.control is None or not self.control.managed(rid) or self.restart.mode == "no":
            return
        if self.clock == "lockstep":         # wait for the verdict now: the run stays deterministic
            self._judge(rid, self.control.exit_status(rid, 2.0))
        else:
            self._suspects[rid] = time.monotonic() + 5.0

    def _check_suspects(self) -> None:
        now = time.monotonic()
        for rid, until in list(self._suspects.items()):
            status = self.control.exit_status(rid, 0.0)
            if status is not None or now > until:
                del self._suspects[rid]
                self._judge(rid, status)

    def _judge(self, rid: int, status: int | None, cause: str = "failure") -> None:
        if status is None:
            return
        delay = self.restart.delay_s(self._restarts[rid])
        self._event("exit", rid, cause, status=status)
        if delay is None:
            self.log(f"robot {rid}'s process exited (status {status}); not restarted "
                     f"({self._restarts[rid]} restarts of {self.restart.limit} allowed)")
            return
        self._held[rid] = "restart"
        self._restart_at[rid] = self.sim.t_s + delay
        self.log(f"robot {rid}'s process exited (status {status}); restart at t = {self.sim.t_s + delay:.2f} s")

    def _supervise(self) -> None:
        """At a control tick: the process actions due now (scheduled, or restarts)."""
        t = self.sim.t_s + 1e-9
        if self._settle:
            self._settle_overruns()
        while self.actions and self.actions[0].t_s <= t:
            a = self.actions.pop(0)
            if self.control is None or not self.control.managed(a.robot):
                self.log(f"robot {a.robot} is not managed by the launcher: its {a.cause} ({a.what}) is skipped")
                continue
            getattr(self, "_do_" + a.what)(a.robot, a.cause)
        for rid, due in sorted(self._restart_at.items()):
            if due <= t:
                del self._restart_at[rid]
                self._restarts[rid] += 1
                self._start(rid, "restart")

    def _await(self, rid: int, present: bool, timeout_s: float) -> bool:
        """Wait (wall clock) until robot rid's liveliness is there (or gone)."""
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if (rid in self._present) == present:
                    return True
            if time.monotonic() > end:
                return False
            self.transport.poll()
            time.sleep(0.005)

    def _do_kill(self, rid: int, cause: str) -> None:
        """reboot: killed, held down until its scheduled start. kill: killed; what comes next is
        run.restart's (as for a process that died by itself, but it is no failure of its own)."""
        if cause == "kill" and rid in self._held:
            return                               # already down (rebooting, hung, restarting)
        self._held[rid] = cause
        self._restart_at.pop(rid, None)
        self._stopped_at.pop(rid, None)
        status = self.control.kill(rid)
        self._event("kill", rid, cause)
        if self.clock == "lockstep":
            self._await(rid, False, 10.0)        # its liveliness gone before a new process can say hello
        self._handle_deaths()                    # (news of it: expected)
        if self.sim.alive[rid]:
            self._take_down(rid, cause)
            self.log(f"robot {rid} killed at t = {self.sim.t_s:.2f} s ({cause})")
        if cause == "kill":
            del self._held[rid]
            if self.restart.mode != "no":
                self._judge(rid, status, cause)

    def _do_start(self, rid: int, cause: str) -> None:
        self._start(rid, cause)

    def _start(self, rid: int, cause: str) -> None:
        self.control.start(rid)
        self._event("start", rid, cause)
        if self.clock == "lockstep":             # the clock waits for the fresh process
            ok = self._await(rid, True, self.join_timeout_s)
            self._handle_deaths()                # liveliness news of the old process: expected
            self._held.pop(rid, None)
            if ok and not self.sim.alive[rid]:
                self._bring_back(rid, cause)
            elif not ok:
                self.log(f"robot {rid} did not rejoin within {self.join_timeout_s:g} s of its {cause}")
        else:
            self._held.pop(rid, None)            # its liveliness brings it back
            with self._lock:
                if rid in self._present:
                    self._appeared.append(rid)

    def _do_stop(self, rid: int, cause: str) -> None:
        self.control.stop(rid)
        self._event("stop", rid, cause)
        if self.clock != "lockstep":
            self._hung[rid] = float("inf")
            self._ov_before.setdefault(rid, self._overruns(rid))
        else:
            self._held[rid] = cause
            self._stopped_at[rid] = time.monotonic()
            if self.sim.alive[rid]:
                self._take_down(rid, cause)
                self.log(f"robot {rid} hung at t = {self.sim.t_s:.2f} s")
        # real time: the host finds out as it would of any hung robot (its liveliness lease)

    def _do_resume(self, rid: int, cause: str) -> None:
        if self.clock != "lockstep":
            self.control.resume(rid)
            self._event("resume", rid, cause)
            # a loss seen a little after the resume is still the hang's (the lease ran out in it)
            self._hung[rid] = self.sim.t_s + 3.0 * (self.lease_s or 0.0)
            if rid in self._ov_before:
                self._settle[rid] = max(self._settle.get(rid, 0), self._next_tick())
            return
        if self._held.get(rid) != cause:         # rebooted meanwhile: nothing to resume
            return
        stopped = self._stopped_at.pop(rid, time.monotonic())
        lease = self.lease_s
        if lease is not None and time.monotonic() - stopped >= 0.5 * lease:
            # The router may have dropped its session: wait until it certainly has, then the
            # resumed process reconnects (zenoh does) and says hello again.
            time.sleep(max(0.0, stopped + 2.0 * lease - time.monotonic()))
            self._await(rid, False, 2.0 * lease)
            self.control.resume(rid)
            self._await(rid, True, self.join_timeout_s)
            time.sleep(0.2)                      # its subscriptions are declared again with its token
        else:
            self.control.resume(rid)
        self._event("resume", rid, cause)
        self._handle_deaths()                    # liveliness news of the hang: still expected
        self._held.pop(rid, None)
        if not self.sim.alive[rid]:
            self._bring_back(rid, cause)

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
        with self._lock:
            self._running = True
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
        downtime = self.downtime_s.copy()
        for rid, since in self._down_since.items():     # still down at the end
            downtime[rid] += self.sim.t_s - since
        for rid in range(self.n):
            if rid not in self._joined_at_start:
                downtime[rid] = 0.0                     # never joined: not "down"
        wall = time.monotonic() - self._wall0 if self._wall0 is not None else 0.0
        return HostResult(np.array(self._times), np.array(self._poses).reshape(len(self._times), self.n, 3),
                          self.misses.copy(), list(self._joined_at_start), list(self.died), completed,
                          interrupted, ticks=max(0, len(self._times) - 1), host_lag_events=self.lag_events,
                          wall_s=wall, realtime=self.realtime if self.clock == "realtime" else None,
                          robot_overruns=self.sim.robot_overruns + self.sim.overruns_banked,
                          extra={"telemetry": np.array(self._telemetry).reshape(
                              len(self._times), self.n, self.sim.telemetry.shape[1])},
                          deaths=list(self.deaths), rejoined=list(self.rejoined), downtime_s=downtime,
                          events=list(self.events), overruns_injected=self._injected_now(),
                          rtt_s=[array("d", x) for x in self.rtt_s])

    def _injected_now(self) -> np.ndarray:
        out = self.overruns_injected.copy()
        for rid, before in self._ov_before.items():     # a hang not settled by the end
            out[rid] += max(0, self._overruns(rid) - before)
        return out

    def end_of_run(self) -> None:
        """Tell every robot the run is over (over zenoh they also stop when the host's token goes)."""
        self.transport.end_of_run()

    def _record(self) -> None:
        if not self._times or self._times[-1] != self.sim.t_s:
            self._times.append(self.sim.t_s)
            self._poses.append(self.sim.poses.copy())
            self._telemetry.append(self.sim.telemetry.copy())

    def _rtt(self, rid: int, now: float) -> None:
        """Robot rid's round trip for the tick its answer closed (its TICK_DONE's tick)."""
        k = self.sim.last_done_tick[rid]
        slot = k % RTT_RING
        if k >= 0 and self._tick_no[slot] == k:
            self.rtt_s[rid].append(now - self._tick_wall[slot])

    def _publish_tick(self, tick: int) -> set[int]:
        bundles = self.sim.sense(tick)
        live = set(np.flatnonzero(self.sim.alive).tolist())
        slot = tick % RTT_RING
        self._tick_wall[slot], self._tick_no[slot] = time.monotonic(), tick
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
            self._supervise()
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
                    self._rtt(rid, time.monotonic())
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
            got = transport.drain()
            if got:
                now = time.monotonic()
                for rid, payload in got:
                    if 0 <= rid < self.n:
                        sim.apply(rid, payload)
                        self._rtt(rid, now)
            if step % per_tick == 0:
                transport.poll()
                self._supervise()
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


RTT_RING = 64          # ticks whose send time is kept for round-trip times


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
