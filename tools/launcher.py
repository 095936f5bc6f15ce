"""Run one scenario: host the zenoh router and the simulator, spawn one OS process per robot,
drive the clock, then write the results folder.

Process hygiene: robots are started with ``--die-with-parent`` (the kernel SIGTERMs them if the
launcher dies, even by SIGKILL); at the end of a run, on Ctrl-C or on SIGTERM they are told the
run is over, given a grace period, then terminated and, last, killed. No process outlives a run.
"""
from __future__ import annotations

import json
import os
import contextlib
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from bus import topics
from bus import zenoh_auth
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint, lease_ms_for
from hostsim.host import Host, HostResult
from hostsim.processes import RestartPolicy
from hostsim.transport import BundleTransport, CanTransport, channel_name
from hostsim.sensors import ProximityRing, RangeBearingSensor
from hostsim.faults import FaultPlan, radio_partitions
from hostsim.radio import PathLoss, RadioChannel
from hostsim.sim import STREAM_START, Simulator
from hostsim.start import start_poses
from hostsim.world import World, world_from_tables

from . import results as res
from .spawn import ForkedProcess, Spawner
from .scenario import Scenario, geometry_of
from .watch import Watch

EXIT_GRACE_S = 5.0          # robots must exit this long after the end of the run (they take
                            # ~0.3 s; the rest is room for a loaded machine) ...
EXIT_GRACE_PER_ROBOT_S = 0.05   # ... plus this per robot: a hundred interpreters tearing down
                                # on two cores take longer than one (measured: 120 need ~4 s)
TAIL_LINES = 12


class Interrupted(KeyboardInterrupt):
    """SIGTERM to the launcher, handled like Ctrl-C."""


@dataclass
class RobotProcess:
    robot_id: int
    proc: ForkedProcess          # subprocess.Popen's interface
    log_path: Path
    returncode: int | None = None
    ended_by: str = ""           # the host ended it on purpose (a scheduled reboot): not a failure
    credentials: Path | None = None     # its zenoh credentials file (None on CAN or an open bus)

    def tail(self, lines: int = TAIL_LINES) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class RunOutcome:
    out_dir: Path
    metrics: dict
    result: HostResult
    robots: list[RobotProcess] = field(default_factory=list)
    failed: list[RobotProcess] = field(default_factory=list)


def telemetry_names(sc: Scenario) -> tuple[str, ...]:
    """The values the scenario's app publishes each tick (its TELEMETRY)."""
    from firmware_py.app import get_app
    return tuple(getattr(get_app(sc.app.name), "TELEMETRY", ()))


def build_world(sc: Scenario) -> World:
    """The scenario's world; moving obstacles' random draws are seeded by (run seed, index)."""
    tables = [ob if isinstance(ob, dict) else asdict(ob) for ob in sc.world.obstacles]
    arena = None if sc.world.arena in (None, "none") else tuple(sc.world.arena)
    return world_from_tables(tables, arena, sc.run.seed)


def build_radio(sc: Scenario, events: list[dict]) -> RadioChannel:
    r, n = sc.radio, sc.run.robots
    path_loss = PathLoss(r.path_loss_exponent, r.ref_distance_m, r.ref_loss_db, r.tx_power_dbm,
                         r.sensitivity_dbm, r.shadowing_db) if r.path_loss else None
    per_robot = {i: spec for robots, spec in sc.faults.radio_robots for i in robots}
    return RadioChannel(n, r.range_m, sc.faults.radio, seed=sc.run.seed, per_robot=per_robot,
                        path_loss=path_loss, line_of_sight=r.line_of_sight,
                        partitions=radio_partitions(events, n))


def build_simulator(sc: Scenario) -> Simulator:
    run, st = sc.run, sc.start
    rng = np.random.default_rng([run.seed, STREAM_START])
    poses = start_poses(st.mode, run.robots, rng, area=st.area, min_separation_m=st.min_separation_m,
                        radius_m=st.radius_m, poses=st.poses)
    rab, prox, faults = sc.sensors.rab, sc.sensors.proximity, sc.faults
    events = [dict(e) for e in faults.events]
    if rab.latency_s > 0:        # sensor latency is the RAB board's "stale" mode, all run long
        events.insert(0, {"kind": "rab", "at_s": 0.0, "mode": "stale", "latency_s": rab.latency_s})
    return Simulator(run.robots, sc.robot, build_world(sc),
                     RangeBearingSensor(rab.range_m, rab.range_noise_m, rab.bearing_noise_rad, rab.occlusion),
                     ProximityRing(prox.beams, prox.range_m), sc.radio.range_m, poses,
                     1.0 / run.physics_hz, run.seed,
                     radio=build_radio(sc, events),
                     faults=FaultPlan(events, run.robots, run.seed, 1.0 / run.control_hz) if events else None,
                     motor_link=faults.motor, sensor_link=faults.sensor,
                     pose_noise=((sc.sensors.pose.position_noise_m, sc.sensors.pose.heading_noise_rad)
                                 if sc.sensors.pose.enabled else None),
                     anonymous_rab=rab.anonymous, goals=list(sc.world.goals), goal_range_m=sc.sensors.goal.range_m)


def firmware_command(sc: Scenario, robot_id: int, run_id: str, endpoint: str, *, managed: bool = True,
                     credentials: Path | None = None) -> list[str]:
    """The firmware's command line. ``endpoint``: the zenoh router (``tcp/127.0.0.1:P``) or, on
    CAN, the socketcand hub (``127.0.0.1:P``); ``credentials``: the robot's zenoh credentials
    file (its path goes on the command line, never the password)."""
    spec = sc.robot
    geometry = asdict(geometry_of(spec))
    params = dict(sc.app.params)          # the app's DEFAULTS with the scenario's values
    if sc.run.bus == "can":
        host, port = endpoint.rsplit(":", 1)
        where = ["--channel", channel_name(robot_id), "--can-interface", sc.can.interface,
                 "--can-host", host, "--can-port", port]
    else:
        where = ["--connect", endpoint] + (["--credentials", str(credentials)] if credentials else [])
    cmd = [sys.executable, "-m", "firmware_py", "--robot-id", str(robot_id), "--run-id", run_id,
           "--bus", sc.run.bus, *where, "--clock", sc.run.clock,
           "--rate", repr(sc.run.control_hz), "--app", sc.app.name, "--params", json.dumps(params),
           "--n-robots", str(sc.run.robots), "--seed", str(sc.run.seed), "--geometry", json.dumps(geometry),
           "--proximity-beams", str(sc.sensors.proximity.beams),
           "--proximity-range", repr(sc.sensors.proximity.range_m)]
    if managed:
        cmd.append(f"--die-with-parent={os.getpid()}")
    return cmd


FIRMWARE_PACKAGES = ("bus", "firmware_py")


def precompile_firmware() -> None:
    """Byte-compile what a robot process imports, once, into the usual __pycache__ folders (as
    any import does unless PYTHONDONTWRITEBYTECODE is set; with it set, every one of a hundred
    robots would compile the same sources again: ~0.1 s of CPU each). Cheap when up to date."""
    import compileall
    import importlib.util
    for name in FIRMWARE_PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            for where in spec.submodule_search_locations:
                try:
                    compileall.compile_dir(where, quiet=2)
                except OSError:          # a read-only install: robots compile as they import
                    pass


ROBOT_NICE = 19     # real time: robots run at the lowest normal priority, below the host: the
                    # simulator stands in for physics, which never waits. CFS weighs each task by its
                    # nice value, so against a hundred busy robots only the lowest one leaves the
                    # host its share (measured: at nice 10 a 120-robot host lagged 0.37 s). Lockstep
                    # keeps them at the host's priority: there the host waits for them anyway, and a
                    # busy machine must not starve them into deadline misses.


def robot_priority(clock: str) -> tuple[int, bool]:
    """(nice, batch) of the robot processes: real time, ROBOT_NICE; lockstep, the host's nice and
    SCHED_BATCH (same share of the CPU, but a robot woken by its bundle does not preempt the
    host, which is still publishing the other robots' bundles: polygon +11-16 % robot-ticks/s,
    medians of 11 alternated runs, docs/benchmarks.md; the floor's echo robots get the same)."""
    return (ROBOT_NICE, False) if clock == "realtime" else (0, True)


def spawn_robots(sc: Scenario, run_id: str, endpoint: str, log_dir: Path, spawner: Spawner,
                 external: frozenset[int] = frozenset(), auth: zenoh_auth.RunAuth | None = None) -> list[RobotProcess]:
    """Fork every robot not in ``external`` from the spawner, each running what
    ``firmware_command`` would run (with its credentials file from ``auth``), its output in
    ``log_dir/robot_K.log``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    nice, batch = robot_priority(sc.run.clock)
    robots = []
    for i in range(sc.run.robots):
        if i in external:
            continue
        path = log_dir / f"robot_{i}.log"
        cred = auth.path(i) if auth is not None else None
        argv = firmware_command(sc, i, run_id, endpoint, managed=False, credentials=cred)[3:]   # after "python -m firmware_py"
        robots.append(RobotProcess(i, spawner.spawn(i, argv, path, nice, batch=batch), path, credentials=cred))
    return robots


class Supervisor:
    """The host's hands on the robot processes the launcher started (hostsim.processes'
    ``RobotControl``): kill, start again, stop, resume. Every process a robot has had is kept in
    ``robots`` (in start order), so the end of the run reaps them all and reports each."""

    def __init__(self, sc: Scenario, run_id: str, endpoint: str, log_dir: Path, spawner: Spawner,
                 robots: list[RobotProcess], auth: zenoh_auth.RunAuth | None = None) -> None:
        self.sc, self.run_id, self.endpoint, self.log_dir, self.spawner = sc, run_id, endpoint, log_dir, spawner
        self.auth = auth
        self.robots = robots
        self.current: dict[int, RobotProcess] = {r.robot_id: r for r in robots}
        self.nice, self.batch = robot_priority(sc.run.clock)

    def managed(self, rid: int) -> bool:
        return rid in self.current

    def kill(self, rid: int) -> int:
        r = self.current[rid]
        if r.proc.poll() is None:
            r.ended_by = "killed by the host (a reboot or kill fault)"
            r.proc.kill()                          # a stopped (hung) process dies as well
        r.returncode = r.proc.wait(10.0)
        return r.returncode

    def start(self, rid: int) -> None:
        old = self.current[rid]
        if old.proc.poll() is None:              # never two processes for one robot
            self.kill(rid)
        cred = self.auth.path(rid) if self.auth is not None else None
        argv = firmware_command(self.sc, rid, self.run_id, self.endpoint, managed=False, credentials=cred)[3:]
        with open(old.log_path, "a") as f:
            f.write(f"--- robot {rid}: a new process ---\n")
        r = RobotProcess(rid, self.spawner.spawn(rid, argv, old.log_path, self.nice, append=True,
                                                  batch=self.batch), old.log_path,
                         credentials=cred)
        self.robots.append(r)
        self.current[rid] = r

    def stop(self, rid: int) -> None:
        self.current[rid].proc.send_signal(signal.SIGSTOP)

    def resume(self, rid: int) -> None:
        self.current[rid].proc.send_signal(signal.SIGCONT)

    def exit_status(self, rid: int, wait_s: float) -> int | None:
        try:
            return self.current[rid].proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            return None


def start_spawner(sc: Scenario) -> Spawner:
    """The process robots are forked from, with the firmware (and python-can on CAN) loaded."""
    precompile_firmware()
    return Spawner(preload=("can", "bus.can_interface") if sc.run.bus == "can" else ())


def reap(robots: list[RobotProcess], grace_s: float | None = None) -> None:
    """Wait for robots to exit by themselves, then terminate, then kill what is left."""
    for r in robots:                  # a hung robot cannot hear the end of the run
        if r.proc.poll() is None:
            r.proc.send_signal(signal.SIGCONT)
    if grace_s is None:
        grace_s = EXIT_GRACE_S + EXIT_GRACE_PER_ROBOT_S * len(robots)
    for sig, wait_s in ((None, grace_s), (signal.SIGTERM, 1.0), (signal.SIGKILL, 1.0)):
        alive = [r for r in robots if r.proc.poll() is None]
        if not alive:
            break
        if sig is not None:
            for r in alive:
                try:
                    r.proc.send_signal(sig)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + wait_s
        while time.monotonic() < end and any(r.proc.poll() is None for r in alive):
            time.sleep(0.02)
    for r in robots:
        r.returncode = r.proc.wait()


def _raise_interrupted(_signum, _frame) -> None:
    raise Interrupted()


EXTERNAL_JOIN_TIMEOUT_S = 24 * 3600.0   # a user starting a firmware by hand: wait (Ctrl-C aborts)


@contextlib.contextmanager
def open_transport(sc: Scenario, run_id: str, out_dir: Path, record_can: bool, extra: dict,
                   listen: tuple[str, ...] = (), remote: frozenset[int] = frozenset()):
    """The host's transport for the run, the endpoint robots connect to and the run's zenoh
    credentials: a zenoh router on loopback (hosting the liveliness token robots watch; also on
    ``listen``, for robots on other machines) that admits only the run's robots, each to its own
    keys (``bus.zenoh_auth``; the robot hosts of ``remote`` robots with a credential of their own;
    credentials removed at the end; none with ``SHOAL_ZENOH_AUTH=off``), or the virtual CAN hub
    (one channel per robot, captured to ``out_dir/can/robotK.log`` with ``record_can``; CAN has
    no authentication)."""
    if sc.run.bus == "zenoh":
        endpoint = free_tcp_endpoint()
        auth = zenoh_auth.RunAuth(run_id, sc.run.robots, remote=remote, listen=listen) if zenoh_auth.enabled() else None
        try:
            with ZenohBus(run_id, mode="router", endpoint=endpoint, auth=auth, lease_ms=lease_ms_for(sc.run.clock),
                          listen=listen) as bus:
                bus.declare_token(topics.HOST_ALIVE)
                transport = BundleTransport(bus)
                yield transport, endpoint, auth
                extra["bundle_bytes"] = {"out": transport.bytes_out, "in": transport.bytes_in}
        finally:
            if auth is not None:
                auth.close()
        return
    from bus.can_hub import EMULATED, WALL, CanHub
    lockstep = sc.run.clock == "lockstep"          # lockstep: the bus model in emulated time
    hub = CanHub(bitrate=sc.can.bitrate, stuffing=sc.can.stuffing, tx_queue_len=sc.can.tx_queue_len,
                 clock=EMULATED if lockstep else WALL).start()
    recordings = []
    try:
        for rid in range(sc.run.robots):
            hub.add_channel(channel_name(rid))
        if record_can:
            (out_dir / "can").mkdir(exist_ok=True)
            recordings = [hub.record(channel_name(r), out_dir / "can" / f"{channel_name(r)}.log")
                          for r in range(sc.run.robots)]
        yield CanTransport(hub, lockstep=lockstep), f"{hub.host}:{hub.port}", None
    finally:
        for rec in recordings:
            rec.stop()
        extra["can"] = {ch: _channel_summary(hub.stats(ch)) for ch in hub.channels()}
        hub.stop()


def _channel_summary(st: dict) -> dict:
    out = {"bitrate": st["bitrate"], "clock": st["clock"], "frames": st["frames"], "bus_load": st["load"],
           "queue_delay_mean_ms": 1000.0 * st["delay_s"]["mean"], "queue_delay_p99_ms": 1000.0 * st["delay_s"]["p99"],
           "queue_delay_max_ms": 1000.0 * st["delay_s"]["max"], "dropped": st["dropped"]}
    if "late_s" in st:                  # wall clock: how late the hub delivered frames
        out["delivery_late_p99_ms"] = 1000.0 * st["late_s"]["p99"]
    out["client_modes"] = sorted(n["mode"] for n in st["nodes"].values() if n["kind"] == "tcp")
    return out


def run_scenario(sc: Scenario, out_dir: Path, *, progress=None, log=print,
                 external: frozenset[int] = frozenset(), record_can: bool = False,
                 on_joined=None, on_tick=None, record: str = "default",
                 live_port: int | None = None, listen: tuple[str, ...] = (),
                 remote: frozenset[int] = frozenset()) -> RunOutcome:
    """Run ``sc`` to its end (or until Ctrl-C) and write the results folder ``out_dir``.
    Robots in ``external`` are not spawned: the host waits for firmwares the user starts (with
    the printed command), as with a board on a bench or a firmware under a debugger.
    ``on_joined(robots)`` is called with the robot processes once all have joined, and
    ``on_tick(tick, sim)`` after each control tick's sensor bundles are out (``sim.last`` holds
    what the devices reported; an observer reads, never changes, the simulator).
    ``record``: run.mcap's level ("default", "full", "off"); ``live_port``: serve the run's
    channels as a Foxglove WebSocket on 127.0.0.1:PORT (0: any free port) while it runs.
    ``listen``: more endpoints for the run's router (e.g. ``tcp/192.168.1.10:7447``); robots in
    ``remote`` are started by ``shoal robots`` on other machines (tools.remote), and awaited."""
    bad = sorted(k for k in external | remote if not 0 <= k < sc.run.robots)
    if bad:
        raise ValueError(f"--external/--remote {bad[0]}: robot ids are 0..{sc.run.robots - 1}")
    if remote and (sc.run.bus != "zenoh" or not listen):
        raise ValueError("--remote needs the zenoh bus and a --listen address other machines can reach")
    tls_listen = [e for e in listen if e.startswith("tls/")]
    if tls_listen and (sc.run.bus != "zenoh" or not zenoh_auth.enabled()):
        raise ValueError("--listen tls/...: TLS needs the zenoh bus and the run's credentials (its certificates "
                         f"are made with them; {zenoh_auth.DISABLE_ENV}=off switches them off)")
    if tls_listen:
        from bus.zenoh_tls import endpoint_host      # a name the certificate can hold, before anything starts
        for e in tls_listen:
            endpoint_host(e)
    out_dir.mkdir(parents=True, exist_ok=True)
    res.write_scenario(out_dir, sc)
    sim = build_simulator(sc)
    sim.set_telemetry(len(telemetry_names(sc)))
    run_id = "r" + secrets.token_hex(6)
    # Watching (tools.watch): run.mcap, --live and replay.html; observers of the simulator only.
    watch = Watch(sc, sim, record=record, live_port=live_port, telemetry_names=telemetry_names(sc), log=log)
    observe = watch.on_tick if on_tick is None else (lambda k, s: (watch.on_tick(k, s), on_tick(k, s)))
    capture_can = sc.run.bus == "can" and record != "off"     # run.mcap's CAN frames come from the captures
    previous = signal.signal(signal.SIGTERM, _raise_interrupted)
    robots: list[RobotProcess] = []
    spawner: Spawner | None = None
    result = None
    extra: dict = {}
    wall0 = time.monotonic()
    try:
        with open_transport(sc, run_id, out_dir, record_can or capture_can, extra, listen,
                            remote) as (transport, endpoint, auth):
            extra["endpoint"] = {"run_id": run_id, **({"can_hub": endpoint} if sc.run.bus == "can"
                                                      else {"zenoh_router": endpoint, "zenoh_auth": auth is not None})}
            log(f"{'CAN hub (socketcand)' if sc.run.bus == 'can' else 'zenoh router'} on {endpoint}, run id {run_id}"
                + (f"; it admits the run's robots only (a read-only observer: credentials {auth.observer_path})"
                   if auth is not None else ""))
            join_timeout = EXTERNAL_JOIN_TIMEOUT_S if external or remote else sc.run.join_timeout_s
            host = Host(sim, transport, control_hz=sc.run.control_hz, duration_s=sc.run.duration_s,
                        clock=sc.run.clock, deadline_s=sc.run.deadline_s, join_timeout_s=join_timeout,
                        realtime_tolerance_s=sc.run.realtime_tolerance_s, progress=progress, log=log,
                        on_tick=observe, process_events=sc.faults.events,
                        restart=RestartPolicy(sc.run.restart, sc.run.restart_backoff_s, sc.run.restart_limit))
            host.listen()                           # before anything can connect and say hello
            if remote:
                from .remote import ASSIGN_TOPIC, Assigner, _ids_text
                cred_note = (f" --credentials FILE   (FILE: a copy of {auth.remote_path}, readable by you only"
                             + ("; it carries the run's TLS client certificate and key" if auth.tls else "") + ")"
                             if auth is not None else "")
                argv_of = lambda k: firmware_command(sc, k, run_id, endpoint, managed=False)[3:]   # noqa: E731
                transport.bus.serve(ASSIGN_TOPIC, Assigner(remote, argv_of, host.present_robots, lambda: list(host.joins),
                                                           {"run_id": run_id, "clock": sc.run.clock}, log))
                for where in listen:
                    log(f"waiting for robots {_ids_text(remote)} from other machines; on each run:\n"
                        f"  shoal robots --connect {where}{cred_note}")
            for k in sorted(external):
                cred = auth.path(k) if auth is not None else None
                log(f"waiting for external robot {k}; start it with:\n  "
                    + " ".join(shlex.quote(a) for a in firmware_command(sc, k, run_id, endpoint, managed=False,
                                                                        credentials=cred))
                    + (f"\n  (robot {k}'s zenoh credentials: {cred}, readable by you only; removed at the end "
                       f"of the run)" if cred else ""))
            def joined(_ids) -> None:
                extra["join_s"] = time.monotonic() - t_spawn
                if on_joined is not None:
                    on_joined(robots)
            try:
                t_spawn = time.monotonic()
                spawner = start_spawner(sc)
                robots = spawn_robots(sc, run_id, endpoint, out_dir / "logs", spawner, external | remote, auth)
                host.control = Supervisor(sc, run_id, endpoint, out_dir / "logs", spawner, robots, auth)
                result = host.run(on_joined=joined, since=t_spawn)
            except KeyboardInterrupt:
                result = host.partial_result(interrupted=True)
            finally:
                try:
                    host.end_of_run()
                except Exception:  # noqa: BLE001 - the session may already be gone
                    pass
                t_reap = time.monotonic()
                reap(robots)
                extra["exit_s"] = time.monotonic() - t_reap
                if spawner is not None:
                    spawner.close()
    finally:
        signal.signal(signal.SIGTERM, previous)
        watch.stop_live()
    result.extra["total_wall_s"] = time.monotonic() - wall0
    result.extra.update(extra)
    failed = [r for r in robots if r.returncode not in (0,) and not r.ended_by]
    telemetry = telemetry_names(sc)
    metrics, series = res.compute_metrics(sc, sim, result, failed, telemetry)
    res.write_results(out_dir, sc, result, metrics, series, sim, telemetry)
    watch.finish(out_dir, sc, sim, result, series, metrics, can_dir=out_dir / "can" if capture_can else None)
    if capture_can and not record_can:
        shutil.rmtree(out_dir / "can", ignore_errors=True)
    metrics["recording"] = watch.report()
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return RunOutcome(out_dir, metrics, result, robots, failed)


def default_out_dir(sc: Scenario) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("results") / f"{sc.name}-{stamp}-{os.getpid()}"
