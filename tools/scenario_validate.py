"""Scenario validation: a raw table (TOML, overrides merged) checked once into a Scenario: unknown
keys with "did you mean", values type- and range-checked, cross-key rules (rates, start poses that
fit, fault events)."""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

from bus.impairments import LinkSpec
from hostsim.motion import make_motion
from hostsim.spec import RobotSpec

from .scenario_app import _app
from .scenario_checks import (Check, _Bad, _arena, _bool, _box, _choice, _Ctx, _float, _fmt, _int, _list,
                              _str, _vec)
from .scenario_schema import (Box, CanConfig, CircleObstacle, FaultsConfig, FormationConfig,
                              GoalSensorConfig, Obstacle, PolygonObstacle, PoseConfig, ProximityConfig,
                              RabConfig, RadioConfig, RunConfig, Scenario, ScenarioError, SensorsConfig,
                              StartConfig, WorldConfig)


_TOP_KEYS = ("name", "description", "run", "robot", "world", "start", "sensors", "radio", "app",
             "formation", "faults", "can")

_RUN_CHECKS: dict[str, Check] = {
    "robots": _int(1, 1000), "duration_s": _float(gt=0), "clock": _choice("lockstep", "realtime"),
    "seed": _int(0), "bus": _choice("zenoh", "can"), "control_hz": _float(gt=0),
    "physics_hz": _float(gt=0), "deadline_s": _float(gt=0), "join_timeout_s": _float(gt=0),
    "realtime_tolerance_s": _float(gt=0), "restart": _choice("no", "on-failure"),
    "restart_backoff_s": _float(ge=0), "restart_limit": _int(0, 1000),
}
_START_CHECKS: dict[str, Check] = {
    "mode": _choice("random", "poses", "circle", "grid"), "area": _box,
    "min_separation_m": _float(ge=0), "radius_m": _float(gt=0), "poses": _list,
}
_RAB_CHECKS: dict[str, Check] = {
    "range_m": _float(gt=0), "range_noise_m": _float(ge=0), "bearing_noise_rad": _float(ge=0),
    "occlusion": _bool, "latency_s": _float(ge=0), "anonymous": _bool,
}
_PROX_CHECKS: dict[str, Check] = {"beams": _int(0, 1024), "range_m": _float(gt=0)}
_RADIO_CHECKS: dict[str, Check] = {
    "range_m": _float(gt=0), "line_of_sight": _bool, "path_loss": _bool, "path_loss_exponent": _float(gt=0),
    "ref_distance_m": _float(gt=0), "ref_loss_db": _float(), "tx_power_dbm": _float(), "sensitivity_dbm": _float(),
    "shadowing_db": _float(ge=0)}
_POSE_CHECKS: dict[str, Check] = {"enabled": _bool, "position_noise_m": _float(ge=0),
                                  "heading_noise_rad": _float(ge=0)}
_FORMATION_CHECKS: dict[str, Check] = {"shape": _choice("polygon", "points", "lattice", "none"), "edge_m": _float(gt=0),
                                       "points": _list, "edges": _list, "leader": _int(-1),
                                       "offset_m": _float()}


def validate_scenario(raw: Mapping, *, label: str = "<dict>", source: str = "<dict>",
                      default_name: str = "scenario",
                      origins: Mapping[str, str] | None = None) -> Scenario:
    """Validate a raw scenario table (as read from TOML, overrides merged) into a Scenario.

    ``label`` prefixes every error message; ``origins`` maps dotted keys to the override that
    set them, so their messages name it. Raises ScenarioError.
    """
    ctx = _Ctx(label, origins or {})
    ctx.keys(raw, _TOP_KEYS, "")
    name = ctx.value("name", raw.get("name", default_name), _str)
    description = ctx.value("description", raw.get("description", ""), _str)
    run = _run(ctx, ctx.table(raw, "run"))
    robot = _robot(ctx, ctx.table(raw, "robot"))
    world = _world(ctx, ctx.table(raw, "world"))
    start = _start(ctx, ctx.table(raw, "start"), run, robot, world)
    sensors_raw = ctx.table(raw, "sensors")
    ctx.keys(sensors_raw, ["rab", "proximity", "pose", "goal"], "sensors.")
    sensors = SensorsConfig(
        rab=RabConfig(**ctx.section(ctx.table(sensors_raw, "rab", "sensors."), RabConfig,
                                    _RAB_CHECKS, "sensors.rab.")),
        proximity=ProximityConfig(**ctx.section(ctx.table(sensors_raw, "proximity", "sensors."),
                                                ProximityConfig, _PROX_CHECKS,
                                                "sensors.proximity.")),
        pose=PoseConfig(**ctx.section(ctx.table(sensors_raw, "pose", "sensors."), PoseConfig,
                                      _POSE_CHECKS, "sensors.pose.")),
        goal=GoalSensorConfig(**ctx.section(ctx.table(sensors_raw, "goal", "sensors."), GoalSensorConfig,
                                            {"range_m": _float(gt=0)}, "sensors.goal.")))
    radio = RadioConfig(**ctx.section(ctx.table(raw, "radio"), RadioConfig, _RADIO_CHECKS,
                                      "radio."))
    formation_raw = ctx.table(raw, "formation")
    formation = FormationConfig(**ctx.section(formation_raw, FormationConfig, _FORMATION_CHECKS,
                                              "formation."))
    formation = _formation_shape(ctx, formation, run.robots)
    app, formation = _app(ctx, ctx.table(raw, "app"), formation, "edge_m" in formation_raw, robot,
                          run.robots)
    faults = _faults(ctx, ctx.table(raw, "faults"), run.robots)
    can = CanConfig(**ctx.section(ctx.table(raw, "can"), CanConfig, _CAN_CHECKS, "can."))
    return Scenario(name=name, description=description, run=run, robot=robot, world=world,
                    start=start, sensors=sensors, radio=radio, app=app, formation=formation,
                    faults=faults, can=can, source=source)


_CAN_CHECKS: dict[str, Check] = {"bitrate": _int(1000, 10_000_000), "stuffing": _choice("worst", "none", "exact"),
                                 "tx_queue_len": _int(1, 100_000), "interface": _choice("shoal", "socketcand")}


_LINK_CHECKS: dict[str, Check] = {
    "delay_ms": _float(ge=0), "jitter_ms": _float(ge=0), "jitter_dist": _choice("uniform", "normal"),
    "loss": _float(ge=0), "ge_p": _float(ge=0), "ge_r": _float(ge=0), "ge_loss_bad": _float(ge=0),
    "ge_loss_good": _float(ge=0), "duplicate": _float(ge=0), "reorder": _float(ge=0),
}


_EVENT_COMMON = {"kind": _choice("motor", "encoder", "rab", "partition", "blackout", "host", "reboot", "hang",
                                 "kill"),
                 "at_s": _float(ge=0), "until_s": _float(ge=0), "robots": _list}
_EVENT_KEYS: dict[str, dict[str, Check]] = {
    "motor": {"wheel": _choice("left", "right", "both"), "mode": _choice("stuck", "dead", "gain"),
              "gain": _float(ge=0)},
    "encoder": {"wheel": _choice("left", "right", "both"), "mode": _choice("freeze", "drift"),
                "drift_counts_per_s": _float()},
    "rab": {"mode": _choice("noisy", "blind", "stale"), "range_noise_m": _float(ge=0),
            "bearing_noise_rad": _float(ge=0), "sector_rad": _vec(2, "[from, to]"), "latency_s": _float(ge=0)},
    "partition": {"group": _list, "versus": _list},
    "blackout": {},
    "host": {"mode": _choice("stall"), "stall_ms": _float(ge=0)},
    "reboot": {"down_s": _float(ge=0)},
    "hang": {},
    "kill": {},
}
_EVENT_REQUIRED = {("motor", "gain"): "gain", ("encoder", "drift"): "drift_counts_per_s",
                   ("rab", "blind"): "sector_rad", ("rab", "stale"): "latency_s", ("host", "stall"): "stall_ms"}


def _link(ctx: _Ctx, raw: dict, name: str) -> LinkSpec:
    fields = ctx.section(ctx.table(raw, name, "faults."), LinkSpec, _LINK_CHECKS, f"faults.{name}.")
    try:
        return LinkSpec(**fields)
    except ValueError as exc:
        raise ctx.error(f"faults.{name}", f"faults.{name}: {exc}") from None


def _event(ctx: _Ctx, raw: object, path: str, n: int) -> dict:
    if not isinstance(raw, dict) or "kind" not in raw:
        raise ctx.error(path, f"{path} must be a table with a kind ({', '.join(_EVENT_KEYS)}), got {_fmt(raw)}")
    kind = ctx.value(f"{path}.kind", raw["kind"], _EVENT_COMMON["kind"])
    checks = {**_EVENT_COMMON, **_EVENT_KEYS[kind]}
    ctx.keys(raw, list(checks), f"{path}.")
    ev = {k: ctx.value(f"{path}.{k}", v, checks[k]) for k, v in raw.items()}
    if "at_s" not in ev:
        raise ctx.error(f"{path}.at_s", f"{path}.at_s is required (when the fault starts, s)")
    if "mode" in checks and "mode" not in ev:
        raise ctx.error(f"{path}.mode", f"{path}.mode is required for a {kind} event")
    need = _EVENT_REQUIRED.get((kind, ev.get("mode")))
    if need and need not in ev:
        raise ctx.error(f"{path}.{need}", f"{path}.{need} is required for {kind} mode {ev['mode']!r}")
    if kind == "reboot" and "down_s" not in ev:
        raise ctx.error(f"{path}.down_s", f"{path}.down_s is required for a reboot (how long the robot stays off, s)")
    if kind == "reboot" and "until_s" in ev:
        raise ctx.error(f"{path}.until_s", f"{path}.until_s: a reboot lasts down_s, it has no until_s")
    if kind == "kill" and "until_s" in ev:
        raise ctx.error(f"{path}.until_s", f"{path}.until_s: a kill has no end (run.restart may start it again)")
    if kind == "hang" and "until_s" not in ev:
        raise ctx.error(f"{path}.until_s", f"{path}.until_s is required for a hang (when the process resumes, s)")
    if kind == "partition" and "group" not in ev:
        raise ctx.error(f"{path}.group", f"{path}.group is required for a partition")
    if ev.get("until_s", math.inf) <= ev["at_s"]:
        raise ctx.error(f"{path}.until_s", f"{path}.until_s must be after at_s")
    for key in ("robots", "group", "versus"):
        for r in ev.get(key, ()):
            if not (isinstance(r, int) and not isinstance(r, bool) and 0 <= r < n):
                raise ctx.error(f"{path}.{key}", f"{path}.{key} must list robot ids 0..{n - 1}, got {_fmt(r)}")
    if "sector_rad" in ev:
        ev["sector_rad"] = list(ev["sector_rad"])
    return ev


def _formation_shape(ctx: _Ctx, f: FormationConfig, n: int) -> FormationConfig:
    """Check ``points`` / ``edges`` / ``leader`` against the robot count; freeze them as tuples."""
    pts = tuple(tuple(ctx.value(f"formation.points[{i}]", p, _vec(2, "[x, y]"))) for i, p in enumerate(f.points))
    if f.shape == "points" and len(pts) != n:
        raise ctx.error("formation.points", f"formation.points has {len(pts)} points, expected one per robot ({n})")
    edges = []
    for k, e in enumerate(f.edges):
        if not (isinstance(e, (list, tuple)) and len(e) == 2 and all(isinstance(x, int) and 0 <= x < n for x in e)
                and e[0] != e[1]):
            raise ctx.error(f"formation.edges[{k}]", f"formation.edges[{k}] must be [i, j] robot ids 0..{n - 1}, got {_fmt(e)}")
        edges.append((min(e), max(e)))
    if f.leader >= n:
        raise ctx.error("formation.leader", f"formation.leader must be a robot id 0..{n - 1} or -1, got {f.leader}")
    return dataclasses.replace(f, points=pts, edges=tuple(sorted(set(edges))))


def _faults(ctx: _Ctx, raw: dict, n: int) -> FaultsConfig:
    ctx.keys(raw, ["radio", "motor", "sensor", "events", "radio_robots"], "faults.")
    per_robot = raw.get("radio_robots", [])
    if not isinstance(per_robot, list):
        raise ctx.error("faults.radio_robots", f"faults.radio_robots must be an array of tables, got {_fmt(per_robot)}")
    radio_robots = []
    for k, entry in enumerate(per_robot):
        path = f"faults.radio_robots[{k}]"
        if not isinstance(entry, dict) or "robots" not in entry:
            raise ctx.error(path, f"{path} must be a table with robots = [...] and link keys, got {_fmt(entry)}")
        robots = ctx.value(f"{path}.robots", entry["robots"], _list)
        for r in robots:
            if not (isinstance(r, int) and not isinstance(r, bool) and 0 <= r < n):
                raise ctx.error(f"{path}.robots", f"{path}.robots must list robot ids 0..{n - 1}, got {_fmt(r)}")
        rest = {key: v for key, v in entry.items() if key != "robots"}
        fields = ctx.section(rest, LinkSpec, _LINK_CHECKS, f"{path}.")
        try:
            radio_robots.append((tuple(robots), LinkSpec(**fields)))
        except ValueError as exc:
            raise ctx.error(path, f"{path}: {exc}") from None
    events = raw.get("events", [])
    if not isinstance(events, list):
        raise ctx.error("faults.events", f"faults.events must be an array of tables, got {_fmt(events)}")
    return FaultsConfig(radio=_link(ctx, raw, "radio"), motor=_link(ctx, raw, "motor"),
                        sensor=_link(ctx, raw, "sensor"), radio_robots=tuple(radio_robots),
                        events=tuple(_event(ctx, ev, f"faults.events[{k}]", n) for k, ev in enumerate(events)))


def _run(ctx: _Ctx, raw: dict) -> RunConfig:
    run = RunConfig(**ctx.section(raw, RunConfig, _RUN_CHECKS, "run."))
    ratio = run.physics_hz / run.control_hz
    # the simulator runs a whole number of physics steps per control tick
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise ctx.error("run.physics_hz",
                        f"run.physics_hz must be an integer multiple of run.control_hz "
                        f"({run.control_hz!r}), got {run.physics_hz!r}")
    return run


def _robot(ctx: _Ctx, raw: dict) -> RobotSpec:
    """RobotSpec overrides: known fields only, each of its default's type, all > 0."""
    names = RobotSpec.field_names()
    ctx.keys(raw, names, "robot.")
    defaults = RobotSpec()
    values = {}
    for k, v in raw.items():
        # every RobotSpec field is a positive physical constant; ints stay ints (encoder_cpr)
        check = _int(1) if isinstance(getattr(defaults, k), int) else _float(gt=0)
        values[k] = ctx.value(f"robot.{k}", v, check)
    return RobotSpec(**values)


def _world(ctx: _Ctx, raw: dict) -> WorldConfig:
    ctx.keys(raw, ["arena", "obstacles", "goals", "finish_x_m"], "world.")
    arena = ctx.value("world.arena", raw.get("arena", list(WorldConfig().arena or ())), _arena)
    obstacles = ctx.value("world.obstacles", raw.get("obstacles", []), _list)
    goals = []
    for i, g in enumerate(ctx.value("world.goals", raw.get("goals", []), _list)):
        path = f"world.goals[{i}]"
        if not isinstance(g, dict) or "position" not in g:
            raise ctx.error(path, f"{path} must be a table with position = [x, y] (and optional velocity), got {_fmt(g)}")
        ctx.keys(g, ["position", "velocity"], f"{path}.")
        goals.append({k: list(ctx.value(f"{path}.{k}", v, _vec(2, "[x, y]"))) for k, v in g.items()})
    finish = ctx.value("world.finish_x_m", raw["finish_x_m"], _float()) if "finish_x_m" in raw else None
    return WorldConfig(arena=arena, finish_x_m=finish,
                       obstacles=tuple(_obstacle(ctx, o, f"world.obstacles[{i}]")
                                       for i, o in enumerate(obstacles)), goals=tuple(goals))


_OBSTACLE_KEYS = {"circle": ("type", "center", "radius"), "polygon": ("type", "points")}
_MOTION_KEYS: dict[str, dict[str, Check]] = {          # hostsim.motion's kinds; * = required
    "waypoints": {"points*": _list, "repeat": _choice("hold", "loop", "bounce")},
    "velocity": {"velocity*": _vec(2, "[vx, vy]")},
    "random-waypoint": {"extent*": _vec(2, "[ax, ay]"), "speed_mps*": _float(gt=0), "pause_s": _float(ge=0)},
}


def _motion(ctx: _Ctx, raw: object, path: str) -> dict:
    """An obstacle's ``motion`` table, checked by building it (hostsim.motion)."""
    example = '{type = "waypoints", points = [[t_s, dx, dy], ...]}'
    if not isinstance(raw, dict) or "type" not in raw:
        raise ctx.error(path, f"{path} must be a table with a type ({', '.join(_MOTION_KEYS)}), "
                              f"like {example}, got {_fmt(raw)}")
    kind = ctx.value(f"{path}.type", raw["type"], _choice(*_MOTION_KEYS))
    checks = {k.rstrip("*"): c for k, c in _MOTION_KEYS[kind].items()}
    ctx.keys(raw, ["type", *checks], f"{path}.")
    for k in _MOTION_KEYS[kind]:
        if k.endswith("*") and k[:-1] not in raw:
            raise ctx.error(f"{path}.{k[:-1]}", f"{path}.{k[:-1]} is required for a {kind} motion")
    out = {"type": kind, **{k: ctx.value(f"{path}.{k}", v, checks[k]) for k, v in raw.items() if k != "type"}}
    if kind == "waypoints":
        out["points"] = tuple(tuple(ctx.value(f"{path}.points[{i}]", p, _vec(3, "[t_s, dx, dy]")))
                              for i, p in enumerate(out["points"]))
    try:
        make_motion(out)
    except ValueError as exc:
        raise ctx.error(path, f"{path}: {exc}") from None
    return out


def _obstacle(ctx: _Ctx, raw: object, path: str) -> Obstacle:
    if not isinstance(raw, dict):
        raise ctx.error(path, f"{path} must be a table like {{type = \"circle\", center = [x, y], "
                              f"radius = r}}, got {_fmt(raw)}")
    if "type" not in raw:
        raise ctx.error(f"{path}.type", f"{path}.type is required: 'circle' or 'polygon'")
    kind = ctx.value(f"{path}.type", raw["type"], _choice(*_OBSTACLE_KEYS))
    ctx.keys(raw, [*_OBSTACLE_KEYS[kind], "motion"], f"{path}.")
    for k in _OBSTACLE_KEYS[kind]:
        if k not in raw:
            raise ctx.error(f"{path}.{k}", f"{path}.{k} is required for a {kind} obstacle")
    motion = _motion(ctx, raw["motion"], f"{path}.motion") if "motion" in raw else None
    if kind == "circle":
        return CircleObstacle(center=ctx.value(f"{path}.center", raw["center"],
                                               _vec(2, "[x, y]")),
                              radius=ctx.value(f"{path}.radius", raw["radius"], _float(gt=0)),
                              motion=motion)
    points = ctx.value(f"{path}.points", raw["points"], _points)
    return PolygonObstacle(points=points, motion=motion)


def _points(v: object) -> tuple[tuple[float, float], ...]:
    what = "an array of >= 3 points [x, y] enclosing a non-zero area"
    if not isinstance(v, (list, tuple)) or len(v) < 3:
        raise _Bad(what)
    try:
        pts = tuple(_vec(2, what)(p) for p in v)
    except _Bad:
        raise _Bad(what) from None
    area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1]))
    if area2 == 0.0:   # the simulator rejects collinear polygons too
        raise _Bad(what)
    return pts  # type: ignore[return-value]


def _start(ctx: _Ctx, raw: dict, run: RunConfig, robot: RobotSpec,
           world: WorldConfig) -> StartConfig:
    values = ctx.section(raw, StartConfig, _START_CHECKS, "start.")
    poses = tuple(ctx.value(f"start.poses[{i}]", p, _vec(3, "[x, y, theta]"))
                  for i, p in enumerate(values.pop("poses", [])))
    start = StartConfig(**values, poses=poses)
    _check_start(ctx, start, run.robots, 2.0 * robot.body_radius_m, world.arena)
    return start


def _check_start(ctx: _Ctx, s: StartConfig, n: int, body_m: float, arena: Box | None) -> None:
    """Start layouts that cannot work: wrong pose count, overlapping bodies, outside the walls."""
    if s.poses and s.mode != "poses":
        raise ctx.error("start.poses", f"start.poses is given but start.mode is '{s.mode}'; "
                                       f"set start.mode = \"poses\" or remove start.poses")
    if s.mode == "poses":
        if len(s.poses) != n:
            raise ctx.error("start.poses", f"start.poses must have exactly run.robots = {n} "
                                           f"poses, got {len(s.poses)}")
        _check_poses(ctx, s.poses, body_m, arena)
    elif s.mode == "random":
        if s.min_separation_m < body_m:
            raise ctx.error("start.min_separation_m",
                            f"start.min_separation_m must be >= 2 * robot.body_radius_m "
                            f"({body_m!r} m) so bodies do not overlap, got {s.min_separation_m!r}")
        _check_fits(ctx, s.area, s.min_separation_m, n)
    elif s.mode == "circle" and n >= 2 and 2.0 * s.radius_m * math.sin(math.pi / n) < body_m:
        raise ctx.error("start.radius_m", f"start.radius_m = {s.radius_m!r} puts {n} robots "
                                          f"closer than 2 * robot.body_radius_m ({body_m!r} m)")
    if s.mode in ("random", "grid") and arena is not None and not _box_inside(s.area, arena):
        raise ctx.error("start.area", f"start.area {list(s.area)} must lie inside world.arena "
                                      f"{list(arena)}")


def _check_fits(ctx: _Ctx, area: Box, sep: float, n: int) -> None:
    """Discs of diameter sep round n points >= sep apart are disjoint and lie in the area grown
    by sep/2, so n * pi sep^2 / 4 <= grown area (a loose bound: it only catches the impossible)."""
    if sep == 0.0:
        return
    grown = (area[2] - area[0] + sep) * (area[3] - area[1] + sep)
    if n * math.pi * sep * sep / 4.0 > grown:
        raise ctx.error("start.area", f"{n} robots {sep!r} m apart cannot fit in start.area "
                                      f"{list(area)}")


def _check_poses(ctx: _Ctx, poses: Sequence[tuple[float, float, float]], body_m: float,
                 arena: Box | None) -> None:
    for i, p in enumerate(poses):
        if arena is not None and not _box_inside((p[0], p[1], p[0], p[1]), arena):
            raise ctx.error(f"start.poses[{i}]", f"start.poses[{i}] {list(p)} is outside "
                                                 f"world.arena {list(arena)}")
        for j in range(i):
            if math.dist(p[:2], poses[j][:2]) < body_m:
                raise ctx.error(f"start.poses[{i}]",
                                f"start.poses[{j}] and start.poses[{i}] are closer than "
                                f"2 * robot.body_radius_m ({body_m!r} m)")


def _box_inside(inner: Box, outer: Box) -> bool:
    return (outer[0] <= inner[0] and outer[1] <= inner[1] and inner[2] <= outer[2]
            and inner[3] <= outer[3])
