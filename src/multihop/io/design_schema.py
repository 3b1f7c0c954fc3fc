"""Pydantic schema of the design JSON file (``multihop-design-1``): the format, checked once.

The models here check everything a design file says about itself: the format
tag, the keys and their types, finite numbers, rectangular matrices (the
numpy-aware :data:`~multihop.io.scenario_schema.Matrix` of the scenario
schema), ``hops + 2`` bases ``W`` per agent, hops within ``1..hops``, gains
sent by an agent of the file with the shape the bases give. What needs the
scenario (fingerprint, ``n``, agent names, in-neighbours, orthogonality of
``W``) is :func:`multihop.io.design.design_from_dict`'s.

Every problem found comes with pydantic's ``loc``; :func:`design_error` turns
the first into one :class:`~multihop.exceptions.InvalidInputError` naming
the field path (``agents[1] (agent "2").N[0].gain``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, get_args, get_origin

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationError, model_validator

from ..exceptions import InvalidInputError
from .scenario_errors import display_loc, format_loc, join_loc
from .scenario_schema import (
    Loc,
    Matrix,
    StrictModel,
    allowed_keys,
    describe_type,
    is_model,
    schema_child,
    strip_optional,
)

__all__ = ["DESIGN_FORMAT", "AgentEntry", "DesignFile", "GainEntry", "design_error",
           "fit_matrix", "validate_design_file"]

DESIGN_FORMAT = "multihop-design-1"

Array = NDArray[np.float64]


def fit_matrix(a: Array, rows: int, cols: int) -> Array | None:
    """``a`` as a ``rows x cols`` matrix, or ``None`` if it has another shape.

    An empty matrix fits any empty shape (``[]`` stands for ``0 x m`` and for
    ``n x 0``).

    Examples
    --------
    >>> fit_matrix(np.zeros((0, 0)), 4, 0).shape
    (4, 0)
    >>> fit_matrix(np.zeros((2, 3)), 3, 2) is None
    True
    """
    if a.shape == (rows, cols):
        return a
    if a.size == 0 and rows * cols == 0:
        out = np.zeros((rows, cols))
        out.setflags(write=False)
        return out
    return None


class GainEntry(StrictModel):
    """One entry of an agent's ``N``: the gain on what ``from`` sends at ``hop``."""

    hop: int = Field(ge=1)
    sender: str = Field(alias="from")
    gain: Matrix


class AgentEntry(StrictModel):
    """One entry of ``agents``: hops, bases ``W_0 .. W_{hops+1}``, gains ``L`` and ``N``."""

    name: str
    hops: int = Field(ge=0)
    W: list[Matrix]
    L: Matrix = Field(default_factory=list, validate_default=True)
    N: list[GainEntry] = Field(default_factory=list)

    @model_validator(mode="after")
    def _counts(self) -> AgentEntry:
        if len(self.W) != self.hops + 2:
            raise InvalidInputError.at_field(
                f"has {len(self.W)} matrices; expected hops + 2 = {self.hops + 2}"
                f" (W_0 .. W_{self.hops + 1}) (corrupted file?)", "W")
        for k, g in enumerate(self.N):
            if g.hop > self.hops:
                raise InvalidInputError.at_field(f"= {g.hop} is outside 1..{self.hops}"
                                        " (corrupted file?)", f"N[{k}].hop")
        return self

    @property
    def dims(self) -> tuple[int, ...]:
        """Column counts ``n_{i,0} .. n_{i,hops+1}`` of the bases."""
        return tuple(np.asarray(w).shape[1] for w in self.W)


class DesignFile(StrictModel):
    """The whole design file (:func:`multihop.io.design.design_to_dict`)."""

    format: Literal["multihop-design-1"]
    scenario: str | None = None
    n: int = Field(ge=1)
    period: float
    rate: float
    fingerprint: dict[str, Any] | None = None   # compared by fingerprint_mismatch
    agents: list[AgentEntry]

    @model_validator(mode="after")
    def _senders(self) -> DesignFile:
        by_name = {a.name: a for a in self.agents}
        for i, a in enumerate(self.agents):
            for k, g in enumerate(a.N):
                f = f"agents[{i}].N[{k}]"
                sender = by_name.get(g.sender)
                if sender is None:
                    raise InvalidInputError.at_field(
                        f"= {g.sender!r} is not an agent of the file (agents:"
                        f" {', '.join(repr(n) for n in by_name)})", f"{f}.from")
                rows = a.dims[g.hop] if g.hop < len(a.dims) else 0
                cols = sender.dims[g.hop - 1] if g.hop - 1 < len(sender.dims) else 0
                got = np.asarray(g.gain)
                if fit_matrix(got, rows, cols) is None:
                    raise InvalidInputError.at_field(
                        f"has shape {got.shape}; expected ({rows}, {cols})"
                        f" (n_{{i,{g.hop}}} x n_{{j,{g.hop - 1}}} from the bases W)", f"{f}.gain")
        return self


def validate_design_file(data: Any, source: str = "design") -> DesignFile:
    """Validate parsed design JSON.

    Raises
    ------
    InvalidInputError
        The first problem found, naming its field path (:func:`design_error`).

    Examples
    --------
    >>> try:
    ...     validate_design_file({"format": "multihop-design-1", "n": "4"}, "d.json")
    ... except InvalidInputError as e:
    ...     print(e.field)
    n
    """
    try:
        return DesignFile.model_validate(data)
    except ValidationError as err:
        raise design_error(err, source, data) from None


def _schema_at(loc: Loc) -> Any:
    tp: Any = DesignFile
    for key in loc:
        if key == "from" and tp is GainEntry:
            key = "sender"
        tp = schema_child(tp, key)
        if tp is None:
            return None
    return tp


def _describe(tp: Any) -> str:
    tp = strip_optional(tp)
    if is_model(tp) or get_origin(tp) is dict:
        return "an object"
    if get_origin(tp) is list and describe_type(get_args(tp)[0]).startswith("a matrix"):
        return "a list of matrices (each a list of rows of numbers)"
    text = describe_type(tp)
    return "a list of objects" if text == "an array of tables" else text


_JSON_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
               list: "a list", dict: "an object", type(None): "null"}


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _error_text(err: Mapping[str, Any], data: Any) -> tuple[str, str]:
    """Message (without source prefix) and dotted path for one pydantic error."""
    loc = tuple(err["loc"])
    kind, value = err["type"], err.get("input")
    if kind == "value_error" and isinstance(err.get("ctx", {}).get("error"), InvalidInputError):
        model_err = err["ctx"]["error"]
        loc = join_loc(loc, model_err.field)
        shown = display_loc(loc, data)
        detail = model_err.detail
        return (f"`{shown}` {detail}" if detail else f"`{shown}`: {model_err}"), format_loc(loc)
    path, shown = format_loc(loc), display_loc(loc, data)
    if kind == "extra_forbidden":
        keys = allowed_keys(_schema_at(loc[:-1]))
        if _schema_at(loc[:-1]) is GainEntry:
            keys = tuple("from" if k == "sender" else k for k in keys)
        return f"unknown key `{shown}`; allowed keys: {', '.join(keys)}", path
    expected = _describe(_schema_at(loc))
    if kind == "missing":
        return (f"`{shown}` ({expected}) is required but missing (corrupted design file?):"
                " run `multihop design` again"), path
    if kind == "finite_number":
        return f"`{shown}` = {value} is not finite (corrupted design file?)", path
    if kind == "ragged":
        return f"`{shown}` {err['msg']}", path
    if kind == "greater_than_equal":
        return f"`{shown}` must be >= {err['ctx']['ge']}; got {_short(value)}", path
    got = _JSON_NAMES.get(type(value), type(value).__name__)
    return f"`{shown}` must be {expected}; got {got} {_short(value)}", path


def _format_error(data: Any) -> InvalidInputError | None:
    got = data.get("format") if isinstance(data, Mapping) else type(data).__name__
    if got == DESIGN_FORMAT:
        return None
    return InvalidInputError(
        f"not a multihop design file (format {got!r}; expected {DESIGN_FORMAT!r})", "format")


def design_error(err: ValidationError, source: str, data: Any) -> InvalidInputError:
    """One readable error for a failed validation of the design ``data`` read from ``source``.

    A wrong format tag (or no object at all) is reported as such; otherwise
    the first problem, with the number of further ones; its path becomes the
    ``field`` of the error.
    """
    wrong = _format_error(data)
    if wrong is not None:
        return InvalidInputError(f"{source}: {wrong}", wrong.field)
    errors = sorted(err.errors(), key=lambda e: e["type"] == "value_error")
    message, path = _error_text(errors[0], data)
    more = len(errors) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    out = InvalidInputError(f"{source}: {message}{tail}", field=path)
    cause = errors[0].get("ctx", {}).get("error")
    out.__cause__ = cause if isinstance(cause, InvalidInputError) else err
    return out
