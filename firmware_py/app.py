"""The contract between the firmware runtime and a control app.

An app is pure computation: ``step(observation) -> Command`` does no I/O, never sleeps and never
reads a clock. The runtime owns the loop, the drivers and the bus (ARGoS' ControlStep, Robotarium's
observe-then-act order). Standard library only: this runs on the robot.
"""
from __future__ import annotations

import operator
import random
from dataclasses import dataclass, field

from .control.angles import reverse_gear, wrap_angle  # noqa: F401  (part of the app contract)
from .params import ParamSpec, robot_defaults


@dataclass(slots=True)
class Neighbour:
    """One range-and-bearing reading: a robot the sensor sees this tick."""
    id: int               # robot id as the sensor board reports it (-1 in anonymous mode)
    range_m: float        # centre-to-centre distance
    bearing_rad: float    # in this robot's frame: 0 ahead, +pi/2 to the left, in (-pi, pi]


@dataclass(slots=True)
class Geometry:
    """What the firmware knows of its own body (its configuration, as flashed on the robot)."""
    wheel_radius_m: float = 0.06
    axle_m: float = 0.28
    body_radius_m: float = 0.18
    max_wheel_speed_rad_s: float = 12.5
    encoder_cpr: int = 2048
    motor_time_constant_s: float = 0.05     # the wheel motors' first-order lag
    max_wheel_accel_rad_s2: float = 25.0    # their acceleration limit at the wheel

    @property
    def max_speed_mps(self) -> float:
        return self.max_wheel_speed_rad_s * self.wheel_radius_m

    @property
    def max_accel_mps2(self) -> float:
        """The fastest a wheel's rim can speed up or brake, m/s^2."""
        return self.max_wheel_accel_rad_s2 * self.wheel_radius_m


@dataclass(slots=True)
class Observation:
    """Everything the robot senses in one tick, decoded by its drivers. The runtime reuses these
    objects (a preallocated pool): an app must copy what it wants to keep past ``step``."""
    tick: int = 0
    t_s: float = 0.0                                   # the robot's clock
    dt_s: float = 0.1                                  # control period
    neighbours: list[Neighbour] = field(default_factory=list)
    proximity_m: list[float] = field(default_factory=list)  # K beams, beam k at 2*pi*k/K (CCW from ahead)
    proximity_max_m: float = 0.0                       # a beam that hits nothing reads this
    wheel_pos_rad: tuple[float, float] = (0.0, 0.0)    # (left, right) from encoder counts
    wheel_vel_rad_s: tuple[float, float] = (0.0, 0.0)  # (left, right) from count differences
    radio: list[tuple[int, bytes]] = field(default_factory=list)  # (source id, payload) received
    pose: tuple[float, float, float] | None = None     # localisation sensor (x m, y m, theta rad), if fitted
    goals: list[tuple[float, float]] = field(default_factory=list)  # goal beacons in range: (range m, bearing rad)


@dataclass(slots=True)
class Command:
    """What the app asks for: a body twist (the runtime turns it into wheel set-points,
    saturating wheel speeds while keeping the curvature) and an optional radio broadcast."""
    v_mps: float = 0.0
    omega_rad_s: float = 0.0
    radio: bytes | None = None


def radio_items(radio, n_robots: int, robot_id: int):
    """The well-formed radio deliveries from other robots: ``(source id, payload bytes)`` with a
    source in 0..n_robots-1; anything else (a bad tuple, id or payload type) is skipped."""
    for item in radio:
        try:
            src, payload = item
            src = operator.index(src)
        except (TypeError, ValueError):
            continue
        if 0 <= src < n_robots and src != robot_id and isinstance(payload, (bytes, bytearray)):
            yield src, payload


class App:
    """Base class of a firmware app. Subclasses set ``name`` and implement ``step``. An app may
    publish values for the experimenter (its estimates, its internal state) by naming them in
    ``TELEMETRY`` and returning them, in that order, from ``telemetry()`` (called after each step;
    NaN for "no value"). ``ROBOT_PARAMS`` maps parameters that describe the robot itself (its
    motors) to the Geometry attribute they default to when the scenario does not set them.
    ``PARAMS`` is the app's parameter specification (firmware_py.params): the app checks its
    parameters with it when constructed, and the scenario loader checks a scenario's with the
    same code (``validate_params``) before any process starts."""
    name = ""
    TELEMETRY: tuple[str, ...] = ()
    ROBOT_PARAMS: dict[str, str] = {}
    PARAMS: ParamSpec | None = None

    @classmethod
    def param_spec(cls) -> ParamSpec:
        """The app's PARAMS, or a specification of its DEFAULTS table (types only)."""
        if cls.PARAMS is None:
            cls.PARAMS = ParamSpec(cls.name, dict(getattr(cls, "DEFAULTS", {}) or {}))
        return cls.PARAMS

    @classmethod
    def check_params(cls, p: dict, n_robots: int) -> None:
        """Rules between merged parameters ``p`` and with the robot count (robot ids, one entry
        per robot); raise params.ParamError. None by default."""

    @classmethod
    def validate_params(cls, params: dict, n_robots: int) -> dict:
        """The app's defaults overlaid with ``params``, every value and rule checked (raises
        params.ParamError, a ValueError): what the app does at construction, and what the
        scenario loader does at load."""
        p = cls.param_spec().merge(params)
        cls.check_params(p, n_robots)
        return p

    def telemetry(self) -> tuple[float, ...]:
        return ()

    def __init__(self, robot_id: int, n_robots: int, params: dict, geometry: Geometry,
                 rng: random.Random) -> None:
        self.robot_id = robot_id
        self.n_robots = n_robots
        self.params = params
        self.geometry = geometry
        self.rng = rng

    def configure(self, params: dict) -> dict:
        """The app's parameters, merged and checked (``validate_params``), those of ROBOT_PARAMS
        defaulting to the robot's Geometry, kept as ``self.cfg``; a robot id outside 0..n-1 is
        refused. What every app's constructor starts with."""
        n = self.n_robots
        p = robot_defaults(self.validate_params(params, n), params, self.geometry, self.ROBOT_PARAMS)
        if n < 1 or not 0 <= self.robot_id < n:
            raise ValueError(f"{self.name}: robot id {self.robot_id} outside 0..{n - 1}")
        self.cfg = p
        return p

    def wheel_limits(self, v_max_frac: float) -> None:
        """The drive constants the control step reads as attributes: body radius ``_body``, wheel
        radius ``_r_w``, half the axle ``_half_axle``, the wheel speed cap ``_w_wheel`` and the
        speed the app allows itself, ``_v_max`` = v_max_frac of the robot's top speed."""
        g = self.geometry
        self._body = g.body_radius_m
        self._r_w = g.wheel_radius_m
        self._half_axle = 0.5 * g.axle_m
        self._w_wheel = g.max_wheel_speed_rad_s
        self._v_max = float(v_max_frac) * g.max_speed_mps

    def step(self, obs: Observation) -> Command:  # pragma: no cover - abstract
        raise NotImplementedError


APPS: dict[str, type[App]] = {}


def register(cls: type[App]) -> type[App]:
    """Class decorator: add an app to the registry, failing loudly on a duplicate name."""
    if not cls.name:
        raise ValueError(f"{cls.__qualname__} has no name")
    if cls.name in APPS and APPS[cls.name] is not cls:
        raise ValueError(f"duplicate app name {cls.name!r}: {APPS[cls.name].__qualname__} and {cls.__qualname__}")
    APPS[cls.name] = cls
    return cls


def get_app(name: str) -> type[App]:
    """The app class called ``name``: a registered one, or a built-in one, imported now (only
    that one: a robot process imports the app it runs and no other)."""
    from . import apps
    if name not in APPS and not apps.load(name):
        apps.load_all()
    try:
        return APPS[name]
    except KeyError:
        raise KeyError(f"unknown app {name!r}; known apps: {', '.join(sorted(APPS))}") from None
