"""A small TOML writer for plain data (tables, arrays of tables, lists, scalars).

Enough for scenario files: :mod:`tomllib` reads its output back to the same
data. Floats are written with :func:`repr` (shortest round-tripping form);
lists of lists (matrices) get one row per line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["dumps_toml"]

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _string(k)


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write the non-finite number {v} to a scenario file")
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write a {type(v).__name__} as a TOML value")


def _value(v: Any) -> str:
    if isinstance(v, list | tuple) and len(v) > 1 and all(isinstance(r, list | tuple) for r in v):
        return "[\n" + "".join(f"    {_scalar(r)},\n" for r in v) + "]"
    return _scalar(v)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _emit(lines: list[str], table: Mapping[str, Any], path: tuple[str, ...]) -> None:
    for k, v in table.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():
        sub = (*path, _key(k))
        if isinstance(v, Mapping):
            lines.extend(("", f"[{'.'.join(sub)}]"))
            _emit(lines, v, sub)
        elif _is_table_array(v):
            for item in v:
                lines.extend(("", f"[[{'.'.join(sub)}]]"))
                _emit(lines, item, sub)


def dumps_toml(data: Mapping[str, Any]) -> str:
    """TOML text of ``data`` (keys in insertion order; ``None`` values are not allowed).

    Examples
    --------
    >>> print(dumps_toml({"name": "x", "plant": {"A": [[0.0, 1.0], [-1.0, 0.0]]}}))
    name = "x"
    <BLANKLINE>
    [plant]
    A = [
        [0.0, 1.0],
        [-1.0, 0.0],
    ]
    <BLANKLINE>
    """
    lines: list[str] = []
    _emit(lines, data, ())
    return "\n".join(lines).lstrip("\n") + "\n"
