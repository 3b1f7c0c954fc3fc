"""``multihop check``: validate a scenario file (and a design file) without computing anything.

Everything the file layer checks is run, and every problem is kept instead
of the first: TOML syntax, the schema (known keys, types, shapes against
``n``, names), the files the scenario refers to (``network.graph``,
``simulation.inputs.file``), and a design file's fingerprint against the
scenario. No decomposition, design or certificate is computed (``analyze``
does that).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
from pydantic import ValidationError

from ..exceptions import InvalidInputError
from ..gains import STRUCTURE_RTOL
from ..model import Scenario
from .design import load_design
from .external import read_external
from .overrides import apply_overrides
from .scenario_errors import scenario_problems
from .scenario_schema import validate_scenario

__all__ = ["FileCheck", "check_files"]


@dataclass(frozen=True)
class FileCheck:
    """What :func:`check_files` found.

    Attributes
    ----------
    source : str
        The scenario file.
    problems : tuple of str
        One line per problem (empty: the files are valid).
    summary : tuple of str
        What the scenario holds, one line per table (empty when it is invalid).
    scenario : Scenario or None
        The validated scenario (``None`` when invalid).
    """

    source: str
    problems: tuple[str, ...]
    summary: tuple[str, ...]
    scenario: Scenario | None

    @property
    def ok(self) -> bool:
        """True when there is no problem."""
        return not self.problems


def check_files(path: str | os.PathLike[str], design: str | os.PathLike[str] | None = None,
                overrides: Sequence[str] = ()) -> FileCheck:
    """Validate the scenario file ``path`` and, if given, the design file against it.

    Examples
    --------
    >>> import tempfile
    >>> from multihop.io.scenario import example_text
    >>> f = Path(tempfile.mkdtemp()) / "s.toml"
    >>> _ = f.write_text(example_text("paper").replace("rate = 1.0", "rate = -1.0"))
    >>> check_files(f).problems[0].endswith("`design.rate` must be > 0; got -1.0")
    True
    """
    source = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        return FileCheck(source, (f"{source}: cannot read the file ({err})",), (), None)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        return FileCheck(source, (f"{source}: invalid TOML: {err}",), (), None)
    try:
        data = apply_overrides(data, overrides) if overrides else data
        data = read_external(data, Path(source).parent)
    except InvalidInputError as err:
        return FileCheck(source, (f"{source}: {err}",), (), None)
    try:
        sc = validate_scenario(data)
    except ValidationError as err:
        return FileCheck(source, tuple(scenario_problems(err, source, data)), (), None)
    problems: list[str] = []
    summary = list(_summary(sc))
    if design is not None:
        try:
            obs = load_design(design, sc)
            summary.append(f"design: {os.fspath(design)} matches the scenario (fingerprint,"
                           " agents, shapes)")
            if obs.structure_residual > STRUCTURE_RTOL:
                problems.append(
                    f"{os.fspath(design)}: the stored bases are not a multi-hop decomposition"
                    f" of this plant and network (hop-pattern residual"
                    f" {obs.structure_residual:.3g} > {STRUCTURE_RTOL:g}): certificates refuse"
                    " it; redesign with `multihop design`")
        except InvalidInputError as err:
            problems.append(str(err))
    return FileCheck(source, tuple(problems), tuple(summary), sc)


def _summary(sc: Scenario) -> list[str]:
    pl = sc.plant
    g = sc.network.to_digraph(sc.names)
    strongly = sc.p == 1 or nx.is_strongly_connected(g)
    lonely = [a.name for a in sc.agents if a.m == 0 and not sc.in_neighbours[sc.index[a.name]]]
    lines = [
        f"scenario {sc.name!r}",
        f"plant: n = {pl.n} states ({', '.join(pl.labels)}), q = {pl.ninputs} known"
        f" input{'s' if pl.ninputs != 1 else ''}",
        f"agents: p = {sc.p} ({', '.join(f'{a.name}: m = {a.m}' for a in sc.agents)})",
        f"network: {len(sc.network.edges)} edges, period {sc.network.period:g} s,"
        f" {'strongly connected' if strongly else 'not strongly connected'}",
        f"design request: rate {sc.design.rate:g}, consensus {sc.design.consensus!r}",
    ]
    partial = [f"{a.name}: {list(a.inputs)}" for a in sc.agents if a.inputs is not None]
    if pl.ninputs and partial:
        lines.append(f"inputs known: {', '.join(partial)}; the others know every input")
    if lonely:
        lines.append(f"note: {', '.join(map(repr, lonely))} have no sensor and no"
                     " in-neighbour (run `multihop analyze` for detectability)")
    sim = sc.simulation
    if sim is not None:
        u = "no inputs" if sim.inputs is None else \
            f"inputs table of {sim.inputs.t.size} rows ({sim.inputs.interpolation})"
        lines.append(f"simulation: duration {sim.duration:g} s, {u}")
    return lines
