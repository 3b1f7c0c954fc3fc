"""Reading the values of a varied parameter, and memory sizes.

* ``start:stop:count``: ``count`` values from ``start`` to ``stop`` inclusive,
  equally spaced (:func:`numpy.linspace`);
* ``log:start:stop:count``: the same, geometrically spaced (both ends > 0);
* ``a,b,c``: a list; each item is read like a ``--set`` value (a TOML value,
  else a bare string), so ``design.consensus=graded,paper`` and
  ``simulation.x0=[1, 0],[0, 1]`` work (commas inside brackets or quotes do
  not split).

Range values are rounded to 12 significant digits (``0.15``, not
``0.15000000000000002``); a linear range with integer ends whose values are all
integers gives integers (for integer settings such as ``simulation.seed``).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError

__all__ = ["format_bytes", "parse_bytes", "parse_values", "toml_text", "vary_error"]

_BRACKETS = {"[": "]", "{": "}"}


def vary_error(path: str, message: str) -> InvalidInputError:
    """The error of a bad ``--vary`` request, naming the parameter."""
    return InvalidInputError(f"vary `{path}`: {message}", path)


def toml_text(value: Any) -> str:
    """TOML text of a plain value, as an override reads it back (written by :mod:`tomli_w`).

    Lists are kept on one line, ``[a, b]``, so that the text reads as a label.

    Examples
    --------
    >>> toml_text(0.1), toml_text("graded"), toml_text([[1, 0], [0.5, True]])
    ('0.1', '"graded"', '[[1, 0], [0.5, true]]')
    """
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    import tomli_w

    if not isinstance(value, bool | int | float | str):
        raise TypeError(type(value).__name__)
    return tomli_w.dumps({"v": value}).removeprefix("v = ").rstrip("\n")


def _plain(value: Any) -> Any:
    """numpy scalars and arrays to Python values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _read_item(text: str) -> Any:
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return parsed["v"] if len(parsed) == 1 else text


def _split_top(spec: str) -> list[str]:
    """Split at commas outside brackets and quotes."""
    out: list[str] = []
    depth: list[str] = []
    cur: list[str] = []
    quote = ""
    for ch in spec:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in _BRACKETS:
            depth.append(_BRACKETS[ch])
        elif depth and ch == depth[-1]:
            depth.pop()
        elif ch == "," and not depth:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur))
    return out


def _number(path: str, text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise vary_error(path, f"the range {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise vary_error(path, f"the range {what} {text.strip()!r} must be finite")
    return value


def _range(path: str, spec: str) -> tuple[list[Any], list[str]]:
    log = spec.startswith("log:")
    body = spec[4:] if log else spec
    parts = body.split(":")
    form = "log:start:stop:count" if log else "start:stop:count"
    if len(parts) != 3:
        raise vary_error(path, f"cannot read the range {spec!r}; write {form}, e.g."
                     f" {'log:0.01:1:5' if log else '0.05:0.5:10'}")
    start, stop = (_number(path, p, w) for p, w in zip(parts[:2], ("start", "stop"),
                                                        strict=True))
    try:
        count = int(parts[2])
    except ValueError:
        raise vary_error(path, f"the range count {parts[2].strip()!r} must be an integer") from None
    if count < 1:
        raise vary_error(path, f"the range {spec!r} is empty (count = {count}); the count must"
                     " be >= 1")
    if count == 1 and start != stop:
        raise vary_error(path, f"the range {spec!r} has count 1 but start != stop; give the"
                     " single value instead")
    if log:
        if start <= 0 or stop <= 0:
            raise vary_error(path, f"a log range needs start and stop > 0; got {spec!r}")
        raw = np.geomspace(start, stop, count)
    else:
        raw = np.linspace(start, stop, count)
    values: list[Any] = [float(f"{v:.12g}") for v in raw]
    ints = not log and all(re.fullmatch(r"\s*[+-]?\d+\s*", p) for p in parts[:2])
    if ints and all(v == round(v) for v in values):
        values = [round(v) for v in values]
    return values, [toml_text(v) for v in values]


def parse_values(path: str, spec: Any) -> tuple[list[Any], list[str]]:
    """Values of one varied parameter and the override text of each.

    Parameters
    ----------
    path : str
        Dotted path of the parameter (for the messages).
    spec : str or sequence
        A range or list as in the module notes, or a sequence of values (a
        numpy array works), or a single value.

    Returns
    -------
    values : list
        Python values, in order.
    texts : list of str
        TOML text of each value (what ``--set path=text`` would read).

    Raises
    ------
    InvalidInputError
        An empty or malformed range or list, or a repeated value.

    Examples
    --------
    >>> parse_values("network.period", "0.05:0.2:4")[0]
    [0.05, 0.1, 0.15, 0.2]
    >>> parse_values("x", "log:0.01:1:3")[0], parse_values("simulation.seed", "0:4:3")[0]
    ([0.01, 0.1, 1.0], [0, 2, 4])
    >>> parse_values("design.consensus", "graded,paper")
    (['graded', 'paper'], ['graded', 'paper'])
    >>> parse_values("network.period", "0.1:0.2")
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: vary `network.period`: cannot read the range \
'0.1:0.2'; write start:stop:count, e.g. 0.05:0.5:10
    """
    if isinstance(spec, str):
        text = spec.strip()
        if not text:
            raise vary_error(path, "no values given; write start:stop:count, log:start:stop:count"
                         " or a list a,b,c")
        looks_range = text.startswith("log:") or (
            ":" in text and not any(c in text for c in ",[{\"'"))
        if looks_range:
            values, texts = _range(path, text)
        else:
            items = [s.strip() for s in _split_top(text)]
            for k, s in enumerate(items):
                if not s:
                    raise vary_error(path, f"value {k + 1} of the list {text!r} is empty")
            values, texts = [_read_item(s) for s in items], items
    else:
        seq = list(spec) if isinstance(spec, Sequence | np.ndarray) else [spec]
        if not seq:
            raise vary_error(path, "no values given (an empty sequence)")
        values = [_plain(v) for v in seq]
        try:
            texts = [toml_text(v) for v in values]
        except TypeError as err:
            raise vary_error(path, f"cannot use a value of type {err} (give numbers, strings,"
                         " booleans or lists)") from None
    seen: dict[str, int] = {}
    for k, t in enumerate(texts):
        key = json.dumps(values[k]) if not isinstance(values[k], str) else t
        if key in seen:
            raise vary_error(path, f"the value {t} appears twice (positions {seen[key] + 1} and"
                         f" {k + 1}); give each value once")
        seen[key] = k
    return values, texts



def parse_bytes(value: int | str) -> int:
    """Bytes from ``"2GB"``, ``"500 MiB"`` or an integer (:func:`dask.utils.parse_bytes`).

    Raises
    ------
    InvalidInputError
        Not a size, or not > 0 (``field`` is ``max_memory``).

    Examples
    --------
    >>> parse_bytes("2GB"), parse_bytes("1KiB"), parse_bytes(10)
    (2000000000, 1024, 10)
    """
    from dask.utils import parse_bytes as dask_parse_bytes

    try:
        n = None if isinstance(value, bool) else dask_parse_bytes(value)
    except (TypeError, ValueError):
        n = None
    if n is None or n <= 0:
        raise InvalidInputError(f"cannot read the memory budget {value!r}; write a size > 0,"
                                " e.g. 2GB, 500MB or 1GiB", "max_memory")
    return int(n)


def format_bytes(n: float) -> str:
    """``2.33 GiB`` style (:func:`dask.utils.format_bytes`, binary units).

    Examples
    --------
    >>> format_bytes(2.5e9), format_bytes(512)
    ('2.33 GiB', '512 B')
    """
    from dask.utils import format_bytes as dask_format_bytes

    return dask_format_bytes(int(n))
