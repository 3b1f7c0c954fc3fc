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
from dataclasses import fields
from importlib import resources
from typing import Any

import numpy as np
from pydantic import ValidationError

from . import _scenario_schema as schema
from ._overrides import apply_overrides
from .exceptions import InvalidInputError
from .model import (
    Agent,
    DesignSpec,
    DisturbanceSpec,
    Dropout,
    Network,
    Plant,
    Scenario,
    SimulationSpec,
    TimingSpec,
)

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
