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

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .disturbances import CHUNK
from .kernels import BlasKernels, Kernels, RowKernels, Step

__all__ = ["SyncLoop", "is_synchronous"]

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
    """One synchronous simulation over the state of an ``_Integrator`` (see module notes).

    Parameters
    ----------
    integ : runner._Integrator
        (typed ``Any`` here: the runner imports this module, not the reverse)
        Settings, streams, schedule and counters of the call.
    deterministic : bool
        :class:`.kernels.RowKernels` (bitwise batch = single) instead of
        :class:`.kernels.BlasKernels`.
    """

    def __init__(self, integ: Any, deterministic: bool) -> None:
        self.it = integ
        self.kernels: Kernels = RowKernels(integ.mats, integ.disc) if deterministic \
            else BlasKernels(integ.mats, integ.disc)
        clock, T = integ.clock, integ.clock.period
        self.base = integ.fires.base
        h = integ.hold
        self.q = 0 if h is None else round(T / h)
        self.holds = [] if h is None else [float(o) for o in np.arange(self.q) * h]
        self.tol = clock.tol
        E = integ.mats.edges
        self._w = integ.comm if integ.comm.active and E else None
        self._loss = integ.loss if E else None
        self._masked = self._loss is not None or bool(integ.dropouts)
        self.plain = 0          # jumps with every message delivered (counted at the end)
        self._memo: dict[tuple[bool, tuple[float, ...]], list[tuple[float, int | None, bool,
                                                                     bool]]] = {}

    # -- schedule --------------------------------------------------------------------
    def _instants(self, k: int) -> list[tuple[float, int | None, bool, bool]]:
        """``(offset, hold step m, sample, exchange)`` of window ``k``, in order.

        The grouping of :meth:`.events.Timeline._group`: sorted by (offset, kind),
        entries within ``tol`` of a group's first entry join it, the group's key
        is its first non-sample entry's. Windows with the same samples repeat
        (memoised); the hold index is ``k q + m``, the exchange round ``k - base``.
        """
        samples = tuple(key[1] for key in self.it.timeline.samples.window(k))
        fires = k >= self.base[0]
        hit = self._memo.get((fires, samples))
        if hit is not None:
            return hit
        items: list[tuple[float, int, int]] = [(o, _HOLD, m) for m, o in enumerate(self.holds)]
        items += [(o, _SAMPLE, 0) for o in samples]
        if fires:
            items.append((self.base[1], _FIRE, 0))
        items.sort(key=lambda e: (e[0], e[1]))
        out: list[tuple[float, int | None, bool, bool]] = []
        i, tol = 0, self.tol
        while i < len(items):
            first = items[i][0]
            hold, sample, fire, key = None, False, False, None
            while i < len(items) and items[i][0] - first <= tol:
                o, kind, payload = items[i]
                if kind == _HOLD:
                    hold = payload
                elif kind == _SAMPLE:
                    sample = True
                else:
                    fire = True
                if kind != _SAMPLE and key is None:
                    key = o
                i += 1
            out.append((first if key is None else key, hold, sample, fire))
        if len(self._memo) < 64:
            self._memo[fires, samples] = out
        return out

    def _release(self, k: int) -> None:
        if k % 32 == 0:                     # streams drop whole chunks of 256 rounds
            below = k - self.base[0] - 2
            for s in (self.it.comm, self.it.loss):
                if s is not None:
                    s.release(below)
        if self.it._bar is not None:
            self.it._bar(k)

    # -- exchanges -------------------------------------------------------------------
    def _jump(self, xh: Array, r: int, t: float) -> Array:
        it, E = self.it, self.it.mats.edges
        trig = it.trigger
        if not self._masked and self._w is None and trig is None:  # the plain synchronous jump
            self.plain += 1
            return self.kernels.jump(xh, None, None)
        w = ok = None
        if self._w is not None:
            w = self._w.get(r)
        if self._loss is not None:
            ok = self._loss.get(r)[:, 0, :] >= it.q
        if it.dropouts:
            silent = it.dropouts.silent(t)[it.mats.senders]
            if silent.any():
                alive = np.broadcast_to(~silent, (it.runs, E))
                ok = alive if ok is None else ok & alive
        if ok is None:
            self.plain += 1
        else:
            it.delivered += ok.sum(axis=-1)
        if w is not None:
            wsq = np.sum(w * w, axis=-1)
            ws = wsq if ok is None else wsq * ok
            it.wmax = np.maximum(it.wmax, ws.sum(axis=-1))
        if trig is not None:   # event-triggered sends: the hold error enters as w
            hold = trig.messages(xh, it.mats.senders) - xh[:, it.mats.senders]
            w = hold if w is None else w + hold
        return self.kernels.jump(xh, w, ok)

    # -- main loop -------------------------------------------------------------------
    def run(self) -> tuple[list[float], list[int], list[Array], list[Array], list[float],
                           Array]:
        """Walk ``[0, end]``; return the records, the jump times and ``sup |d|^2`` per run."""
        it, ker = self.it, self.kernels
        spec, mats, clock, R = it.settings.spec, it.mats, it.clock, it.runs
        n, p, mw = mats.n, mats.p, mats.B.shape[2]
        end, T = it.end, clock.period
        held = it.hold is not None
        x = np.tile(np.asarray(spec.x0, dtype=float), (R, 1))
        xh = ker.state(np.tile(np.asarray(spec.xhat0, dtype=float), (R, 1, 1)))
        d0: Array | None = np.zeros((R, n)) if held else None
        dm: Array | None = np.zeros((R, p, mats.own_width)) if held else None
        zero0, zerom = np.zeros((R, n)), np.zeros((R, p, mw))
        dmax = np.zeros(R)
        used: list[tuple[Array, Array]] = []
        cur: tuple[int, float] = (0, 0.0)
        pending: list[Step] = []
        j = 0
        rt: list[float] = []
        rj: list[int] = []
        rx: list[Array] = []
        rxh: list[Array] = []
        jumps: list[float] = []
        rec_jumps = it.record not in ("samples", "final")
        for k in range(end[0] + 1):
            self._release(k)
            window = self._instants(k)
            hbase, rnd = k * self.q, k - self.base[0]
            stop = False
            for o, m, sample, fire in window:
                key = (k, o)
                g = None if m is None else hbase + m
                gap = clock.step(key, end)
                if gap < -clock.tol:
                    stop = True
                    break
                if g is not None and gap <= clock.tol:
                    g = None
                jumping = fire
                if (jumping or g is not None) and key != cur:
                    pending.append((it._step(cur, key), d0, dm))
                    cur = key
                if g is not None:
                    d0 = it.proc.get(g)[:, 0] if it.proc.active else zero0
                    dm = it.meas.get(g) if it.meas.active else zerom
                    if g % CHUNK == 0:
                        it.proc.release(g)
                        it.meas.release(g)
                    used.append((d0, dm))
                    if len(used) == 32:
                        dmax = _sup(dmax, used)
                        used = []
                    d0, dm = it.held(g, d0, dm)
                if not (sample or jumping):
                    continue
                t = k * T + o
                if pending:
                    x, xh = ker.flow_steps(x, xh, pending)
                    pending = []
                px, pxh = x, xh
                if key != cur and sample:
                    px, pxh = ker.flow(x, xh, it._step(cur, key), d0, dm)
                if sample or (jumping and rec_jumps):
                    rt.append(t)
                    rj.append(j)
                    rx.append(px)
                    rxh.append(ker.rows(pxh))
                if jumping:
                    xh = self._jump(xh, rnd, t)
                    j += 1
                    jumps.append(t)
                    if sample or rec_jumps:
                        rt.append(t)
                        rj.append(j)
                        rx.append(x)
                        rxh.append(ker.rows(xh))
            if stop:
                break
        if used:
            dmax = _sup(dmax, used)
        it.sent += mats.edges * j
        it.delivered += mats.edges * self.plain
        return rt, rj, rx, rxh, jumps, dmax
