"""Run a scenario's lockstep in one process: the real simulator, the real firmware runtimes and
apps, the real host clock loop, joined by a transport that calls each robot directly instead of
crossing zenoh. Not a product path (robots are processes there); it is the reference the
multi-process run is checked against (same seed, same trajectory hash) and the profiler's view
of where a tick's time goes, host side and robot side, without the transport.
"""
from __future__ import annotations

import collections
import json
import random
import time
from dataclasses import asdict

from bus.frames import pack, unpack
from firmware_py.__main__ import robot_seed
from firmware_py.app import Geometry, get_app
from firmware_py.runtime import Runtime
from hostsim.host import Host, HostResult
from hostsim.transport import HostTransport

from .launcher import build_simulator, telemetry_names
from .scenario import Scenario, geometry_of


class _NoLink:
    """A Runtime's link when the runtime is driven directly (nothing is received or sent)."""
    malformed = 0

    def wake(self) -> None:
        pass


def make_runtime(sc: Scenario, robot_id: int) -> Runtime:
    """Robot ``robot_id``'s firmware as ``python -m firmware_py`` builds it from the launcher's
    command line (parameters through JSON, as they travel there)."""
    geometry = Geometry(**json.loads(json.dumps(asdict(geometry_of(sc.robot)))))
    params = json.loads(json.dumps(dict(sc.app.params)))
    app = get_app(sc.app.name)(robot_id, sc.run.robots, params, geometry,
                               random.Random(robot_seed(sc.run.seed, robot_id)))
    return Runtime(robot_id, _NoLink(), app, geometry, clock="lockstep", rate_hz=sc.run.control_hz,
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

    def recv(self, timeout_s: float):
        return self.answers.popleft() if self.answers else None

    def drain(self):
        out = list(self.answers)
        self.answers.clear()
        return out


def run_inprocess(sc: Scenario) -> tuple[HostResult, object, DirectTransport]:
    """Lockstep ``sc`` in this process; returns the host's result, the simulator and the transport."""
    if sc.run.clock != "lockstep":
        raise ValueError("the in-process runner is lockstep only")
    sim = build_simulator(sc)
    sim.set_telemetry(len(telemetry_names(sc)))
    transport = DirectTransport([make_runtime(sc, i) for i in range(sc.run.robots)])
    host = Host(sim, transport, control_hz=sc.run.control_hz, duration_s=sc.run.duration_s,
                clock="lockstep", deadline_s=sc.run.deadline_s, join_timeout_s=1.0)
    return host.run(), sim, transport
