"""The baselines on an imperfect network: each method's updates as events of the shared schedule.

:mod:`.events` gives the schedule (the simulator's jitter draws, the delay)
and the march; this module writes each kind of method as an
:class:`~.events.EventMethod`, with the semantics of the simulator:

* :func:`consensus` (``dt-multihop``, ``kcf``): at agent ``i``'s firing
  instant its local update ``L_i (y_i - C_i xhat_i)`` is applied at once and
  the messages ``xhat_j + w_ij`` are sampled; ``delay`` later
  ``G_ij (message - xhat_i)`` is added (lost messages add nothing);
* :func:`centre` (``kalman-sampled``): each sensor samples ``y_i`` at its own
  firing instant; ``delay`` later the centre adds its part
  ``K_i (y_i - C_i xhat)`` of the Kalman update (``K = [K_i]_i``; the gains of
  round ``k``). The samples are not lost (as without imperfections: the
  fusion centre is the ideal-network reference);
* :func:`held` (``kim-shim``): the message of edge ``j -> i`` replaces the
  held value at its arrival (a lost one leaves the previous value held,
  extrapolated by ``e^{A t}`` with the model-based hold), ``u_i = sum_j``
  held values.

With every agent firing together and no delay each is exactly the
synchronous update of its module (``exchange_update`` and friends).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ._common import HeldSystem, Problem, Realisation
from .events import Instant, march_events, plant_at

__all__ = ["centre", "consensus", "held"]

Array = NDArray[np.float64]


class _Expm:
    """``expm(A s)`` cached by ``s`` (bounded)."""

    def __init__(self, A: Array) -> None:
        self.A = A
        self._cache: dict[float, Array] = {}

    def __call__(self, s: float) -> Array:
        hit = self._cache.get(s)
        if hit is None:
            hit = sla.expm(self.A * s)
            if len(self._cache) < 4096:
                self._cache[s] = hit
        return hit


class _Base:
    def __init__(self, pb: Problem, real: Realisation) -> None:
        self.pb, self.real = pb, real
        self.at = plant_at(pb.scenario.plant.A)
        self.into = [np.flatnonzero(pb.receivers == i) for i in range(pb.scenario.p)]
        self.pending: dict[tuple[int, int], tuple[Array, NDArray[np.bool_] | None]] = {}
        self.expm = _Expm(pb.scenario.plant.A)

    def flow(self, xh: Array, g: int, offset: float, s: float) -> Array:
        """Between instants the estimates are predicted open loop: ``xhat @ e^{A s}^T``."""
        del g, offset
        return xh @ self.expm(s).T

    def plant(self, ev: Instant) -> Array:
        """``x`` at the instant, ``(len(runs), n)``."""
        return self.at(self.real.x[ev.runs, ev.g], self.real.d0[ev.runs, ev.g], ev.offset)

    def measure(self, ev: Instant, x: Array, i: int) -> Array:
        C = self.pb.scenario.agents[i].C
        return x @ C.T + self.real.dm[ev.runs, ev.g, i, :C.shape[0]]

    def stash(self, key: tuple[int, int], ev: Instant, value: Array,
              ok: NDArray[np.bool_] | None) -> None:
        """Keep what agent ``key[0]`` sampled at its round ``key[1]`` until it arrives."""
        R = self.real.runs
        msg, okk = self.pending.get(key, (None, None))
        if msg is None:
            msg = np.zeros((R, *value.shape[1:]))
            okk = None if ok is None else np.ones((R, *ok.shape[1:]), dtype=bool)
        msg[ev.runs] = value
        if ok is not None and okk is not None:
            okk[ev.runs] = ok
        self.pending[key] = (msg, okk)

    def take(self, key: tuple[int, int], ev: Instant) -> tuple[Array, NDArray[np.bool_] | None]:
        msg, ok = self.pending[key]
        return msg[ev.runs], None if ok is None else ok[ev.runs]

    def messages(self, pre: Array, ev: Instant, i: int, k: int
                 ) -> tuple[Array, NDArray[np.bool_] | None]:
        """``xhat_j + w_ij`` for the edges into ``i`` at its round ``k``, and their delivery."""
        edges = self.into[i]
        msg = pre[:, self.pb.senders[edges]] + self.real.w[ev.runs, k][:, edges]
        ok = None if self.real.delivered is None else self.real.delivered[ev.runs, k][:, edges]
        return msg, ok


class _Consensus(_Base):
    def __init__(self, pb: Problem, real: Realisation,
                 local: Callable[[int], Sequence[Array]], edge: Callable[[int], Array]) -> None:
        super().__init__(pb, real)
        self.local, self.edge = local, edge

    def instant(self, xh: Array, ev: Instant) -> Array:
        pre, out = xh, xh.copy()
        x = self.plant(ev) if ev.fires else None
        for i, k in ev.fires:
            ag = self.pb.scenario.agents[i]
            if ag.m and x is not None:
                y = self.measure(ev, x, i)
                out[:, i] += (y - pre[:, i] @ ag.C.T) @ self.local(k)[i].T
            if self.into[i].size:
                self.stash((i, k), ev, *self.messages(pre, ev, i, k))
        for i, k in ev.arrivals:
            edges = self.into[i]
            if not edges.size:
                continue
            msg, ok = self.take((i, k), ev)
            diff = msg - pre[:, i][:, None]
            if ok is not None:
                diff = diff * ok[..., None]
            out[:, i] += np.einsum("eab,reb->ra", self.edge(k)[edges], diff)
        return out


def consensus(pb: Problem, real: Realisation, xhat0: Array,
              local: Callable[[int], Sequence[Array]], edge: Callable[[int], Array]) -> Array:
    """A consensus-type observer (local innovation and edge corrections) on the schedule.

    Parameters
    ----------
    pb : Problem
        With a :attr:`~._common.Problem.schedule`.
    real : Realisation
    xhat0 : ndarray, shape (runs, p, n)
    local : callable
        ``local(k)[i]``: agent ``i``'s innovation gain ``(n, m_i)`` at its round ``k``.
    edge : callable
        ``edge(k)``: ``(E, n, n)`` edge gains at the receiver's round ``k``.

    Returns
    -------
    ndarray, shape (runs, K, p, n)
        ``x - xhat_i`` at the records.
    """
    return _march(pb, real, xhat0, _Consensus(pb, real, local, edge))


class _Centre(_Base):
    def __init__(self, pb: Problem, real: Realisation, sensing: tuple[int, ...],
                 gains: Sequence[Array]) -> None:
        super().__init__(pb, real)
        self.gains = gains
        offs = np.cumsum([0] + [pb.scenario.agents[i].m for i in sensing])
        self.cols = {i: slice(int(offs[q]), int(offs[q + 1])) for q, i in enumerate(sensing)}

    def instant(self, xh: Array, ev: Instant) -> Array:
        pre, out = xh, xh.copy()
        x = self.plant(ev) if ev.fires else None
        for i, k in ev.fires:
            if i in self.cols and x is not None:
                self.stash((i, k), ev, self.measure(ev, x, i), None)
        for i, k in ev.arrivals:
            if i not in self.cols:
                continue
            y, _ = self.take((i, k), ev)
            K = self.gains[min(k, len(self.gains) - 1)][:, self.cols[i]]
            C = self.pb.scenario.agents[i].C
            out[:, 0] += (y - pre[:, 0] @ C.T) @ K.T
        return out


def centre(pb: Problem, real: Realisation, xhat0: Array, sensing: tuple[int, ...],
           gains: Sequence[Array]) -> Array:
    """A fusion centre whose sensors sample at their own instants, on the schedule.

    Parameters
    ----------
    pb : Problem
    real : Realisation
    xhat0 : ndarray, shape (runs, 1, n)
    sensing : tuple of int
        The agents with a sensor, in the order of the columns of the gains.
    gains : sequence of ndarray, shape (n, m)
        Kalman gain of round ``k`` (the last one for later rounds).

    Returns
    -------
    ndarray, shape (runs, K, 1, n)
    """
    return _march(pb, real, xhat0, _Centre(pb, real, sensing, gains))


class _Held(_Base):
    def __init__(self, pb: Problem, real: Realisation, system: HeldSystem, deg: Array,
                 model: bool) -> None:
        super().__init__(pb, real)
        self.sys, self.model = system, model
        R = real.runs
        x0 = pb.xhat0
        self.u = np.broadcast_to(x0 * deg[:, None], (R, *x0.shape)).copy()
        self.last = np.broadcast_to(x0[pb.receivers], (R, pb.receivers.size, x0.shape[1])).copy()

    def flow(self, xh: Array, g: int, offset: float, s: float) -> Array:
        r = self.real
        x = self.at(r.x[:, g], r.d0[:, g], offset)
        out, u = self.sys.step(xh, x, r.d0[:, g], r.dm[:, g], s, self.u)
        assert u is not None
        self.u = u
        if self.model:                 # the held values are extrapolated with e^{A t}
            self.last = self.last @ self.expm(s).T
        return out

    def instant(self, xh: Array, ev: Instant) -> Array:
        for i, k in ev.fires:
            if self.into[i].size:
                self.stash((i, k), ev, *self.messages(xh, ev, i, k))
        for i, k in ev.arrivals:
            edges = self.into[i]
            if not edges.size:
                continue
            msg, ok = self.take((i, k), ev)
            cur = self.last[ev.runs][:, edges]
            new = msg if ok is None else np.where(ok[..., None], msg, cur)
            rows = self.last[ev.runs]
            rows[:, edges] = new
            self.last[ev.runs] = rows
            self.u[ev.runs, i] = new.sum(axis=1)
        return xh


def held(pb: Problem, real: Realisation, xhat0: Array, system: HeldSystem, deg: Array,
         model: bool) -> Array:
    """A continuous-coupling observer with held messages (``kim-shim``), on the schedule.

    Parameters
    ----------
    pb : Problem
    real : Realisation
    xhat0 : ndarray, shape (runs, p, n)
    system : HeldSystem
        The observer's step maps (its input ``u_i`` is the sum of the held messages).
    deg : ndarray, shape (p,)
        In-degrees (the initial held values are the receiver's own estimate).
    model : bool
        Model-based hold (``u`` and the held values follow ``e^{A t}``).

    Returns
    -------
    ndarray, shape (runs, K, p, n)
    """
    return _march(pb, real, xhat0, _Held(pb, real, system, deg, model))


def _march(pb: Problem, real: Realisation, xhat0: Array, method: _Base) -> Array:
    assert pb.schedule is not None, "the synchronous schedule runs on march()"
    tol = max(1e-12 * pb.period, 16 * np.spacing(pb.steps * pb.hold_step))
    return march_events(pb.hold_step, pb.steps, pb.record, pb.schedule, real.x, xhat0,
                        method, float(tol))  # type: ignore[arg-type]
