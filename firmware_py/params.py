"""App parameters: the app's DEFAULTS overlaid with the scenario's values, checked once."""
from __future__ import annotations

import difflib
import math


def merge_params(app: str, user: dict, defaults: dict, choices: dict | None = None) -> dict:
    """DEFAULTS overlaid with the user's overrides; unknown keys and wrong types raise
    ValueError (with a did-you-mean hint). ``choices`` lists the allowed values of string
    parameters; a list-valued parameter takes nested lists of numbers (copied, so the app owns
    it; the app checks the shape)."""
    choices = choices or {}
    out = dict(defaults)
    for key, val in user.items():
        if key not in defaults:
            near = difflib.get_close_matches(key, list(defaults), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ValueError(f"{app}: unknown parameter {key!r}{hint}")
        ref = defaults[key]
        if isinstance(ref, bool):
            ok = isinstance(val, bool)
        elif isinstance(ref, (int, float)):
            ok = isinstance(val, (int, float)) and not isinstance(val, bool) and math.isfinite(val)
        elif isinstance(ref, (list, tuple)):
            ok = isinstance(val, (list, tuple)) and _numeric_tree(val)
            if ok:
                val = _copy_tree(val)
        else:
            ok = val in choices.get(key, (ref,))
        if not ok:
            expect = choices.get(key, type(ref).__name__)
            raise ValueError(f"{app}: parameter {key!r} = {val!r}, expected {expect}")
        out[key] = val
    return out



def robot_defaults(p: dict, user: dict, geometry, robot_params: dict) -> dict:
    """Parameters that describe the robot itself (its motors) default to its Geometry, the
    configuration flashed with the firmware, rather than to the DEFAULTS table (which lists the
    AmigoBot's values), unless the user sets them. ``robot_params`` maps a parameter to the
    Geometry attribute it defaults to (an app's ROBOT_PARAMS). Updates and returns ``p``."""
    for key, attr in robot_params.items():
        if key not in user:
            p[key] = getattr(geometry, attr)
    return p


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _numeric_tree(x) -> bool:
    """A number, or a list of such trees."""
    return _number(x) or (isinstance(x, (list, tuple)) and all(_numeric_tree(v) for v in x))


def _copy_tree(x):
    return [_copy_tree(v) for v in x] if isinstance(x, (list, tuple)) else x
