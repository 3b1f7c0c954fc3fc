"""Scenario files: TOML -> validated :class:`~multihop.model.Scenario`, and back.

A scenario file holds the plant, the agents, the network, the design request
and, optionally, the simulation settings. Reading one goes through two
stages, each with messages that start with the file name and name the field as
a dotted path (``agents[2] (agent "3").C``, ``simulation.timing.jitter``):

1. TOML syntax (:mod:`tomllib`, with line and column);
2. one pydantic validation (:mod:`multihop.io.scenario_schema`) that checks
   the format (known keys, required keys, types, finite numbers) and builds
   the dataclasses of :mod:`multihop.model`, whose own checks (shapes against
   ``n``, bounds that depend on the period, names of agents) run inside it;
   :mod:`multihop.io.scenario_errors` words the first problem from its ``loc``.

Overrides ``path=value`` (:func:`~multihop.io.overrides.apply_overrides`) edit
the parsed TOML first, so they are validated exactly like the file.
:func:`dumps_scenario` writes a scenario back (with :mod:`tomli_w`) as TOML that
reads back to the same scenario; the design is written as the user gave it.

See ``multihop/examples/paper.toml`` (:func:`example_text`) for a commented
file.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from ..exceptions import InvalidInputError
from ..model import Scenario
from .external import read_external
from .overrides import apply_overrides
from .scenario_errors import scenario_error
from .scenario_schema import validate_scenario

__all__ = [
    "dumps_scenario",
    "example_scenario",
    "example_text",
    "list_examples",
    "load_scenario",
    "parse_scenario",
    "save_scenario",
    "scenario_to_dict",
]


def parse_scenario(
    text_or_dict: str | Mapping[str, Any],
    source: str = "<string>",
    *,
    overrides: Sequence[str] = (),
    base: str | os.PathLike[str] | None = None,
) -> Scenario:
    """Validate a scenario given as TOML text or as an already parsed dict.

    Parameters
    ----------
    text_or_dict : str or mapping
        TOML text, or the dict :func:`tomllib.loads` would return.
    source : str
        Name put at the start of every error message (usually the file name).
    overrides : sequence of str
        ``"dotted.path=value"`` assignments applied first
        (:func:`~multihop.io.overrides.apply_overrides`).
    base : path-like, optional
        Folder of relative file names (``network.graph``,
        ``simulation.inputs.file``, :mod:`multihop.io.external`); default the
        working directory.

    Returns
    -------
    Scenario
        With ``simulation`` a :class:`~multihop.model.SimulationSpec` checked
        against the scenario and kept as written, or ``None``; the design as written.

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
    >>> s.names, s.agents[1].C.shape, s.design.local_abscissa  # as written: a default
    (('a', 'b'), (0, 2), None)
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
        raise InvalidInputError(f"{source}: {err}", err.field) from err
    try:
        data = read_external(data, None if base is None else Path(base))
    except InvalidInputError as err:
        raise InvalidInputError(f"{source}: {err}", err.field) from err
    try:
        return validate_scenario(data)
    except ValidationError as err:
        exc = scenario_error(err, source, data)
        raise exc from exc.__cause__


def load_scenario(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario TOML file.

    Parameters
    ----------
    path : str or path-like
        The file; its name starts every error message.
    overrides : sequence of str
        ``"dotted.path=value"`` assignments
        (:func:`~multihop.io.overrides.apply_overrides`), e.g.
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
    return parse_scenario(text, source, overrides=overrides, base=Path(source).parent)


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """Plain-Python (TOML-ready) form of a scenario, as read by :func:`parse_scenario`.

    The design appears as the user gave it (defaults left out, so they follow
    a changed period); an all-zero ``xhat0`` and an empty dropout list are
    left out (they are the defaults).

    Parameters
    ----------
    scenario : Scenario
        The scenario to convert.

    Returns
    -------
    dict
        Nested dicts, lists, strings and numbers.

    Examples
    --------
    >>> from multihop.model import Agent, DesignSpec, Network, Plant
    >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> scenario_to_dict(s)["design"]
    {'rate': 1.0, 'consensus': 'graded'}
    """
    d = scenario.design
    out: dict[str, Any] = {
        "name": scenario.name,
        "plant": _plant_dict(scenario),
        "agents": [{"name": a.name, "C": a.C.tolist()}
                   | ({} if a.inputs is None else {"inputs": list(a.inputs)})
                   for a in scenario.agents],
        "network": {"period": scenario.network.period,
                    "edges": [list(e) for e in scenario.network.edges]},
        "design": {k: v for k, v in (("rate", d.rate), ("local_abscissa", d.local_abscissa),
                                     ("consensus_radius", d.consensus_radius),
                                     ("consensus", d.consensus)) if v is not None}
        | ({"objective": d.objective} if d.objective != "rate" else {}),
    }
    sim = scenario.simulation
    if sim is None:
        return out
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
    if sim.inputs is not None:
        s["inputs"] = {"t": sim.inputs.t.tolist(), "u": sim.inputs.u.tolist(),
                       "interpolation": sim.inputs.interpolation}
    out["simulation"] = s
    return out


def _plant_dict(scenario: Scenario) -> dict[str, Any]:
    pl = scenario.plant
    out: dict[str, Any] = {"A": pl.A.tolist()}
    if pl.ninputs:
        out["B"] = pl.B.tolist()  # type: ignore[union-attr]  # set by Plant
    if pl.states is not None:
        out["states"] = list(pl.states)
    if pl.units is not None:
        out["units"] = list(pl.units)
    return out


def dumps_scenario(scenario: Scenario) -> str:
    """TOML text of a scenario; :func:`parse_scenario` reads it back to the same scenario.

    Parameters
    ----------
    scenario : Scenario
        The scenario to write.

    Returns
    -------
    str

    Examples
    --------
    >>> from multihop.model import Agent, DesignSpec, Network, Plant
    >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> print(dumps_scenario(s).splitlines()[0])
    name = "scenario"
    >>> scenario_to_dict(parse_scenario(dumps_scenario(s))) == scenario_to_dict(s)
    True
    """
    import tomli_w

    return _rows_on_one_line(tomli_w.dumps(scenario_to_dict(scenario)))


#: an innermost TOML array as tomli_w writes it: one item per line, no nested brackets
_INNER_ARRAY = re.compile(r'\[\n((?:[ \t]*(?:"(?:[^"\\\n]|\\.)*"|[^\[\]"\n])*,\n)+)[ \t]*\]')


def _rows_on_one_line(text: str) -> str:
    """``text`` with each innermost array (a vector, a matrix row, an edge) on one line.

    tomli_w writes one entry per line; a matrix then takes ``n * (n + 2)``
    lines. Items are whole lines ending in ``,`` (a string item never holds a
    raw newline: TOML escapes it), so joining them changes no value.
    """
    def join(m: re.Match[str]) -> str:
        items = [line.strip().removesuffix(",") for line in m.group(1).splitlines()]
        return "[" + ", ".join(items) + "]"

    return _INNER_ARRAY.sub(join, text)


def save_scenario(scenario: Scenario, path: str | os.PathLike[str], *,
                  force: bool = False) -> Path:
    """Write ``scenario`` as a TOML scenario file that :func:`load_scenario` reads back.

    Parameters
    ----------
    scenario : Scenario
        The scenario to write.
    path : path-like
        The ``.toml`` file. Its folder must exist.
    force : bool
        Replace an existing file (otherwise :class:`~multihop.io.OutputExistsError`).

    Returns
    -------
    pathlib.Path
        The file written (atomically: an interrupted write leaves no partial file).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> out = save_scenario(example_scenario("paper"), folder / "mine.toml")
    >>> load_scenario(out).network.period
    0.1
    """
    from .files import atomic_write, check_output_path

    target = check_output_path(path, force=force)
    text = dumps_scenario(scenario)
    return atomic_write(target, lambda tmp: tmp.write_text(text, encoding="utf-8"),
                        force=force)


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

    Parameters
    ----------
    name : str
        The example's name (:func:`list_examples`).

    Returns
    -------
    str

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
    uses, :data:`multihop.experiments.PAPER_OVERRIDES`).

    Parameters
    ----------
    name : str
        A name of :func:`list_examples`.
    overrides : sequence of str
        ``"dotted.path=value"`` assignments
        (:func:`~multihop.io.overrides.apply_overrides`).

    Examples
    --------
    >>> s = example_scenario("paper")
    >>> s.p, s.n, s.network.period, s.design.consensus
    (4, 4, 0.1, 'graded')
    """
    return parse_scenario(example_text(name), source=f"examples/{name}.toml",
                          overrides=overrides)
