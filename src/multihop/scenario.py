"""Scenario files: TOML -> validated :class:`~multihop.model.Scenario`, and back.

A scenario file holds the plant, the agents, the network, the design request
and, optionally, the simulation settings. Reading one goes through three
stages, each with messages that start with the file name and name the field as
a dotted path (``agents[2].C``, ``simulation.timing.jitter``):

1. TOML syntax (:mod:`tomllib`, with line and column);
2. structure (:mod:`multihop._scenario_schema`, pydantic): known keys, required
   keys, types, finite numbers;
3. meaning: shapes against ``n``, bounds that depend on the period, names of
   agents (:mod:`multihop.model` and :class:`SimulationSpec`).

``--set`` style overrides (:func:`apply_overrides`) edit the parsed TOML before
stage 2, so they are validated exactly like the file. :func:`dumps_scenario`
writes a scenario back as TOML that reads back to the same scenario.

See ``multihop/examples/paper.toml`` (:func:`example_text`) for a commented
file.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from . import _scenario_schema as schema
from ._overrides import apply_overrides
from ._validation import as_matrix, as_positive, as_vector
from .exceptions import InvalidInputError
from .model import Agent, DesignSpec, Network, Plant, Scenario

__all__ = [
    "DisturbanceSpec",
    "Dropout",
    "SimulationSpec",
    "TimingSpec",
    "apply_overrides",
    "dumps_scenario",
    "example_scenario",
    "example_text",
    "list_examples",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
]

DISTURBANCE_KINDS = ("ball", "box", "gaussian")


@dataclass(frozen=True)
class DisturbanceSpec:
    """Bounds on ``sup_t |.|`` of the disturbances, and how they are drawn.

    Parameters
    ----------
    process : float
        Bound on the process disturbance ``d_0`` (>= 0).
    measurement : float
        Bound on each measurement noise ``d_i`` (>= 0).
    communication : float
        Bound on each communication disturbance ``w_ij`` (>= 0).
    kind : {"ball", "box", "gaussian"}
        Distribution of the random selections within the bounds.
    """

    process: float = 0.0
    measurement: float = 0.0
    communication: float = 0.0
    kind: str = "ball"

    def __post_init__(self) -> None:
        for name in ("process", "measurement", "communication"):
            value = as_positive(getattr(self, name), f"simulation.disturbances.{name}",
                                allow_zero=True)
            object.__setattr__(self, name, value)
        if self.kind not in DISTURBANCE_KINDS:
            raise InvalidInputError(
                f"`simulation.disturbances.kind` = {self.kind!r} is unknown; use one of"
                f" {', '.join(repr(k) for k in DISTURBANCE_KINDS)}",
                "simulation.disturbances.kind",
            )


@dataclass(frozen=True)
class TimingSpec:
    """Non-ideal communication: timer jitter, delay and packet loss.

    Parameters
    ----------
    jitter : float
        Half-width ``epsilon_tau`` of the window ``[T - eps, T + eps]`` in which
        each agent's timer fires; ``0 <= jitter < period / 2``.
    delay : float
        Fixed transmission delay in seconds; ``0 <= delay < period``.
    loss : float
        Probability that a message is lost; ``0 <= loss < 1``.
    """

    jitter: float = 0.0
    delay: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        for name in ("jitter", "delay", "loss"):
            value = as_positive(getattr(self, name), f"simulation.timing.{name}", allow_zero=True)
            object.__setattr__(self, name, value)
        if self.loss >= 1:
            raise InvalidInputError(
                f"`simulation.timing.loss` = {self.loss} must lie in [0, 1) (a probability;"
                " 1 would mean no message ever arrives)",
                "simulation.timing.loss",
            )

    def check(self, period: float) -> None:
        """Check the bounds that depend on the exchange period ``T``."""
        if self.jitter >= period / 2:
            raise InvalidInputError(
                f"`simulation.timing.jitter` = {self.jitter} must be < period/2 ="
                f" {period / 2:g} so that consecutive exchanges cannot overlap",
                "simulation.timing.jitter",
            )
        if self.delay >= period:
            raise InvalidInputError(
                f"`simulation.timing.delay` = {self.delay} must be < period = {period:g}"
                " (a message must arrive before the next one is sent)",
                "simulation.timing.delay",
            )


@dataclass(frozen=True)
class Dropout:
    """Agent ``agent`` sends nothing over the time interval ``[start, stop)``."""

    agent: str
    start: float
    stop: float

    def __post_init__(self) -> None:
        if not isinstance(self.agent, str) or not self.agent:
            raise InvalidInputError(
                f"`simulation.dropout.agent` must be an agent name; got {self.agent!r}",
                "simulation.dropout.agent",
            )
        start = as_positive(self.start, "simulation.dropout.start", allow_zero=True)
        stop = as_positive(self.stop, "simulation.dropout.stop", allow_zero=True)
        if stop <= start:
            raise InvalidInputError(
                f"`simulation.dropout.stop` = {stop} must be > start = {start}",
                "simulation.dropout.stop",
            )
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", stop)


@dataclass(frozen=True, eq=False)
class SimulationSpec:
    """What to simulate: horizon, initial conditions, disturbances, timing.

    Parameters
    ----------
    duration : float
        Simulated time in seconds (> 0).
    x0 : array_like, shape (n,)
        Initial plant state.
    xhat0 : array_like, shape (p, n), optional
        Initial estimates, one row per agent; ``None`` means zeros (filled in
        by :meth:`resolved`).
    hold_step : float, optional
        Zero-order-hold step ``h`` of the disturbances; ``period / h`` must be
        an integer. ``None`` means ``period / 100`` (filled in by :meth:`resolved`).
    seed : int
        Seed of :func:`numpy.random.default_rng` (>= 0).
    timer0 : float
        Initial timer value in ``[0, period)``.
    disturbances : DisturbanceSpec
    timing : TimingSpec
    dropout : sequence of Dropout

    Examples
    --------
    >>> spec = SimulationSpec(10.0, [1.0, 0.0]).resolved(period=0.1, n=2, names=("a", "b"))
    >>> spec.hold_step, spec.xhat0.shape
    (0.001, (2, 2))
    """

    duration: float
    x0: NDArray[np.float64]
    xhat0: NDArray[np.float64] | None = None
    hold_step: float | None = None
    seed: int = 0
    timer0: float = 0.0
    disturbances: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    dropout: tuple[Dropout, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "duration", as_positive(self.duration, "simulation.duration"))
        set_(self, "x0", as_vector(self.x0, "simulation.x0"))
        if self.xhat0 is not None:
            set_(self, "xhat0", as_matrix(self.xhat0, "simulation.xhat0"))
        if self.hold_step is not None:
            set_(self, "hold_step", as_positive(self.hold_step, "simulation.hold_step"))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) \
                or self.seed < 0:
            raise InvalidInputError(
                f"`simulation.seed` must be an integer >= 0; got {self.seed!r}", "simulation.seed"
            )
        set_(self, "seed", int(self.seed))
        set_(self, "timer0", as_positive(self.timer0, "simulation.timer0", allow_zero=True))
        for name, cls in (("disturbances", DisturbanceSpec), ("timing", TimingSpec)):
            if not isinstance(getattr(self, name), cls):
                raise InvalidInputError(f"`simulation.{name}` must be a {cls.__name__}",
                                        f"simulation.{name}")
        dropout = tuple(self.dropout)
        for k, d in enumerate(dropout):
            if not isinstance(d, Dropout):
                raise InvalidInputError(f"`simulation.dropout[{k}]` must be a Dropout",
                                        f"simulation.dropout[{k}]")
        set_(self, "dropout", dropout)

    def resolved(self, *, period: float, n: int, names: Sequence[str]) -> SimulationSpec:
        """Return a copy with defaults filled in and checked against the scenario.

        Parameters
        ----------
        period : float
            Exchange period ``T`` of the network.
        n : int
            Number of plant states.
        names : sequence of str
            Agent names, in order (``p = len(names)``).

        Raises
        ------
        InvalidInputError
            ``x0`` or ``xhat0`` of the wrong shape, ``hold_step`` not dividing
            the period, ``timer0``, jitter or delay too large for the period, a
            dropout naming an unknown agent.
        """
        p = len(names)
        if self.x0.shape != (n,):
            raise InvalidInputError(
                f"`simulation.x0` has length {self.x0.size}; expected n = {n}"
                " (one entry per plant state)",
                "simulation.x0",
            )
        xhat0 = np.zeros((p, n)) if self.xhat0 is None else self.xhat0
        if xhat0.shape != (p, n):
            raise InvalidInputError(
                f"`simulation.xhat0` has shape {xhat0.shape[0]}x{xhat0.shape[1]}; expected"
                f" {p}x{n} (one row of n = {n} entries per agent, in the order of [[agents]])",
                "simulation.xhat0",
            )
        h = period / 100 if self.hold_step is None else self.hold_step
        steps = period / h
        if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise InvalidInputError(
                f"`simulation.hold_step` = {h} does not divide the period {period:g}"
                f" (period/hold_step = {steps:.6g}); choose period/N for an integer N,"
                f" e.g. {period / max(1, round(steps)):g}",
                "simulation.hold_step",
            )
        if self.timer0 >= period:
            raise InvalidInputError(
                f"`simulation.timer0` = {self.timer0} must lie in [0, period) = [0, {period:g})",
                "simulation.timer0",
            )
        self.timing.check(period)
        for k, d in enumerate(self.dropout):
            if d.agent not in names:
                raise InvalidInputError(
                    f"`simulation.dropout[{k}].agent` = {d.agent!r} is not an agent; known"
                    f" agents: {', '.join(repr(a) for a in names)}",
                    f"simulation.dropout[{k}].agent",
                )
        return SimulationSpec(self.duration, self.x0, xhat0, h, self.seed, self.timer0,
                              self.disturbances, self.timing, self.dropout)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimulationSpec):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------


def _build(m: schema.ScenarioModel) -> Scenario:
    plant = Plant(schema.rect_matrix(m.plant.A, "plant.A", square=True))
    agents = []
    for k, a in enumerate(m.agents):
        with schema.indexed("agents", k, a.name):
            agents.append(Agent(a.name, schema.rect_matrix(a.C, f"agents[{k}].C", cols=plant.n)))
    network = Network(tuple(tuple(e) for e in m.network.edges), m.network.period)
    design = DesignSpec(m.design.rate, m.design.local_abscissa, m.design.consensus_radius,
                        m.design.consensus)
    simulation = None
    if m.simulation is not None:
        s = m.simulation
        dropout = []
        for k, d in enumerate(s.dropout):
            with schema.indexed("simulation.dropout", k):
                dropout.append(Dropout(d.agent, d.start, d.stop))
        xhat0 = None if s.xhat0 is None else schema.rect_matrix(s.xhat0, "simulation.xhat0")
        simulation = SimulationSpec(
            s.duration, s.x0, xhat0, s.hold_step, s.seed, s.timer0,
            DisturbanceSpec(**s.disturbances.model_dump()),
            TimingSpec(**s.timing.model_dump()), tuple(dropout),
        ).resolved(period=network.period, n=plant.n, names=[a.name for a in agents])
    return Scenario(plant, tuple(agents), network, design, name=m.name, simulation=simulation)


def parse_scenario(
    text_or_dict: str | Mapping[str, Any],
    source: str = "<string>",
    *,
    overrides: Sequence[str] = (),
) -> Scenario:
    """Validate a scenario given as TOML text or as an already parsed dict.

    Parameters
    ----------
    text_or_dict : str or mapping
        TOML text, or the dict :func:`tomllib.loads` would return.
    source : str
        Name put at the start of every error message (usually the file name).
    overrides : sequence of str
        ``"dotted.path=value"`` assignments applied first (:func:`apply_overrides`).

    Returns
    -------
    Scenario
        With ``simulation`` a resolved :class:`SimulationSpec`, or ``None``.

    Raises
    ------
    InvalidInputError
        Invalid TOML, unknown or missing keys, wrong types, or inconsistent
        values; ``.field`` is the dotted path of the offending entry.

    Examples
    --------
    >>> text = '''
    ... [plant]
    ... A = [[0.0, 1.0], [-1.0, 0.0]]
    ... [[agents]]
    ... name = "a"
    ... C = [[1, 0]]
    ... [[agents]]
    ... name = "b"
    ... C = []
    ... [network]
    ... period = 0.1
    ... edges = [["a", "b"]]
    ... [design]
    ... rate = 1.0
    ... '''
    >>> s = parse_scenario(text)
    >>> s.names, s.agents[1].C.shape, s.design.local_abscissa
    (('a', 'b'), (0, 2), -5.0)
    >>> parse_scenario(text.replace("period = 0.1", "period = -1"), "f.toml")
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: f.toml: `network.period` must be > 0; got -1.0
    """
    if isinstance(text_or_dict, str):
        try:
            data: Any = tomllib.loads(text_or_dict)
        except tomllib.TOMLDecodeError as err:
            raise InvalidInputError(
                f"{source}: invalid TOML: {err}; fix the syntax there", None
            ) from err
    elif isinstance(text_or_dict, Mapping):
        data = text_or_dict
    else:
        raise InvalidInputError(
            f"{source}: expected TOML text or a dict; got {type(text_or_dict).__name__}", None
        )
    try:
        data = apply_overrides(data, overrides) if overrides else data
    except InvalidInputError as err:
        raise schema.prefixed(err, source) from err
    try:
        model = schema.ScenarioModel.model_validate(data)
    except ValidationError as err:
        raise schema.name_agents(schema.validation_error(err, source), data) from err
    try:
        return _build(model)
    except InvalidInputError as err:
        raise schema.name_agents(schema.prefixed(err, source), data) from err


def load_scenario(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario TOML file.

    Parameters
    ----------
    path : str or path-like
        The file; its name starts every error message.
    overrides : sequence of str
        ``"dotted.path=value"`` assignments (:func:`apply_overrides`), e.g.
        ``["simulation.timing.jitter=0.01"]``.

    Raises
    ------
    InvalidInputError
        Missing or unreadable file, or any problem listed in :func:`parse_scenario`.
    """
    source = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8")
    except FileNotFoundError as err:
        raise InvalidInputError(
            f"{source}: no such file; check the path, or start from the paper's example with"
            " `multihop example paper > scenario.toml`",
            None,
        ) from err
    except (OSError, UnicodeDecodeError) as err:
        raise InvalidInputError(f"{source}: cannot read the file as UTF-8 text ({err})",
                                None) from err
    return parse_scenario(text, source, overrides=overrides)


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """Plain-Python (TOML-ready) form of a scenario, as read by :func:`parse_scenario`.

    Design defaults appear resolved (the scenario holds them so); an all-zero
    ``xhat0`` and an empty dropout list are left out (they are the defaults).

    Examples
    --------
    >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> scenario_to_dict(s)["design"]["local_abscissa"]
    -5.0
    """
    d = scenario.design
    out: dict[str, Any] = {
        "name": scenario.name,
        "plant": {"A": scenario.plant.A.tolist()},
        "agents": [{"name": a.name, "C": a.C.tolist()} for a in scenario.agents],
        "network": {"period": scenario.network.period,
                    "edges": [list(e) for e in scenario.network.edges]},
        "design": {k: v for k, v in (("rate", d.rate), ("local_abscissa", d.local_abscissa),
                                     ("consensus_radius", d.consensus_radius),
                                     ("consensus", d.consensus)) if v is not None},
    }
    sim = scenario.simulation
    if sim is None:
        return out
    if not isinstance(sim, SimulationSpec):
        raise InvalidInputError(
            f"`simulation` must be a SimulationSpec or None; got {type(sim).__name__}",
            "simulation",
        )
    s: dict[str, Any] = {"duration": sim.duration, "x0": sim.x0.tolist()}
    if sim.xhat0 is not None and np.any(sim.xhat0):
        s["xhat0"] = sim.xhat0.tolist()
    if sim.hold_step is not None:
        s["hold_step"] = sim.hold_step
    s["seed"] = sim.seed
    s["timer0"] = sim.timer0
    s["disturbances"] = {f.name: getattr(sim.disturbances, f.name)
                         for f in fields(sim.disturbances)}
    s["timing"] = {f.name: getattr(sim.timing, f.name) for f in fields(sim.timing)}
    if sim.dropout:
        s["dropout"] = [{"agent": x.agent, "start": x.start, "stop": x.stop} for x in sim.dropout]
    out["simulation"] = s
    return out


def dumps_scenario(scenario: Scenario) -> str:
    """TOML text of a scenario; :func:`parse_scenario` reads it back to the same scenario.

    Examples
    --------
    >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> print(dumps_scenario(s).splitlines()[0])
    name = "scenario"
    >>> scenario_to_dict(parse_scenario(dumps_scenario(s))) == scenario_to_dict(s)
    True
    """
    import tomli_w

    return tomli_w.dumps(scenario_to_dict(scenario))


# ---------------------------------------------------------------------------
# Packaged examples
# ---------------------------------------------------------------------------


def _examples_dir() -> Any:
    return resources.files("multihop").joinpath("examples")


def list_examples() -> tuple[str, ...]:
    """Names of the packaged example scenarios.

    Examples
    --------
    >>> "paper" in list_examples()
    True
    """
    return tuple(sorted(p.name[:-5] for p in _examples_dir().iterdir()
                        if p.name.endswith(".toml")))


def example_text(name: str = "paper") -> str:
    """Commented TOML text of a packaged example (a starting point for new scenarios).

    Raises
    ------
    InvalidInputError
        If there is no example of that name.

    Examples
    --------
    >>> "[network]" in example_text("paper")
    True
    """
    names = list_examples()
    if name not in names:
        raise InvalidInputError(
            f"unknown example {name!r}; available examples: {', '.join(names)}", "example"
        )
    return _examples_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def example_scenario(name: str = "paper", overrides: Sequence[str] = ()) -> Scenario:
    """A packaged example scenario, validated.

    The packaged ``paper`` example uses the recommended default consensus
    targets (``"graded"``); the paper's own setting is one override away,
    ``overrides=["design.consensus=paper"]`` (what ``multihop reproduce paper``
    uses, :data:`multihop.experiments.paper.PAPER_OVERRIDES`).

    Parameters
    ----------
    name : str
        A name of :func:`list_examples`.
    overrides : sequence of str
        ``"dotted.path=value"`` assignments (:func:`apply_overrides`).

    Examples
    --------
    >>> s = example_scenario("paper")
    >>> s.p, s.n, s.network.period, s.design.consensus
    (4, 4, 0.1, 'graded')
    """
    return parse_scenario(example_text(name), source=f"examples/{name}.toml",
                          overrides=overrides)
