"""Pydantic schema of the scenario TOML file: it validates the format once and builds the model.

Each table of the file has a model here; validating one returns the
:mod:`multihop.model` dataclass it describes (``[plant]`` gives a
:class:`~multihop.model.Plant`, each ``[[agents]]`` an
:class:`~multihop.model.Agent`, the whole file a
:class:`~multihop.model.Scenario`). Checks of the *format* (known keys,
required keys, types, finite numbers, rectangular matrices) are pydantic's;
checks of the *meaning* (shapes against ``n``, bounds that depend on the
period, agent names) are the dataclasses' own, run inside the validator of
the table they belong to, so every error carries pydantic's ``loc``
(:mod:`multihop.io.scenario_errors` turns it into a message).

The models are strict: a string is never read as a number, a float never as an
integer and a boolean never as either; integers are accepted where a float is
expected. TOML's ``nan`` and ``inf`` literals are rejected. Matrices and
vectors may also be given as numpy arrays (when a parsed dict is validated).
"""

from __future__ import annotations

import types
from collections.abc import Sequence
from typing import Annotated, Any, Literal, Union, cast, get_args, get_origin

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidatorFunctionWrapHandler,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..model import (
    Agent,
    DesignSpec,
    DisturbanceSpec,
    Dropout,
    InputSignal,
    Network,
    Plant,
    Scenario,
    SimulationSpec,
    TimingSpec,
)

__all__ = [
    "Matrix",
    "ScenarioModel",
    "StrictModel",
    "Vector",
    "allowed_keys",
    "describe_type",
    "is_model",
    "is_string_leaf",
    "schema_at",
    "schema_child",
    "strip_optional",
    "validate_scenario",
]

Loc = Sequence[str | int]


# ---------------------------------------------------------------------------
# numpy-aware types
# ---------------------------------------------------------------------------


def _from_numpy(value: Any) -> Any:
    """numpy arrays (and scalars) to plain lists, so the strict list schema reads them."""
    return value.tolist() if isinstance(value, np.ndarray | np.generic) else value


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def _matrix(rows: list[list[float]]) -> NDArray[np.float64]:
    for i, row in enumerate(rows[1:], start=1):
        if len(row) != len(rows[0]):
            raise PydanticCustomError(
                "ragged",
                "is ragged: row {row} has {got} entries but row 0 has {want}; every row must"
                " have the same number of entries",
                {"row": i, "got": len(row), "want": len(rows[0])},
            )
    return _readonly(np.array(rows, dtype=float).reshape(len(rows), -1 if rows else 0))


#: a matrix given as a list of rows of numbers (``[]``: no rows), read as a read-only array
Matrix = Annotated[list[list[float]], BeforeValidator(_from_numpy), AfterValidator(_matrix)]
#: a flat list of numbers, read as a read-only array
Vector = Annotated[list[float], BeforeValidator(_from_numpy),
                   AfterValidator(lambda v: _readonly(np.array(v, dtype=float)))]


# ---------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------


class StrictModel(BaseModel):
    """The base of every table of the scenario and design files: unknown keys, wrong types
    (no coercion) and non-finite numbers are errors."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False,
                              arbitrary_types_allowed=True)


class _Builds(StrictModel):
    """A table whose validation returns the model object it describes (:meth:`build`).

    Errors raised by the object's constructor are reported by pydantic at the
    table's ``loc``, the constructor's own ``field`` naming the key inside.
    """

    @model_validator(mode="wrap")
    @classmethod
    def _build(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        return handler(data).build()

    def build(self) -> Any:  # pragma: no cover - every table defines it
        raise NotImplementedError


class PlantModel(_Builds):
    """``[plant]``."""

    A: Matrix
    B: Matrix | None = None
    states: list[str] | None = None
    units: list[str] | None = None

    def build(self) -> Plant:
        """The :class:`~multihop.model.Plant`."""
        return Plant(np.asarray(self.A),  # validated: already a read-only array
                     None if self.B is None else np.asarray(self.B),
                     None if self.states is None else tuple(self.states),
                     None if self.units is None else tuple(self.units))


class AgentModel(_Builds):
    """One ``[[agents]]`` table."""

    name: str
    C: Matrix
    inputs: list[int] | None = None

    def build(self) -> Agent:
        """The :class:`~multihop.model.Agent` (``C = []``: no sensor)."""
        return Agent(self.name, np.asarray(self.C),
                     None if self.inputs is None else tuple(self.inputs))


class NetworkModel(_Builds):
    """``[network]`` (a ``graph = "file"`` is read into ``edges`` before validation)."""

    period: float
    edges: list[list[str]]
    graph: str | None = None   # read into edges by multihop.io.external before validation

    def build(self) -> Network:
        """The :class:`~multihop.model.Network`."""
        return Network(tuple(tuple(e) for e in self.edges), self.period)  # type: ignore[misc]


class DesignModel(_Builds):
    """``[design]``."""

    rate: float
    local_abscissa: float | None = None
    consensus_radius: float | None = None
    consensus: str = "graded"
    objective: str = "rate"

    def build(self) -> DesignSpec:
        """The :class:`~multihop.model.DesignSpec`, as written (defaults left unresolved)."""
        return DesignSpec(self.rate, self.local_abscissa, self.consensus_radius, self.consensus,
                          self.objective)


class DisturbancesModel(_Builds):
    """``[simulation.disturbances]``."""

    process: float = 0.0
    measurement: float = 0.0
    communication: float = 0.0
    kind: Literal["ball", "box", "gaussian"] = "ball"

    def build(self) -> DisturbanceSpec:
        """The :class:`~multihop.model.DisturbanceSpec`."""
        return DisturbanceSpec(self.process, self.measurement, self.communication, self.kind)


class TimingModel(_Builds):
    """``[simulation.timing]``."""

    jitter: float = 0.0
    delay: float = 0.0
    loss: float = 0.0

    def build(self) -> TimingSpec:
        """The :class:`~multihop.model.TimingSpec`."""
        return TimingSpec(self.jitter, self.delay, self.loss)


class DropoutModel(_Builds):
    """One ``[[simulation.dropout]]`` table."""

    agent: str
    start: float
    stop: float

    def build(self) -> Dropout:
        """The :class:`~multihop.model.Dropout`."""
        return Dropout(self.agent, self.start, self.stop)


class InputsModel(_Builds):
    """``[simulation.inputs]`` (a ``file = "..."`` is read into ``t`` and ``u`` first)."""

    t: Vector
    u: Matrix
    interpolation: Literal["previous", "linear"] = "previous"
    file: str | None = None    # read into t and u by multihop.io.external before validation

    def build(self) -> InputSignal:
        """The :class:`~multihop.model.InputSignal`."""
        return InputSignal(np.asarray(self.t), np.asarray(self.u), self.interpolation)


class SimulationModel(_Builds):
    """``[simulation]``."""

    duration: float
    x0: Vector
    xhat0: Matrix | None = None
    hold_step: float | None = None
    seed: int = 0
    timer0: float = 0.0
    # the defaults are the built objects (pydantic does not validate defaults)
    disturbances: DisturbancesModel = Field(default_factory=DisturbanceSpec)  # type: ignore[assignment]
    timing: TimingModel = Field(default_factory=TimingSpec)  # type: ignore[assignment]
    dropout: list[DropoutModel] = []
    inputs: InputsModel | None = None

    def build(self) -> SimulationSpec:
        """The :class:`~multihop.model.SimulationSpec` (checked against the scenario later)."""
        xhat0 = None if self.xhat0 is None else np.asarray(self.xhat0)
        return SimulationSpec(self.duration, np.asarray(self.x0), xhat0, self.hold_step,
                              self.seed, self.timer0, cast(DisturbanceSpec, self.disturbances),
                              cast(TimingSpec, self.timing),
                              tuple(cast(list[Dropout], self.dropout)),
                              cast(InputSignal | None, self.inputs))


class ScenarioModel(_Builds):
    """The whole file."""

    name: str = "scenario"
    plant: PlantModel
    agents: list[AgentModel]
    network: NetworkModel
    design: DesignModel
    simulation: SimulationModel | None = None
    runtime: dict[str, Any] | None = None   # [runtime]: read by multihop.runtime.config

    def build(self) -> Scenario:
        """The :class:`~multihop.model.Scenario`, its simulation checked against it.

        The simulation is stored as written (``hold_step`` and ``xhat0`` stay
        ``None`` when absent): the run resolves them against the scenario it is
        given (:func:`~multihop.simulation.settings.resolve_settings`).
        """
        plant, network = cast(Plant, self.plant), cast(Network, self.network)
        agents = tuple(cast(list[Agent], self.agents))
        sc = Scenario(plant, agents, network, cast(DesignSpec, self.design), name=self.name)
        sim = cast(SimulationSpec | None, self.simulation)
        if sim is None:
            return sc
        sim.resolved(period=network.period, n=sc.n, names=sc.names,
                     ninputs=plant.ninputs)  # the checks, once
        return sc.replace(simulation=sim)


def validate_scenario(data: Any) -> Scenario:
    """Validate parsed TOML data and build the :class:`~multihop.model.Scenario`.

    Raises
    ------
    pydantic.ValidationError
        Every problem found, each with its ``loc``; the meaning checks of a
        table (``value_error``) carry the model's :class:`InvalidInputError`
        in ``ctx["error"]``.
    """
    return cast(Scenario, ScenarioModel.model_validate(data))


# ---------------------------------------------------------------------------
# Walking the schema (used for error messages and for overrides)
# ---------------------------------------------------------------------------


def strip_optional(tp: Any) -> Any:
    """``X | None`` and ``Annotated[X, ...]`` -> ``X``."""
    if get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return strip_optional(args[0])
    return tp


def is_model(tp: Any) -> bool:
    """True when ``tp`` is a table of the schema (a pydantic model class)."""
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
    tp = strip_optional(tp)
    if isinstance(key, int):
        if get_origin(tp) in (list, tuple):
            return strip_optional(get_args(tp)[0])
        return None
    if is_model(tp) and key in tp.model_fields:
        return strip_optional(tp.model_fields[key].annotation)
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
    tp = strip_optional(tp)
    return tuple(tp.model_fields) if is_model(tp) else ()


def describe_type(tp: Any) -> str:
    """Plain-words description of a schema type, for messages.

    Examples
    --------
    >>> describe_type(schema_at(["agents", 0, "C"]))
    'a matrix (a list of rows of numbers)'
    """
    tp = strip_optional(tp)
    if is_model(tp):
        return "a table"
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if get_origin(tp) is list:
        inner = strip_optional(get_args(tp)[0])
        if inner is float:
            return "a list of numbers"
        if is_model(inner):
            return "an array of tables"
        if get_origin(inner) is list and strip_optional(get_args(inner)[0]) is float:
            return "a matrix (a list of rows of numbers)"
        if get_origin(inner) is list:
            return "a list of [sender, receiver] pairs"
        return "a list"
    return {float: "a number", int: "an integer", str: "a string"}.get(tp, str(tp))


def is_string_leaf(tp: Any) -> bool:
    """Whether values at this schema type are strings (``str`` or a string literal)."""
    tp = strip_optional(tp)
    return tp is str or get_origin(tp) is Literal
