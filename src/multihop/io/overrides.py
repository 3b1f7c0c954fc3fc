"""``--set dotted.path=value`` overrides of a parsed scenario file.

Paths are checked against the scenario schema (:mod:`multihop.io.scenario_schema`)
before anything is changed, so a misspelt key fails with the keys allowed at
that level instead of being silently added. The edited data is then validated
exactly like a file.
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

from ..exceptions import InvalidInputError
from . import scenario_schema as schema
from .scenario_errors import format_loc

__all__ = ["apply_overrides"]

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def _override_error(assignment: str, message: str, path: str | None) -> InvalidInputError:
    return InvalidInputError(f"override `{assignment}`: {message}", path)


def _tokens(path: str, assignment: str) -> list[str | int]:
    out: list[str | int] = []
    for part in path.split("."):
        m = _SEGMENT.fullmatch(part.strip())
        if m is None:
            raise _override_error(
                assignment,
                f"cannot read the path `{path}`; write dotted keys with optional list"
                " indices, e.g. `simulation.timing.jitter` or `agents[1].C`",
                path,
            )
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\d+", m.group(2)))
    return out


def _check_path(tokens: list[str | int], assignment: str) -> Any:
    """Walk the schema along ``tokens``; return the leaf type or raise naming the allowed keys."""
    tp: Any = schema.ScenarioModel
    for depth, key in enumerate(tokens):
        child = schema.schema_child(tp, key)
        if child is None:
            here, there = format_loc(tokens[:depth]), format_loc(tokens[: depth + 1])
            keys = schema.allowed_keys(tp)
            where = f"`{here}`" if here else "the top level of the file"
            if keys and isinstance(key, str):
                msg = f"unknown key `{key}` at {where}; allowed keys there: {', '.join(keys)}"
            else:
                what = "indexed with [k]" if isinstance(key, int) else f"given a key `{key}`"
                msg = f"`{here}` is {schema.describe_type(tp)}; it cannot be {what}"
            raise _override_error(assignment, msg, there)
        tp = child
    return tp


def _value(text: str, leaf: Any) -> Any:
    """TOML value if ``text`` is one, else the bare string; always a string for string fields."""
    try:
        parsed = tomllib.loads(f"v = {text}")
        value = parsed["v"] if len(parsed) == 1 else text
    except tomllib.TOMLDecodeError:
        value = text
    if schema.is_string_leaf(leaf) and not isinstance(value, str):
        value = text
    return value


def _assign(data: dict[str, Any], tokens: list[str | int], value: Any, assignment: str) -> None:
    """Set ``value`` at ``tokens`` in ``data``, creating absent tables (not list entries)."""
    node: Any = data
    for depth, key in enumerate(tokens):
        parent, here = format_loc(tokens[:depth]), format_loc(tokens[: depth + 1])
        if isinstance(key, str) and not isinstance(node, dict):
            raise _override_error(assignment, f"`{parent}` in the file is not a table", here)
        if isinstance(key, int):
            if not isinstance(node, list):
                raise _override_error(assignment, f"`{parent}` in the file is not a list", here)
            if key >= len(node):
                raise _override_error(
                    assignment,
                    f"index {key} is out of range: `{parent}` has {len(node)} entries"
                    " (overrides can change existing list entries only)",
                    here,
                )
        if depth == len(tokens) - 1:
            node[key] = value
            return
        if isinstance(key, str) and node.get(key) is None:
            if isinstance(tokens[depth + 1], int):
                raise _override_error(
                    assignment,
                    f"`{here}` is absent; overrides can change existing list entries only",
                    here,
                )
            node[key] = {}
        node = node[key]


def apply_overrides(data: Mapping[str, Any], assignments: Sequence[str]) -> dict[str, Any]:
    """Return a copy of parsed TOML ``data`` with ``path=value`` assignments applied.

    Parameters
    ----------
    data : mapping
        Parsed scenario TOML (not modified).
    assignments : sequence of str
        ``"dotted.path=value"``, e.g. ``"simulation.timing.jitter=0.01"`` or
        ``"agents[1].C=[[0, 1, 0, 0]]"``. The value is read as a TOML value
        when it is one (number, boolean, list, quoted string), else as a bare
        string; for string fields (names, ``kind``) the text is kept as written,
        so ``agents[0].name=7`` gives the name ``"7"``. Tables absent from
        ``data`` are created; list entries must already exist.

    Raises
    ------
    InvalidInputError
        A malformed assignment, a path that the scenario schema does not have
        (the message lists the allowed keys where it failed), or an index out
        of range.

    Examples
    --------
    >>> apply_overrides({"network": {"period": 0.1}}, ["simulation.timing.loss=0.1"])
    {'network': {'period': 0.1}, 'simulation': {'timing': {'loss': 0.1}}}
    >>> apply_overrides({}, ["simulation.timng.loss=0.1"])
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: override `simulation.timng.loss=0.1`: unknown key \
`timng` at `simulation`; allowed keys there: duration, x0, xhat0, hold_step, seed, timer0, \
disturbances, timing, dropout, inputs
    """
    if isinstance(assignments, str):
        assignments = [assignments]
    out = copy.deepcopy(dict(data))
    for assignment in assignments:
        path, eq, text = assignment.partition("=")
        if not eq or not path.strip():
            raise _override_error(assignment, "expected `dotted.path=value`, e.g."
                                  " `simulation.timing.jitter=0.01`", path.strip() or None)
        tokens = _tokens(path.strip(), assignment)
        value = _value(text.strip(), _check_path(tokens, assignment))
        _assign(out, tokens, value, assignment)
    return out

