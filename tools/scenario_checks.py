"""The check language of scenario validation: value checks (``_int(1, 1000)``, ``_choice(...)``)
that normalise a value or say what was expected, and ``_Ctx``, which turns a failed check into a
ScenarioError naming the file, the dotted key and the override that set it."""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from .scenario_schema import Box, ScenarioError


def _hint(word: str, allowed: Sequence[str], prefix: str = "") -> str:
    """" — did you mean 'x'?" for the closest allowed word, or "" if none is close."""
    m = difflib.get_close_matches(word, list(allowed), n=1)
    return f" — did you mean '{prefix}{m[0]}'?" if m else ""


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
