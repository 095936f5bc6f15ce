"""Run a scenario's lockstep in one process: the real simulator, the real firmware runtimes and
apps, the real host clock loop, joined by a transport that calls each robot directly instead of
crossing zenoh. Not a product path (robots are processes there); it is the reference the
multi-process run is checked against (same seed, same trajectory hash), the profiler's view
of where a tick's time goes, host side and robot side, without the transport, and the tests'
closed-loop runner (``run_swarm``: the product's physics and sensing, per-tick observers, an
early stop, the run's metrics.json and series).
"""
from __future__ import annotations

import collections
import json
import random
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from bus.frames import pack, unpack
from bus.robot_link import NullLink
from firmware_py.__main__ import robot_seed
from firmware_py.app import Geometry, get_app
from firmware_py.runtime import Runtime
from hostsim.host import Host, HostResult
from hostsim.transport import HostTransport
from hostsim.world import _point_segment_dist2

from . import metrics as mt
from . import results
from .launcher import build_simulator, telemetry_names
from .scenario import Scenario, geometry_of, load_scenario


def make_runtime(sc: Scenario, robot_id: int) -> Runtime:
    """Robot ``robot_id``'s firmware as ``python -m firmware_py`` builds it from the launcher's
    command line (parameters through JSON, as they travel there)."""
    geometry = Geometry(**json.loads(json.dumps(asdict(geometry_of(sc.robot)))))
    params = json.loads(json.dumps(dict(sc.app.params)))
    app = get_app(sc.app.name)(robot_id, sc.run.robots, params, geometry,
                               random.Random(robot_seed(sc.run.seed, robot_id)))
    return Runtime(robot_id, NullLink(), app, geometry, clock="lockstep", rate_hz=sc.run.control_hz,
                   proximity_beams=sc.sensors.proximity.beams, proximity_max_m=sc.sensors.proximity.range_m)


class DirectTransport(HostTransport):
    """Each bundle the host sends is handed to the robot's runtime at once; its answer queues."""

    def __init__(self, runtimes: list[Runtime]) -> None:
        self.runtimes = runtimes
        self.answers: collections.deque = collections.deque()
        self.robot_s = 0.0                       # wall time spent inside the robots

    def start(self, n: int, on_robot) -> None:
        for rid in range(n):
            on_robot(rid, True)

    def send(self, rid: int, bundle: bytes) -> None:
        t0 = time.perf_counter()
        rt = self.runtimes[rid]
        rt.clock.fresh = False
        rt.ingest_frames(unpack(bundle))
        if rt.clock.fresh:
            self.answers.append((rid, pack(rt.step(rt.clock.tick, rt.clock.t_s))))
        self.robot_s += time.perf_counter() - t0

    def _pull(self, timeout_s: float):
        return self.answers.popleft() if self.answers else None

    def _pull_all(self) -> list:
        out = list(self.answers)
        self.answers.clear()
        return out

    def _end_of_run(self) -> None:
        pass


def run_inprocess(sc: Scenario, on_tick: Callable | None = None,
                  transport: DirectTransport | None = None) -> tuple[HostResult, object, DirectTransport]:
    """Lockstep ``sc`` in this process; returns the host's result, the simulator and the transport.
    ``on_tick(tick, sim, apps)`` is called each tick once every robot has computed, before the
    physics moves them (sim.poses, sim.t_s: the snapshot the robots sensed); raising
    ``StopRun`` from it ends the run there (the result then holds the ticks up to this one).
    ``transport``: a DirectTransport (or subclass) over ``sc``'s runtimes, made here by default."""
    if sc.run.clock != "lockstep":
        raise ValueError("the in-process runner is lockstep only")
    sim = build_simulator(sc)
    sim.set_telemetry(len(telemetry_names(sc)))
    if transport is None:
        transport = DirectTransport([make_runtime(sc, i) for i in range(sc.run.robots)])
    apps = [rt.app for rt in transport.runtimes]
    hook = None if on_tick is None else (lambda tick, s: on_tick(tick, s, apps))
    host = Host(sim, transport, control_hz=sc.run.control_hz, duration_s=sc.run.duration_s,
                clock="lockstep", deadline_s=sc.run.deadline_s, join_timeout_s=1.0, on_tick=hook)
    try:
        result = host.run()
    except StopRun:
        result = host.partial_result()
    return result, sim, transport


class RecordingTransport(DirectTransport):
    """DirectTransport that also keeps every bundle the host sends, in order, per tick."""

    def __init__(self, runtimes: list[Runtime]) -> None:
        super().__init__(runtimes)
        self.sent: list[tuple[int, bytes]] = []

    def send(self, rid: int, bundle: bytes) -> None:
        self.sent.append((rid, bundle))
        super().send(rid, bundle)


def record_bundles(sc: Scenario) -> list[list[tuple[int, bytes]]]:
    """Every tick's rx bundles of ``sc``'s lockstep run, in the order the host sent them (robot
    ids ascending): what each robot's firmware receives in the multi-process run of the same
    scenario and seed, bit for bit (the two runs' trajectories are the same; a test checks)."""
    transport = RecordingTransport([make_runtime(sc, i) for i in range(sc.run.robots)])
    ticks: list[list[tuple[int, bytes]]] = []

    def cut(_tick: int, _sim, _apps) -> None:  # on_tick: this tick's bundles are all out
        ticks.append(transport.sent)
        transport.sent = []
    run_inprocess(sc, cut, transport)
    return ticks


class StopRun(Exception):
    """Raised by an ``on_tick`` observer to end an in-process run at that tick."""


@dataclass
class SwarmRun:
    """One in-process lockstep run: the scenario, the host's result, the simulator (its counters,
    collisions, world) and the robots' apps as they ended."""
    sc: Scenario
    result: HostResult
    sim: object
    apps: list
    stopped: bool                                  # ended early by ``stop``
    _metrics: tuple | None = field(default=None, repr=False)

    @property
    def t(self) -> np.ndarray:                     # (T,) s
        return self.result.t

    @property
    def poses(self) -> np.ndarray:                 # (T, N, 3)
        return self.result.poses

    def metrics(self) -> tuple[dict, dict[str, np.ndarray]]:
        """metrics.json's content and the series behind it, as the launcher computes them."""
        if self._metrics is None:
            self._metrics = results.compute_metrics(self.sc, self.sim, self.result, [], telemetry_names(self.sc))
        return self._metrics

    def e_d(self) -> np.ndarray:
        """(T,) E_D against the scenario's formation (tools.metrics.formation_error_series)."""
        edges, desired, _shape, _edge = results.formation_of(self.sc)
        return mt.formation_error_series(results.measured_points(self.sc, self.poses), edges, desired)

    def shape_error(self) -> np.ndarray:
        """(T,) shape error against the scenario's formation (tools.metrics.shape_error)."""
        _edges, _desired, shape, edge_m = results.formation_of(self.sc)
        pts = results.measured_points(self.sc, self.poses)
        return np.array([mt.shape_error(p, shape, edge_m) for p in pts])

    def min_pair_m(self) -> np.ndarray:
        """(T,) the smallest centre distance between two robots at each sample."""
        xy = self.poses[..., :2]
        d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)
        d[:, np.arange(self.sc.run.robots), np.arange(self.sc.run.robots)] = np.inf
        return d.min(axis=(1, 2))

    def obstacle_gap(self) -> np.ndarray:
        """(T,) the smallest distance from a robot's rim to an obstacle (circles, polygon edges;
        moving ones where they were) at each sample; inf without obstacles. Not the arena walls."""
        world = self.sim.world
        xy = self.poses[..., :2]
        best = np.full(len(self.t), np.inf)
        for k, ob in enumerate(world.obstacles):
            p = xy - np.array([world.offsets(tk)[k] for tk in self.t])[:, None, :] if world.moving[k] else xy
            if hasattr(ob, "radius"):
                d = np.linalg.norm(p - np.asarray(ob.center, dtype=float), axis=-1) - ob.radius
            else:
                a = np.asarray(ob.points, dtype=float)
                b = np.roll(a, -1, axis=0)
                d = np.sqrt(_point_segment_dist2(p[..., None, 0], p[..., None, 1], a[:, 0], a[:, 1],
                                                 b[:, 0], b[:, 1]).min(axis=-1))
            best = np.minimum(best, d.min(axis=1))
        return best - self.sc.robot.body_radius_m


def run_swarm(scenario: str | Scenario, cli: Mapping[str, object] | None = None, overrides: Sequence[str] = (), *,
              observe: Callable | None = None, stop: Callable | None = None) -> SwarmRun:
    """Load ``scenario`` (a built-in name or file, with ``--set``-style ``overrides`` and ``cli``
    dotted keys, as ``shoal run`` would) and run it in this process. ``observe(tick, sim, apps)``
    sees every tick (see run_inprocess); ``stop(tick, sim, apps) -> bool`` ends the run when true."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, overrides, cli)
    stopped = [False]

    def on_tick(tick, sim, apps):
        if observe is not None:
            observe(tick, sim, apps)
        if stop is not None and stop(tick, sim, apps):
            stopped[0] = True
            raise StopRun
    result, sim, transport = run_inprocess(sc, on_tick if (observe or stop) else None)
    return SwarmRun(sc, result, sim, [rt.app for rt in transport.runtimes], stopped[0])


class Settled:
    """A ``stop`` condition: ``value(sim) < threshold`` for ``hold_s`` of sim time in a row
    (e.g. E_D and shape error both below 0.01 for 2 s: converged)."""

    def __init__(self, value: Callable[[object], float], threshold: float, hold_s: float, control_hz: float) -> None:
        self.value, self.threshold = value, threshold
        self.hold = max(1, int(round(hold_s * control_hz)))
        self.below = 0

    def __call__(self, tick, sim, apps) -> bool:
        self.below = self.below + 1 if self.value(sim) < self.threshold else 0
        return self.below >= self.hold


class Still:
    """A ``stop`` condition: no robot moved more than ``tol_m`` in the last ``window_s``."""

    def __init__(self, window_s: float, control_hz: float, tol_m: float = 0.01) -> None:
        self.window = max(1, int(round(window_s * control_hz)))
        self.tol_m = tol_m
        self.history: collections.deque = collections.deque(maxlen=self.window + 1)

    def __call__(self, tick, sim, apps) -> bool:
        self.history.append(sim.poses[:, :2].copy())
        if len(self.history) <= self.window:
            return False
        return float(np.linalg.norm(self.history[-1] - self.history[0], axis=1).max()) < self.tol_m
