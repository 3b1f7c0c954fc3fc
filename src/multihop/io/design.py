"""The design JSON file (format ``multihop-design-1``).

Design file (``"format": "multihop-design-1"``)::

    {"format": "multihop-design-1", "scenario": NAME, "n": 4, "period": 0.1, "rate": 1.0,
     "agents": [{"name": "1", "hops": 1,
                 "W": [W_0, ..., W_{hops+1}],   # each n rows of n_{i,r} numbers
                 "L": L,                         # n_{i,0} rows of m_i numbers; [] if n_{i,0}=0
                 "N": [{"hop": r, "from": "4", "gain": N_ijr}, ...]},   # n_{i,r} x n_{j,r-1}
                ...]}

Agents are in scenario order. The file also carries a ``"fingerprint"`` of
what the design was computed for (:func:`design_fingerprint`: hashes of the
plant ``A``, of each agent's ``C`` and of the edges, the period and the
resolved design targets). Reading a design back refuses one made for another
scenario in one line that names what differs, then checks it against the
scenario (dimensions, agent names, rate, period, in-neighbours) and checks
that every ``W_i`` is orthogonal, then recomputes all diagnostics from the
gains, so the observer read back is the one that was written.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..decomposition import AgentDecomposition, Decomposition
from ..exceptions import InvalidInputError
from ..gains import (
    ConsensusGain,
    DesignTargets,
    ObserverDesign,
    assemble_design,
    resolve_targets,
)
from ..model import Scenario
from .design_schema import DESIGN_FORMAT, fit_matrix, validate_design_file
from .files import atomic_write
from .scenario_errors import display_loc, format_loc

__all__ = ["DESIGN_FORMAT", "design_fingerprint", "design_from_dict",
           "design_to_dict", "fingerprint_mismatch", "load_design", "save_design"]

Array = NDArray[np.float64]


def _digest(*arrays: Any) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(repr(a.shape).encode())
        h.update((a + 0.0).tobytes())  # + 0.0: -0.0 and 0.0 hash alike
    return h.hexdigest()[:16]


def design_fingerprint(scenario: Scenario, targets: DesignTargets | None = None
                       ) -> dict[str, Any]:
    """What a design is computed for: plant, sensors, edges, period and targets.

    The targets are the scenario's request resolved against its period
    (:func:`~multihop.gains.resolve_targets`), so that a default radius and
    the same radius written out give the same fingerprint; ``targets``
    replaces them (a design's own :attr:`~multihop.gains.ObserverDesign.targets`).

    Parameters
    ----------
    scenario : Scenario
        The scenario the design is (or would be) computed for.
    targets : DesignTargets, optional
        Resolved targets to record instead of the scenario's request.

    Returns
    -------
    dict
        ``plant``, ``sensors`` (per agent), ``edges``: SHA-256 hashes;
        ``period`` and ``targets`` as values.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> a = design_fingerprint(example_scenario("paper"))
    >>> b = design_fingerprint(example_scenario("paper", overrides=["plant.A[0][1]=2"]))
    >>> sorted(a), fingerprint_mismatch(b, a)
    (['edges', 'period', 'plant', 'sensors', 'targets'], 'the plant A differs')
    """
    d = resolve_targets(scenario.design, scenario.network.period) if targets is None else targets
    edges = "\n".join(f"{s}->{r}" for s, r in scenario.network.edges)
    return {
        "plant": _digest(scenario.plant.A),
        "sensors": {a.name: _digest(a.C) for a in scenario.agents},
        "edges": hashlib.sha256(edges.encode()).hexdigest()[:16],
        "period": scenario.network.period,
        "targets": {"rate": d.rate, "local_abscissa": d.local_abscissa,
                    "consensus_radius": d.consensus_radius, "consensus": d.consensus},
    }


def fingerprint_mismatch(stored: Any, current: dict[str, Any]) -> str | None:
    """What differs between a stored fingerprint and the scenario's, in words.

    Parameters
    ----------
    stored : object
        The fingerprint read from a design file (anything: it is checked).
    current : dict
        :func:`design_fingerprint` of the scenario at hand.

    Returns
    -------
    str or None
        The differences joined by ``"; "``; ``None`` if nothing differs.
    """
    if not isinstance(stored, dict):
        return "the fingerprint is unreadable"
    why = []
    if stored.get("plant") != current["plant"]:
        why.append("the plant A differs")
    sensors = stored.get("sensors")
    if isinstance(sensors, dict):
        changed = [n for n, h in current["sensors"].items() if n in sensors and sensors[n] != h]
        if changed:
            why.append(f"the sensors C of {', '.join(f'agent {n!r}' for n in changed)} differ")
    if stored.get("edges") != current["edges"]:
        why.append("the edges differ")
    if stored.get("period") != current["period"]:
        why.append(f"the period differs ({stored.get('period')} in the design,"
                   f" {current['period']} here)")
    targets = stored.get("targets")
    if isinstance(targets, dict):
        why += [f"design.{k} differs ({targets.get(k)!r} in the design, {v!r} here)"
                for k, v in current["targets"].items() if targets.get(k) != v]
    return "; ".join(why) or None


def _rows(a: Array) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(a)]


def design_to_dict(design: ObserverDesign) -> dict[str, Any]:
    """The design as a JSON-ready dict (format ``multihop-design-1``).

    Parameters
    ----------
    design : ObserverDesign
        The design to store.

    Returns
    -------
    dict
        Per agent its hops, bases ``W`` and gains ``L``, ``N``; the period,
        the rate and the fingerprint (:func:`design_fingerprint`).
    """
    sc = design.scenario
    agents = []
    for i, ag in enumerate(design.decomposition.agents):
        agents.append({
            "name": ag.name,
            "hops": ag.hops,
            "W": [_rows(w) for w in ag.W],
            "L": _rows(design.L[i]) if design.L[i].shape[0] else [],
            "N": [{"hop": g.hop, "from": sc.agents[g.sender].name, "gain": _rows(g.gain)}
                  for g in design.N[i]],
        })
    return {"format": DESIGN_FORMAT, "scenario": sc.name, "n": sc.n,
            "period": sc.network.period, "rate": design.rate,
            "fingerprint": design_fingerprint(sc, design.targets), "agents": agents}


def save_design(design: ObserverDesign, path: str | os.PathLike[str], *,
                force: bool = True) -> Path:
    """Write the design JSON atomically.

    Parameters
    ----------
    design : ObserverDesign
        The design to store (:func:`design_to_dict`).
    path : path-like
        Destination ``.json`` file; its folder must exist.
    force : bool
        Replace an existing file (default); with False it is refused.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InvalidInputError
        A missing folder, or an existing file with ``force=False``
        (:class:`~multihop.exceptions.OutputExistsError`).
    """
    text = json.dumps(design_to_dict(design), indent=1)
    return atomic_write(path, lambda p: p.write_text(text + "\n"), force=force)


def design_from_dict(data: Any, scenario: Scenario, source: str = "design") -> ObserverDesign:
    """Rebuild an :class:`ObserverDesign` from :func:`design_to_dict` output.

    The format is validated once (:mod:`multihop.io.design_schema`); what is
    checked here is what needs the scenario: the fingerprint, ``n``, the
    period, the rate, the agent names, the in-neighbours of each gain, the
    shapes of ``W`` and ``L`` and the orthogonality of each ``W_i``.

    Parameters
    ----------
    data : object
        The parsed JSON (anything: it is checked).
    scenario : Scenario
        The scenario the design must belong to (its fingerprint must match).
    source : str
        Name of the input in error messages (e.g. the file name).

    Returns
    -------
    ObserverDesign
        Reassembled over ``scenario``, its diagnostics recomputed from the gains.

    Raises
    ------
    InvalidInputError
        Wrong format, a design made for another scenario, or corrupted content;
        the message names the field path (``agents[1] (agent "2").N[0].gain``).
    """
    f = validate_design_file(data, source)

    def bad(msg: str, loc: tuple[str | int, ...]) -> InvalidInputError:
        shown = display_loc(loc, data)
        return InvalidInputError(f"{source}: `{shown}` {msg}" if loc else f"{source}: {msg}",
                                 format_loc(loc))

    if "fingerprint" in data:   # validated: data is a dict
        why = fingerprint_mismatch(f.fingerprint, design_fingerprint(scenario))
        if why is not None:
            raise InvalidInputError(f"{source}: made for another scenario ({why}): run"
                                    " `multihop design` again", "fingerprint")
    n = scenario.n
    if f.n != n:
        raise InvalidInputError(
            f"{source}: made for a plant with n = {f.n} states; this scenario has n = {n}:"
            " the design belongs to another scenario, run `multihop design` again", "n")
    for key, value, mine in (("period", f.period, scenario.network.period),
                             ("rate", f.rate, scenario.design.rate)):
        if not math.isclose(value, mine, rel_tol=1e-12):
            raise InvalidInputError(f"{source}: made for {key} = {value}; this scenario has"
                                    f" {key} = {mine}: run `multihop design` again", key)
    names = [a.name for a in f.agents]
    if names != list(scenario.names):
        raise InvalidInputError(f"{source}: agents {names} differ from the scenario's"
                                f" {list(scenario.names)}: the design belongs to another"
                                " scenario", "agents")
    decs: list[AgentDecomposition] = []
    Ls: list[Array] = []
    A = scenario.plant.A
    for i, a in enumerate(f.agents):
        Ws = []
        for r, w in enumerate(a.W):
            fitted = fit_matrix(np.asarray(w), n, np.asarray(w).shape[1])
            if fitted is None:
                raise bad(f"has {np.asarray(w).shape[0]} rows; expected n = {n}",
                          ("agents", i, "W", r))
            Ws.append(fitted)
        Wi = np.hstack(Ws)
        if Wi.shape != (n, n) or not np.allclose(Wi.T @ Wi, np.eye(n), atol=1e-8):
            raise bad("the bases do not form an orthogonal n x n matrix (corrupted file?)",
                      ("agents", i, "W"))
        dims = [w.shape[1] for w in Ws]
        Wl = Ws[-1]
        eigs = np.linalg.eigvals(Wl.T @ A @ Wl) if Wl.shape[1] else np.zeros(0, complex)
        slow = float(np.max(eigs.real)) if eigs.size else -math.inf
        decs.append(AgentDecomposition(
            name=scenario.names[i], index=i, hops=a.hops, W=tuple(Ws),
            observable_dims=tuple(int(x) for x in np.cumsum(dims[:-1])),
            unobservable_eigenvalues=eigs.astype(complex), margin=-slow - f.rate,
            decisions=()))
        m = scenario.agents[i].m
        L = fit_matrix(np.asarray(a.L), dims[0], m)
        if L is None:
            raise bad(f"has shape {np.asarray(a.L).shape}; expected ({dims[0]}, {m})"
                      f" (n_{{i,0}} x m_i)", ("agents", i, "L"))
        Ls.append(L)
    decomposition = Decomposition(scenario, f.rate, tuple(decs), math.nan, 0.0)
    N_final = []
    for i, a in enumerate(f.agents):
        out = []
        for k, g in enumerate(a.N):
            j = scenario.index[g.sender]
            if j not in scenario.in_neighbours[i]:
                raise bad(f"= {g.sender!r} is not an in-neighbour of {a.name!r} in this"
                          " scenario's network: the design belongs to another network",
                          ("agents", i, "N", k, "from"))
            gain = fit_matrix(np.asarray(g.gain), decs[i].dims[g.hop], decs[j].dims[g.hop - 1])
            assert gain is not None  # shape checked by the schema
            out.append(ConsensusGain(i, j, g.hop, gain))
        expected = {(r, j) for r in range(1, a.hops + 1) for j in scenario.in_neighbours[i]}
        if {(g.hop, g.sender) for g in out} != expected or len(out) != len(expected):
            raise bad(f"expected one gain per hop 1..{a.hops} and in-neighbour",
                      ("agents", i, "N"))
        N_final.append(tuple(sorted(out, key=lambda g: (g.hop, scenario.in_neighbours[i]
                                                        .index(g.sender)))))
    return assemble_design(scenario, decomposition, tuple(Ls), tuple(N_final))


def load_design(path: str | os.PathLike[str], scenario: Scenario) -> ObserverDesign:
    """Read a design JSON written by :func:`save_design` and check it against ``scenario``.

    Parameters
    ----------
    path : path-like
        The design ``.json`` file.
    scenario : Scenario
        The scenario the design must belong to (same plant, sensors, edges,
        period and targets); the design is rebuilt over it.

    Returns
    -------
    ObserverDesign

    Raises
    ------
    InvalidInputError
        Missing or unreadable file, invalid JSON, or a design for another scenario.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise InvalidInputError(f"cannot read design file {str(path)!r}: {err.strerror}",
                                "design") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InvalidInputError(f"{path}: invalid JSON at line {err.lineno} column {err.colno}:"
                                f" {err.msg} (corrupted design file?)", "design") from err
    return design_from_dict(data, scenario, source=str(path))
