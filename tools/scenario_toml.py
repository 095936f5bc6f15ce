"""A small TOML writer for what ``Scenario.to_dict`` makes (results' scenario.toml, round-trips
through ``tomllib``)."""
from __future__ import annotations

import re
from typing import Mapping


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
