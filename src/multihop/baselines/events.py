"""Imperfect networks in the comparison: the simulator's jitter, delay and loss for every method.

Schedule
--------
With ``simulation.timing.jitter > 0`` agent ``i``'s ``k``-th exchange is at
``(k + 1) T - timer0 + eps sum_{q <= k} u_q``, ``u_q ~ U[-1, 1]`` drawn from
the ``"jitter"`` stream of run ``r`` (seed ``seed + r``):
:func:`build_schedule` replays :class:`multihop.simulation.events.FireSchedule`
on that very stream, so run ``r`` of every method fires at the instants of
run ``r`` of the hybrid observer. Message ``e`` of round ``k`` carries
``w_e(k)`` and is lost as in the simulator (its ``"communication"`` and
``"loss"`` streams, indexed by the receiver's round). With a delay ``delta``
the messages sampled at ``s`` are applied at ``s + delta``.

Semantics (those of :mod:`multihop.simulation.events`, for every method)
------------------------------------------------------------------------
* At its firing instant ``s`` agent ``i`` samples ``xhat_j(s) + w_ij`` of its
  in-neighbours (and, for a method with a local update, its own measurement
  ``y_i(s) = C_i x(s) + d_i``, applied at once: it does not travel).
* At ``s + delta`` the messages are applied against the receiver's estimate
  *then*: ``xhat_i + G_ij (xhat_j(s) + w_ij - xhat_i(s + delta))`` (no delay
  compensation, as the simulator).
* Everything happening at one instant is computed from the values before any
  update at that instant (the order at one instant of the simulator).

Between events every method flows exactly (its own step map over the
sub-step, the disturbances held on the hold grid), so the only approximation
is the one of the method itself.

:func:`march_events` runs a method given as an :class:`EventMethod` (its
flow over a sub-step and its update at an instant) on this schedule; runs
are advanced together, sub-step by sub-step, and each instant is applied to
the runs it concerns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..simulation.disturbances import BlockStream, run_streams
from ..simulation.events import Clock, FireSchedule

__all__ = ["EventMethod", "Instant", "Schedule", "build_schedule", "march_events", "plant_at"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Schedule:
    """Exchange instants of every run and agent, and the message delay.

    Attributes
    ----------
    fire : ndarray, shape (runs, rounds, p)
        Time of agent ``i``'s ``k``-th exchange in run ``r`` (``inf`` after the end).
    delay : float
        Messages sampled at ``s`` are applied at ``s + delay``.
    jitter : float
        Half-width of the timer jitter (0: every agent fires at the nominal instants).
    """

    fire: Array
    delay: float
    jitter: float

    @property
    def rounds(self) -> int:
        """Largest number of exchanges of any agent in any run."""
        return int(self.fire.shape[1])


def build_schedule(seeds: Sequence[int], p: int, period: float, timer0: float, jitter: float,
                   delay: float, duration: float) -> Schedule:
    """The simulator's exchange instants for the runs of ``seeds``.

    Parameters
    ----------
    seeds : sequence of int
        One seed per run (``seed + r``).
    p : int
        Agents.
    period, timer0, jitter, delay, duration : float
        ``network.period`` and the resolved ``simulation`` settings.

    Returns
    -------
    Schedule

    Examples
    --------
    >>> s = build_schedule([0], 2, 0.1, 0.0, 0.0, 0.0, 0.35)
    >>> s.fire[0].round(12).tolist()
    [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]]
    """
    clock = Clock(period, max(1e-12 * period, 16 * math.ulp(duration)))
    end = duration + clock.tol
    rows: list[list[list[float]]] = []
    for s in seeds:
        stream = None
        if jitter > 0:
            rng = [run_streams(int(s))["jitter"]]
            stream = BlockStream.random("jitter", lambda g, c: g.uniform(-1.0, 1.0, (c, 1, p)),
                                        rng, [p], p)
        fs = FireSchedule(clock, p, timer0, jitter, stream)
        per: list[list[float]] = [[] for _ in range(p)]
        k = 0
        while True:
            got = fs.window(k)
            for key, i, _r in got:
                t = clock.join(key)
                if t <= end:
                    per[i].append(t)
            # jitter < T (resolve_settings): past this window no agent fires before the end
            if k * period - jitter * (k + 1) > end + period:
                break
            k += 1
        rows.append(per)
    rounds = max((len(a) for per in rows for a in per), default=0)
    fire = np.full((len(seeds), rounds, p), np.inf)
    for r, per in enumerate(rows):
        for i, times in enumerate(per):
            fire[r, :len(times), i] = times
    return Schedule(fire, float(delay), float(jitter))


@dataclass(frozen=True)
class Instant:
    """What happens at one instant for a group of runs.

    Attributes
    ----------
    g : int
        Hold step (the instant lies in ``[g h, (g + 1) h)``).
    offset : float
        Time after ``g h``.
    runs : ndarray of int
        The runs concerned.
    fires : tuple of (agent, round)
        Exchanges firing (sampling) now.
    arrivals : tuple of (agent, round)
        Exchanges whose messages are applied now (sampled ``delay`` earlier;
        with no delay, the same as ``fires``).
    """

    g: int
    offset: float
    runs: NDArray[np.int64]
    fires: tuple[tuple[int, int], ...]
    arrivals: tuple[tuple[int, int], ...]


class EventMethod(Protocol):
    """A method run by :func:`march_events`."""

    def flow(self, xh: Array, g: int, offset: float, s: float) -> Array:
        """Every run's estimate ``s`` later, from ``g h + offset`` (within hold step ``g``)."""

    def instant(self, xh: Array, ev: Instant) -> Array:
        """The estimates of ``ev.runs`` (rows of ``xh``) after the updates of ``ev``."""


def _events(sched: Schedule, runs: int, h: float, tol: float, steps: int
            ) -> dict[tuple[int, float], dict[int, tuple[list[tuple[int, int]],
                                                         list[tuple[int, int]]]]]:
    out: dict[tuple[int, float], dict[int, tuple[list[tuple[int, int]],
                                                 list[tuple[int, int]]]]] = {}

    def key(t: float) -> tuple[int, float] | None:
        g = math.floor(t / h + 1e-9)
        o = t - g * h
        if o < tol:
            o = 0.0
        elif h - o < tol:
            g, o = g + 1, 0.0
        return (g, o) if g < steps or (g == steps and o == 0.0) else None

    for r in range(runs):
        for k in range(sched.rounds):
            for i in range(sched.fire.shape[2]):
                t = float(sched.fire[r, k, i])
                if not math.isfinite(t):
                    continue
                for kind, when in ((0, t), (1, t + sched.delay)):
                    kk = key(when)
                    if kk is None:
                        continue
                    slot = out.setdefault(kk, {}).setdefault(r, ([], []))
                    slot[kind].append((i, k))
    return out


def march_events(h: float, steps: int, record: NDArray[np.int64], sched: Schedule,
                 x: Array, xhat0: Array, method: EventMethod, tol: float = 1e-12) -> Array:
    """Run ``method`` on the schedule; returns ``x - xhat`` at the records.

    Parameters
    ----------
    h : float
        Hold step.
    steps : int
        Hold steps of the run (``S``).
    record : ndarray of int
        Hold indices of the records (taken after the updates of that instant).
    sched : Schedule
        Its first ``runs`` rows are used.
    x : ndarray, shape (runs, S + 1, n)
        The plant on the hold grid.
    xhat0 : ndarray, shape (runs, q, n)
    method : EventMethod
    tol : float
        Instants closer than ``tol`` to a hold boundary are on it.

    Returns
    -------
    ndarray, shape (runs, K, q, n)
    """
    runs = x.shape[0]
    ev = _events(sched, runs, h, tol, steps)
    by_step: dict[int, list[float]] = {}
    for g, o in ev:
        if o > 0:
            by_step.setdefault(g, []).append(o)
    xh = np.array(xhat0, dtype=float)
    rec = set(record.tolist())
    out = np.zeros((runs, record.size, *xh.shape[1:]))
    k = 0

    def apply(g: int, o: float) -> None:
        groups: dict[tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]],
                     list[int]] = {}
        for r, (fl, al) in ev.get((g, o), {}).items():
            groups.setdefault((tuple(sorted(fl)), tuple(sorted(al))), []).append(r)
        for (fires, arrivals), rs in groups.items():
            idx = np.asarray(sorted(rs), dtype=np.int64)
            xh[idx] = method.instant(xh[idx], Instant(g, o, idx, fires, arrivals))

    with np.errstate(over="ignore", invalid="ignore"):
        for g in range(steps + 1):
            apply(g, 0.0)
            if g in rec:
                out[:, k] = x[:, g, None, :] - xh
                k += 1
            if g == steps:
                break
            prev = 0.0
            for o in sorted(set(by_step.get(g, []))):
                xh[...] = method.flow(xh, g, prev, o - prev)
                apply(g, o)
                prev = o
            xh[...] = method.flow(xh, g, prev, h - prev)
    return out


def plant_at(A: Array) -> Callable[[Array, Array, float], Array]:
    """``x(g h + o)`` from ``x_g`` and the held ``d_0[g]``: ``f(x_g, d0_g, o)`` (cached maps)."""
    n = A.shape[0]
    cache: dict[float, tuple[Array, Array]] = {}

    def at(xg: Array, d0: Array, o: float) -> Array:
        if o == 0.0:
            return xg
        hit = cache.get(o)
        if hit is None:
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n], M[:n, n:] = A, np.eye(n)
            E = sla.expm(M * o)[:n]
            hit = (E[:, :n], E[:, n:])
            if len(cache) < 4096:
                cache[o] = hit
        return xg @ hit[0].T + d0 @ hit[1].T

    return at
