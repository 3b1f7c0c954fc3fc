"""Readable messages for the errors of a scenario file, from pydantic's ``loc``.

Every problem found while validating a file (:mod:`multihop.io.scenario_schema`)
comes with its location, a tuple such as ``("agents", 2, "C")``. The message
names that location as a dotted path, with the agent's name after its index
(``agents[2] (agent "3").C``), says what is wrong and how to fix it:

* format problems (unknown or missing keys, wrong types, non-finite numbers,
  ragged matrices) are described here from the pydantic error type;
* meaning problems (a shape against ``n``, a bound that depends on the period)
  are the model's :class:`~multihop.exceptions.InvalidInputError`, raised
  inside the validator of its table: its ``field`` is joined to the table's
  ``loc`` and its ``detail`` kept.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any, get_args, get_origin

from pydantic import ValidationError

from ..exceptions import InvalidInputError
from .scenario_schema import allowed_keys, describe_type, is_model, schema_at, strip_optional

__all__ = ["display_loc", "format_loc", "join_loc", "parse_loc", "scenario_error",
           "scenario_problems"]

Loc = Sequence[str | int]


def format_loc(loc: Loc) -> str:
    """Dotted path of a location: ``("agents", 2, "C")`` -> ``"agents[2].C"``.

    Examples
    --------
    >>> format_loc(("network", "edges", 1, 0))
    'network.edges[1][0]'
    """
    out = ""
    for key in loc:
        if isinstance(key, int):
            out += f"[{key}]"
        else:
            out += f".{key}" if out else str(key)
    return out


_TOKEN = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def parse_loc(path: str) -> tuple[str | int, ...]:
    """Inverse of :func:`format_loc`: ``"agents[2].C"`` -> ``("agents", 2, "C")``.

    Examples
    --------
    >>> parse_loc("simulation.dropout[0].stop")
    ('simulation', 'dropout', 0, 'stop')
    """
    return tuple(int(i) if i else k for k, i in _TOKEN.findall(path))


def join_loc(loc: Loc, field: str | None) -> tuple[str | int, ...]:
    """Location of a model error: the table's ``loc`` followed by the rest of ``field``.

    A model names its fields from the top of the file, without the index of a
    list entry it cannot know (a :class:`~multihop.model.Dropout` says
    ``simulation.dropout.stop``); the keys of ``field`` that ``loc`` already
    holds are skipped.

    Examples
    --------
    >>> join_loc(("simulation", "dropout", 0), "simulation.dropout.stop")
    ('simulation', 'dropout', 0, 'stop')
    >>> join_loc((), "agents[2].C"), join_loc(("network",), "network.edges[3]")
    (('agents', 2, 'C'), ('network', 'edges', 3))
    """
    rest = list(parse_loc(field or ""))
    for key in (k for k in loc if isinstance(k, str)):
        if rest and rest[0] == key:
            rest.pop(0)
            while rest and isinstance(rest[0], int):  # an index the model did know
                rest.pop(0)
    return (*loc, *rest)


def display_loc(loc: Loc, data: Any) -> str:
    """:func:`format_loc` with each agent named: ``agents[2] (agent "3").C``.

    ``data`` is the parsed file the location points into.

    Examples
    --------
    >>> display_loc(("agents", 1, "C"), {"agents": [{"name": "a"}, {"name": "b"}]})
    'agents[1] (agent "b").C'
    """
    text = format_loc(loc)
    if len(loc) >= 2 and loc[0] == "agents" and isinstance(loc[1], int):
        agents = data.get("agents") if isinstance(data, Mapping) else None
        entry = agents[loc[1]] if isinstance(agents, list) and loc[1] < len(agents) else None
        name = entry.get("name") if isinstance(entry, Mapping) else None
        if isinstance(name, str):
            head = f'agents[{loc[1]}] (agent "{name}")'
            text = head + text[len(format_loc(loc[:2])):]
    return text


def _where(loc: Loc, data: Any) -> str:
    """Name of the table holding a key, for messages (``"the top level"`` at the root)."""
    return f"`{display_loc(loc, data)}`" if loc else "the top level of the file"


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _quoted_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return isinstance(value, str)


_TOML_NAMES = {
    bool: "a boolean", int: "an integer", float: "a number", str: "a string",
    list: "a list", dict: "a table",
}


def _error_text(err: Mapping[str, Any], data: Any) -> tuple[str, str]:
    """Message (without source prefix) and dotted path for one pydantic error."""
    loc = tuple(err["loc"])
    kind = err["type"]
    value = err.get("input")
    if kind == "value_error" and isinstance(err.get("ctx", {}).get("error"), InvalidInputError):
        model_err = err["ctx"]["error"]
        loc = join_loc(loc, model_err.field)
        shown = display_loc(loc, data)
        text = f"`{shown}` {model_err.detail}" if model_err.detail else \
            f"`{shown}`: {model_err}"
        return text, format_loc(loc)
    path, shown = format_loc(loc), display_loc(loc, data)
    if kind == "extra_forbidden":
        keys = allowed_keys(schema_at(loc[:-1]))
        return (
            f"unknown key `{shown}`; allowed keys at {_where(loc[:-1], data)}:"
            f" {', '.join(keys)}. Remove it or fix its spelling",
            path,
        )
    tp = schema_at(loc)
    expected = describe_type(tp)
    if kind == "missing":
        if is_model(tp):
            fix = f"add a [{path}] table"
        elif get_origin(tp) is list and is_model(strip_optional(get_args(tp)[0])):
            fix = f"add one [[{path}]] table per entry"
        else:
            fix = f"add `{loc[-1]} = ...` ({expected}) to {_where(loc[:-1], data)}"
        return f"`{shown}` is required but missing: {fix}", path
    if kind == "finite_number":
        return (
            f"`{shown}` = {value} is not finite; write a finite number"
            " (TOML's nan and inf are not accepted)",
            path,
        )
    if kind == "ragged":
        return f"`{shown}` {err['msg']}", path
    got = _TOML_NAMES.get(type(value), type(value).__name__)
    if kind == "literal_error":
        return f"`{shown}` = {_short(value)} is not allowed; expected {expected}", path
    hint = " (remove the quotes)" if _quoted_number(value) and "number" in expected else ""
    return f"`{shown}` must be {expected}; got {got} {_short(value)}{hint}", path


def _rank(err: Mapping[str, Any]) -> int:
    # An unknown key is often a misspelt required one: report it first; the meaning of
    # the values only after their format.
    return {"extra_forbidden": 0, "value_error": 2}.get(err["type"], 1)


def scenario_error(err: ValidationError, source: str, data: Any) -> InvalidInputError:
    """One readable error for a failed validation of ``data`` (read from ``source``).

    The first problem is reported (with the number of further problems); its
    location becomes the dotted ``field`` of the :class:`InvalidInputError`.
    A model error keeps its own error as ``__cause__``, a format error the
    pydantic one.

    Examples
    --------
    >>> from multihop.io.scenario_schema import ScenarioModel
    >>> data = {"plant": {"A": [[0]], "B": 1}}
    >>> try:
    ...     ScenarioModel.model_validate(data)
    ... except ValidationError as e:
    ...     print(scenario_error(e, "f.toml", data).field)
    plant.B
    """
    errors = sorted(err.errors(), key=_rank)
    message, path = _error_text(errors[0], data)
    more = len(errors) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    out = InvalidInputError(f"{source}: {message}{tail}", field=path)
    cause = errors[0].get("ctx", {}).get("error") if errors[0]["type"] == "value_error" else None
    out.__cause__ = cause if isinstance(cause, InvalidInputError) else err
    return out


def scenario_problems(err: ValidationError, source: str, data: Any) -> list[str]:
    """Every problem of a failed validation, one readable line each (``multihop check``).

    Examples
    --------
    >>> from multihop.io.scenario_schema import ScenarioModel
    >>> data = {"plant": {"A": [[0]], "B": 1}}
    >>> try:
    ...     ScenarioModel.model_validate(data)
    ... except ValidationError as e:
    ...     print(len(scenario_problems(e, "f.toml", data)) > 1)
    True
    """
    return [f"{source}: {_error_text(e, data)[0]}" for e in sorted(err.errors(), key=_rank)]

