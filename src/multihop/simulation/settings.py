"""Simulation settings: the scenario's ``[simulation]`` section with keyword overrides.

Every override is validated by the same dataclasses as the scenario file
(:class:`~multihop.model.SimulationSpec` and friends, re-exported here), so a
bad value gets the same message, naming the field (``simulation.timing.jitter``
...). This module imports the data model only, never the file layer.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError
from ..model import DisturbanceSpec, Dropout, Scenario, SimulationSpec, TimingSpec
from .disturbances import NOISE_KINDS, NoiseModel, noise

__all__ = ["OVERRIDES", "DisturbanceSpec", "Dropout", "RunSettings", "SimulationSpec", "TimingSpec",
           "resolve_settings"]

_SPEC = ("duration", "x0", "xhat0", "hold_step", "seed", "timer0", "dropout")
_DIST = ("process", "measurement", "communication")
_TIMING = ("jitter", "delay", "loss")

#: keyword overrides accepted by :func:`multihop.simulation.simulate`
OVERRIDES = (*_SPEC, *_DIST, "kind", *_TIMING)

#: a disturbance given by the user: a bound, a noise model, samples or a function
Source = NoiseModel | np.ndarray | Callable[[Any], Any] | None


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
    """

    scenario: Scenario
    spec: SimulationSpec
    process: Source
    measurement: Source
    communication: Source
    notes: tuple[str, ...]


def _dropouts(value: Any) -> tuple[Dropout, ...]:
    out = []
    for k, d in enumerate(value):
        if isinstance(d, Dropout):
            out.append(d)
        elif isinstance(d, Mapping):
            out.append(Dropout(d.get("agent"), d.get("start"), d.get("stop")))
        elif isinstance(d, tuple | list) and len(d) == 3:
            out.append(Dropout(*d))
        else:
            raise InvalidInputError(
                f"`simulation.dropout[{k}]` must be a Dropout or (agent, start, stop); got {d!r}",
                f"simulation.dropout[{k}]")
    return tuple(out)


def _source(name: str, value: Any, default: float) -> tuple[float | None, Source, str | None]:
    """``(bound for the spec or None, explicit source or None, note)``."""
    if value is None:
        return default, None, None
    if isinstance(value, bool):
        raise InvalidInputError(
            f"`simulation.disturbances.{name}` must be a number, a noise model, an array or a"
            f" callable; got {value!r}", f"simulation.disturbances.{name}")
    if isinstance(value, numbers.Real):
        return float(value), None, None
    if isinstance(value, NoiseModel):
        return value.bound, value, None
    if callable(value):
        return 0.0, value, f"{name} disturbance: user-supplied function"
    return 0.0, np.asarray(value, dtype=float), f"{name} disturbance: user-supplied samples"


def resolve_settings(scenario: Scenario, overrides: Mapping[str, Any]) -> RunSettings:
    """Merge ``overrides`` into the scenario's simulation section and validate them.

    Raises
    ------
    InvalidInputError
        Unknown override, invalid value (the message names the field), or a
        scenario without ``[simulation]`` when ``duration`` or ``x0`` is missing.

    Examples
    --------
    >>> from multihop.scenario import example_scenario
    >>> sc = example_scenario("paper")
    >>> resolve_settings(sc, {"jitter": 0.01}).spec.timing.jitter
    0.01
    >>> resolve_settings(sc, {"jitter": 0.2})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: `simulation.timing.jitter` = 0.2 must be < ...
    """
    unknown = sorted(set(overrides) - set(OVERRIDES))
    if unknown:
        raise InvalidInputError(
            f"unknown simulation setting(s) {', '.join(repr(u) for u in unknown)}; known:"
            f" {', '.join(OVERRIDES)}", f"simulation.{unknown[0]}")
    base = scenario.simulation
    if base is None:
        missing = [k for k in ("duration", "x0") if overrides.get(k) is None]
        if missing:
            raise InvalidInputError(
                f"scenario {scenario.name!r} has no [simulation] section: pass"
                f" {' and '.join(f'{k}=' for k in missing)} to simulate() (or add a"
                " [simulation] section with duration and x0)", f"simulation.{missing[0]}")
        base = SimulationSpec(overrides["duration"], overrides["x0"])
    if not isinstance(base, SimulationSpec):
        raise InvalidInputError("`scenario.simulation` must be a SimulationSpec or None",
                                "simulation")
    changes = {k: overrides[k] for k in _SPEC if overrides.get(k) is not None}
    if "dropout" in changes:
        changes["dropout"] = _dropouts(changes["dropout"])
    timing = dataclasses.replace(base.timing, **{k: overrides[k] for k in _TIMING
                                                 if overrides.get(k) is not None})
    kind = overrides.get("kind") or base.disturbances.kind
    bounds, sources, notes = {}, {}, []
    for name in _DIST:
        b, src, note = _source(name, overrides.get(name), getattr(base.disturbances, name))
        bounds[name], sources[name] = b, src
        if note:
            notes.append(note)
    dist = DisturbanceSpec(**bounds, kind=kind)  # type: ignore[arg-type]
    spec = dataclasses.replace(base, **changes, timing=timing, disturbances=dist)
    spec = spec.resolved(period=scenario.network.period, n=scenario.n, names=scenario.names)
    T = scenario.network.period
    if spec.timing.jitter > 0 and spec.timer0 + spec.timing.jitter >= T:
        raise InvalidInputError(
            f"`simulation.timer0` = {spec.timer0} plus `simulation.timing.jitter` ="
            f" {spec.timing.jitter} must be < period = {T:g}, so that no timer can fire"
            " at t = 0; lower timer0", "simulation.timer0")
    for name in _DIST:
        if sources[name] is None:
            b = getattr(dist, name)
            sources[name] = noise(kind, b) if b > 0 else None
        elif isinstance(sources[name], NoiseModel) and sources[name].kind != kind:
            notes.append(f"{name} disturbance: {sources[name].kind} noise (not {kind!r})")
    assert kind in NOISE_KINDS
    return RunSettings(scenario.replace(simulation=spec), spec, sources["process"],
                       sources["measurement"], sources["communication"], tuple(notes))

