"""Simulation settings: the scenario's ``[simulation]`` section with :class:`Overrides`.

Every override is validated by the same dataclasses as the scenario file
(:class:`~multihop.model.SimulationSpec` and friends, re-exported here), so a
bad value gets the same message, naming the field (``simulation.timing.jitter``
...). This module imports the data model only, never the file layer.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..caching import table
from ..exceptions import InvalidInputError
from ..model import DisturbanceSpec, Dropout, InputSignal, Scenario, SimulationSpec, TimingSpec
from .disturbances import NOISE_KINDS, NoiseModel, noise

__all__ = ["DisturbanceInput", "DisturbanceSpec", "Dropout", "InputSource", "Overrides",
           "RunSettings", "SimulationSpec", "Source", "TimingSpec", "resolve", "resolve_settings"]

#: a disturbance given by the user: a bound, a noise model, samples or a function
DisturbanceInput = float | NoiseModel | ArrayLike | Callable[[Any], Any] | None

#: where a resolved disturbance comes from: a noise model, samples, a function or nothing
Source = NoiseModel | np.ndarray | Callable[[Any], Any] | None

#: the known input ``u``: a table, samples per hold step ``(steps, q)``, ``f(t) -> (q,)``
InputSource = InputSignal | np.ndarray | Callable[[float], Any] | None


@dataclass(frozen=True, eq=False)
class Overrides:
    """Settings that replace those of a scenario's ``[simulation]`` section.

    Each is ``None`` to keep the scenario's value. They are the keyword
    arguments of :func:`~multihop.simulation.simulate` (documented there) and
    are checked by :func:`resolve_settings` with the scenario's own dataclasses.

    Attributes
    ----------
    duration, x0, xhat0, hold_step, seed, timer0, dropout
        Replace ``simulation.<name>``.
    jitter, delay, loss
        Replace ``simulation.timing.<name>``.
    kind
        Replaces ``simulation.disturbances.kind``.
    process, measurement, communication
        A bound replaces ``simulation.disturbances.<name>``; a noise model, an
        array of samples or a callable gives the signal itself.
    inputs
        Replaces ``simulation.inputs``, the known input ``u``: an
        :class:`~multihop.model.InputSignal`, an array ``(steps, q)`` (one row
        per hold step) or a callable ``f(t) -> (q,)`` evaluated at each
        hold-step start.

    Examples
    --------
    >>> Overrides(jitter=0.01).keywords()["jitter"]
    0.01
    >>> Overrides(speed=2)
    Traceback (most recent call last):
    ...
    TypeError: Overrides.__init__() got an unexpected keyword argument 'speed'
    """

    duration: float | None = None
    x0: ArrayLike | None = None
    xhat0: ArrayLike | None = None
    hold_step: float | None = None
    seed: int | None = None
    timer0: float | None = None
    dropout: Sequence[Dropout | tuple[str, float, float]] | None = None
    jitter: float | None = None
    delay: float | None = None
    loss: float | None = None
    kind: str | None = None
    process: DisturbanceInput = None
    measurement: DisturbanceInput = None
    communication: DisturbanceInput = None
    inputs: InputSource = None

    def keywords(self) -> dict[str, Any]:
        """The overrides as keyword arguments of :func:`~multihop.simulation.simulate`."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class RunSettings:
    """Resolved settings of one simulation call.

    Attributes
    ----------
    scenario : Scenario
        The scenario with ``simulation`` replaced by ``spec``.
    spec : SimulationSpec
        Resolved (defaults filled, checked against the scenario).
    process, measurement, communication : NoiseModel, ndarray, callable or None
        Where each disturbance comes from (``None``: zero).
    notes : tuple of str
    inputs : InputSignal, ndarray, callable or None
        The known input ``u`` (``None``: zero, or a plant without inputs).
    """

    scenario: Scenario
    spec: SimulationSpec
    process: Source
    measurement: Source
    communication: Source
    notes: tuple[str, ...]
    inputs: InputSource = None


def _dropouts(value: Any) -> tuple[Dropout, ...]:
    out = []
    for k, d in enumerate(value):
        if isinstance(d, Dropout):
            out.append(d)
        elif isinstance(d, Mapping):
            missing = [key for key in ("agent", "start", "stop") if key not in d]
            if missing:
                raise InvalidInputError(
                    f"`simulation.dropout[{k}]` lacks {', '.join(missing)}; give agent, start"
                    " and stop", f"simulation.dropout[{k}].{missing[0]}")
            out.append(Dropout(d["agent"], d["start"], d["stop"]))
        elif isinstance(d, tuple | list) and len(d) == 3:
            out.append(Dropout(*d))
        else:
            raise InvalidInputError.at_field(
                f"must be a Dropout or (agent, start, stop); got {d!r}",
                f"simulation.dropout[{k}]")
    return tuple(out)


def _source(name: str, value: Any, default: float) -> tuple[float | None, Source, str | None]:
    """``(bound for the spec or None, explicit source or None, note)``."""
    if value is None:
        return default, None, None
    if isinstance(value, bool):
        raise InvalidInputError.at_field(
            f"must be a number, a noise model, an array or a"
            f" callable; got {value!r}", f"simulation.disturbances.{name}")
    if isinstance(value, numbers.Real):
        return float(value), None, None
    if isinstance(value, NoiseModel):
        return value.bound, value, None
    if callable(value):
        return 0.0, value, f"{name} disturbance: user-supplied function"
    return 0.0, np.asarray(value, dtype=float), f"{name} disturbance: user-supplied samples"


#: resolved settings kept per scenario object and overrides (compared by value), at most
#: this many per scenario: a Monte Carlo loop of single runs resolves the same settings
#: once (calls with callables, large arrays or dropouts are not kept)
SETTINGS_CACHE = 64


@functools.cache
def _fields() -> tuple[str, ...]:
    """The field names of :class:`Overrides`, in order."""
    return tuple(f.name for f in dataclasses.fields(Overrides))


def _fingerprint(o: Overrides) -> tuple[Any, ...] | None:
    """The overrides by value, or ``None`` when they are not worth keeping (or comparing)."""
    out: list[Any] = []
    for name in _fields():
        v = getattr(o, name)
        if v is None or isinstance(v, bool | int | float | str | np.integer | np.floating):
            out.append((name, type(v).__name__, v))
        elif name in ("x0", "xhat0") or isinstance(v, list | tuple | np.ndarray):
            if name not in ("x0", "xhat0"):
                return None
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                return None
            if a.size > 4096:
                return None
            out.append((name, a.shape, a.tobytes()))
        elif isinstance(v, NoiseModel):
            out.append((name, type(v).__name__, v.bound))
        else:
            return None
    return tuple(out)


def resolve_settings(scenario: Scenario, overrides: Overrides | None = None) -> RunSettings:
    """:func:`resolve` once per scenario object and overrides, kept on the scenario.

    See :data:`SETTINGS_CACHE` and :mod:`multihop.caching`.

    Raises
    ------
    InvalidInputError
        As :func:`resolve`.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> resolve_settings(sc, Overrides(seed=1)) is resolve_settings(sc, Overrides(seed=1))
    True
    """
    o = Overrides() if overrides is None else overrides
    key = _fingerprint(o) if isinstance(o, Overrides) else None
    if key is None:
        return resolve(scenario, o)
    kept: dict[tuple[Any, ...], RunSettings] = table(scenario, "settings")  # multihop.caching
    hit = kept.get(key)
    if hit is not None:
        return hit
    out = resolve(scenario, o)
    if len(kept) >= SETTINGS_CACHE:
        kept.pop(next(iter(kept)), None)
    kept[key] = out
    return out


def resolve(scenario: Scenario, overrides: Overrides | None = None) -> RunSettings:
    """Merge ``overrides`` into the scenario's simulation section and validate them.

    Raises
    ------
    InvalidInputError
        An invalid value (the message names the field), or a scenario without
        ``[simulation]`` when ``duration`` or ``x0`` is missing.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> resolve(sc, Overrides(jitter=0.01)).spec.timing.jitter
    0.01
    >>> resolve(sc, Overrides(jitter=0.2))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: `simulation.timing.jitter` = 0.2 must be < ...
    """
    o = Overrides() if overrides is None else overrides
    if not isinstance(o, Overrides):
        raise InvalidInputError.at_field(f"must be an Overrides; got {type(o).__name__}",
                                "overrides")
    base = scenario.simulation
    if base is None:
        missing = [k for k, v in (("duration", o.duration), ("x0", o.x0)) if v is None]
        if missing:
            raise InvalidInputError(
                f"scenario {scenario.name!r} has no [simulation] section: pass"
                f" {' and '.join(f'{k}=' for k in missing)} to simulate() (or add a"
                " [simulation] section with duration and x0)", f"simulation.{missing[0]}")
        base = SimulationSpec(o.duration, o.x0)  # type: ignore[arg-type]
    if not isinstance(base, SimulationSpec):
        raise InvalidInputError("`scenario.simulation` must be a SimulationSpec or None",
                                "simulation")
    spec_changes: dict[str, Any] = {
        "duration": o.duration, "x0": o.x0, "xhat0": o.xhat0, "hold_step": o.hold_step,
        "seed": o.seed, "timer0": o.timer0,
        "dropout": None if o.dropout is None else _dropouts(o.dropout)}
    timing_changes = {"jitter": o.jitter, "delay": o.delay, "loss": o.loss}
    changed = {k: v for k, v in timing_changes.items() if v is not None}
    timing = dataclasses.replace(base.timing, **changed) if changed else base.timing
    kind = o.kind or base.disturbances.kind
    given = {"process": o.process, "measurement": o.measurement,
             "communication": o.communication}
    bounds, sources, notes = {}, {}, []
    for name, value in given.items():
        b, src, note = _source(name, value, getattr(base.disturbances, name))
        bounds[name], sources[name] = b, src
        if note:
            notes.append(note)
    same = kind == base.disturbances.kind and all(
        bounds[k] == getattr(base.disturbances, k) for k in bounds)
    dist = base.disturbances if same else DisturbanceSpec(**bounds, kind=kind)  # type: ignore[arg-type]
    spec = dataclasses.replace(base, **{k: v for k, v in spec_changes.items() if v is not None},
                               timing=timing, disturbances=dist)
    inputs: InputSource = o.inputs
    if isinstance(inputs, InputSignal):
        spec = dataclasses.replace(spec, inputs=inputs)
        inputs = None
    spec = spec.resolved(period=scenario.network.period, n=scenario.n, names=scenario.names,
                         ninputs=scenario.plant.ninputs)
    inputs = _inputs(scenario, spec, inputs)
    for name in given:
        src = sources[name]
        if src is None:
            b = getattr(dist, name)
            sources[name] = noise(kind, b) if b > 0 else None
        elif isinstance(src, NoiseModel) and src.kind != kind:
            notes.append(f"{name} disturbance: {src.kind} noise (not {kind!r})")
    assert kind in NOISE_KINDS
    return RunSettings(scenario.replace(simulation=spec), spec, sources["process"],
                       sources["measurement"], sources["communication"], tuple(notes), inputs)


def _inputs(scenario: Scenario, spec: SimulationSpec, given: Any) -> InputSource:
    """The known input of a run: the override (array or callable), else ``spec.inputs``."""
    q = scenario.plant.ninputs
    if given is None:
        return spec.inputs
    if q == 0:
        raise InvalidInputError.at_field(
            "were given but the plant has no inputs: give plant.B (n x q)", "inputs")
    if callable(given):
        return given
    arr = np.asarray(given, dtype=float)
    if arr.ndim == 1 and q == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != q or not np.all(np.isfinite(arr)):
        raise InvalidInputError.at_field(
            f"as an array must be finite with shape (hold steps, q = {q}); got shape"
            f" {arr.shape}", "inputs")
    return arr

