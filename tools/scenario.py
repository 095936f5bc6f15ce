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

import tomllib
from pathlib import Path
from typing import Mapping, Sequence

# The schema, the checks, validation and the writer live in tools.scenario_*; this module loads
# and re-exports them, so ``from tools.scenario import ...`` keeps working.
from .scenario_app import geometry_of
from .scenario_checks import _hint
from .scenario_schema import (AppConfig, Box, CanConfig, CircleObstacle, FaultsConfig, FormationConfig,
                              GoalSensorConfig, Obstacle, PolygonObstacle, PoseConfig, ProximityConfig,
                              RabConfig, RadioConfig, RunConfig, Scenario, ScenarioError, SensorsConfig,
                              StartConfig, WorldConfig)
from .scenario_toml import _value, dump_toml
from .scenario_validate import validate_scenario

__all__ = [
    "AppConfig", "CircleObstacle", "FormationConfig", "PolygonObstacle", "ProximityConfig",
    "RabConfig", "RadioConfig", "RunConfig", "Scenario", "ScenarioError", "SensorsConfig",
    "StartConfig", "WorldConfig", "builtin_scenarios", "dump_toml", "load_scenario",
    "parse_set", "validate_scenario",
]

BUILTIN_DIR = Path(__file__).with_name("scenarios")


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
