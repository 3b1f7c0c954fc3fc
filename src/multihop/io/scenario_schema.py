"""Pydantic schema of the scenario TOML file, and readable messages for its errors.

This module checks the *structure* of a scenario file: known keys, required
keys, value types and finiteness. Checks that need the meaning of the values
(shapes against ``n``, bounds that depend on the period ...) belong to
:mod:`multihop.model` and :mod:`multihop.scenario`.

The models are strict: a string is never read as a number, a float never as an
integer and a boolean never as either; integers are accepted where a float is
expected. TOML's ``nan`` and ``inf`` literals are rejected.
"""

from __future__ import annotations

import re
import types
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Literal, Union, get_args, get_origin

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError

from ._validation import as_matrix
from .exceptions import InvalidInputError

__all__ = [
    "ScenarioModel",
    "allowed_keys",
    "describe_type",
    "format_loc",
    "indexed",
    "is_string_leaf",
    "prefixed",
    "rect_matrix",
    "schema_at",
    "schema_child",
    "validation_error",
]

Loc = Sequence[str | int]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class PlantModel(_Strict):
    """``[plant]``."""

    A: list[list[float]]


class AgentModel(_Strict):
    """One ``[[agents]]`` table."""

    name: str
    C: list[list[float]]


class NetworkModel(_Strict):
    """``[network]``."""

    period: float
    edges: list[list[str]]


class DesignModel(_Strict):
    """``[design]``."""

    rate: float
    local_abscissa: float | None = None
    consensus_radius: float | None = None
    consensus: str = "graded"


class DisturbancesModel(_Strict):
    """``[simulation.disturbances]``."""

    process: float = 0.0
    measurement: float = 0.0
    communication: float = 0.0
    kind: Literal["ball", "box", "gaussian"] = "ball"


class TimingModel(_Strict):
    """``[simulation.timing]``."""

    jitter: float = 0.0
    delay: float = 0.0
    loss: float = 0.0


class DropoutModel(_Strict):
    """One ``[[simulation.dropout]]`` table."""

    agent: str
    start: float
    stop: float


class SimulationModel(_Strict):
    """``[simulation]``."""

    duration: float
    x0: list[float]
    xhat0: list[list[float]] | None = None
    hold_step: float | None = None
    seed: int = 0
    timer0: float = 0.0
    disturbances: DisturbancesModel = DisturbancesModel()
    timing: TimingModel = TimingModel()
    dropout: list[DropoutModel] = []


class ScenarioModel(_Strict):
    """The whole file."""

    name: str = "scenario"
    plant: PlantModel
    agents: list[AgentModel]
    network: NetworkModel
    design: DesignModel
    simulation: SimulationModel | None = None
    runtime: dict[str, Any] | None = None   # [runtime]: read by multihop.runtime.config


# ---------------------------------------------------------------------------
# Walking the schema (used for error messages and for ``--set`` paths)
# ---------------------------------------------------------------------------


def _strip_optional(tp: Any) -> Any:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def schema_child(tp: Any, key: str | int) -> Any:
    """Type found under ``key`` (a field name or a list index) of type ``tp``.

    Returns ``None`` when ``tp`` has no such child (unknown field, index into a
    non-list, key into a non-table).

    Examples
    --------
    >>> schema_child(ScenarioModel, "network").__name__
    'NetworkModel'
    >>> schema_child(schema_child(ScenarioModel, "agents"), 0).__name__
    'AgentModel'
    >>> schema_child(ScenarioModel, "nope") is None
    True
    """
    tp = _strip_optional(tp)
    if isinstance(key, int):
        if get_origin(tp) in (list, tuple):
            return _strip_optional(get_args(tp)[0])
        return None
    if _is_model(tp) and key in tp.model_fields:
        return _strip_optional(tp.model_fields[key].annotation)
    return None


def schema_at(loc: Loc) -> Any:
    """Type at ``loc`` from the root, or ``None`` if the path leaves the schema."""
    tp: Any = ScenarioModel
    for key in loc:
        tp = schema_child(tp, key)
        if tp is None:
            return None
    return tp


def allowed_keys(tp: Any) -> tuple[str, ...]:
    """Field names of a table type (empty for anything else).

    Examples
    --------
    >>> allowed_keys(schema_at(["simulation", "timing"]))
    ('jitter', 'delay', 'loss')
    """
    tp = _strip_optional(tp)
    return tuple(tp.model_fields) if _is_model(tp) else ()


def describe_type(tp: Any) -> str:
    """Plain-words description of a schema type, for messages.

    Examples
    --------
    >>> describe_type(schema_at(["agents", 0, "C"]))
    'a matrix (a list of rows of numbers)'
    """
    tp = _strip_optional(tp)
    if _is_model(tp):
        return "a table"
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if get_origin(tp) is list:
        inner = _strip_optional(get_args(tp)[0])
        if inner is float:
            return "a list of numbers"
        if _is_model(inner):
            return "an array of tables"
        if get_origin(inner) is list and _strip_optional(get_args(inner)[0]) is float:
            return "a matrix (a list of rows of numbers)"
        if get_origin(inner) is list:
            return "a list of [sender, receiver] pairs"
        return "a list"
    return {float: "a number", int: "an integer", str: "a string"}.get(tp, str(tp))


def is_string_leaf(tp: Any) -> bool:
    """Whether values at this schema type are strings (``str`` or a string literal)."""
    tp = _strip_optional(tp)
    return tp is str or get_origin(tp) is Literal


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


def _where(loc: Loc) -> str:
    """Name of the table holding a key, for messages (``"the top level"`` at the root)."""
    return f"`{format_loc(loc)}`" if loc else "the top level of the file"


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


def _error_text(err: Any) -> tuple[str, str]:
    """Message (without source prefix) and dotted path for one pydantic error."""
    loc = tuple(err["loc"])
    path = format_loc(loc)
    kind = err["type"]
    value = err.get("input")
    if kind == "extra_forbidden":
        keys = allowed_keys(schema_at(loc[:-1]))
        return (
            f"unknown key `{path}`; allowed keys at {_where(loc[:-1])}: {', '.join(keys)}."
            " Remove it or fix its spelling",
            path,
        )
    tp = schema_at(loc)
    expected = describe_type(tp)
    if kind == "missing":
        if _is_model(tp):
            fix = f"add a [{path}] table"
        elif get_origin(tp) is list and _is_model(_strip_optional(get_args(tp)[0])):
            fix = f"add one [[{path}]] table per entry"
        else:
            fix = f"add `{loc[-1]} = ...` ({expected}) to {_where(loc[:-1])}"
        return f"`{path}` is required but missing: {fix}", path
    if kind == "finite_number":
        return (
            f"`{path}` = {value} is not finite; write a finite number"
            " (TOML's nan and inf are not accepted)",
            path,
        )
    got = _TOML_NAMES.get(type(value), type(value).__name__)
    if kind == "literal_error":
        return f"`{path}` = {_short(value)} is not allowed; expected {expected}", path
    hint = " (remove the quotes)" if _quoted_number(value) and "number" in expected else ""
    return f"`{path}` must be {expected}; got {got} {_short(value)}{hint}", path


def validation_error(err: ValidationError, source: str) -> InvalidInputError:
    """Turn a pydantic :class:`~pydantic.ValidationError` into one readable error.

    The first problem is reported (with the number of further problems); its
    ``loc`` becomes the dotted ``field`` of the :class:`InvalidInputError`.

    Examples
    --------
    >>> try:
    ...     ScenarioModel.model_validate({"plant": {"A": [[0]], "B": 1}})
    ... except ValidationError as e:
    ...     print(validation_error(e, "f.toml").field)
    plant.B
    """
    # An unknown key is often a misspelt required one: report it first.
    errors = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")
    message, path = _error_text(errors[0])
    more = len(errors) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return InvalidInputError(f"{source}: {message}{tail}", field=path)


# ---------------------------------------------------------------------------
# Errors of the later stages
# ---------------------------------------------------------------------------


def name_agents(err: InvalidInputError, data: Any) -> InvalidInputError:
    """Same error with each ``agents[k]`` of the message followed by the agent's name.

    ``agents[2].C`` becomes ``agents[2] (agent "3").C`` when the third agent is
    called "3"; ``field`` keeps the plain path.

    Examples
    --------
    >>> e = name_agents(InvalidInputError("`agents[1].C` is bad", "agents[1].C"),
    ...                 {"agents": [{"name": "a"}, {"name": "b"}]})
    >>> str(e), e.field
    ('`agents[1] (agent "b").C` is bad', 'agents[1].C')
    """
    agents = data.get("agents") if isinstance(data, dict) else None
    if not isinstance(agents, list):
        return err

    def named(match: re.Match[str]) -> str:
        k = int(match.group(1))
        entry = agents[k] if k < len(agents) else None
        name = entry.get("name") if isinstance(entry, dict) else None
        return f'{match.group(0)} (agent "{name}")' if isinstance(name, str) else match.group(0)

    message = re.sub(r"agents\[(\d+)\](?! \(agent)", named, str(err))
    return InvalidInputError(message, err.field)


def prefixed(err: InvalidInputError, source: str) -> InvalidInputError:
    """Same error with the source in front (and the field named if the text does not)."""
    message = str(err)
    if err.field and err.field not in message:
        message = f"`{err.field}`: {message}"
    return InvalidInputError(f"{source}: {message}", err.field)


@contextmanager
def indexed(prefix: str, k: int, name: str | None = None) -> Iterator[None]:
    """Rewrite ``prefix.x`` (and ``agent 'name'``) as ``prefix[k].x`` in errors raised inside."""
    try:
        yield
    except InvalidInputError as err:
        message, path = str(err), err.field or prefix
        if name is not None:
            message = message.replace(f"agent '{name}'.", f"{prefix}[{k}].")
            path = path.replace(f"agent '{name}'.", f"{prefix}[{k}].")
        message = message.replace(f"`{prefix}.", f"`{prefix}[{k}].")
        if path == prefix or path.startswith(prefix + "."):
            path = f"{prefix}[{k}]{path[len(prefix):]}"
        raise InvalidInputError(message, path) from err


def rect_matrix(rows: list[list[float]], path: str, **kw: Any) -> NDArray[np.float64]:
    """``as_matrix`` with a clear message for ragged input."""
    for i, row in enumerate(rows[1:], start=1):
        if len(row) != len(rows[0]):
            raise InvalidInputError(
                f"`{path}` is ragged: row {i} has {len(row)} entries but row 0 has"
                f" {len(rows[0])}; every row must have the same number of entries",
                path,
            )
    return as_matrix(rows, path, **kw)
