"""``simulate``: run the hybrid observer on a scenario.

See :mod:`.engine` for the exact flow and jump maps, :mod:`.events` for the
schedule (timers, jitter, delay, loss, dropout; the order of simultaneous
events) and :mod:`.disturbances` for the bound convention and the seeding.

Two loops walk the schedule: the event queue (:class:`.events.Timeline`, any
schedule) and, when every agent fires at the same instants (no jitter, no
delay), the fused synchronous loop (:mod:`.fused`), chosen automatically.
Both use the same step lengths, grouping and records; with
``deterministic=True`` their values are bitwise equal.

Large batches run in chunks of runs (:func:`chunk_runs`): the working memory of
a chunk (state, temporaries and the noise blocks drawn ahead) stays under
:data:`CHUNK_BYTES`; the records of every run are kept, so the whole call
needs about ``CHUNK_BYTES`` plus four times the records (lists, stack,
concatenation of the chunks, :class:`~.trajectory.Trajectory`). With
``record="final"`` a batch of 10 000 runs of the paper's example needs a
few megabytes of records.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import InputSignal, Scenario
from .batches import CHUNK_BYTES, ProgressBar, chunk_runs, concat_runs, runs_slice
from .clocks import AgentClocks
from .disturbances import BlockStream, NoiseModel, run_streams
from .engine import Discretisation, ObserverMatrices
from .events import Clock, Dropouts, FireSchedule, Instant, SampleSource, Timeline
from .fused import SyncLoop, is_synchronous
from .links import LinkModel
from .settings import (
    DisturbanceInput,
    Dropout,
    InputSource,
    Overrides,
    RunSettings,
    Source,
    resolve_settings,
)
from .trajectory import Trajectory
from .trigger import EventTrigger, TriggerState

__all__ = ["CHUNK_BYTES", "ENGINES", "RECORD_MODES", "SAMPLES_PER_PERIOD", "chunk_runs",
           "simulate"]

Array = NDArray[np.float64]

#: spacing of the default output grid: ``period / SAMPLES_PER_PERIOD``
SAMPLES_PER_PERIOD = 20

#: ``"all"``: output grid and every jump (before and after); ``"samples"``: the
#: output grid only; ``"jumps"``: ``t = 0``, every jump and the final time;
#: ``"final"``: the final time only
RECORD_MODES = ("all", "samples", "jumps", "final")

#: ``engine=`` of :func:`simulate`: the fused synchronous path where the schedule allows
#: (``"auto"``), always the event queue (``"events"``), or the fused path (``"fused"``)
ENGINES = ("auto", "fused", "events")


def simulate(
    scenario: Scenario,
    design: ObserverDesign | None = None,
    *,
    runs: int = 1,
    sample_times: Sequence[float] | NDArray[np.float64] | None = None,
    record: str = "all",
    progress: bool = False,
    deterministic: bool = False,
    engine: str = "auto",
    chunk: int | None = None,
    links: LinkModel | None = None,
    compensated: bool = False,
    clocks: AgentClocks | None = None,
    trigger: EventTrigger | None = None,
    duration: float | None = None,
    x0: ArrayLike | None = None,
    xhat0: ArrayLike | None = None,
    hold_step: float | None = None,
    seed: int | None = None,
    timer0: float | None = None,
    dropout: Sequence[Dropout | tuple[str, float, float]] | None = None,
    jitter: float | None = None,
    delay: float | None = None,
    loss: float | None = None,
    kind: str | None = None,
    process: DisturbanceInput = None,
    measurement: DisturbanceInput = None,
    communication: DisturbanceInput = None,
    inputs: InputSource = None,
) -> Trajectory:
    """Simulate plant and distributed hybrid observer exactly (paper eqs. 1, 7, 8).

    Parameters
    ----------
    scenario : Scenario
        Its ``simulation`` section gives the defaults of every setting.
    design : ObserverDesign, optional
        Default: :func:`multihop.gains.design` of ``scenario``.
    runs : int
        Monte Carlo runs, simulated together; run ``r`` uses the seed
        ``seed + r`` and equals the single run with that seed. Needs
        ``jitter = 0`` (all runs then share their jump times).
    sample_times : array_like, optional
        Output times in ``[0, duration]``; default a grid of
        ``period / 20`` (with ``t = 0`` and ``duration``). Samples never change
        the computed values: each is propagated exactly from the last event
        (bitwise with ``deterministic=True``; otherwise to rounding, since the
        default kernels compose the hold steps between two records into one map).
    record : {"all", "samples", "jumps", "final"}
        Output grid and jumps, output grid only, ``t = 0``, the jumps and
        ``duration`` only, or ``duration`` only (long runs: the cost is then
        the recursion alone; a jump at ``duration`` keeps the values before and
        after it, as every record of a jump).
    progress : bool
        Show a progress bar (:mod:`rich`) on the terminal.
    deterministic : bool
        Use the einsum kernels, whose sums do not depend on the number of runs:
        run ``r`` of a batch is then *bitwise* the single run with seed
        ``seed + r`` (and bitwise the event queue's result). The default BLAS
        kernels are faster and agree with it to rounding (relative ``1e-13``
        in the tests; :mod:`multihop.simulation.kernels`).
    engine : {"auto", "fused", "events"}
        ``"auto"``: the fused synchronous path (:mod:`.fused`: one batched
        flow and one batched jump per exchange) when there is no jitter and no
        delay, else the event queue (:mod:`.events`). ``"fused"`` insists on
        the former, ``"events"`` always uses the latter (with the einsum
        kernels).
    chunk : int, optional
        Runs simulated together. Default: as many as keep the working memory
        (state, temporaries, drawn noise blocks; records not counted) of one
        chunk under :data:`CHUNK_BYTES` (:func:`chunk_runs`). The chunks run
        one after the other and their records are concatenated; the values
        do not depend on the chunking with ``deterministic=True`` (and to
        rounding otherwise).
    links : EdgeLoss, GilbertElliott or SwitchingGraph, optional
        Which messages arrive, per edge and round (:mod:`.links`): per-edge loss
        probabilities, bursty losses, a switching graph on the scenario's edges
        (missing edges are losses). Not with ``simulation.timing.loss``.
    compensated : bool
        Time-stamped delay compensation: the receiver propagates each message
        by ``expm(A delay)`` (its age) before using it.
    clocks : AgentClocks, optional
        Per-agent clock offset and drift (:mod:`.clocks`); the agents then fire
        at their own instants (event queue).
    trigger : EventTrigger, optional
        Event-triggered sends (:mod:`.trigger`): a message not transmitted is
        not counted in ``messages_delivered``.
    duration : float, optional
        Replaces ``simulation.duration`` (seconds; needed when the scenario has
        no ``[simulation]`` section). Every setting below is ``None`` to keep
        the scenario's value.
    x0 : array_like, shape (n,), optional
        Replaces ``simulation.x0``, the plant's initial state (needed without
        a ``[simulation]`` section).
    xhat0 : array_like, shape (p, n), optional
        Replaces ``simulation.xhat0``: the initial estimates, one row per agent.
    hold_step : float, optional
        Replaces ``simulation.hold_step``, the zero-order-hold step of the
        disturbances (``period / hold_step`` must be an integer).
    seed : int, optional
        Replaces ``simulation.seed`` (run ``r`` uses ``seed + r``).
    timer0 : float, optional
        Replaces ``simulation.timer0``, the initial timer value in
        ``[0, period)`` (the first exchange is at ``period - timer0``).
    dropout : sequence of Dropout or (agent, start, stop), optional
        Replaces ``simulation.dropout``: each agent sends nothing over
        ``[start, stop)``.
    jitter, delay, loss : float, optional
        Replace ``simulation.timing.jitter`` (half-width of the uniform timer
        jitter), ``.delay`` (message delay) and ``.loss`` (probability that a
        message is lost).
    kind : {"ball", "box", "gaussian"}, optional
        Replaces ``simulation.disturbances.kind``, the noise of the bounds.
    process, measurement, communication : float, NoiseModel, array_like or callable, optional
        A bound (float) replaces ``simulation.disturbances.<name>``; a noise
        model (:class:`BallNoise` ...), an array of samples (process
        ``(steps, n)``, measurement ``(steps, sum m_i)``, communication
        ``(rounds, E, n)``, optionally with a leading ``runs`` axis) or a
        callable (``f(t)`` at each hold-step start for process and
        measurement, ``f(k)`` for exchange round ``k`` for communication)
        gives the signal itself.
    inputs : InputSignal, array_like or callable, optional
        Replaces ``simulation.inputs``, the known input ``u`` of a plant with
        ``B``: a table (:class:`~multihop.model.InputSignal`), samples
        ``(steps, q)`` one row per hold step, or ``f(t) -> (q,)`` evaluated at
        each hold-step start. ``u`` is held on each hold step and ``B u``
        integrated exactly (:mod:`.engine`); agents copy the inputs they know
        (``Agent.inputs``).

    Returns
    -------
    Trajectory
        Always with the leading run axis: ``x`` ``(runs, K, n)``, ``xhat``
        ``(runs, K, p, n)``, also for ``runs=1`` (:meth:`Trajectory.run`
        gives one run without it).

    Raises
    ------
    TypeError
        An unknown keyword argument (Python's own message names it).
    InvalidInputError
        An invalid setting (the message names the field, e.g.
        ``simulation.timing.jitter``), a scenario without ``[simulation]``
        and no ``duration`` / ``x0``, or a design for another scenario.

    Notes
    -----
    Between events the flow is the exact matrix exponential of each agent's
    augmented generator with the disturbances held on each hold step; at an
    exchange the jump (8) is applied edge by edge. Disturbances, jitter and
    loss come from independent seeded streams. See :mod:`multihop.simulation`.

    References
    ----------
    Bertollo, Millán, Orihuela, Seuret, Zaccarian, "Distributed hybrid
    observer with prescribed convergence rate for a linear plant using
    multi-hop decomposition", Secs. II, III-B and V.

    Examples
    --------
    >>> from multihop.examples import oscillators
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> traj = simulate(sc, duration=1.0, x0=[1.0, 0.0])
    >>> traj.jump_times.size, traj.xhat.shape       # (runs, K, p, n)
    (10, (1, 211, 2, 2))
    >>> e = traj.run(0).stacked_error_norm
    >>> bool(e[-1] < e[0])
    True
    """
    settings = resolve_settings(scenario, Overrides(
        duration=duration, x0=x0, xhat0=xhat0, hold_step=hold_step, seed=seed, timer0=timer0,
        dropout=dropout, jitter=jitter, delay=delay, loss=loss, kind=kind, process=process,
        measurement=measurement, communication=communication, inputs=inputs))
    spec = settings.spec
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise InvalidInputError(f"`runs` must be an integer >= 1; got {runs!r}", "runs")
    if runs > 1 and spec.timing.jitter > 0:
        raise InvalidInputError(
            f"`runs` = {runs} needs a common jump schedule, but with"
            f" `simulation.timing.jitter` = {spec.timing.jitter} every run has its own jump"
            " times: call simulate() once per seed (seed=..., runs=1)", "runs")
    if record not in RECORD_MODES:
        raise InvalidInputError(
            f"`record` = {record!r} is unknown; use one of {', '.join(map(repr, RECORD_MODES))}",
            "record")
    if record in ("jumps", "final") and sample_times is not None:
        raise InvalidInputError(
            f"`sample_times` is not used with record={record!r} (which keeps only t = 0, the"
            " jumps and the final time, or the final time): use record='all' or 'samples'",
            "sample_times")
    if engine not in ENGINES:
        raise InvalidInputError(
            f"`engine` = {engine!r} is unknown; use one of {', '.join(map(repr, ENGINES))}",
            "engine")
    sync = is_synchronous(spec.timing.jitter, spec.timing.delay) and clocks is None
    if engine == "fused" and not sync:
        raise InvalidInputError(
            "`engine` = 'fused' needs a synchronous schedule (simulation.timing.jitter = 0 and"
            f" delay = 0; got {spec.timing.jitter} and {spec.timing.delay}): use"
            " engine='auto'", "engine")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int | np.integer)
                              or chunk < 1):
        raise InvalidInputError(f"`chunk` must be an integer >= 1; got {chunk!r}", "chunk")
    times = _sample_times(sample_times, spec.duration)
    if record == "final":
        times = np.array([float(spec.duration)])
    if design is None:
        from ..gains import design as make_design

        design = make_design(scenario)
    _check_design(design, scenario)
    mats = ObserverMatrices.cached(design)
    fused = engine == "fused" or (engine == "auto" and sync)
    size = int(runs) if chunk is None else min(int(chunk), int(runs))
    if chunk is None and runs > 1:
        size = chunk_runs(mats, spec.duration / scenario.network.period, int(runs))
    parts: list[Trajectory] = []
    bar = ProgressBar(progress, -(-int(runs) // size) * (settings.spec.duration
                                                 / scenario.network.period + 1))
    with bar:
        for first in range(0, int(runs), size):
            integ = _Integrator(settings, design, mats, min(size, int(runs) - first), times,
                                record, bar, first, links, compensated, clocks, trigger)
            parts.append(integ.run(fused, deterministic))
    return parts[0] if len(parts) == 1 else concat_runs(parts, spec.seed)


def _sample_times(value: Any, duration: float) -> NDArray[np.float64] | None:
    if value is None:
        return None
    try:
        t = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"`sample_times` must be numbers ({err})", "sample_times") \
            from err
    if not np.all(np.isfinite(t)) or (t.size and (t.min() < 0 or t.max() > duration * (1 + 1e-12))):
        raise InvalidInputError(
            f"`sample_times` must be finite and lie in [0, duration] = [0, {duration:g}]",
            "sample_times")
    return np.unique(np.minimum(t, duration))


def _check_design(design: ObserverDesign, scenario: Scenario) -> None:
    d = design.scenario
    if d is scenario:
        return
    same = (d.names == scenario.names and d.n == scenario.n
            and d.network.edges == scenario.network.edges
            and d.network.period == scenario.network.period
            and np.array_equal(d.plant.A, scenario.plant.A)
            and np.array_equal(d.plant.B, scenario.plant.B)  # type: ignore[arg-type]
            and all(np.array_equal(a.C, b.C) and a.inputs == b.inputs
                    for a, b in zip(d.agents, scenario.agents, strict=True)))
    if not same:
        raise InvalidInputError(
            f"`design` was made for scenario {d.name!r}, which differs from {scenario.name!r}"
            " (plant, sensors, agents, edges or period): design this scenario with"
            " multihop.design(scenario)", "design")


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
                raise InvalidInputError(f"`inputs` function failed at t = {t:g}: {err}",
                                        "inputs") from err
            if v.shape != (q,) or not np.all(np.isfinite(v)):
                raise InvalidInputError(
                    f"`inputs` function returned {v.shape[0]} value(s) at t = {t:g}; expected"
                    f" q = {q} finite numbers, one per column of plant.B", "inputs")
            rows.append(v)
        return np.array(rows)
    if source.shape[0] < steps:
        raise InvalidInputError(
            f"`inputs` array has {source.shape[0]} rows; the simulation needs one per hold"
            f" step: {steps} (duration / hold_step)", "inputs")
    return np.ascontiguousarray(source[:steps], dtype=float)


def _stream(name: str, source: Source, rngs: Sequence[np.random.Generator], runs: int,
            dims: Sequence[int], width: int, unit: str,
            arg: Callable[[int], Any]) -> BlockStream:
    if source is None:
        return BlockStream(name, runs, dims, width)
    if isinstance(source, NoiseModel):
        if source.bound == 0:
            return BlockStream(name, runs, dims, width)
        model = source
        return BlockStream.random(name, lambda rng, c: model.draw(rng, c, dims, width), rngs,
                                  dims, width)
    if callable(source):
        return BlockStream.from_callable(name, source, runs, dims, width, arg)
    return BlockStream.from_array(name, source, runs, dims, width, unit)


@dataclass
class _Batch:
    """Messages sampled at one instant for one exchange round."""

    round: int
    edges: NDArray[np.int64]
    messages: Array
    delivered: NDArray[np.bool_] | None
    wsq: Array | None


class _Integrator:
    """State and bookkeeping of one :func:`simulate` call."""

    def __init__(self, settings: RunSettings, design: ObserverDesign, mats: ObserverMatrices,
                 runs: int, times: NDArray[np.float64] | None, record: str,
                 bar: ProgressBar | None = None, first: int = 0,
                 links: LinkModel | None = None, compensated: bool = False,
                 clocks: AgentClocks | None = None,
                 trigger: EventTrigger | None = None) -> None:
        spec, sc = settings.spec, settings.scenario
        self.settings, self.design, self.mats, self.runs = settings, design, mats, runs
        self.record, self.first = record, first
        T, n, p, E = sc.network.period, mats.n, mats.p, mats.edges
        self.clock = clock = Clock(T, max(1e-12 * T, 16 * math.ulp(spec.duration)))
        self.end = end = clock.split(spec.duration)
        rngs = [run_streams(spec.seed + first + r) for r in range(runs)]
        assert spec.hold_step is not None  # RunSettings holds a resolved spec
        h = float(spec.hold_step)
        mw = mats.B.shape[2]

        def pick(stream: str) -> list[np.random.Generator]:
            return [g[stream] for g in rngs]

        def mine(source: Source, dims: Sequence[int], width: int) -> Source:
            return runs_slice(source, dims, width, first, runs)

        self.proc = _stream("process", mine(settings.process, [n], n), pick("process"), runs,
                            [n], n, "hold steps", lambda g: g * h)
        self.meas = _stream("measurement", mine(settings.measurement, mats.m.tolist(), mw),
                            pick("measurement"), runs, mats.m.tolist(), mw, "hold steps",
                            lambda g: g * h)
        self.comm = _stream("communication", mine(settings.communication, [n] * E, n),
                            pick("communication"), runs, [n] * E, n, "exchange rounds",
                            lambda k: k)
        steps = math.floor(spec.duration / h - 1e-9) + 1
        self.u = _input_samples(settings.inputs, mats.q, steps, h)
        held = self.proc.active or self.meas.active or self.u is not None
        if self.u is not None and compensated and settings.spec.timing.delay > 0:
            raise InvalidInputError(
                "`compensated` propagates messages by expm(A delay), which leaves out the"
                " known input B u: with inputs, use compensated=False", "compensated")
        for s in (self.proc, self.meas):
            if s.length() is not None and s.length() < steps:  # type: ignore[operator]
                raise InvalidInputError(
                    f"`{s.name}` array has {s.length()} rows; the simulation needs one per hold"
                    f" step: {steps} (duration / hold_step)", s.name)
        tm = spec.timing
        self.delay, self.q = tm.delay, tm.loss
        jit = BlockStream.random("jitter", lambda rng, c: rng.uniform(-1.0, 1.0, (c, 1, p)),
                                 pick("jitter"), [p], p) if tm.jitter > 0 else None
        self.loss = BlockStream.random("loss", lambda rng, c: rng.random((c, 1, E)),
                                       pick("loss"), [E], E) if tm.loss > 0 and E else None
        if links is not None and E:  # flags 1.0 / 0.0 compared with q = 0.5 (see .links)
            if tm.loss > 0:
                raise InvalidInputError("give either `links` or simulation.timing.loss, not"
                                        " both", "links")
            self.loss, self.q = BlockStream.random("loss", links.sampler(sc), pick("loss"),
                                                   [E], E), 0.5
        self.compensate = None
        self.trigger = TriggerState(trigger, mats, runs) if trigger is not None and E else None
        offs, drifts = clocks.arrays(sc) if clocks is not None else (None, None)
        self.fires = FireSchedule(clock, p, spec.timer0, tm.jitter, jit, offs, drifts)
        samples = SampleSource(
            clock, end, per_period=SAMPLES_PER_PERIOD if times is None else None,
            times=times, ends_only=record == "jumps")
        self.timeline = Timeline(clock, end, self.fires, samples, h if held else None,
                                 self._window)
        self.disc = Discretisation(mats, held)
        if compensated and self.delay > 0:
            self.compensate = self.disc.maps(self.delay).plant[:, :n]  # e^{A delay}
        self.hold = h if held else None
        self.dropouts = Dropouts([(sc.index[d.agent], d.start, d.stop) for d in spec.dropout],
                                 p, clock.tol)
        self._edge_sets: dict[tuple[int, ...], NDArray[np.int64]] = {}
        self.sent = 0
        self.delivered = np.zeros(runs, dtype=np.int64)
        self.wround: dict[int, Array] = {}
        self.wmax = np.zeros(runs)
        self._bar: ProgressBar | None = bar if bar is not None and bar.show else None
        self._total = bar.total if bar is not None else 0

    # -- bookkeeping ----------------------------------------------------------------
    def held(self, g: int, d0: Array, dm: Array) -> tuple[Array, Array]:
        """The held inputs of hold step ``g``: the disturbances with the known input added."""
        if self.mats.q == 0:
            return d0, dm
        u = self.u[g] if self.u is not None else np.zeros(self.mats.q)  # no signal: u = 0
        return self.mats.with_inputs(d0, dm, u)

    def _window(self, k: int) -> None:
        below = self.fires.min_round() - 2
        for s in (self.comm, self.loss):
            if s is not None:
                s.release(below)
        for r in [r for r in self.wround if r < below]:
            self.wmax = np.maximum(self.wmax, self.wround.pop(r))
        if self._bar is not None:
            self._bar(k)

    def _edges(self, agents: tuple[int, ...]) -> NDArray[np.int64]:
        e = self._edge_sets.get(agents)
        if e is None:
            into = self.mats.edges_into
            e = np.concatenate([into[i] for i in agents]) if agents else np.zeros(0, np.int64)
            self._edge_sets[agents] = e
        return e

    def _step(self, a: tuple[int, float], b: tuple[int, float]) -> float:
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

    # -- exchanges ------------------------------------------------------------------
    def _send(self, inst: Instant, xhat: Array) -> list[_Batch]:
        by_round: dict[int, list[int]] = {}
        for i, r in inst.fires:
            by_round.setdefault(r, []).append(i)
        silent = self.dropouts.silent(inst.t) if self.dropouts else None
        out = []
        for r, agents in by_round.items():
            edges = self._edges(tuple(agents))
            senders = self.mats.senders[edges]
            msgs = xhat[:, senders] if self.trigger is None else \
                self.trigger.messages(xhat, senders)
            wsq = None
            if self.comm.active and edges.size:
                w = self.comm.get(r)[:, edges]
                msgs = msgs + w
                wsq = np.sum(w * w, axis=-1)
            if self.compensate is not None:   # time stamps: the receiver propagates by e^{A delay}
                msgs = np.einsum("ab,rkb->rka", self.compensate, msgs)
            ok = None
            if self.loss is not None and edges.size:
                ok = self.loss.get(r)[:, 0, edges] >= self.q
            if silent is not None and silent[senders].any():
                alive = np.broadcast_to(~silent[senders], (self.runs, edges.size))
                ok = alive if ok is None else ok & alive
            self.sent += int(edges.size)
            out.append(_Batch(r, edges, msgs, ok, wsq))
        return out

    def _apply(self, xhat: Array, batches: list[_Batch]) -> Array:
        for b in batches:
            if b.delivered is None:
                self.delivered += b.edges.size
            else:
                self.delivered += b.delivered.sum(axis=-1)
            if b.wsq is not None:
                ws = b.wsq if b.delivered is None else b.wsq * b.delivered
                self.wround[b.round] = self.wround.get(b.round, 0.0) + ws.sum(axis=-1)
        if len(batches) == 1:
            b = batches[0]
            return self.mats.jump(xhat, b.edges, b.messages, b.delivered)
        edges = np.concatenate([b.edges for b in batches])
        msgs = np.concatenate([b.messages for b in batches], axis=1)
        ok = None
        if any(b.delivered is not None for b in batches):
            ok = np.concatenate([np.ones((self.runs, b.edges.size), bool) if b.delivered is None
                                 else b.delivered for b in batches], axis=1)
        return self.mats.jump(xhat, edges, msgs, ok)

    # -- main loop ------------------------------------------------------------------
    def run(self, fused: bool = False, deterministic: bool = False) -> Trajectory:
        """The fused synchronous loop (:mod:`.fused`) or the event queue."""
        out = SyncLoop(self, deterministic).run() if fused else self._loop()
        for s in (self.proc, self.meas, self.comm, self.loss):
            if s is not None:     # drop the drawn blocks now: the next chunk draws its own
                s.release(2**62)
        self.timeline.on_window = None                  # no cycle through the timeline
        if self._bar is not None:
            self._bar.chunk_done(self.end[0] + 1)
        return self._finish(*out)

    def _loop(self) -> tuple[list[float], list[int], list[Array], list[Array], list[float],
                             Array]:
        spec, mats, clock, disc, R = self.settings.spec, self.mats, self.clock, self.disc, \
            self.runs
        n, p = mats.n, mats.p
        x = np.tile(np.asarray(spec.x0, dtype=float), (R, 1))
        xh = np.tile(np.asarray(spec.xhat0, dtype=float), (R, 1, 1))
        d0, dm = np.zeros((R, n)), np.zeros((R, p, mats.own_width))
        dmax = np.zeros(R)
        cur, j = (0, 0.0), 0
        rt: list[float] = []
        rj: list[int] = []
        rx: list[Array] = []
        rxh: list[Array] = []
        jumps: list[float] = []
        rec_jumps = self.record not in ("samples", "final")
        for inst in self.timeline:
            key = inst.key
            jumping = bool(inst.applies) or (bool(inst.fires) and self.delay == 0)
            if (jumping or inst.hold is not None) and key != cur:
                x, xh = disc.flow(x, xh, self._step(cur, key), d0, dm)
                cur = key
            if inst.hold is not None:
                g = inst.hold
                d0, dm = self.proc.get(g)[:, 0], self.meas.get(g)
                self.proc.release(g)
                self.meas.release(g)
                dmax = np.maximum(dmax, np.sum(d0 * d0, axis=-1) + np.sum(dm * dm, axis=(1, 2)))
                d0, dm = self.held(g, d0, dm)
            px, pxh = x, xh
            if key != cur and (inst.sample or inst.fires):
                px, pxh = disc.flow(x, xh, self._step(cur, key), d0, dm)
            if inst.sample or (jumping and rec_jumps):
                rt.append(inst.t)
                rj.append(j)
                rx.append(px)
                rxh.append(pxh)
            batches = self._send(inst, pxh) if inst.fires else []
            applies = inst.applies
            if self.delay == 0:
                applies = applies + batches
            else:
                due = clock.normalize(key[0], key[1] + self.delay)
                for b in batches:
                    self.timeline.push_apply(due, b)
            if applies:
                xh = self._apply(xh, applies)
                j += 1
                jumps.append(inst.t)
                if inst.sample or rec_jumps:
                    rt.append(inst.t)
                    rj.append(j)
                    rx.append(x)
                    rxh.append(xh)
        return rt, rj, rx, rxh, jumps, dmax

    def _finish(self, rt: list[float], rj: list[int], rx: list[Array], rxh: list[Array],
                jumps: list[float], dmax: Array) -> Trajectory:
        spec, R, n, p = self.settings.spec, self.runs, self.mats.n, self.mats.p
        for r in list(self.wround):
            self.wmax = np.maximum(self.wmax, self.wround.pop(r))
        X = np.stack(rx, axis=1) if rx else np.zeros((R, 0, n))
        XH = np.stack(rxh, axis=1) if rxh else np.zeros((R, 0, p, n))
        d_sup, w_sup = np.sqrt(dmax), np.sqrt(self.wmax)
        delivered: Any = self.delivered
        if self.trigger is not None:
            delivered = delivered - self.trigger.saved
        return Trajectory(np.array(rt), np.array(rj, dtype=np.int64), X, XH, np.array(jumps),
                          self.settings.scenario, self.design, spec.seed + self.first, d_sup,
                          w_sup, self.sent, delivered, self.disc.computed, self.record,
                          self.settings.notes)
