"""``simulate``: run the hybrid observer on a scenario.

See :mod:`.engine` for the exact flow and jump maps, :mod:`.events` for the
schedule (timers, jitter, delay, loss, dropout; the order of simultaneous
events) and :mod:`.disturbances` for the bound convention and the seeding.

Two loops walk the schedule: the event queue (:class:`.events.Timeline`, any
schedule) and, when every agent fires at the same instants (no jitter, no
delay), the fused synchronous loop (:mod:`.fused`), chosen automatically.
Both read the same frozen :class:`~.plan.RunPlan` of each chunk of runs and
keep their own counters; they use the same step lengths, grouping and
records, and with ``deterministic=True`` their values are bitwise equal.

Large batches run in chunks of runs (:func:`chunk_runs`): the working memory of
a chunk (state, temporaries and the noise blocks drawn ahead) stays under
:data:`CHUNK_BYTES`; the records of every run are kept, so the whole call
needs about ``CHUNK_BYTES`` plus four times the records (lists, stack,
concatenation of the chunks, :class:`~.trajectory.Trajectory`). With
``record="final"`` a batch of 10 000 runs of the paper's example needs a
few megabytes of records.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario
from .batches import CHUNK_BYTES, ProgressBar, chunk_runs, concat_runs
from .clocks import AgentClocks
from .engine import ObserverMatrices
from .events import Instant, Timeline
from .fused import SyncLoop, is_synchronous
from .links import LinkModel
from .plan import PLOT_SAMPLES, SAMPLES_PER_PERIOD, LoopOutput, RunOptions, RunPlan, grid_per_period
from .settings import DisturbanceInput, Dropout, InputSource, Overrides, resolve_settings
from .stacked import StackedLoop, use_stacked
from .trajectory import Trajectory
from .trigger import EventTrigger

__all__ = ["CHUNK_BYTES", "ENGINES", "PLOT_SAMPLES", "RECORD_MODES", "SAMPLES_PER_PERIOD",
           "chunk_runs", "grid_per_period", "simulate"]

Array = NDArray[np.float64]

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
    overrides: Overrides | None = None,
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
        Output times in ``[0, duration]``; default a grid of about
        :data:`PLOT_SAMPLES` points in all, at most 20 per period
        (:func:`grid_per_period`; with ``t = 0`` and ``duration``): what a figure
        shows. Samples never change the computed values: each is the exact flow
        from the last event, evaluated in batches after the jumps are known
        (:class:`.fused.Records`), so the values at the jumps are those of
        ``record="jumps"``, and bitwise the event queue's with ``deterministic=True``.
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
        in the tests; :mod:`multihop.simulation.kernels`), and so does the
        stacked recursion they use for small networks (:mod:`.stacked`).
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
    overrides : Overrides, optional
        The settings below as one value (:class:`~.settings.Overrides`); the
        keywords are a shorthand for it. A setting given both ways is an error.
    duration : float, optional
        Replaces ``simulation.duration`` (seconds; needed when the scenario has
        no ``[simulation]`` section). Every setting below is ``None`` to keep
        the scenario's value.
    x0 : array_like, shape (n,) or (runs, n), optional
        Replaces ``simulation.x0``, the plant's initial state (needed without
        a ``[simulation]`` section); ``(runs, n)``: one per run of the batch
        (run ``r`` then equals the single run with ``x0[r]`` and seed ``seed + r``).
    xhat0 : array_like, shape (p, n) or (runs, p, n), optional
        Replaces ``simulation.xhat0``: the initial estimates, one row per agent;
        ``(runs, p, n)``: one set per run.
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
    over = _merged(overrides, Overrides(
        duration=duration, x0=x0, xhat0=xhat0, hold_step=hold_step, seed=seed, timer0=timer0,
        dropout=dropout, jitter=jitter, delay=delay, loss=loss, kind=kind, process=process,
        measurement=measurement, communication=communication, inputs=inputs))
    x0_run, xhat0_run, starts = _per_run_initial(over.x0, over.xhat0, runs, scenario)
    if x0_run is not over.x0 or xhat0_run is not over.xhat0:    # per-run states: run 0's
        over = dataclasses.replace(over, x0=x0_run, xhat0=xhat0_run)
    settings = resolve_settings(scenario, over)
    spec = settings.spec
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise InvalidInputError.at_field(f"must be an integer >= 1; got {runs!r}", "runs")
    if runs > 1 and spec.timing.jitter > 0:
        raise InvalidInputError.at_field(
            f"= {runs} needs a common jump schedule, but with"
            f" `simulation.timing.jitter` = {spec.timing.jitter} every run has its own jump"
            " times: call simulate() once per seed (seed=..., runs=1)", "runs")
    if record not in RECORD_MODES:
        raise InvalidInputError.at_field(
            f"= {record!r} is unknown; use one of {', '.join(map(repr, RECORD_MODES))}",
            "record")
    if record in ("jumps", "final") and sample_times is not None:
        raise InvalidInputError.at_field(
            f"is not used with record={record!r} (which keeps only t = 0, the"
            " jumps and the final time, or the final time): use record='all' or 'samples'",
            "sample_times")
    if engine not in ENGINES:
        raise InvalidInputError.at_field(
            f"= {engine!r} is unknown; use one of {', '.join(map(repr, ENGINES))}",
            "engine")
    sync = is_synchronous(spec.timing.jitter, spec.timing.delay) and clocks is None
    if engine == "fused" and not sync:
        raise InvalidInputError.at_field(
            "= 'fused' needs a synchronous schedule (simulation.timing.jitter = 0 and"
            f" delay = 0; got {spec.timing.jitter} and {spec.timing.delay}): use"
            " engine='auto'", "engine")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int | np.integer)
                              or chunk < 1):
        raise InvalidInputError.at_field(f"must be an integer >= 1; got {chunk!r}", "chunk")
    initial = starts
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
    options = RunOptions(times, record, links, compensated, clocks, trigger)
    parts: list[Trajectory] = []
    bar = ProgressBar(progress, -(-int(runs) // size) * (settings.spec.duration
                                                 / scenario.network.period + 1))
    with bar:
        for first in range(0, int(runs), size):
            count = min(size, int(runs) - first)
            plan = RunPlan.build(settings, design, mats, options, runs=count, first=first,
                                 initial=(None if initial[0] is None
                                          else initial[0][first:first + count],
                                          None if initial[1] is None
                                          else initial[1][first:first + count]),
                                 bar=bar)
            parts.append(_run_plan(plan, fused, deterministic))
    return parts[0] if len(parts) == 1 else concat_runs(parts, spec.seed)


def _merged(overrides: Overrides | None, keywords: Overrides) -> Overrides:
    """The ``overrides`` value with the keyword shorthands of :func:`simulate` added."""
    if overrides is None:
        return keywords
    if not isinstance(overrides, Overrides):
        raise InvalidInputError.at_field(
            f"must be a multihop.simulation.Overrides; got"
            f" {type(overrides).__name__}", "overrides")
    given = {f.name: getattr(keywords, f.name) for f in dataclasses.fields(keywords)
             if getattr(keywords, f.name) is not None}
    both = [k for k in given if getattr(overrides, k) is not None]
    if both:
        raise InvalidInputError.at_field(
            "is given twice, in `overrides` and as a keyword of simulate(): give"
            " it once", both[0])
    return dataclasses.replace(overrides, **given) if given else overrides


def _per_run_initial(x0: ArrayLike | None, xhat0: ArrayLike | None, runs: Any,
                     scenario: Scenario) -> tuple[Any, Any, tuple[Array | None, Array | None]]:
    """Split per-run initial states ``x0`` (R, n), ``xhat0`` (R, p, n) from the shared ones.

    Returns the values the settings validate (run 0's state for a per-run array)
    and the per-run arrays (``None`` where the state is shared).
    """
    out: list[Array | None] = [None, None]
    given = [x0, xhat0]
    n, p = scenario.n, scenario.p
    forms = (("x0", 2, f"(runs, n = {n})", (n,)),
             ("xhat0", 3, f"(runs, p = {p}, n = {n})", (p, n)))
    for q, (name, ndim, shape, want) in enumerate(forms):
        v = given[q]
        if v is None:
            continue
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            continue               # the settings name the field and the problem
        if a.ndim != ndim:
            continue
        if isinstance(runs, int | np.integer) and not isinstance(runs, bool) \
                and a.shape[0] != runs:
            raise InvalidInputError.at_field(
                f"has {a.shape[0]} rows of per-run initial states {shape}; the batch"
                f" has runs = {runs}: give one per run, or one state for every run", name)
        if a.shape[1:] != want or not np.all(np.isfinite(a)):
            raise InvalidInputError.at_field(
                f"as per-run initial states must be finite with shape {shape};"
                f" got {a.shape}", name)
        out[q] = a
        given[q] = a[0]
    return given[0], given[1], (out[0], out[1])


def _sample_times(value: Any, duration: float) -> NDArray[np.float64] | None:
    if value is None:
        return None
    try:
        t = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise InvalidInputError.at_field(f"must be numbers ({err})", "sample_times") \
            from err
    if not np.all(np.isfinite(t)) or (t.size and (t.min() < 0 or t.max() > duration * (1 + 1e-12))):
        raise InvalidInputError.at_field(
            f"must be finite and lie in [0, duration] = [0, {duration:g}]",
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
        raise InvalidInputError.at_field(
            f"was made for scenario {d.name!r}, which differs from {scenario.name!r}"
            " (plant, sensors, agents, edges or period): design this scenario with"
            " multihop.design(scenario)", "design")


@dataclass
class _Batch:
    """Messages sampled at one instant for one exchange round."""

    round: int
    edges: NDArray[np.int64]
    messages: Array
    delivered: NDArray[np.bool_] | None
    wsq: Array | None


class _EventQueue:
    """The event queue over a :class:`~.plan.RunPlan`: any schedule, one instant at a time.

    It keeps its own counters (messages sent and delivered, ``sup |w|^2`` per
    round); the plan is only read.
    """

    def __init__(self, plan: RunPlan) -> None:
        self.plan = plan
        self.timeline = Timeline(plan.clock, plan.end, plan.fires, plan.samples, plan.hold,
                                 self._window)
        self._edge_sets: dict[tuple[int, ...], NDArray[np.int64]] = {}
        self.sent = 0
        self.delivered = np.zeros(plan.runs, dtype=np.int64)
        self.wround: dict[int, Array] = {}
        self.wmax = np.zeros(plan.runs)

    # -- bookkeeping ----------------------------------------------------------------
    def _window(self, k: int) -> None:
        plan = self.plan
        below = plan.fires.min_round() - 2
        for s in (plan.comm, plan.loss):
            if s is not None:
                s.release(below)
        for r in [r for r in self.wround if r < below]:
            self.wmax = np.maximum(self.wmax, self.wround.pop(r))
        if plan.bar is not None:
            plan.bar(k)

    def _edges(self, agents: tuple[int, ...]) -> NDArray[np.int64]:
        e = self._edge_sets.get(agents)
        if e is None:
            into = self.plan.mats.edges_into
            e = np.concatenate([into[i] for i in agents]) if agents else np.zeros(0, np.int64)
            self._edge_sets[agents] = e
        return e

    # -- exchanges ------------------------------------------------------------------
    def _send(self, inst: Instant, xhat: Array) -> list[_Batch]:
        plan = self.plan
        by_round: dict[int, list[int]] = {}
        for i, r in inst.fires:
            by_round.setdefault(r, []).append(i)
        silent = plan.dropouts.silent(inst.t) if plan.dropouts else None
        out = []
        for r, agents in by_round.items():
            edges = self._edges(tuple(agents))
            senders = plan.mats.senders[edges]
            msgs = xhat[:, senders] if plan.trigger is None else \
                plan.trigger.messages(xhat, senders)
            wsq = None
            if plan.comm.active and edges.size:
                w = plan.comm.get(r)[:, edges]
                msgs = msgs + w
                wsq = np.sum(w * w, axis=-1)
            if plan.compensate is not None:   # time stamps: the receiver propagates by e^{A delay}
                msgs = np.einsum("ab,rkb->rka", plan.compensate, msgs)
            ok = None
            if plan.loss is not None and edges.size:
                ok = plan.loss.get(r)[:, 0, edges] >= plan.loss_threshold
            if silent is not None and silent[senders].any():
                alive = np.broadcast_to(~silent[senders], (plan.runs, edges.size))
                ok = alive if ok is None else ok & alive
            self.sent += int(edges.size)
            out.append(_Batch(r, edges, msgs, ok, wsq))
        return out

    def _apply(self, xhat: Array, batches: list[_Batch]) -> Array:
        mats = self.plan.mats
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
            return mats.jump(xhat, b.edges, b.messages, b.delivered)
        edges = np.concatenate([b.edges for b in batches])
        msgs = np.concatenate([b.messages for b in batches], axis=1)
        ok = None
        if any(b.delivered is not None for b in batches):
            ok = np.concatenate([np.ones((self.plan.runs, b.edges.size), bool)
                                 if b.delivered is None else b.delivered for b in batches],
                                axis=1)
        return mats.jump(xhat, edges, msgs, ok)

    # -- main loop ------------------------------------------------------------------
    def run(self) -> LoopOutput:
        """Walk the timeline; the records, the jump times, ``sup |d|^2`` and the counters."""
        plan = self.plan
        mats, clock, disc, R = plan.mats, plan.clock, plan.disc, plan.runs
        n, p = mats.n, mats.p
        x, xh = plan.initial_states()
        d0, dm = np.zeros((R, n)), np.zeros((R, p, mats.own_width))
        dmax = np.zeros(R)
        cur, j = (0, 0.0), 0
        rt: list[float] = []
        rj: list[int] = []
        rx: list[Array] = []
        rxh: list[Array] = []
        jumps: list[float] = []
        rec_jumps = plan.record not in ("samples", "final")
        for inst in self.timeline:
            key = inst.key
            jumping = bool(inst.applies) or (bool(inst.fires) and plan.delay == 0)
            if (jumping or inst.hold is not None) and key != cur:
                x, xh = disc.flow(x, xh, plan.step(cur, key), d0, dm)
                cur = key
            if inst.hold is not None:
                g = inst.hold
                d0, dm = plan.proc.get(g)[:, 0], plan.meas.get(g)
                plan.proc.release(g)
                plan.meas.release(g)
                dmax = np.maximum(dmax, np.sum(d0 * d0, axis=-1) + np.sum(dm * dm, axis=(1, 2)))
                d0, dm = plan.held(g, d0, dm)
            px, pxh = x, xh
            if key != cur and (inst.sample or inst.fires):
                px, pxh = disc.flow(x, xh, plan.step(cur, key), d0, dm)
            if inst.sample or (jumping and rec_jumps):
                rt.append(inst.t)
                rj.append(j)
                rx.append(px)
                rxh.append(pxh)
            batches = self._send(inst, pxh) if inst.fires else []
            applies = inst.applies
            if plan.delay == 0:
                applies = applies + batches
            else:
                due = clock.normalize(key[0], key[1] + plan.delay)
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
        self.timeline.on_window = None                  # no cycle through the timeline
        for r in list(self.wround):
            self.wmax = np.maximum(self.wmax, self.wround.pop(r))
        X = np.stack(rx, axis=1) if rx else np.zeros((R, 0, n))
        XH = np.stack(rxh, axis=1) if rxh else np.zeros((R, 0, p, n))
        return LoopOutput(rt, rj, X, XH, jumps, dmax, self.sent, self.delivered, self.wmax)


def _run_plan(plan: RunPlan, fused: bool, deterministic: bool) -> Trajectory:
    """The fused synchronous loop (:mod:`.fused`) or the event queue, then the trajectory."""
    if fused and use_stacked(plan, deterministic):
        out = StackedLoop(plan).run()
    else:
        out = SyncLoop(plan, deterministic).run() if fused else _EventQueue(plan).run()
    plan.release()          # drop the drawn blocks now: the next chunk draws its own
    if plan.bar is not None:
        plan.bar.chunk_done(plan.end[0] + 1)
    spec = plan.settings.spec
    d_sup, w_sup = np.sqrt(out.dmax), np.sqrt(out.wmax)
    delivered: Any = out.delivered
    if plan.trigger is not None:
        delivered = delivered - plan.trigger.saved
    return Trajectory(np.array(out.t), np.array(out.j, dtype=np.int64), out.x, out.xhat,
                      np.array(out.jumps), plan.settings.scenario, plan.design,
                      spec.seed + plan.first, d_sup, w_sup, out.sent, delivered,
                      plan.disc.computed, plan.record, plan.settings.notes)
