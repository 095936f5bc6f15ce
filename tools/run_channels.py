"""The channels of a run as Foxglove sees them: topics, schemas and the messages of each tick.

One ``RunChannels`` is bound to a ``foxglove.Context``; the recording (run.mcap, written at the
end of the run) and the live WebSocket view each own one, so both carry the same channels:

  /scene                foxglove.SceneUpdate      arena walls, obstacles, goals, robots' bodies
                                                   (entities in their own frames; sent once)
  /tf                   foxglove.FrameTransforms  world -> robot<i> (x, y, heading) at every
                                                   snapshot, world -> obstacle<k> / goal<g>
                                                   for the ones that move
  /sensing/rab          foxglove.SceneUpdate      a line from each robot to every neighbour its
                                                   range-and-bearing board sensed (true ids)
  /sensing/rab/readings foxglove.PointCloud       (full) every reading at the sensed position:
                                                   robot, neighbour, range_m, bearing_rad
  /sensing/proximity    foxglove.SceneUpdate      proximity beams that hit something (full:
                                                   every beam)
  /sensing/localisation foxglove.PosesInFrame     the localisation readings, where fitted
  /radio                foxglove.SceneUpdate      deliveries (green) and dropped copies (red)
  /radio/copies         JSON shoal.RadioCopies    the same, as sender/receiver lists + counts
  /motors               JSON shoal.Motors         set-point and encoder velocity of each wheel
  /motors/watchdog      foxglove.Log              a wheel's watchdog expiring
  /faults               foxglove.Log              injected faults switching on and off
  /metrics              JSON shoal.Metrics        the metric series (E_D, energy, lattice ...)
  /telemetry            JSON shoal.Telemetry      the app's telemetry, one array per name
  /can/<channel>        JSON shoal.CanFrame       (CAN runs) every frame, raw and DBC-decoded

Frames: "world" is the arena's frame (x, y in m, z up; robots live at z = 0). Log times are
nanoseconds of simulated time (a run starts at 1970-01-01 00:00:00 in Foxglove's clock).
Per-robot values in the JSON channels are arrays indexed by robot id, so Foxglove's Plot
panel plots e.g. ``/motors.left_velocity_rad_s[3]`` or ``/metrics.formation_error``.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .scene_pb import line_list, scene_update

TOPICS_DEFAULT = ("/scene", "/tf", "/sensing/rab", "/sensing/proximity", "/sensing/localisation",
                  "/radio", "/radio/copies", "/motors", "/motors/watchdog", "/faults", "/metrics",
                  "/telemetry")
TOPICS_FULL = ("/sensing/rab/readings",)

ROBOT_HEIGHT_M = 0.08          # drawn body height (the simulator is planar)
OBSTACLE_HEIGHT_M = 0.3
LINE_M = 0.01                  # drawn line thickness
PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
           (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))     # matplotlib's tab10, as plot.png


def ns(t_s: float) -> int:
    """Simulated seconds -> log time in integer nanoseconds."""
    return int(round(t_s * 1e9))


def _json_schema(title: str, properties: dict[str, Any]) -> dict:
    return {"title": title, "type": "object", "properties": properties}


_NUMS = {"type": "array", "items": {"type": ["number", "null"]}}
_INTS = {"type": "array", "items": {"type": "integer"}}
JSON_SCHEMAS = {
    "/radio/copies": ("shoal.RadioCopies", {
        "t_s": {"type": "number"}, "delivered": {"type": "integer"}, "dropped": {"type": "integer"},
        "delivered_src": _INTS, "delivered_dst": _INTS, "dropped_src": _INTS, "dropped_dst": _INTS,
        "dropped_cause": {"type": "array", "items": {"type": "string"}}}),
    "/motors": ("shoal.Motors", {
        "t_s": {"type": "number"}, "left_setpoint_rad_s": _NUMS, "right_setpoint_rad_s": _NUMS,
        "left_velocity_rad_s": _NUMS, "right_velocity_rad_s": _NUMS,
        "left_axis_error": _INTS, "right_axis_error": _INTS}),
    "/metrics": ("shoal.Metrics", {"t_s": {"type": "number"}}),
    "/telemetry": ("shoal.Telemetry", {"t_s": {"type": "number"}}),
    "/can": ("shoal.CanFrame", {
        "t_s": {"type": "number"}, "tick": {"type": "integer"}, "channel": {"type": "string"},
        "id": {"type": "integer"}, "extended": {"type": "boolean"}, "dlc": {"type": "integer"},
        "data": {"type": "string", "description": "payload bytes as hex"},
        "name": {"type": ["string", "null"], "description": "DBC message name"},
        "signals": {"type": "object", "description": "DBC-decoded signals"}}),
}


def _num_list(a: np.ndarray) -> list:
    """float array -> JSON-safe list (NaN/inf -> None)."""
    a = np.asarray(a, dtype=np.float64)
    out = a.tolist()
    if not np.isfinite(a).all():
        out = [x if math.isfinite(x) else None for x in out]
    return out


@dataclass
class SceneInfo:
    """What the static scene needs to know about a run (from its scenario and simulator)."""
    n: int
    body_radius_m: float
    arena: tuple[float, float, float, float] | None
    obstacles: list[dict]                    # scenario-style tables (circle / polygon)
    moving: np.ndarray                       # (K,) bool
    goals: list[dict]                        # {"position": (x, y), "velocity": (vx, vy)}
    beam_angles_rad: np.ndarray              # proximity ring, relative to the heading
    proximity_range_m: float
    telemetry_names: tuple[str, ...] = ()
    can_channels: tuple[str, ...] = ()
    moving_goals: list[int] = field(default_factory=list)

    @classmethod
    def of(cls, sc, sim, telemetry_names: Sequence[str] = (), can_channels: Sequence[str] = ()) -> "SceneInfo":
        arena = None if sc.world.arena in (None, "none") else tuple(float(v) for v in sc.world.arena)
        obstacles = [ob.to_dict() if hasattr(ob, "to_dict") else dict(ob) for ob in sc.world.obstacles]
        goals = [dict(g) for g in sim.goals]
        return cls(sim.n, sim.spec.body_radius_m, arena, obstacles, np.asarray(sim.world.moving, bool), goals,
                   np.asarray(sim.prox.beam_angles_rad, float), float(sim.prox.range_m), tuple(telemetry_names),
                   tuple(can_channels),
                   [g for g, goal in enumerate(goals) if any(goal.get("velocity", (0.0, 0.0)))])


class RunChannels:
    """The run's channels in one foxglove Context, and the messages that go on them."""

    def __init__(self, context, info: SceneInfo, full: bool = False) -> None:
        import foxglove
        from foxglove import channels as fc
        from foxglove import messages as fm
        self.fm, self.info, self.full = fm, info, full
        self.context = context
        mk = lambda cls, topic: cls(topic, context=context)   # noqa: E731 - one line per channel below
        self.scene = mk(fc.SceneUpdateChannel, "/scene")
        self.tf = mk(fc.FrameTransformsChannel, "/tf")
        # line lists, encoded by tools.scene_pb (bytes on a channel with SceneUpdate's schema)
        lines = lambda topic: foxglove.Channel(topic, schema=fm.SceneUpdate.get_schema(),   # noqa: E731
                                               message_encoding="protobuf", context=context)
        self.rab = lines("/sensing/rab")
        self.rab_readings = mk(fc.PointCloudChannel, "/sensing/rab/readings") if full else None
        self.prox = lines("/sensing/proximity")
        self.loc = mk(fc.PosesInFrameChannel, "/sensing/localisation")
        self.radio = lines("/radio")
        self.watchdog = mk(fc.LogChannel, "/motors/watchdog")
        self.faults = mk(fc.LogChannel, "/faults")
        self.json = {}
        for topic in ("/radio/copies", "/motors", "/metrics", "/telemetry"):
            self.json[topic] = self._json_channel(foxglove, topic, topic)
        for ch in info.can_channels:
            self.json[f"/can/{ch}"] = self._json_channel(foxglove, f"/can/{ch}", "/can")
        self.robot_frames = [f"robot{i}" for i in range(info.n)]
        self._white = fm.Color(r=1.0, g=1.0, b=1.0, a=1.0)
        self._identity = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def _json_channel(self, foxglove, topic: str, kind: str):
        name, props = JSON_SCHEMAS[kind]
        schema = foxglove.Schema(name=name, encoding="jsonschema",
                                 data=json.dumps(_json_schema(name, props), sort_keys=True).encode())
        return foxglove.Channel(topic, schema=schema, message_encoding="json", context=self.context)

    def channels(self) -> list:
        """Every channel object (typed and JSON)."""
        out = [self.scene, self.tf, self.rab, self.prox, self.loc, self.radio, self.watchdog, self.faults,
               *self.json.values()]
        return out + ([self.rab_readings] if self.rab_readings is not None else [])

    def has_sinks(self) -> bool:
        return any(ch.has_sinks() for ch in (self.scene, self.tf, self.rab, self.prox, self.radio, *self.json.values()))

    # ------------------------------------------------------------------ helpers
    def _ts(self, t_ns: int):
        return self.fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)

    def _v3(self, x: float, y: float, z: float = 0.0):
        return self.fm.Vector3(x=float(x), y=float(y), z=float(z))

    def _pose(self, x: float, y: float, z: float = 0.0, yaw: float = 0.0):
        fm = self.fm
        q = self._identity if yaw == 0.0 else fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return fm.Pose(position=self._v3(x, y, z), orientation=q)

    def _color(self, rgb, a: float = 1.0):
        return self.fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def _lines(self, t_ns: int, entity: str, points: np.ndarray, indices, rgba, thickness: float = LINE_M,
               z: float = 0.02) -> bytes:
        """A SceneUpdate (encoded) with one LineList entity in the world frame: points (P, 2),
        index pairs (None: consecutive pairs); no line when there are no segments."""
        has = len(points) and (indices is None or len(indices))
        return scene_update(t_ns, "world", entity, [line_list(points, indices, rgba, thickness, z)] if has else [])

    # ------------------------------------------------------------------ the static scene
    def log_static(self, t_ns: int = 0, sink_id: int | None = None) -> None:
        """Arena walls, obstacles (moving ones in their own frame), goals and robots' bodies."""
        fm, info = self.fm, self.info
        ts = self._ts(t_ns)
        ents = []
        if info.arena is not None:
            x0, y0, x1, y1 = info.arena
            corners = [fm.Point3(x=x, y=y, z=0.0) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
            ents.append(fm.SceneEntity(timestamp=ts, frame_id="world", id="arena", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineLoop, thickness=0.05, points=corners,
                color=fm.Color(r=0.1, g=0.1, b=0.1, a=1.0))]))
        grey = fm.Color(r=0.6, g=0.6, b=0.6, a=0.9)
        for k, ob in enumerate(info.obstacles):
            frame = f"obstacle{k}" if info.moving[k] else "world"
            if ob["type"] == "circle":
                (cx, cy), r = ob["center"], float(ob["radius"])
                prims = {"cylinders": [fm.CylinderPrimitive(pose=self._pose(cx, cy, OBSTACLE_HEIGHT_M / 2),
                                                            size=self._v3(2 * r, 2 * r, OBSTACLE_HEIGHT_M),
                                                            bottom_scale=1.0, top_scale=1.0, color=grey)]}
            else:
                pts = [fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in ob["points"]]
                prims = {"lines": [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=0.04,
                                                    points=pts, color=grey)],
                         "triangles": [self._fan(ob["points"], grey)]}
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=frame, id=f"obstacle/{k}", **prims))
        gold = fm.Color(r=0.85, g=0.65, b=0.13, a=1.0)
        for g, goal in enumerate(info.goals):
            moving = g in info.moving_goals
            x, y = (0.0, 0.0) if moving else goal["position"]
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=f"goal{g}" if moving else "world", id=f"goal/{g}",
                                       spheres=[fm.SpherePrimitive(pose=self._pose(x, y, 0.1),
                                                                   size=self._v3(0.2, 0.2, 0.2), color=gold)]))
        r = info.body_radius_m
        for i in range(info.n):
            rgb = PALETTE[i % len(PALETTE)]
            ents.append(fm.SceneEntity(
                timestamp=ts, frame_id=self.robot_frames[i], id=f"robot/{i}", frame_locked=True,
                cylinders=[fm.CylinderPrimitive(pose=self._pose(0.0, 0.0, ROBOT_HEIGHT_M / 2),
                                                size=self._v3(2 * r, 2 * r, ROBOT_HEIGHT_M),
                                                bottom_scale=1.0, top_scale=1.0, color=self._color(rgb, 0.85))],
                arrows=[fm.ArrowPrimitive(pose=self._pose(0.0, 0.0, ROBOT_HEIGHT_M + 0.01), shaft_length=r,
                                          shaft_diameter=0.03, head_length=0.5 * r, head_diameter=0.08,
                                          color=fm.Color(r=0.1, g=0.1, b=0.1, a=1.0))],
                texts=[fm.TextPrimitive(pose=self._pose(0.0, 0.0, ROBOT_HEIGHT_M + 0.15), billboard=True,
                                        font_size=14.0, scale_invariant=True, color=self._white, text=str(i))]))
        self.scene.log(fm.SceneUpdate(entities=ents), log_time=t_ns, sink_id=sink_id)

    def _fan(self, points, color):
        """A polygon's fill as a triangle fan from its first vertex (exact for convex ones)."""
        fm = self.fm
        p = [fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in points]
        tri = [q for k in range(1, len(p) - 1) for q in (p[0], p[k], p[k + 1])]
        return fm.TriangleListPrimitive(points=tri, color=fm.Color(r=0.75, g=0.75, b=0.75, a=0.6))

    # ------------------------------------------------------------------ per snapshot
    def log_tf(self, t_ns: int, poses: np.ndarray, offsets: np.ndarray | None = None,
               goals: np.ndarray | None = None) -> None:
        """world -> robot<i> for every robot; world -> obstacle<k> (offsets (K, 2) m, moving
        ones) and world -> goal<g> (goals (G, 2) m, moving ones)."""
        fm, info = self.fm, self.info
        ts = self._ts(t_ns)
        tfs = [fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=name,
                                 translation=fm.Vector3(x=x, y=y, z=0.0),
                                 rotation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2)))
               for name, (x, y, th) in zip(self.robot_frames, np.asarray(poses, dtype=np.float64).tolist())]
        if offsets is not None:
            for k in np.flatnonzero(info.moving).tolist():
                tfs.append(fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=f"obstacle{k}",
                                             translation=self._v3(*offsets[k]), rotation=self._identity))
        if goals is not None:
            for g in info.moving_goals:
                tfs.append(fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=f"goal{g}",
                                             translation=self._v3(*goals[g]), rotation=self._identity))
        self.tf.log(fm.FrameTransforms(transforms=tfs), log_time=t_ns)

    def log_metrics(self, t_ns: int, t_s: float, values: dict[str, float]) -> None:
        msg = {"t_s": t_s, **{k: (v if math.isfinite(v) else None) for k, v in values.items()}}
        self.json["/metrics"].log(msg, log_time=t_ns)

    def log_telemetry(self, t_ns: int, t_s: float, tel: np.ndarray) -> None:
        """tel (N, C): one array per telemetry name, indexed by robot."""
        msg = {"t_s": t_s, **{name: _num_list(tel[:, c]) for c, name in enumerate(self.info.telemetry_names)}}
        self.json["/telemetry"].log(msg, log_time=t_ns)

    # ------------------------------------------------------------------ per control tick
    def log_tick(self, s, drops: Sequence[tuple[int, int, str]] = ()) -> None:
        """One tick's sensing, radio and motors. ``s``: a recorder.TickSample; drops: the
        (src, dst, cause) copies sent at this tick and lost."""
        t_ns = ns(s.t_s)
        xy = s.poses[:, :2]
        n = len(xy)
        src = np.repeat(np.arange(n), s.rab_counts)
        pairs = np.column_stack([src, s.rab_ids]).ravel()
        self.rab.log(self._lines(t_ns, "rab", xy, pairs, (0.2, 0.55, 1.0, 0.5)), log_time=t_ns)
        if self.rab_readings is not None:
            self.rab_readings.log(self._rab_cloud(t_ns, s, src), log_time=t_ns)
        self.prox.log(self._proximity(t_ns, s), log_time=t_ns)
        if s.pose is not None:
            fm = self.fm
            poses = [self._pose(x, y, 0.0, th) for x, y, th in s.pose.tolist() if math.isfinite(x)]
            self.loc.log(fm.PosesInFrame(timestamp=self._ts(t_ns), frame_id="world", poses=poses), log_time=t_ns)
        self._log_radio(t_ns, s, xy, drops)
        sp, vel = s.setpoint_rad_s, s.velocity_rad_s
        self.json["/motors"].log({
            "t_s": s.t_s, "left_setpoint_rad_s": sp[:, 0].tolist(), "right_setpoint_rad_s": sp[:, 1].tolist(),
            "left_velocity_rad_s": vel[:, 0].tolist(), "right_velocity_rad_s": vel[:, 1].tolist(),
            "left_axis_error": s.axis_error[:, 0].tolist(), "right_axis_error": s.axis_error[:, 1].tolist()},
            log_time=t_ns)

    def _rab_cloud(self, t_ns: int, s, src: np.ndarray):
        """Every reading as a point where it was sensed (float32 x, y, z=0, range, bearing;
        uint16 robot, neighbour)."""
        fm = self.fm
        th = s.poses[src, 2] + s.rab_bearings_rad
        rec = np.zeros(len(src), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("range_m", "<f4"),
                                         ("bearing_rad", "<f4"), ("robot", "<u2"), ("neighbour", "<u2")])
        rec["x"] = s.poses[src, 0] + s.rab_ranges_m * np.cos(th)
        rec["y"] = s.poses[src, 1] + s.rab_ranges_m * np.sin(th)
        rec["range_m"], rec["bearing_rad"] = s.rab_ranges_m, s.rab_bearings_rad
        rec["robot"], rec["neighbour"] = src, s.rab_ids
        T = fm.PackedElementFieldNumericType
        fields = [fm.PackedElementField(name=name, offset=off, type=T.Float32 if kind == "f" else T.Uint16)
                  for name, (dt, off) in rec.dtype.fields.items() for kind in [dt.kind]]
        return fm.PointCloud(timestamp=self._ts(t_ns), frame_id="world", pose=self._pose(0.0, 0.0),
                             point_stride=rec.dtype.itemsize, fields=fields, data=rec.tobytes())

    def _proximity(self, t_ns: int, s):
        """Rays from each robot's rim to what its beams hit (full: every beam, to its range)."""
        info = self.info
        prox = np.asarray(s.proximity_m, dtype=np.float64)
        n, beams = prox.shape
        rows, cols = (np.nonzero(prox < info.proximity_range_m) if not self.full
                      else np.indices((n, beams)).reshape(2, -1))
        ang = s.poses[rows, 2] + info.beam_angles_rad[cols]
        c, si = np.cos(ang), np.sin(ang)
        r = info.body_radius_m
        start = s.poses[rows, :2] + r * np.column_stack([c, si])
        end = start + prox[rows, cols, None] * np.column_stack([c, si])
        pts = np.empty((2 * len(rows), 2))
        pts[0::2], pts[1::2] = start, end
        return self._lines(t_ns, "proximity", pts, None, (1.0, 0.3, 0.1, 0.9), 0.015)

    def _log_radio(self, t_ns: int, s, xy: np.ndarray, drops) -> None:
        dst = np.repeat(np.arange(len(s.radio_counts)), np.asarray(s.radio_counts, np.int64))
        d_src = [d[0] for d in drops]
        d_dst = [d[1] for d in drops]
        self.json["/radio/copies"].log({
            "t_s": s.t_s, "delivered": int(len(dst)), "dropped": len(drops),
            "delivered_src": list(s.radio_srcs), "delivered_dst": dst.tolist(),
            "dropped_src": d_src, "dropped_dst": d_dst, "dropped_cause": [d[2] for d in drops]}, log_time=t_ns)
        ok = np.column_stack([np.asarray(s.radio_srcs, np.int64), dst]).ravel()
        lost = np.column_stack([np.asarray(d_src, np.int64), np.asarray(d_dst, np.int64)]).ravel()
        lines = [line_list(xy, idx, (*rgb, 0.6), 0.008, 0.05)
                 for idx, rgb in ((ok, (0.1, 0.7, 0.2)), (lost, (0.9, 0.1, 0.1))) if len(idx)]
        self.radio.log(scene_update(t_ns, "world", "radio", lines), log_time=t_ns)

    # ------------------------------------------------------------------ events
    def log_watchdog(self, t_ns: int, robot: int, wheel: int) -> None:
        fm = self.fm
        side = ("left", "right")[wheel]
        self.watchdog.log(fm.Log(timestamp=self._ts(t_ns), level=fm.LogLevel.Warning, name=f"robot{robot}",
                                 message=f"robot {robot} {side} wheel: ERROR_WATCHDOG_TIMER_EXPIRED (axis to idle)"),
                          log_time=t_ns)

    def log_fault(self, event: dict) -> None:
        """One events.jsonl entry ({"t_s", "event", "kind", ...}) as a Log message."""
        fm = self.fm
        t_ns = ns(event["t_s"])
        rest = {k: v for k, v in event.items() if k not in ("t_s", "event", "kind")}
        level = fm.LogLevel.Info if event.get("event") == "end" else fm.LogLevel.Warning
        self.faults.log(fm.Log(timestamp=self._ts(t_ns), level=level, name=str(event.get("kind", "fault")),
                               message=f"{event.get('kind', 'fault')} {event.get('event', '')}: "
                                       + json.dumps(rest, sort_keys=True, default=str)), log_time=t_ns)

    def log_can(self, t_ns: int, frame: dict) -> None:
        self.json[f"/can/{frame['channel']}"].log(frame, log_time=t_ns)
