"""The fused synchronous path: every agent fires at the same instants.

When there is no jitter and no delay (loss and dropout are masks on the
messages), every exchange instant is one synchronous jump of all agents, and
the instants of a period window are known in advance: hold-step starts
``k T + m h``, output samples, and the exchange at ``k T + (T - timer0)``.
:class:`SyncLoop` walks them without a heap and without per-agent events:

* the flows between instants are *pending* steps, applied only when a value
  is needed (a record or a jump), so ``L`` consecutive hold steps become one
  composed map (:class:`.kernels.BlasKernels`) or ``L`` exact steps
  (:class:`.kernels.RowKernels`, ``deterministic=True``);
* a jump is one batched product over all edges (gather, matmul, segmented sum);
* only what ``record`` asks is kept: noise-free with ``record="jumps"`` or
  ``"final"`` a period costs one flow and one jump, the LTI recursion
  ``z_(k+1) = J F z_k``.

Order and grouping of the instants are those of :class:`.events.Timeline`
(keys within ``Clock.tol`` are one instant; hold before sample before fire), so
the step lengths, the discretisation cache and the records are the event
queue's; with ``deterministic=True`` the values are bitwise the event
queue's, otherwise equal to rounding (``tests/test_fused.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..caching import table
from .disturbances import CHUNK
from .kernels import COMPOSE_MIN_RUNS, BlasKernels, Kernels, RowKernels, Step
from .plan import LoopOutput, RunPlan

__all__ = ["SyncLoop", "Window", "is_synchronous", "window_instants"]

Array = NDArray[np.float64]

_HOLD, _SAMPLE, _FIRE = 0, 1, 2


def _sup(dmax: Array, used: list[tuple[Array, Array]]) -> Array:
    """``max(dmax, |d_0|^2 + sum_i |d_i|^2)`` over the hold values ``used``, per run."""
    d0s = np.stack([u[0] for u in used])
    dms = np.stack([u[1] for u in used])
    return np.maximum(dmax, (np.sum(d0s * d0s, axis=-1)
                             + np.sum(dms * dms, axis=(2, 3))).max(axis=0))


def is_synchronous(jitter: float, delay: float) -> bool:
    """True when every agent fires at the same instants and messages apply at once.

    Examples
    --------
    >>> is_synchronous(0.0, 0.0), is_synchronous(0.01, 0.0), is_synchronous(0.0, 1e-3)
    (True, False, False)
    """
    return jitter == 0 and delay == 0


class SyncLoop:
    """One synchronous simulation of a :class:`~.plan.RunPlan` (see module notes).

    Parameters
    ----------
    plan : RunPlan
        Settings, streams and schedule of the chunk (only read; the loop keeps
        its own counters).
    deterministic : bool
        :class:`.kernels.RowKernels` (bitwise batch = single) instead of
        :class:`.kernels.BlasKernels`.
    """

    def __init__(self, plan: RunPlan, deterministic: bool) -> None:
        self.plan = plan
        self.kernels: Kernels = RowKernels(plan.mats, plan.disc) if deterministic \
            else BlasKernels(plan.mats, plan.disc)
        if not deterministic and plan.runs >= COMPOSE_MIN_RUNS:
            for s in (plan.proc, plan.meas):   # composed hold steps read a period per run
                s.index_major = False
        clock, T = plan.clock, plan.clock.period
        self.base = plan.fires.base
        h = plan.hold
        self.q = 0 if h is None else round(T / h)
        self.holds = [] if h is None else [float(o) for o in np.arange(self.q) * h]
        self.tol = clock.tol
        E = plan.mats.edges
        self._w = plan.comm if plan.comm.active and E else None
        self._loss = plan.loss if E else None
        self._masked = self._loss is not None or bool(plan.dropouts)
        self.plain = 0          # jumps with every message delivered (counted at the end)
        self.delivered = np.zeros(plan.runs, dtype=np.int64)
        self.wmax = np.zeros(plan.runs)
        # windows memoised per matrices and schedule (shared by repeated calls of one design)
        self._memo: dict[tuple[Any, ...], Window] = table(
            plan.mats, "windows", T, tuple(self.holds), self.base[1], self.tol)

    # -- schedule --------------------------------------------------------------------
    def _instants(self, k: int) -> Window:
        """The instants of window ``k`` (:func:`window_instants`), memoised per samples."""
        samples = self.plan.samples.offsets(k)
        fires = k >= self.base[0]
        hit = self._memo.get((fires, samples))
        if hit is not None:
            return hit
        out = window_instants(self.holds, samples, self.base[1] if fires else None, self.tol)
        if len(self._memo) < 256:
            self._memo[fires, samples] = out
        return out

    def _release(self, k: int) -> None:
        if k % 32 == 0:                     # streams drop whole chunks of 256 rounds
            below = k - self.base[0] - 2
            for s in (self.plan.comm, self.plan.loss):
                if s is not None:
                    s.release(below)
        if self.plan.bar is not None:
            self.plan.bar(k)

    # -- exchanges -------------------------------------------------------------------
    def _jump(self, xh: Array, r: int, t: float) -> Array:
        it, E = self.plan, self.plan.mats.edges
        trig = it.trigger
        if not self._masked and self._w is None and trig is None:  # the plain synchronous jump
            self.plain += 1
            return self.kernels.jump(xh, None, None)
        w = ok = None
        if self._w is not None:
            w = self._w.get(r)
        if self._loss is not None:
            ok = self._loss.get(r)[:, 0, :] >= it.loss_threshold
        if it.dropouts:
            silent = it.dropouts.silent(t)[it.mats.senders]
            if silent.any():
                alive = np.broadcast_to(~silent, (it.runs, E))
                ok = alive if ok is None else ok & alive
        if ok is None:
            self.plain += 1
        else:
            self.delivered += ok.sum(axis=-1)
        if w is not None:
            wsq = np.sum(w * w, axis=-1)
            ws = wsq if ok is None else wsq * ok
            self.wmax = np.maximum(self.wmax, ws.sum(axis=-1))
        if trig is not None:   # event-triggered sends: the hold error enters as w
            hold = trig.messages(xh, it.mats.senders) - xh[:, it.mats.senders]
            w = hold if w is None else w + hold
        return self.kernels.jump(xh, w, ok)

    # -- main loop -------------------------------------------------------------------
    def run(self) -> LoopOutput:
        """Walk ``[0, end]``: the records, the jump times, ``sup |d|^2`` and the counters."""
        it, ker = self.plan, self.kernels
        mats, clock, R = it.mats, it.clock, it.runs
        n, p, mw = mats.n, mats.p, mats.B.shape[2]
        end, T = it.end, clock.period
        held = it.hold is not None
        x, xh = it.initial_states()
        xh = ker.state(xh)
        d0: Array | None = np.zeros((R, n)) if held else None
        dm: Array | None = np.zeros((R, p, mats.own_width)) if held else None
        zero0, zerom = np.zeros((R, n)), np.zeros((R, p, mw))
        dmax = np.zeros(R)
        used: list[tuple[Array, Array]] = []
        # random streams keep |d|^2 per drawn chunk: sup |d| without a second pass over d
        fast = all(s.drawn or not s.active for s in (it.proc, it.meas))
        glast = -1
        cur: tuple[int, float] = (0, 0.0)
        pending: tuple[Step, ...] = ()
        lengths: tuple[float, ...] = ()
        j = 0
        rt: list[float] = []
        rj: list[int] = []
        records = Records(ker, it, R)
        jumps: list[float] = []
        rec_jumps = it.record not in ("samples", "final")
        for k in range(end[0] + 1):
            self._release(k)
            lead, window = self._instants(k)
            hbase, rnd = k * self.q, k - self.base[0]
            last = k == end[0]
            if lead:
                records.defer(len(rt), x, xh, pending, lengths, cur, k, lead, d0, dm)
                rt.extend([k * T + o for o in lead])
                rj.extend([j] * len(lead))
            for o, m, sample, fire, after in window:
                key = (k, o)
                g = None if m is None else hbase + m
                if last:
                    gap = clock.step(key, end)
                    if gap < -clock.tol:
                        break
                    if g is not None and gap <= clock.tol:
                        g = None
                if (fire or g is not None) and key != cur:
                    s = it.step(cur, key)
                    pending += ((s, d0, dm),)
                    lengths += (s,)
                    cur = key
                if g is not None:
                    if fast and g and g % CHUNK == 0:   # a whole chunk used: its sup, now
                        dmax = np.maximum(dmax, (it.proc.sq(g - CHUNK, g)
                                                 + it.meas.sq(g - CHUNK, g)).max(axis=1))
                    d0 = it.proc.get(g)[:, 0] if it.proc.active else zero0
                    dm = it.meas.get(g) if it.meas.active else zerom
                    if g % CHUNK == 0:
                        it.proc.release(g)
                        it.meas.release(g)
                    if fast:
                        glast = g
                    else:
                        used.append((d0, dm))
                        if len(used) == 32:
                            dmax = _sup(dmax, used)
                            used = []
                    d0, dm = it.held(g, d0, dm)
                if fire:
                    t = k * T + o
                    if pending:
                        x, xh = ker.flow_steps(x, xh, pending)
                        pending, lengths = (), ()
                    if sample or rec_jumps:
                        rt.append(t)
                        rj.append(j)
                        records.keep(x, ker.rows(xh))
                    xh = self._jump(xh, rnd, t)
                    j += 1
                    jumps.append(t)
                    if sample or rec_jumps:
                        rt.append(t)
                        rj.append(j)
                        records.keep(x, ker.rows(xh))
                elif sample:
                    after = (o, *after)
                if after:
                    records.defer(len(rt), x, xh, pending, lengths, cur, k, after, d0, dm)
                    rt.extend([k * T + a for a in after])
                    rj.extend([j] * len(after))
        if used:
            dmax = _sup(dmax, used)
        if glast >= 0:
            lo = glast - glast % CHUNK
            dmax = np.maximum(dmax, (it.proc.sq(lo, glast + 1)
                                     + it.meas.sq(lo, glast + 1)).max(axis=1))
        self.delivered += mats.edges * self.plain
        X, XH = records.arrays(len(rt))
        return LoopOutput(rt, rj, X, XH, jumps, dmax, mats.edges * j, self.delivered, self.wmax)


class Window(NamedTuple):
    """The instants of one period window (:meth:`SyncLoop._instants`)."""

    lead: tuple[float, ...]
    events: tuple[tuple[float, int | None, bool, bool, tuple[float, ...]], ...]


def window_instants(holds: Sequence[float], samples: Sequence[float], fire: float | None,
                    tol: float) -> Window:
    """The instants of one period window: samples before its first event, then the events.

    The grouping of :meth:`.events.Timeline._group`: sorted by (offset, kind),
    entries within ``tol`` of a group's first entry join it, the group's key
    is its first non-sample entry's. An event (a hold-step start or the
    exchange) is ``(offset, hold step m, sample, exchange, after)``, with
    ``after`` the offsets of the samples that follow it before the next event;
    ``lead`` are the samples before the first event. The hold index is
    ``k q + m`` in window ``k``. Shared by :class:`SyncLoop` and the stacked
    path (:mod:`.stacked`), so both place the samples alike.

    Parameters
    ----------
    holds : sequence of float
        Offsets of the hold-step starts, ``m h`` (empty: nothing held).
    samples : sequence of float
        Offsets of the output samples of the window.
    fire : float or None
        Offset of the exchange (``None``: no exchange in this window).
    tol : float
        ``Clock.tol``: offsets this close are one instant.

    Returns
    -------
    Window

    Examples
    --------
    >>> w = window_instants((), (0.0, 0.05, 0.08), 0.05, 1e-12)
    >>> w.lead, w.events                      # the sample at 0.05 joins the exchange
    ((0.0,), ((0.05, None, True, True, (0.08,)),))
    """
    items: list[tuple[float, int, int]] = [(o, _HOLD, m) for m, o in enumerate(holds)]
    items += [(o, _SAMPLE, 0) for o in samples]
    if fire is not None:
        items.append((fire, _FIRE, 0))
    items.sort(key=lambda e: (e[0], e[1]))
    lead: list[float] = []
    events: list[tuple[float, int | None, bool, bool, list[float]]] = []
    i = 0
    while i < len(items):
        first = items[i][0]
        hold, sample, fired, key = None, False, False, None
        while i < len(items) and items[i][0] - first <= tol:
            o, kind, payload = items[i]
            if kind == _HOLD:
                hold = payload
            elif kind == _SAMPLE:
                sample = True
            else:
                fired = True
            if kind != _SAMPLE and key is None:
                key = o
            i += 1
        if key is None:                      # a sample alone: after the last event
            (events[-1][4] if events else lead).append(first)
        else:
            events.append((key, hold, sample, fired, []))
    return Window(tuple(lead), tuple((o, m, sm, f, tuple(af)) for o, m, sm, f, af in events))


class Records:
    """The records of one loop: the values at jumps, and the samples, evaluated in batches.

    A sample at ``t`` is the exact flow from the last state the loop computed
    (the last jump, or the start) over the steps still pending (the hold steps
    since then, with their held values) and the partial step to ``t``. It is
    never fed back, so the loop need not stop at it: the events are computed
    exactly as with ``record="jumps"`` (the same pending steps, the same
    composed maps). The samples of a stretch between two events are deferred
    together (:meth:`defer`); stretches with the same step lengths (the same
    place in their periods) are stacked along the run axis and flowed together:
    one batched flow per place and sample instead of one small flow per sample.
    With :class:`.kernels.RowKernels` every product is an einsum whose sums do
    not depend on the batch, so the values are bitwise those of one sample at a
    time (and of the event queue). Deferred stretches are evaluated once their
    base states and held values hold :data:`DEFERRED_BYTES`, and at the end: the
    deferral adds at most that, plus the few noise chunks those held values keep
    alive, to the memory of a call.

    Parameters
    ----------
    ker : Kernels
        The loop's kernels.
    plan : RunPlan
        Its :meth:`~.plan.RunPlan.step` gives the step lengths, as in the loop.
    runs : int
        Runs of the batch.
    """

    def __init__(self, ker: Kernels, plan: RunPlan, runs: int) -> None:
        self.ker, self.plan, self.runs = ker, plan, runs
        self._kept: list[tuple[Array, Array]] = []
        self._groups: dict[tuple[Any, ...], list[tuple[Any, ...]]] = {}
        self._done: list[tuple[NDArray[np.int64], Array, Array]] = []
        self._bytes = 0

    def keep(self, x: Array, xh: Array) -> None:
        """Record ``(x, xh)`` (runs, n), (runs, p, n) at the next slot."""
        self._kept.append((x, xh))

    def defer(self, slot: int, x: Array, xh: Array, pending: tuple[Step, ...],
              lengths: tuple[float, ...], cur: tuple[int, float], k: int,
              offsets: tuple[float, ...], d0: Array | None, dm: Array | None) -> None:
        """Samples at ``(k, offsets)`` from the state ``(x, xh)`` at ``cur``, ``pending`` after it.

        They take the record slots ``slot, slot + 1, ...``.
        """
        key = (lengths, k - cur[0], cur[1], offsets)
        self._groups.setdefault(key, []).append((slot, x, xh, pending, d0, dm))
        # the held values they need are views into the noise chunks: counted too, so that
        # the deferred stretch (and the chunks it keeps alive) stays bounded
        held = sum(a.size + b.size for _, a, b in pending if a is not None and b is not None)
        if d0 is not None and dm is not None:
            held += d0.size + dm.size
        self._bytes += 8 * (x.size + xh.size + held)
        if self._bytes >= DEFERRED_BYTES:
            self.evaluate()

    def evaluate(self) -> None:
        """Flow every deferred stretch, one batch per group of equal step lengths."""
        ker, R, it = self.ker, self.runs, self.plan
        for (lengths, dk, c, offsets), items in self._groups.items():
            G = len(items)
            if G == 1 and not lengths and offsets == (c,) and dk == 0:   # at the state itself
                slot, x, xh = items[0][:3]
                self._done.append((np.array([[slot]]), x[None, None], ker.rows(xh)[None, None]))
                continue
            X = np.concatenate([item[1] for item in items])
            XH = ker.state(np.concatenate([ker.rows(item[2]) for item in items]))
            for q, ln in enumerate(lengths):   # the pending steps, one batched flow each
                X, XH = ker.flow(X, XH, ln, _cat([item[3][q][1] for item in items]),
                                 _cat([item[3][q][2] for item in items]))
            d0, dm = _cat([item[4] for item in items]), _cat([item[5] for item in items])
            cur = (0, c)
            steps = tuple(it.step(cur, (dk, o)) if (dk, o) != cur else 0.0 for o in offsets)
            px, pxh = ker.flow_many(X, XH, steps, d0, dm)     # (S, G R, n), (S, G R, p, n)
            S = len(steps)
            slots = np.array([item[0] for item in items], dtype=np.int64)[:, None] \
                + np.arange(S)
            self._done.append((slots, px.reshape(S, G, R, -1).transpose(1, 0, 2, 3),
                               pxh.reshape((S, G, R, *pxh.shape[2:])).transpose(1, 0, 2, 3, 4)))
        self._groups.clear()
        self._bytes = 0

    def arrays(self, K: int) -> tuple[Array, Array]:
        """Every record as ``x`` (runs, K, n) and ``xhat`` (runs, K, p, n)."""
        self.evaluate()
        mats, R = self.plan.mats, self.runs
        X = np.empty((R, K, mats.n))
        XH = np.empty((R, K, mats.p, mats.n))
        if self._kept:
            filled = np.zeros(K, dtype=bool)
            for slots, _, _ in self._done:
                filled[slots.reshape(-1)] = True
            free = np.flatnonzero(~filled)
            X[:, free] = np.stack([a for a, _ in self._kept], axis=1)
            XH[:, free] = np.stack([b for _, b in self._kept], axis=1)
        for slots, gx, gxh in self._done:    # gx: (G, S, R, n) -> records (R, G * S, n)
            flat = slots.reshape(-1)
            X[:, flat] = gx.reshape(-1, R, gx.shape[-1]).transpose(1, 0, 2)
            XH[:, flat] = gxh.reshape((-1, R, *gxh.shape[3:])).transpose(1, 0, 2, 3)
        return X, XH


#: deferred samples are evaluated once they hold this many bytes of base states
DEFERRED_BYTES = 32 * 1024**2


def _cat(parts: list[Array | None]) -> Array | None:
    return None if parts[0] is None else np.concatenate(parts)  # type: ignore[arg-type]
