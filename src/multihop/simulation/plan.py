"""The plan of one chunk of runs: what both loops of :func:`~.runner.simulate` read.

:func:`~.runner.simulate` resolves the settings once (:mod:`.settings`), then
lays out each chunk of runs as a frozen :class:`RunPlan`: the clock and the end
instant, the fire schedule and the output samples, the disturbance, input,
jitter and loss streams, the discretisation, the dropouts and the trigger. The
two loops that walk the schedule, the event queue (:mod:`.runner`) and the
fused synchronous loop (:mod:`.fused`), take the same plan and keep their own
counters, so neither reads the other's state: the plan is the one place where
the step lengths (:meth:`RunPlan.step`), the held inputs (:meth:`RunPlan.held`)
and the initial states are decided.

The plan's streams are drawn lazily while a loop runs (they are the plan's
references to mutable buffers, not values); everything else is fixed when the
plan is built.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import InputSignal
from .batches import ProgressBar, runs_slice
from .clocks import AgentClocks
from .disturbances import BlockStream, NoiseModel, run_streams
from .engine import Discretisation, ObserverMatrices
from .events import Clock, Dropouts, FireSchedule, Key, SampleSource
from .links import LinkModel
from .settings import InputSource, RunSettings, Source
from .trigger import EventTrigger, TriggerState

__all__ = ["PLOT_SAMPLES", "SAMPLES_PER_PERIOD", "LoopOutput", "RunOptions", "RunPlan",
           "grid_per_period"]

Array = NDArray[np.float64]

#: densest default output grid: ``period / SAMPLES_PER_PERIOD`` (short runs)
SAMPLES_PER_PERIOD = 20

#: the default output grid has about this many points over the whole run (at most
#: :data:`SAMPLES_PER_PERIOD` per period, at least one): what a figure can show. Every
#: sample costs a flow of the whole network, so a grid that grew with the horizon
#: would make the default recording many times slower than the jumps alone.
PLOT_SAMPLES = 200


def grid_per_period(duration: float, period: float) -> int:
    """Points per period of the default output grid: about :data:`PLOT_SAMPLES` in all.

    Examples
    --------
    >>> grid_per_period(1.0, 0.1), grid_per_period(10.0, 0.1), grid_per_period(1e3, 0.1)
    (20, 2, 1)
    """
    periods = max(duration / period, 1e-300)
    return max(1, min(SAMPLES_PER_PERIOD, math.ceil(PLOT_SAMPLES / periods - 1e-9)))


@dataclass(frozen=True)
class RunOptions:
    """What one :func:`~.runner.simulate` call asks besides the settings (every chunk alike).

    Attributes
    ----------
    times : ndarray or None
        The output times (``None``: the default grid, :func:`grid_per_period`).
    record : str
        One of :data:`~.runner.RECORD_MODES`.
    links, compensated, clocks, trigger
        As the keywords of :func:`~.runner.simulate`.
    """

    times: Array | None
    record: str
    links: LinkModel | None = None
    compensated: bool = False
    clocks: AgentClocks | None = None
    trigger: EventTrigger | None = None


@dataclass(frozen=True, eq=False)
class RunPlan:
    """One chunk of runs laid out for a loop (see the module notes).

    Build it with :meth:`build`. The streams (``proc``, ``meas``, ``comm``,
    ``loss``) and ``trigger`` are drawn and updated by the loop that runs the
    plan; the other attributes never change.

    Attributes
    ----------
    settings : RunSettings
    design : ObserverDesign
    mats : ObserverMatrices
    disc : Discretisation
        The exact step maps (cached per design and step length).
    runs, first : int
        Runs of the chunk and the index of its first run in the call.
    record : str
    clock : Clock
        Period and tolerance of the instants.
    end : tuple of (int, float)
        The final instant as ``(period window, offset)``.
    hold : float or None
        Hold step ``h`` of the disturbances and inputs (``None``: nothing held).
    u : ndarray or None
        The known input at every hold-step start, ``(steps, q)``.
    proc, meas, comm : BlockStream
        Process, measurement and communication disturbances.
    loss : BlockStream or None
        Loss draws per round and edge (uniform, or the flags of ``links``).
    loss_threshold : float
        A message is delivered when its draw is ``>= loss_threshold``.
    delay : float
        Message delay.
    fires : FireSchedule
    samples : SampleSource
    compensate : ndarray or None
        ``e^{A delay}`` for time-stamped delay compensation.
    dropouts : Dropouts
    trigger : TriggerState or None
    initial : tuple of (ndarray or None, ndarray or None)
        Per-run initial ``x`` and ``xhat`` of the chunk (``None``: the spec's).
    bar : ProgressBar or None
        The shown progress bar (``None`` when hidden).
    """

    settings: RunSettings
    design: ObserverDesign
    mats: ObserverMatrices
    disc: Discretisation
    runs: int
    first: int
    record: str
    clock: Clock
    end: Key
    hold: float | None
    u: Array | None
    proc: BlockStream
    meas: BlockStream
    comm: BlockStream
    loss: BlockStream | None
    loss_threshold: float
    delay: float
    fires: FireSchedule
    samples: SampleSource
    compensate: Array | None
    dropouts: Dropouts
    trigger: TriggerState | None
    initial: tuple[Array | None, Array | None]
    bar: ProgressBar | None

    @classmethod
    def build(cls, settings: RunSettings, design: ObserverDesign, mats: ObserverMatrices,
              options: RunOptions, *, runs: int, first: int = 0,
              initial: tuple[Array | None, Array | None] = (None, None),
              bar: ProgressBar | None = None) -> RunPlan:
        """Lay out runs ``first .. first + runs - 1`` of a call.

        Raises
        ------
        InvalidInputError
            Samples or inputs too short for the duration, ``links`` together
            with ``simulation.timing.loss``, ``compensated`` with inputs.

        Examples
        --------
        >>> from multihop import design, example_scenario
        >>> from multihop.simulation.settings import Overrides, resolve_settings
        >>> sc = example_scenario("paper")
        >>> obs = design(sc)
        >>> plan = RunPlan.build(resolve_settings(sc, Overrides(duration=1.0)), obs,
        ...                      ObserverMatrices.cached(obs), RunOptions(None, "jumps"), runs=2)
        >>> plan.end, plan.hold, plan.step((0, 0.0), (0, 0.05))   # noise-free: no hold steps
        ((10, 0.0), None, 0.05)
        """
        spec, sc = settings.spec, settings.scenario
        T, n, p, E = sc.network.period, mats.n, mats.p, mats.edges
        clock = Clock(T, max(1e-12 * T, 16 * math.ulp(spec.duration)))
        end = clock.split(spec.duration)
        made: list[dict[str, np.random.Generator]] = []

        def rngs() -> list[dict[str, np.random.Generator]]:
            if not made:    # seeded on first use: a noise-free run draws nothing
                made.extend(run_streams(spec.seed + first + r) for r in range(runs))
            return made
        assert spec.hold_step is not None  # RunSettings holds a resolved spec
        h = float(spec.hold_step)
        mw = mats.B.shape[2]

        def pick(stream: str) -> Callable[[], list[np.random.Generator]]:
            return lambda: [g[stream] for g in rngs()]

        def mine(source: Source, dims: Sequence[int], width: int) -> Source:
            return runs_slice(source, dims, width, first, runs)

        proc = _stream("process", mine(settings.process, [n], n), pick("process"), runs,
                       [n], n, "hold steps", lambda g: g * h)
        meas = _stream("measurement", mine(settings.measurement, mats.m.tolist(), mw),
                       pick("measurement"), runs, mats.m.tolist(), mw, "hold steps",
                       lambda g: g * h)
        comm = _stream("communication", mine(settings.communication, [n] * E, n),
                       pick("communication"), runs, [n] * E, n, "exchange rounds",
                       lambda k: k)
        steps = math.floor(spec.duration / h - 1e-9) + 1
        u = _input_samples(settings.inputs, mats.q, steps, h)
        held = proc.active or meas.active or u is not None
        if u is not None and options.compensated and spec.timing.delay > 0:
            raise InvalidInputError.at_field(
                "propagates messages by expm(A delay), which leaves out the"
                " known input B u: with inputs, use compensated=False", "compensated")
        for s in (proc, meas):
            if s.length() is not None and s.length() < steps:  # type: ignore[operator]
                raise InvalidInputError.at_field(
                    f"array has {s.length()} rows; the simulation needs one per hold"
                    f" step: {steps} (duration / hold_step)", s.name)
        tm = spec.timing
        threshold = tm.loss
        jit = BlockStream.random("jitter", lambda rng, c: rng.uniform(-1.0, 1.0, (c, 1, p)),
                                 pick("jitter")(), [p], p) if tm.jitter > 0 else None
        loss = BlockStream.random("loss", lambda rng, c: rng.random((c, 1, E)),
                                  pick("loss")(), [E], E) if tm.loss > 0 and E else None
        links = options.links
        if links is not None and E:  # flags 1.0 / 0.0 compared with q = 0.5 (see .links)
            if tm.loss > 0:
                raise InvalidInputError("give either `links` or simulation.timing.loss, not"
                                        " both", "links")
            loss, threshold = BlockStream.random("loss", links.sampler(sc), pick("loss")(),
                                                 [E], E), 0.5
        trigger = TriggerState(options.trigger, mats, runs) \
            if options.trigger is not None and E else None
        clocks = options.clocks
        offs, drifts = clocks.arrays(sc) if clocks is not None else (None, None)
        fires = FireSchedule(clock, p, spec.timer0, tm.jitter, jit, offs, drifts)
        samples = SampleSource(
            clock, end,
            per_period=grid_per_period(spec.duration, T) if options.times is None else None,
            times=options.times, ends_only=options.record == "jumps")
        disc = Discretisation(mats, held)
        compensate = disc.maps(tm.delay).plant[:, :n] \
            if options.compensated and tm.delay > 0 else None            # e^{A delay}
        dropouts = Dropouts([(sc.index[d.agent], d.start, d.stop) for d in spec.dropout],
                            p, clock.tol)
        return cls(settings, design, mats, disc, runs, first, options.record, clock, end,
                   h if held else None, u, proc, meas, comm, loss, threshold, tm.delay, fires,
                   samples, compensate, dropouts, trigger, initial,
                   bar if bar is not None and bar.show else None)

    # -- what both loops share -------------------------------------------------------
    def initial_states(self) -> tuple[Array, Array]:
        """``x`` (runs, n) and ``xhat`` (runs, p, n) at ``t = 0``, fresh arrays."""
        spec, R = self.settings.spec, self.runs
        x, xh = self.initial
        return (np.tile(np.asarray(spec.x0, dtype=float), (R, 1)) if x is None
                else np.array(x, dtype=float),
                np.tile(np.asarray(spec.xhat0, dtype=float), (R, 1, 1)) if xh is None
                else np.array(xh, dtype=float))

    def held(self, g: int, d0: Array, dm: Array) -> tuple[Array, Array]:
        """The held inputs of hold step ``g``: the disturbances with the known input added."""
        if self.mats.q == 0:
            return d0, dm
        u = self.u[g] if self.u is not None else np.zeros(self.mats.q)  # no signal: u = 0
        return self.mats.with_inputs(d0, dm, u)

    def step(self, a: Key, b: Key) -> float:
        """Length of the step from key ``a`` to ``b``, snapped to a multiple of the hold step.

        Hold instants sit at ``k T + m h``; their offsets are rounded, so the
        differences ``o_(m+1) - o_m`` differ from ``h`` (and from each other) in the
        last bits and every hold offset would need its own exponential. A step
        within ``clock.tol`` of ``q h`` (instants that close are the same instant
        for the clock) is taken as exactly ``q h``: one discretisation per hold
        step, and no less accurate.
        """
        s = self.clock.step(a, b)
        h = self.hold
        if h is not None:
            q = round(s / h)
            if q >= 1 and abs(s - q * h) <= self.clock.tol:
                return q * h
        return s

    def release(self) -> None:
        """Drop every drawn block of the streams (the next chunk draws its own)."""
        for s in (self.proc, self.meas, self.comm, self.loss):
            if s is not None:
                s.release(2**62)


class LoopOutput(NamedTuple):
    """What a loop returns for one plan: the records, the jumps and its counters.

    Attributes
    ----------
    t, j : list
        Record times and jump counts.
    x, xhat : ndarray
        Records ``(runs, K, n)`` and ``(runs, K, p, n)``.
    jumps : list of float
        Jump times.
    dmax : ndarray, shape (runs,)
        ``sup |d|^2`` over the hold steps used.
    sent : int
        Messages sent (per run).
    delivered : ndarray of int, shape (runs,)
        Messages delivered.
    wmax : ndarray, shape (runs,)
        ``sup |w|^2`` over the exchange rounds (delivered messages).
    """

    t: list[float]
    j: list[int]
    x: Array
    xhat: Array
    jumps: list[float]
    dmax: Array
    sent: int
    delivered: NDArray[np.int64]
    wmax: Array


def _input_samples(source: InputSource, q: int, steps: int, h: float) -> Array | None:
    """The known input at every hold-step start ``g h``: ``(steps, q)``, or ``None``."""
    if source is None or q == 0:
        return None
    times = np.arange(steps) * h
    if isinstance(source, InputSignal):
        # a break of the table within 1e-9 h of a hold start counts as at it (rounding of
        # both times must not move a step of the table by one hold step)
        nudge = 1e-9 * h if source.interpolation == "previous" else 0.0
        return np.ascontiguousarray(source.at(times + nudge))
    if callable(source):
        rows = []
        for t in times:
            try:
                v = np.asarray(source(float(t)), dtype=float).reshape(-1)
            except (TypeError, ValueError) as err:
                raise InvalidInputError.at_field(f"function failed at t = {t:g}: {err}",
                                        "inputs") from err
            if v.shape != (q,) or not np.all(np.isfinite(v)):
                raise InvalidInputError.at_field(
                    f"function returned {v.shape[0]} value(s) at t = {t:g}; expected"
                    f" q = {q} finite numbers, one per column of plant.B", "inputs")
            rows.append(v)
        return np.array(rows)
    if source.shape[0] < steps:
        raise InvalidInputError.at_field(
            f"array has {source.shape[0]} rows; the simulation needs one per hold"
            f" step: {steps} (duration / hold_step)", "inputs")
    return np.ascontiguousarray(source[:steps], dtype=float)


def _stream(name: str, source: Source, rngs: Callable[[], Sequence[np.random.Generator]],
            runs: int, dims: Sequence[int], width: int, unit: str,
            arg: Callable[[int], Any]) -> BlockStream:
    if source is None:
        return BlockStream(name, runs, dims, width)
    if isinstance(source, NoiseModel):
        if source.bound == 0:
            return BlockStream(name, runs, dims, width)
        model = source
        return BlockStream.random(name, lambda rng, c: model.draw(rng, c, dims, width), rngs(),
                                  dims, width,
                                  lambda gens, c, out: model.draw_runs(gens, c, dims, width,
                                                                       out))
    if callable(source):
        return BlockStream.from_callable(name, source, runs, dims, width, arg)
    return BlockStream.from_array(name, source, runs, dims, width, unit)
