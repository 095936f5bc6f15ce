"""App parameters at scenario load: the app's own specification (firmware_py.params) checks them,
with the same code the firmware runs at start, before any process starts."""
from __future__ import annotations

import dataclasses
import random

from firmware_py import app as fw_app
from firmware_py import params as fw_params
from hostsim.spec import RobotSpec

from .scenario_checks import _Ctx, _fmt, _hint, _str
from .scenario_schema import AppConfig, FormationConfig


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
