"""App parameters: each app's specification (name, type, range or allowed values, default, doc),
checked once, by the app when it is constructed and by the scenario loader (tools/scenario.py)
before any process starts: one piece of code decides what a valid parameter is.

An app declares ``PARAMS = ParamSpec(name, DEFAULTS, choices=..., ranges=..., shapes=...)``:
the type of a parameter is its default's (bool, int, float, str, or a list of numbers); a
string parameter takes one of ``choices[key]`` (any string without); a number lies in
``ranges[key]`` (a ``Range``; without one, a parameter whose unit, read off its name, is a
length, a duration, a speed, a rate or an acceleration must be >= 0); a list parameter has
``shapes[key]`` (``SHAPES``). Checks that
need the robot count (robot ids, one entry per robot) are the app's ``check_params``.
A bad value raises ``ParamError`` (a ValueError) naming the key, the allowed values and, for a
misspelt key or choice, the closest one. Standard library only: this runs on the robot.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass


class ParamError(ValueError):
    """A parameter that is unknown or out of its specification. ``key`` is the parameter,
    ``expected`` what it takes (e.g. "one of 'vector', 'angle_sum'"), ``hint`` the closest
    allowed name or choice ("" if none is close)."""

    def __init__(self, app: str, key: str, message: str, expected: str = "", hint: str = "") -> None:
        super().__init__(f"{app}: {message}" + (f"; did you mean {hint!r}?" if hint else ""))
        self.app, self.key, self.message, self.expected, self.hint = app, key, message, expected, hint


@dataclass(frozen=True, slots=True)
class Range:
    """A closed or half-open interval of numbers; None for no bound."""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def text(self) -> str:
        if self.lo is not None and self.hi is not None:
            return (f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                    f"{')' if self.hi_open else ']'}")
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return ""


ANY = Range()
POSITIVE = Range(0.0, lo_open=True)
NON_NEGATIVE = Range(0.0)
UNIT = Range(0.0, 1.0)


def between(lo: float, hi: float) -> Range:
    return Range(lo, hi)


def at_least(lo: float) -> Range:
    return Range(lo)


# Units (name endings) of quantities that are never negative: lengths, durations, speeds,
# rates, accelerations. A parameter with another unit (or none: gains, fractions) has no bound
# unless the app gives it one.
_NON_NEGATIVE_UNITS = ("_m", "_s", "_per_s", "_mps", "_mps2", "_rad_s", "_rad_s2")

# List shapes: what the elements of a list parameter are (the app checks counts against n).
SHAPES = {
    "numbers": "an array of numbers (nested arrays allowed)",
    "xy": "[] or [x, y]",
    "points": "an array of [x, y] points",
    "ids": "an array of integer robot ids",
    "pairs": "an array of [i, j] robot id pairs",
    "ints": "an array of integers",
}


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _integer(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _numeric_tree(x) -> bool:
    """A number, or a list of such trees."""
    return _number(x) or (isinstance(x, (list, tuple)) and all(_numeric_tree(v) for v in x))


def _copy_tree(x):
    return [_copy_tree(v) for v in x] if isinstance(x, (list, tuple)) else x


def _is_list(x) -> bool:
    return isinstance(x, (list, tuple))


def _shape_ok(shape: str, v) -> bool:
    if not _is_list(v):
        return False
    if shape == "numbers":
        return _numeric_tree(v)
    if shape == "xy":
        return len(v) in (0, 2) and all(_number(x) for x in v)
    if shape == "points":
        return all(_is_list(p) and len(p) == 2 and all(_number(x) for x in p) for p in v)
    if shape in ("ids", "ints"):
        return all(_integer(x) for x in v)
    if shape == "pairs":
        return all(_is_list(e) and len(e) == 2 and all(_integer(x) for x in e) for e in v)
    raise ValueError(f"unknown list shape {shape!r}")


def _fmt(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v)


@dataclass(frozen=True, slots=True)
class Param:
    """One parameter: its name, default (which gives its type), allowed values, unit and doc."""
    name: str
    default: object
    kind: str                        # "bool" | "int" | "float" | "str" | "list"
    choices: tuple[str, ...] = ()    # str: the allowed values
    range: Range = ANY               # int, float
    shape: str = "numbers"           # list: a key of SHAPES
    doc: str = ""

    def expected(self) -> str:
        """What the parameter takes, in words."""
        if self.kind == "bool":
            return "true or false"
        if self.kind == "str":
            return "one of " + ", ".join(f"'{c}'" for c in self.choices) if self.choices else "a string"
        if self.kind == "list":
            return SHAPES[self.shape]
        what = "an integer" if self.kind == "int" else "a finite number"
        bound = self.range.text()
        return f"{what} {bound}" if bound else what

    def check(self, app: str, v):
        """The value, normalised (int -> float for a float parameter, lists copied); raises
        ParamError when it is not in the specification."""
        kind = self.kind
        if kind == "bool":
            ok = isinstance(v, bool)
        elif kind == "int":
            ok = _integer(v) and v in self.range
        elif kind == "float":
            ok = _number(v) and v in self.range
            if ok:
                v = float(v)
        elif kind == "str":
            ok = isinstance(v, str) and (not self.choices or v in self.choices)
            if not ok:
                near = difflib.get_close_matches(v, self.choices, n=1) if isinstance(v, str) else []
                raise ParamError(app, self.name, f"parameter {self.name!r} = {_fmt(v)}, expected "
                                 f"{self.expected()}", self.expected(), near[0] if near else "")
        else:
            ok = _shape_ok(self.shape, v)
            if ok:
                v = _copy_tree(v)
        if not ok:
            raise ParamError(app, self.name, f"parameter {self.name!r} = {_fmt(v)}, expected "
                             f"{self.expected()}", self.expected())
        return v


def _kind(default) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if isinstance(default, (list, tuple)):
        return "list"
    raise TypeError(f"a parameter default must be bool, int, float, str or a list, got {default!r}")


class ParamSpec:
    """The parameters of one app, built from its DEFAULTS table and the rules beside it."""

    def __init__(self, app: str, defaults: dict, *, choices: dict | None = None,
                 ranges: dict | None = None, shapes: dict | None = None,
                 docs: dict | None = None) -> None:
        choices, ranges, shapes, docs = choices or {}, ranges or {}, shapes or {}, docs or {}
        for table in (choices, ranges, shapes, docs):
            extra = set(table) - set(defaults)
            if extra:
                raise ValueError(f"{app}: rules for unknown parameters {sorted(extra)}")
        self.app = app
        self.params: dict[str, Param] = {}
        for name, default in defaults.items():
            kind = _kind(default)
            rng = ranges.get(name)
            if rng is None:
                rng = NON_NEGATIVE if kind in ("int", "float") and name.endswith(_NON_NEGATIVE_UNITS) else ANY
            opts = tuple(choices.get(name, ()))      # a string without choices takes any string
            p = Param(name, default, kind, opts, rng, shapes.get(name, "numbers"), docs.get(name, ""))
            p.check(app, default)            # a default outside its own rules is the app's bug
            self.params[name] = p

    def __iter__(self):
        return iter(self.params.values())

    def __contains__(self, key: str) -> bool:
        return key in self.params

    def defaults(self) -> dict:
        return {p.name: _copy_tree(p.default) if p.kind == "list" else p.default for p in self}

    def unknown(self, key: str) -> ParamError:
        near = difflib.get_close_matches(key, list(self.params), n=1)
        return ParamError(self.app, key, f"unknown parameter {key!r}",
                          "one of " + ", ".join(self.params), near[0] if near else "")

    def check(self, key: str, value):
        """One parameter's value, normalised; raises ParamError."""
        p = self.params.get(key)
        if p is None:
            raise self.unknown(key)
        return p.check(self.app, value)

    def merge(self, user: dict) -> dict:
        """The defaults overlaid with the user's values, each checked; raises ParamError."""
        out = self.defaults()
        for key, val in user.items():
            out[key] = self.check(key, val)
        return out


def merge_params(app: str, user: dict, defaults: dict, choices: dict | None = None) -> dict:
    """DEFAULTS overlaid with the user's overrides, checked by a ParamSpec of the defaults and
    ``choices`` (for an app that declares no PARAMS). Raises ParamError."""
    return ParamSpec(app, defaults, choices=choices).merge(user)


def robot_defaults(p: dict, user: dict, geometry, robot_params: dict) -> dict:
    """Parameters that describe the robot itself (its motors) default to its Geometry, the
    configuration flashed with the firmware, rather than to the DEFAULTS table (which lists the
    AmigoBot's values), unless the user sets them. ``robot_params`` maps a parameter to the
    Geometry attribute it defaults to (an app's ROBOT_PARAMS). Updates and returns ``p``."""
    for key, attr in robot_params.items():
        if key not in user:
            p[key] = getattr(geometry, attr)
    return p


def robot_ids(app: str, key: str, ids, n: int) -> None:
    """Every id of ``ids`` is a robot id 0..n-1, else ParamError."""
    for r in ids:
        if not (_integer(r) and 0 <= r < n):
            raise ParamError(app, key, f"parameter {key!r}: {_fmt(r)} is not a robot id 0..{n - 1}",
                             f"robot ids 0..{n - 1}")


def per_robot(app: str, key: str, values, n: int, what: str) -> None:
    """``values`` is empty (the app's default) or has one entry per robot, else ParamError."""
    if values and len(values) != n:
        raise ParamError(app, key, f"parameter {key!r} needs one {what} per robot ({n}), "
                         f"got {len(values)}", f"[] or {n} entries of {what}")
