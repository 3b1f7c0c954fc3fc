"""What a sweep is: the varied parameters, their values, the points and their seeds.

A sweep varies scenario values given by the same dotted paths as ``--set``
(:func:`multihop.io.scenario.apply_overrides`), with values written as ranges or
lists (:func:`multihop.sweeps.values.parse_values`).

The parameter points are the Cartesian product of the values, in C order (the
last parameter varies fastest). Run ``r`` of a point uses the seed
``point_seed + r``. With ``seeds="independent"`` (default) ``point_seed`` is
drawn by :class:`numpy.random.SeedSequence` from the point's
``simulation.seed`` and a hash of the rest of its scenario
(:func:`point_seed`); with ``seeds="common"`` it is ``simulation.seed`` itself
(common random numbers: every point sees the same noise draws). Either way it
depends on the point's scenario only, so a point can be rerun alone (in a
one-point sweep, or by :func:`multihop.simulate` with the stored ``seed``) and
gives the same numbers; a batch of runs gives the numbers of the single runs.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from ..exceptions import InvalidInputError
from ..io.initial_states import InitialStates
from ..io.overrides import apply_overrides
from ..io.scenario import parse_scenario, scenario_to_dict
from ..model import Scenario
from .initial import RunStarts
from .values import format_bytes, parse_bytes, parse_values, vary_error

__all__ = ["SEED_MODES", "Parameter", "PointPlan", "SweepDefinition", "grid_for", "point_seed"]

#: how seeds are chosen per point (see the module notes)
SEED_MODES = ("independent", "common")

#: dimension names the results use themselves
_RESERVED = ("run", "time")

#: bytes per run kept in the results beside the samples (summaries, seed)
_PER_RUN = 8
#: rough bytes per point (constants, status, reason, notes)
_PER_POINT = 1024


@dataclass(frozen=True)
class Parameter:
    """One varied scenario value.

    Attributes
    ----------
    path : str
        Dotted path, as for ``--set`` (``network.period``).
    name : str
        Dimension name in the results (the last key, ``period``, unless that is
        ambiguous).
    values : tuple
        The values, in order.
    texts : tuple of str
        The override text of each value.
    """

    path: str
    name: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.values) != len(self.texts) or not self.values:
            raise InvalidInputError(f"vary `{self.path}`: values and texts differ in length",
                                    self.path)

    def coordinate(self) -> NDArray[Any]:
        """Values as a coordinate array (numbers, strings, or the texts of lists)."""
        vals = self.values
        if all(isinstance(v, bool) for v in vals):
            return np.array(vals, dtype=bool)
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            return np.array(vals)
        if all(isinstance(v, str) for v in vals):
            return np.array(vals, dtype=str)
        return np.array(self.texts, dtype=str)


def _names(paths: Sequence[str]) -> list[str]:
    last = [re.sub(r"\[\d+\]", "", p.split(".")[-1]) for p in paths]
    out = []
    for p, n in zip(paths, last, strict=True):
        if last.count(n) > 1 or n in _RESERVED or not n.isidentifier():
            n = re.sub(r"\W+", "_", p).strip("_")
        out.append(n)
    return out


def point_seed(scenario: Scenario, mode: str = "independent") -> int:
    """Seed of run 0 at a point (run ``r`` uses this plus ``r``).

    Parameters
    ----------
    scenario : Scenario
        The point's scenario, with its ``[simulation]`` section.
    mode : {"independent", "common"}
        ``"common"``: the scenario's ``simulation.seed``. ``"independent"``:
        62 bits drawn from ``numpy.random.SeedSequence([seed, *h])``, ``h``
        four 32-bit words of the SHA-256 of the scenario's data
        (:func:`~multihop.io.scenario.scenario_to_dict` of the scenario with its
        simulation resolved, without its ``name`` and ``seed``). The seed is
        thus a function of the point's scenario only:
        the same point in another sweep (another order of the parameters, a
        subset of the values, a value given by ``--set``) gets the same runs.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> renamed = sc.replace(name="renamed")
    >>> point_seed(sc) == point_seed(renamed) != point_seed(sc, "common")
    True
    >>> point_seed(sc, "common")
    0
    """
    spec = scenario.simulation
    if spec is None:
        raise InvalidInputError(f"scenario {scenario.name!r} has no [simulation] section: a"
                                " sweep point needs one (duration, x0, seed)", "simulation")
    seed = int(spec.seed)
    if mode == "common":
        return seed
    sim = spec.resolved(period=scenario.network.period, n=scenario.n,
                        names=scenario.names)  # hold_step as run
    data = scenario_to_dict(scenario.replace(simulation=sim))
    data.pop("name", None)
    data["simulation"].pop("seed", None)
    digest = hashlib.sha256(json.dumps(data, sort_keys=True).encode()).digest()
    words = [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]
    a, b = (int(x) for x in np.random.SeedSequence([seed, *words]).generate_state(2, np.uint32))
    return (a << 30) | (b >> 2)  # 62 bits: seed + run stays within int64


@dataclass(frozen=True)
class PointPlan:
    """One parameter point as checked on the client, before any task runs.

    Attributes
    ----------
    index : int
        Flat index (C order).
    assignments : tuple of str
        The ``path=value`` overrides of this point.
    status, reason : str
        ``"ok"`` and ``""``, or ``"invalid"`` and the validation message.
    duration : float
        Simulated time of the point (NaN when invalid).
    seed : int
        Seed of run 0 (:func:`point_seed`), ``-1`` when invalid.
    notes : tuple of str
        Warnings raised while reading the point's scenario.
    """

    index: int
    assignments: tuple[str, ...]
    status: str
    reason: str
    duration: float
    seed: int
    notes: tuple[str, ...] = ()


def _check_int(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InvalidInputError.at_field(f"must be an integer >= {minimum}; got {value!r}", name)
    return int(value)


def _check_fraction(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not 0 < v < 1:
        raise InvalidInputError.at_field(f"must lie in (0, 1); got {value!r}", name)
    return v


@dataclass(frozen=True)
class SweepDefinition:
    """Everything that decides the numbers of a sweep (its manifest).

    Build one with :meth:`build`; it validates the parameters against the
    scenario before any work starts.

    Attributes
    ----------
    scenario : dict
        The base scenario as TOML-ready data, ``overrides`` applied.
    source : str
        Name of the scenario (file name) starting every message.
    parameters : tuple of Parameter
    runs : int
        Monte Carlo runs per point.
    samples : int
        Points of the common time grid ``linspace(0, max duration, samples)``.
    chunk_runs : int
        Runs simulated by one task.
    window : float
        Late window (fraction of each point's duration) of the steady-state
        statistics.
    tolerance : float
        Settling threshold relative to ``|e(0)|``.
    seeds : {"independent", "common"}
    initial : RunStarts or None
        Per-run initial states (:mod:`multihop.sweeps.initial`): run ``r`` of
        every point starts from row ``r`` of a file and/or a spread drawn from
        the run's seed; ``None``: the point's ``x0`` and ``xhat0``.
    """

    scenario: dict[str, Any]
    source: str
    parameters: tuple[Parameter, ...]
    runs: int
    samples: int
    chunk_runs: int
    window: float = 0.2
    tolerance: float = 0.01
    seeds: str = "independent"
    initial: RunStarts | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "runs", _check_int(self.runs, "runs", 1))
        set_(self, "samples", _check_int(self.samples, "samples", 2))
        set_(self, "chunk_runs", _check_int(self.chunk_runs, "chunk_runs", 1))
        set_(self, "window", _check_fraction(self.window, "window"))
        set_(self, "tolerance", _check_fraction(self.tolerance, "tolerance"))
        if self.seeds not in SEED_MODES:
            raise InvalidInputError.at_field(f"= {self.seeds!r} is unknown; use one of"
                                    f" {', '.join(map(repr, SEED_MODES))}", "seeds")
        if not self.parameters:
            raise InvalidInputError("a sweep needs at least one varied parameter in `vary`, e.g."
                                    " network.period=0.05:0.5:10", "vary")
        paths = [p.path for p in self.parameters]
        if len(set(paths)) != len(paths) or len({p.name for p in self.parameters}) != len(paths):
            raise InvalidInputError("each parameter may be varied once", "vary")

    # -- building -------------------------------------------------------------------------
    @classmethod
    def build(
        cls,
        scenario: Scenario | str | os.PathLike[str] | Mapping[str, Any],
        vary: Mapping[str, Any] | Sequence[str],
        *,
        runs: int = 100,
        samples: int = 200,
        chunk_runs: int | None = None,
        overrides: Sequence[str] = (),
        window: float = 0.2,
        tolerance: float = 0.01,
        seeds: str = "independent",
        initial_states: InitialStates | str | os.PathLike[str] | None = None,
        initial_spread: Sequence[str] | Mapping[str, str] | None = None,
    ) -> SweepDefinition:
        """Read and check a sweep request.

        Parameters
        ----------
        scenario : Scenario, path or mapping
            A scenario file (its keys as written: design defaults left out are
            re-derived at every point), parsed TOML data, or a
            :class:`~multihop.model.Scenario` (its design as the user gave it,
            so its defaults follow a varied period or rate just the same).
        vary : mapping or sequence of str
            Path -> values (see :func:`parse_values`), or ``"path=values"``
            strings as on the command line.
        runs, samples, chunk_runs, window, tolerance, seeds
            See the class attributes; ``chunk_runs`` defaults to at most 64
            runs per task, balanced.
        overrides : sequence of str
            ``path=value`` assignments applied to the base scenario first.
        initial_states : path or InitialStates, optional
            Per-run initial states, one row per run (``runs`` rows;
            :func:`multihop.io.initial_states.load_initial_states`).
        initial_spread : sequence of str, optional
            ``name=law:scale`` spreads of the initial states per run
            (:mod:`multihop.sweeps.initial`), e.g. ``["error=normal:0.5"]``.

        Raises
        ------
        InvalidInputError
            An unreadable scenario, a scenario without ``[simulation]``, an
            unknown path, a malformed or empty range, a value of the wrong
            type, or a bad setting; the message names the parameter.
        """
        data, source = _base_data(scenario)
        data = apply_overrides(data, list(overrides)) if overrides else data
        base = parse_scenario(data, source)
        if base.simulation is None:
            raise InvalidInputError(
                f"{source}: the scenario has no [simulation] section; a sweep simulates it:"
                " add one (see `multihop example paper`)", "simulation")
        items = _vary_items(vary)
        names = _names([p for p, _ in items])
        params = []
        for (path, spec), name in zip(items, names, strict=True):
            values, texts = parse_values(path, spec)
            _check_values(data, source, path, texts)
            params.append(Parameter(path, name, tuple(values), tuple(texts)))
        runs = _check_int(runs, "runs", 1)
        initial = RunStarts.maybe(initial_states, initial_spread)
        if initial is not None:
            initial.check(base.n, base.p, runs)
        if chunk_runs is None:
            n_chunks = math.ceil(runs / 64)
            chunk_runs = math.ceil(runs / n_chunks)
        return cls(data, source, tuple(params), runs, samples, chunk_runs, window, tolerance,
                   seeds, initial)

    # -- the points -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values of each parameter."""
        return tuple(len(p.values) for p in self.parameters)

    @property
    def names(self) -> tuple[str, ...]:
        """Dimension names of the parameters."""
        return tuple(p.name for p in self.parameters)

    @property
    def points(self) -> int:
        """Number of parameter points."""
        return math.prod(self.shape)

    def assignments(self, index: int) -> tuple[str, ...]:
        """``path=value`` overrides of point ``index`` (flat, C order)."""
        idx = np.unravel_index(index, self.shape)
        return tuple(f"{p.path}={p.texts[int(i)]}"
                     for p, i in zip(self.parameters, idx, strict=True))

    def chunks(self) -> list[tuple[int, int, int]]:
        """``(chunk, first run, end run)`` of every task of one point."""
        return [(c, a, min(a + self.chunk_runs, self.runs))
                for c, a in enumerate(range(0, self.runs, self.chunk_runs))]

    def plan(self, index: int) -> PointPlan:
        """Validate point ``index`` (no design, no simulation)."""
        assign = self.assignments(index)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                sc = parse_scenario(self.scenario, self.source, overrides=assign)
            except InvalidInputError as err:
                return PointPlan(index, assign, "invalid", str(err), math.nan, -1)
        notes = tuple(dict.fromkeys(str(w.message) for w in caught))
        if sc.simulation is None:  # pragma: no cover - build() checked the section
            return PointPlan(index, assign, "invalid", "no [simulation] section", math.nan, -1)
        return PointPlan(index, assign, "ok", "", sc.simulation.duration,
                         point_seed(sc, self.seeds), notes)

    def plans(self) -> list[PointPlan]:
        """:meth:`plan` of every point."""
        return [self.plan(k) for k in range(self.points)]

    # -- size -----------------------------------------------------------------------------
    def estimate_bytes(self) -> int:
        """Size of the results: points x runs x (samples + summaries) x 8 bytes, roughly."""
        return self.points * (self.runs * (self.samples + _PER_RUN) * 8 + _PER_POINT)

    def check_memory(self, budget: int | str | None) -> None:
        """Refuse a sweep whose results would exceed ``budget`` bytes (``"2GB"`` works).

        Raises
        ------
        InvalidInputError
            When :meth:`estimate_bytes` exceeds the budget; the message names
            the parameters and their value counts.
        """
        if budget is None:
            return
        limit = parse_bytes(budget)
        need = self.estimate_bytes()
        if need > limit:
            dims = " x ".join(f"{p.path} ({len(p.values)})" for p in self.parameters)
            raise InvalidInputError(
                f"the sweep needs about {format_bytes(need)} ({dims} = {self.points} points x"
                f" {self.runs} runs x {self.samples} samples x 8 bytes), over the memory budget"
                f" of {format_bytes(limit)}: lower `runs` or `samples`, or give fewer values",
                "max_memory")

    # -- manifest -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form; two sweeps with equal dicts compute the same numbers."""
        return {
            "scenario": self.scenario, "source": self.source,
            "parameters": [{"path": p.path, "name": p.name, "texts": list(p.texts)}
                           for p in self.parameters],
            "runs": self.runs, "samples": self.samples, "chunk_runs": self.chunk_runs,
            "window": self.window, "tolerance": self.tolerance, "seeds": self.seeds,
            "initial": None if self.initial is None else self.initial.to_dict(),
        }

    def differences(self, other: Mapping[str, Any]) -> list[str]:
        """Keys of :meth:`to_dict` whose values differ from ``other`` (a stored manifest)."""
        mine = json.loads(json.dumps(self.to_dict()))
        return [k for k in mine if k != "source" and mine[k] != other.get(k)]


def _base_data(scenario: Any) -> tuple[dict[str, Any], str]:
    if isinstance(scenario, Scenario):
        return scenario_to_dict(scenario), scenario.name
    if isinstance(scenario, Mapping):
        return dict(scenario), "<scenario>"
    if isinstance(scenario, str | os.PathLike):
        from ..io.scenario import load_scenario

        load_scenario(scenario)  # the file's own messages for a missing or bad file
        with open(scenario, "rb") as fh:
            return tomllib.load(fh), os.fspath(scenario)
    raise InvalidInputError.at_field(f"must be a Scenario, a file path or parsed TOML; got"
                            f" {type(scenario).__name__}", "scenario")


def _vary_items(vary: Any) -> list[tuple[str, Any]]:
    if isinstance(vary, Mapping):
        items = [(str(k).strip(), v) for k, v in vary.items()]
    elif isinstance(vary, Sequence) and not isinstance(vary, str):
        items = []
        for a in vary:
            path, eq, spec = str(a).partition("=")
            if not eq or not path.strip():
                raise InvalidInputError(f"cannot read `vary` entry {str(a)!r}; write"
                                        " path=values, e.g. network.period=0.05:0.5:10", "vary")
            items.append((path.strip(), spec))
    else:
        raise InvalidInputError.at_field("must map paths to values, e.g."
                                " {'network.period': '0.05:0.5:10'}", "vary")
    if not items:
        raise InvalidInputError("a sweep needs at least one varied parameter in `vary`, e.g."
                                " network.period=0.05:0.5:10", "vary")
    seen = set()
    for path, _ in items:
        if path in seen:
            raise vary_error(path, "given twice; list all its values in one entry")
        seen.add(path)
    return items


_PREFIX = re.compile(r"^override `[^`]*`: ")


def _check_values(data: dict[str, Any], source: str, path: str, texts: Sequence[str]) -> None:
    """Reject unknown paths and values of the wrong type (not values infeasible at a point)."""
    for text in texts:
        assign = f"{path}={text}"
        try:
            apply_overrides(data, [assign])
        except InvalidInputError as err:
            raise vary_error(path, _PREFIX.sub("", str(err))) from err
        try:
            parse_scenario(data, source, overrides=[assign])
        except InvalidInputError as err:
            if isinstance(err.__cause__, ValidationError):  # the format, not the meaning
                raise vary_error(path, f"value {text}: {err}") from err


def grid_for(plans: Sequence[PointPlan], samples: int) -> NDArray[np.float64]:
    """The common time grid: ``linspace(0, longest duration, samples)``."""
    durations = [p.duration for p in plans if p.status == "ok"]
    end = max(durations) if durations else 1.0
    return np.linspace(0.0, end, samples)
