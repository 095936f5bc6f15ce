"""The scenario schema: frozen dataclasses of one shoal run, with the defaults (tools.scenario
loads a file into them; tools.scenario_validate checks every value)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from bus.impairments import LinkSpec
from hostsim.spec import RobotSpec

from .scenario_toml import dump_toml

Box = tuple[float, float, float, float]   # (xmin, ymin, xmax, ymax) in m


class ScenarioError(Exception):
    """A scenario that cannot be loaded: bad file, unknown key or bad value."""


@dataclass(frozen=True)
class RunConfig:
    """How the run is executed: robot count, duration and clocking."""
    robots: int = 8                 # number of robot processes, 1..1000
    duration_s: float = 60.0        # simulated seconds
    clock: str = "lockstep"         # "lockstep" (deterministic) | "realtime"
    seed: int = 1                   # master seed of every random source
    bus: str = "zenoh"              # "zenoh" | "can" (each robot on its own virtual CAN channel)
    control_hz: float = 10.0        # firmware tick rate
    physics_hz: float = 100.0       # simulator step rate, an integer multiple of control_hz
    deadline_s: float = 2.0         # lockstep: wall-clock wait for a robot before a deadline miss
    join_timeout_s: float = 30.0    # wall-clock wait for all robot processes to join
    realtime_tolerance_s: float = 0.1   # realtime: the most the simulation may lag the wall clock
    restart: str = "no"             # "no" | "on-failure": restart a robot process that dies on its own
    restart_backoff_s: float = 1.0  # on-failure: sim time before the first restart, doubled each time
    restart_limit: int = 3          # on-failure: restarts per robot at most

    @property
    def physics_per_control(self) -> int:
        """Physics steps per control tick."""
        return round(self.physics_hz / self.control_hz)


@dataclass(frozen=True)
class CircleObstacle:
    """A circular obstacle: centre (x, y) in m and radius in m.

    ``type`` is a field (not a ClassVar) so ``dataclasses.asdict`` gives the scenario's table.
    """
    center: tuple[float, float]
    radius: float
    type: str = "circle"
    motion: dict | None = field(default=None, hash=False)   # hostsim.motion table; None = static

    def __post_init__(self) -> None:
        if self.type != "circle":
            raise ValueError(f"CircleObstacle type must be 'circle', got {self.type!r}")
        # normalise so an obstacle built from its own to_dict() compares equal
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "radius", float(self.radius))

    def to_dict(self) -> dict:
        d = {"type": self.type, "center": list(self.center), "radius": self.radius}
        return {**d, "motion": _motion_dict(self.motion)} if self.motion else d


@dataclass(frozen=True)
class PolygonObstacle:
    """A simple polygon obstacle: >= 3 vertices (x, y) in m, either winding, closed implicitly."""
    points: tuple[tuple[float, float], ...]
    type: str = "polygon"
    motion: dict | None = field(default=None, hash=False)   # hostsim.motion table; None = static

    def __post_init__(self) -> None:
        if self.type != "polygon":
            raise ValueError(f"PolygonObstacle type must be 'polygon', got {self.type!r}")
        object.__setattr__(self, "points", tuple(tuple(float(c) for c in p) for p in self.points))

    def to_dict(self) -> dict:
        d = {"type": self.type, "points": [list(p) for p in self.points]}
        return {**d, "motion": _motion_dict(self.motion)} if self.motion else d


Obstacle = CircleObstacle | PolygonObstacle


def _motion_dict(motion: dict) -> dict:
    return {k: [list(p) for p in v] if k == "points" else (list(v) if isinstance(v, tuple) else v)
            for k, v in motion.items()}


@dataclass(frozen=True)
class WorldConfig:
    """Static world: arena walls (None for none) and obstacles; goal beacons (``goals``: tables
    with ``position = [x, y]`` and optional ``velocity = [vx, vy]``, m and m/s), sensed within
    ``sensors.goal.range_m``."""
    arena: Box | None = (-6.0, -6.0, 6.0, 6.0)
    obstacles: tuple[Obstacle, ...] = ()
    goals: tuple = ()
    finish_x_m: float | None = None   # a finish line x = this: metrics finish_time_s / finish_count


@dataclass(frozen=True)
class StartConfig:
    """Initial poses: random in ``area``, given ``poses``, on a circle or on a grid in ``area``."""
    mode: str = "random"                          # "random" | "poses" | "circle" | "grid"
    area: Box = (-2.0, -2.0, 2.0, 2.0)            # random/grid region
    min_separation_m: float = 0.6                 # random: minimum centre distance
    radius_m: float = 2.0                         # circle radius
    poses: tuple[tuple[float, float, float], ...] = ()   # poses: (x m, y m, theta rad) per robot


@dataclass(frozen=True)
class RabConfig:
    """Range-and-bearing sensor."""
    range_m: float = 10.0
    range_noise_m: float = 0.0        # standard deviation
    bearing_noise_rad: float = 0.0    # standard deviation
    occlusion: bool = False           # whether bodies and obstacles block the line of sight
    latency_s: float = 0.0            # readings reach the firmware this old (rounded to control ticks)
    anonymous: bool = False           # ids stripped (0xFFFF on the wire, -1 in the firmware)


@dataclass(frozen=True)
class ProximityConfig:
    """Ring of proximity beams, beam k at 2*pi*k/beams from ahead."""
    beams: int = 8
    range_m: float = 0.5


@dataclass(frozen=True)
class GoalSensorConfig:
    """Goal-beacon receiver: range and bearing to each goal within ``range_m`` (the sensing boundary)."""
    range_m: float = 5.0


@dataclass(frozen=True)
class PoseConfig:
    """Localisation sensor (motion capture, AMCL): the world pose, with Gaussian noise."""
    enabled: bool = False
    position_noise_m: float = 0.0
    heading_noise_rad: float = 0.0


@dataclass(frozen=True)
class SensorsConfig:
    rab: RabConfig = field(default_factory=RabConfig)
    proximity: ProximityConfig = field(default_factory=ProximityConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    goal: GoalSensorConfig = field(default_factory=GoalSensorConfig)


@dataclass(frozen=True)
class RadioConfig:
    """The radio between robots. Beyond ``range_m`` nothing is heard; inside it, optionally a
    log-distance path-loss model (``path_loss``: PL(d) = ref_loss_db + 10 n log10(d / ref_distance_m)
    + N(0, shadowing_db); lost when tx_power_dbm - PL < sensitivity_dbm) and line-of-sight
    blocking by obstacles."""
    range_m: float = 20.0
    line_of_sight: bool = False
    path_loss: bool = False
    path_loss_exponent: float = 2.5
    ref_distance_m: float = 1.0
    ref_loss_db: float = 40.0
    tx_power_dbm: float = 0.0
    sensitivity_dbm: float = -80.0
    shadowing_db: float = 0.0


@dataclass(frozen=True)
class CanConfig:
    """The virtual CAN channels (run.bus = "can"): one per robot, emulated at their bitrate."""
    bitrate: int = 500_000          # bit/s
    stuffing: str = "worst"         # "worst" (worst-case bit stuffing) | "none" | "exact"
    tx_queue_len: int = 64          # frames a node may have pending; past it frames are dropped
    interface: str = "shoal"        # the robots' python-can interface to the hub: "shoal" (binary,
                                    # batched) | "socketcand" (python-can's stock text client)


@dataclass(frozen=True)
class FaultsConfig:
    """Injected impairments. ``radio``: the link impairments of the radio between robots, a
    ``bus.impairments.LinkSpec`` (netem's vocabulary: delay_ms, jitter_ms, jitter_dist, loss,
    ge_p, ge_r, ge_loss_bad, ge_loss_good, duplicate, reorder), in sim time under lockstep."""
    radio: LinkSpec = field(default_factory=LinkSpec)
    motor: LinkSpec = field(default_factory=LinkSpec)     # firmware -> motor controller frames
    sensor: LinkSpec = field(default_factory=LinkSpec)    # encoder and sensor-board frames -> firmware
    events: tuple = ()                                    # scheduled faults (dicts), see hostsim/faults.py
    radio_robots: tuple = ()                              # ((robot ids), LinkSpec): links from/to them


@dataclass(frozen=True)
class AppConfig:
    """The firmware app and its parameters: the app's DEFAULTS updated with the scenario's.

    ``params`` is a plain dict (it must pickle and it is what ``App`` takes); treat it as read-only.
    """
    name: str = "rf-polygon"
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FormationConfig:
    """Desired formation the metrics measure against: the seed 000 polygon over robot ids, given
    ``points`` (robot i's place in the formation frame; ``edges`` as [i, j] pairs, default all
    pairs), a seed 004 lattice, or none. ``leader`` (a robot id, -1 for none) adds the
    orientation error E_O of the followers against it."""
    shape: str = "polygon"      # "polygon" | "points" | "lattice" (seed 004: spacing edge_m) | "none"
    edge_m: float = 1.0         # polygon side / lattice spacing / the normalising length of "points"
    points: tuple = ()
    edges: tuple = ()
    leader: int = -1
    offset_m: float = 0.0       # measure the point this far ahead of each robot's centre (seed 002's off-axis point)


@dataclass(frozen=True)
class Scenario:
    """One validated scenario. ``source`` is the file path or "builtin:NAME" (not compared)."""
    name: str
    description: str = ""
    run: RunConfig = field(default_factory=RunConfig)
    robot: RobotSpec = field(default_factory=RobotSpec)
    world: WorldConfig = field(default_factory=WorldConfig)
    start: StartConfig = field(default_factory=StartConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    radio: RadioConfig = field(default_factory=RadioConfig)
    app: AppConfig = field(default_factory=AppConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    can: CanConfig = field(default_factory=CanConfig)
    source: str = field(default="<dict>", compare=False)

    def to_dict(self) -> dict:
        """The scenario as plain TOML-able types (every key, defaults included)."""
        return {
            "name": self.name,
            "description": self.description,
            "run": dataclasses.asdict(self.run),
            "robot": {k: getattr(self.robot, k) for k in RobotSpec.field_names()},
            "world": {"arena": "none" if self.world.arena is None else list(self.world.arena),
                      "obstacles": [o.to_dict() for o in self.world.obstacles],
                      "goals": [dict(g) for g in self.world.goals],
                      **({"finish_x_m": self.world.finish_x_m} if self.world.finish_x_m is not None else {})},
            "start": {"mode": self.start.mode, "area": list(self.start.area),
                      "min_separation_m": self.start.min_separation_m,
                      "radius_m": self.start.radius_m,
                      "poses": [list(p) for p in self.start.poses]},
            "sensors": {"rab": dataclasses.asdict(self.sensors.rab),
                        "proximity": dataclasses.asdict(self.sensors.proximity),
                        "pose": dataclasses.asdict(self.sensors.pose),
                        "goal": dataclasses.asdict(self.sensors.goal)},
            "radio": dataclasses.asdict(self.radio),
            "app": {"name": self.app.name, "params": dict(self.app.params)},
            "formation": {**dataclasses.asdict(self.formation),
                          "points": [list(p) for p in self.formation.points],
                          "edges": [list(e) for e in self.formation.edges]},
            "faults": {"radio": dataclasses.asdict(self.faults.radio),
                       "motor": dataclasses.asdict(self.faults.motor),
                       "sensor": dataclasses.asdict(self.faults.sensor),
                       "events": [dict(e) for e in self.faults.events],
                       "radio_robots": [{"robots": list(r), **dataclasses.asdict(spec)}
                                        for r, spec in self.faults.radio_robots]},
            "can": dataclasses.asdict(self.can),
        }

    def to_toml(self) -> str:
        return dump_toml(self.to_dict())
