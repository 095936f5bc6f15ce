"""Scenarios: the TOML schema of one shoal run, loaded and validated once into frozen dataclasses.

A scenario is a TOML file or the name of a built-in one (``tools/scenarios/NAME.toml``).

Config precedence, highest first (each layer replaces single keys, not whole tables):

  1. the CLI's own flags (``cli`` mapping of dotted keys, e.g. ``{"run.robots": 12}``;
     None values mean "flag not given" and are skipped),
  2. ``--set key=value`` overrides, in order (a later ``--set`` of the same key wins),
  3. the scenario file,
  4. the defaults written in the dataclasses below.

The layers are merged into one raw table, which is then validated exactly once: unknown keys at
every depth are errors with a "did you mean" hint, values are type- and range-checked, and the
cross-key rules (physics rate a multiple of the control rate, start poses that fit) are checked.
Every message names the file and the dotted key, plus the override that set it, if any.

Units are in the key names (``_m``, ``_s``, ``_hz``, ``_rad``); positions are in the world frame.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import random
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from firmware_py import app as fw_app
from firmware_py import params as fw_params
from bus.impairments import LinkSpec
from hostsim.motion import make_motion
from hostsim.spec import RobotSpec

__all__ = [
    "AppConfig", "CircleObstacle", "FormationConfig", "PolygonObstacle", "ProximityConfig",
    "RabConfig", "RadioConfig", "RunConfig", "Scenario", "ScenarioError", "SensorsConfig",
    "StartConfig", "WorldConfig", "builtin_scenarios", "dump_toml", "load_scenario",
    "parse_set", "validate_scenario",
]

BUILTIN_DIR = Path(__file__).with_name("scenarios")
Box = tuple[float, float, float, float]   # (xmin, ymin, xmax, ymax) in m


class ScenarioError(Exception):
    """A scenario that cannot be loaded: bad file, unknown key or bad value."""


# --------------------------------------------------------------------------- dataclasses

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


# --------------------------------------------------------------------------- loading

def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios (stems of ``tools/scenarios/*.toml``), sorted."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def load_scenario(name_or_path: str, overrides: Sequence[str] = (),
                  cli: Mapping[str, object] | None = None) -> Scenario:
    """Load a scenario file or built-in name, apply ``--set`` overrides then CLI flags, validate.

    ``overrides`` are "dotted.key=value" strings, the value parsed as a TOML value (falling back
    to a plain string); ``cli`` maps dotted keys to already-typed values (None = not given).
    Raises ScenarioError.
    """
    path, label, source = _resolve(name_or_path)
    raw = _read_toml(path, label)
    origins: dict[str, str] = {}
    layers = [(*parse_set(text), f"--set {text}") for text in overrides]
    layers += [(k, v, f"command line {k}={v!r}") for k, v in (cli or {}).items() if v is not None]
    for key, value, origin in layers:
        _set_dotted(raw, key, value, label, origin)
        origins.pop(key, None)   # keep origins in order of application: later beats earlier
        origins[key] = origin
    return validate_scenario(raw, label=label, source=source, default_name=path.stem,
                             origins=origins)


def parse_set(text: str) -> tuple[str, object]:
    """Split "a.b=value" into ("a.b", value), value as TOML, else the stripped string."""
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise ScenarioError(f"--set {text!r}: expected key=value, e.g. run.robots=12")
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value   # a bare word such as realtime


def _resolve(name_or_path: str) -> tuple[Path, str, str]:
    """(path, label for messages, Scenario.source) of a scenario file or built-in name."""
    path = Path(name_or_path)
    if path.is_file():
        return path, str(path), str(path)
    builtins = builtin_scenarios()
    if name_or_path in builtins:
        p = BUILTIN_DIR / f"{name_or_path}.toml"
        return p, p.name, f"builtin:{name_or_path}"
    if path.suffix == ".toml" or "/" in name_or_path or "\\" in name_or_path:
        raise ScenarioError(f"scenario file not found: {name_or_path}")
    raise ScenarioError(f"unknown scenario {name_or_path!r}; built-in scenarios: "
                        f"{', '.join(builtins) or '(none)'}{_hint(name_or_path, builtins)}")


def _read_toml(path: Path, label: str) -> dict:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{label}: invalid TOML: {e}") from None
    except UnicodeDecodeError as e:                 # TOML is UTF-8 text
        raise ScenarioError(f"{label}: invalid TOML: not UTF-8 text (byte {e.start}: "
                            f"{e.object[e.start:e.start + 1]!r})") from None
    except OSError as e:
        raise ScenarioError(f"{label}: cannot read: {e.strerror or e}") from None


def _set_dotted(raw: dict, key: str, value: object, label: str, origin: str) -> None:
    """Set raw[a][b][c] = value for key "a.b.c", creating missing tables."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise ScenarioError(f"{label} ({origin}): bad key {key!r}")
    table = raw
    for i, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(f"{label} ({origin}): cannot set {key!r}: "
                                f"{'.'.join(parts[:i + 1])!r} is not a table")
        table = nxt
    table[parts[-1]] = value


def _hint(word: str, allowed: Sequence[str], prefix: str = "") -> str:
    """" — did you mean 'x'?" for the closest allowed word, or "" if none is close."""
    m = difflib.get_close_matches(word, list(allowed), n=1)
    return f" — did you mean '{prefix}{m[0]}'?" if m else ""


# --------------------------------------------------------------------------- validation

class _Bad(Exception):
    """A value is not what its key expects; args[0] says what it expects."""


Check = Callable[[object], object]   # returns the normalised value or raises _Bad


def _fmt(v: object) -> str:
    """A value as the user wrote it (TOML-ish): 'fast', true, 3.5."""
    return ("true" if v else "false") if isinstance(v, bool) else repr(v)


def _is_num(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _int(lo: int | None = None, hi: int | None = None) -> Check:
    exp = ("an integer" + (f" in {lo}..{hi}" if hi is not None else "")
           + (f" >= {lo}" if lo is not None and hi is None else ""))

    def check(v: object) -> int:
        # bools are ints in Python but not in a scenario
        if not isinstance(v, int) or isinstance(v, bool) or (lo is not None and v < lo) or (
                hi is not None and v > hi):
            raise _Bad(exp)
        return v
    return check


def _float(gt: float | None = None, ge: float | None = None) -> Check:
    exp = "a finite number" + (f" > {gt}" if gt is not None else "") + (
        f" >= {ge}" if ge is not None else "")

    def check(v: object) -> float:
        # ints are accepted where floats are expected; bools are not numbers
        if not _is_num(v) or not math.isfinite(v) or (gt is not None and not v > gt) or (
                ge is not None and not v >= ge):
            raise _Bad(exp)
        return float(v)
    return check


def _choice(*options: str) -> Check:
    exp = "one of " + ", ".join(f"'{o}'" for o in options)

    def check(v: object) -> str:
        if not isinstance(v, str) or v not in options:
            raise _Bad(exp)
        return v
    return check


def _str(v: object) -> str:
    if not isinstance(v, str):
        raise _Bad("a string")
    return v


def _bool(v: object) -> bool:
    if not isinstance(v, bool):
        raise _Bad("true or false")
    return v


def _vec(n: int, what: str) -> Check:
    def check(v: object) -> tuple[float, ...]:
        # tuples too: CLI flags pass already-typed values
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(
                _is_num(x) and math.isfinite(x) for x in v):
            raise _Bad(what)
        return tuple(float(x) for x in v)
    return check


def _box(v: object) -> Box:
    what = "[xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax"
    b = _vec(4, what)(v)
    if not (b[0] < b[2] and b[1] < b[3]):
        raise _Bad(what)
    return b  # type: ignore[return-value]


def _arena(v: object) -> Box | None:
    if v == "none":
        return None
    try:
        return _box(v)
    except _Bad as e:
        raise _Bad(f'{e.args[0]}, or "none"') from None


def _list(v: object) -> list:
    if not isinstance(v, (list, tuple)):
        raise _Bad("an array")
    return list(v)


@dataclass
class _Ctx:
    """Where values come from, for messages: the file label and the overrides that set keys."""
    label: str
    origins: Mapping[str, str]

    def error(self, path: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.where(path)}: {msg}")

    def where(self, path: str) -> str:
        key = self._override(path)
        return f"{self.label} ({self.origins[key]})" if key else self.label

    def rank(self, path: str, present: bool) -> int:
        """Precedence of the layer that set ``path``: 0 default, 1 file, 2+ overrides in order."""
        if not present:
            return 0
        key = self._override(path)
        return 1 if key is None else 2 + list(self.origins).index(key)

    def _override(self, path: str) -> str | None:
        """The override key that set ``path``: the longest prefix of it that was overridden."""
        parts = re.sub(r"\[\d+\]", "", path).split(".")
        for k in range(len(parts), 0, -1):
            key = ".".join(parts[:k])
            if key in self.origins:
                return key
        return None

    def value(self, path: str, v: object, check: Check) -> Any:
        try:
            return check(v)
        except _Bad as e:
            raise self.error(path, f"{path} must be {e.args[0]}, got {_fmt(v)}") from None

    def keys(self, table: Mapping, allowed: Sequence[str], prefix: str) -> None:
        """Fail on the first key of ``table`` not in ``allowed`` (prefix: "run." etc.)."""
        for k in table:
            if k not in allowed:
                hint = _hint(k, allowed, prefix) or f" (allowed: {', '.join(allowed) or 'none'})"
                raise self.error(prefix + k, f"unknown key '{prefix}{k}'{hint}")

    def table(self, parent: Mapping, key: str, prefix: str = "") -> dict:
        v = parent.get(key, {})
        if not isinstance(v, dict):
            raise self.error(prefix + key, f"{prefix}{key} must be a table, got {_fmt(v)}")
        return v

    def section(self, raw: Mapping, cls: type, checks: Mapping[str, Check], prefix: str) -> dict:
        """Key-check ``raw`` against ``cls``'s fields and check each given value."""
        names = [f.name for f in dataclasses.fields(cls)]
        self.keys(raw, names, prefix)
        return {k: self.value(prefix + k, v, checks[k]) for k, v in raw.items()}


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


def geometry_of(spec: RobotSpec) -> fw_app.Geometry:
    """What the firmware is configured with of its own body: the robot's spec, less the
    simulator-only parts."""
    return fw_app.Geometry(wheel_radius_m=spec.wheel_radius_m, axle_m=spec.axle_m,
                           body_radius_m=spec.body_radius_m,
                           max_wheel_speed_rad_s=spec.max_wheel_speed_rad_s,
                           encoder_cpr=spec.encoder_cpr,
                           motor_time_constant_s=spec.motor_time_constant_s,
                           max_wheel_accel_rad_s2=spec.max_wheel_accel_rad_s2)


def _app(ctx: _Ctx, raw: dict, formation: FormationConfig, formation_edge_given: bool,
         robot: RobotSpec, n_robots: int) -> tuple[AppConfig, FormationConfig]:
    """App name and params (DEFAULTS updated with the given ones), and the shared edge length.
    Parameters that describe the robot (the app's ROBOT_PARAMS), when not given, come from
    [robot] instead of DEFAULTS, so the resolved scenario shows what the firmware will use.

    An app parameter ``edge_m`` and ``formation.edge_m`` are one quantity (the metrics measure
    the shape the app was asked for): the one set by the higher-precedence layer is used for
    both; different values from the same layer are an error.
    """
    ctx.keys(raw, ["name", "params"], "app.")
    name = ctx.value("app.name", raw.get("name", AppConfig.name), _str)
    cls = _app_class(ctx, name)
    spec = (cls.param_spec() if hasattr(cls, "param_spec")        # the firmware's own checks
            else fw_params.ParamSpec(name, dict(getattr(cls, "DEFAULTS", {}) or {})))
    defaults = spec.defaults()
    edge_key = getattr(cls, "FORMATION_EDGE_PARAM", "edge_m")   # the app's name for formation.edge_m
    given = ctx.table(raw, "params", "app.")
    if given and not defaults:
        raise ctx.error("app.params", f"app '{name}' takes no parameters, got "
                                      f"{', '.join(given)}")
    ctx.keys(given, list(defaults), "app.params.")
    params = dict(defaults)
    geometry = geometry_of(robot)
    for k, attr in getattr(cls, "ROBOT_PARAMS", {}).items():
        if k in params:
            params[k] = getattr(geometry, attr)
    for k, v in given.items():
        try:
            params[k] = spec.check(k, v)
        except fw_params.ParamError as e:
            raise ctx.error(f"app.params.{k}", f"app.params.{k} must be {e.expected}, got {_fmt(v)}"
                                               f"{f' — did you mean {e.hint!r}?' if e.hint else ''}") from None
    if edge_key in defaults and formation.shape != "none":
        r_app = ctx.rank(f"app.params.{edge_key}", edge_key in given)
        r_formation = ctx.rank("formation.edge_m", formation_edge_given)
        if r_app == r_formation > 0 and params[edge_key] != formation.edge_m:
            raise ctx.error(f"app.params.{edge_key}",
                            f"app.params.{edge_key} ({params[edge_key]!r}) and formation.edge_m "
                            f"({formation.edge_m!r}) must agree; set only one of them")
        if r_app > r_formation:
            formation = dataclasses.replace(formation, edge_m=float(params[edge_key]))
        else:
            params[edge_key] = formation.edge_m
    _check_app(ctx, cls, name, params, n_robots, geometry)
    return AppConfig(name=name, params=params), formation


def _check_app(ctx: _Ctx, cls: type, name: str, params: dict, n: int, geometry: fw_app.Geometry) -> None:
    """The rules between the app's parameters and with the robot count (the app's own
    ``check_params``), then robot 0's app built as its firmware will build it: what would make
    every robot process fail at start fails here, before any process starts."""
    if not (isinstance(cls, type) and issubclass(cls, fw_app.App)):
        return
    try:
        cls.check_params(params, n)
    except fw_params.ParamError as e:
        allowed = f" (expected {e.expected})" if e.expected else ""
        raise ctx.error(f"app.params.{e.key}", f"app.params.{e.key}: {e.message}{allowed}") from None
    try:
        cls(0, n, dict(params), geometry, random.Random(0))
    except fw_params.ParamError as e:
        raise ctx.error(f"app.params.{e.key}", f"app.params.{e.key}: {e.message}") from None
    except (ValueError, TypeError, KeyError, IndexError, ArithmeticError) as e:
        raise ctx.error("app.params", f"app.params: app '{name}' rejects these parameters "
                                      f"for {n} robots: {e}") from None


def _app_class(ctx: _Ctx, name: str) -> type:
    try:
        return fw_app.get_app(name)
    except KeyError:
        known = sorted(fw_app.APPS)
        raise ctx.error("app.name", f"app.name: unknown app '{name}'; known apps: "
                                    f"{', '.join(known) or '(none)'}"
                                    f"{_hint(name, known)}") from None


# --------------------------------------------------------------------------- TOML writer

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
            "\r": "\\r"}


def dump_toml(d: Mapping[str, object]) -> str:
    """TOML text of a table of str/int/float/bool, arrays and nested tables (what to_dict makes).

    Floats are written with repr, so ``tomllib.loads`` gives back the same float; a table's
    plain keys come before its sub-tables, as TOML requires. Arrays of tables are written as
    arrays of inline tables (one per line). None has no TOML form and raises TypeError.
    """
    lines: list[str] = []
    _dump_table(d, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _dump_table(d: Mapping[str, object], path: tuple[str, ...], lines: list[str]) -> None:
    subtables = [(k, v) for k, v in d.items() if isinstance(v, Mapping)]
    if path:
        lines.append("")
        lines.append("[" + ".".join(_key(p) for p in path) + "]")
    for k, v in d.items():
        if not isinstance(v, Mapping):
            lines.append(f"{_key(k)} = {_value(v, multiline=True)}")
    for k, v in subtables:
        _dump_table(v, path + (k,), lines)  # type: ignore[arg-type]


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:   # other control characters must be escaped
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: object, multiline: bool = False) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)   # shortest repr round-trips exactly; inf/nan are TOML too
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        items = [_value(x) for x in v]
        if multiline and any(isinstance(x, Mapping) for x in v):
            return "[\n" + "".join(f"    {i},\n" for i in items) + "]"
        return "[" + ", ".join(items) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}: {v!r}")
