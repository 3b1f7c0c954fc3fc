"""Event schedule of the hybrid simulation: timers, jitter, delay, loss, dropout, samples.

Time keys
---------
Times are kept as keys ``(k, o)``: period index ``k`` and offset
``o in [0, T)``, ``t = k T + o``. The length of a step between two events is
``(k_b - k_a) T + (o_b - o_a)``: offsets repeat from one period to the next, so
a periodic schedule produces *bitwise* repeated step lengths and every
discretisation is computed once (the engine caches them by exact step length).
Keys closer than ``Clock.tol`` are the same instant.

Timers (receiver driven)
------------------------
Agent ``i``'s timer starts at ``timer0`` at ``t = 0``; its ``k``-th exchange
(``k = 0, 1, ...``) happens when the timer reaches ``T``, i.e. at
``(k + 1) T - timer0``, so there is no exchange at ``t = 0``. At an exchange
agent ``i`` samples the *current* estimates ``xhat_j + w_ij`` of its
in-neighbours and applies the jump ``xhat_i+ = xhat_i + sum_j G_ij (xhat_j +
w_ij - xhat_i)``.

* Jitter ``eps``: each agent draws each inter-exchange interval uniformly in
  ``[T - eps, T + eps]`` (its own timer), so its ``k``-th exchange is at
  ``(k + 1) T - timer0 + eps sum_{q <= k} u_q``, ``u_q ~ U[-1, 1]``. The
  agents then jump one after the other, and an agent firing after an
  in-neighbour uses that neighbour's estimate *after* its jump: even a tiny
  jitter changes the sequence of jumps (it is not a small perturbation of the
  synchronous map), while ``jitter = 0`` is the nominal run exactly.
* Delay ``delta``: the messages sampled at an exchange instant ``s`` are
  applied at ``s + delta`` against the receiver's estimate at that time,
  ``xhat_i+ = xhat_i(s + delta) + sum_j G_ij (xhat_j(s) + w_ij - xhat_i(s + delta))``.
  The jump of the hybrid arc is at ``s + delta``.
* Loss ``q``: each message is lost independently with probability ``q``; a
  lost message contributes nothing (the receiver still jumps, with the other
  messages).
* Dropout ``[start, stop)`` of agent ``j``: messages *sampled* from ``j`` at a
  time in the window are not delivered. ``j`` keeps observing and receiving.

Order at one instant
--------------------
1. the state flows up to the instant (exactly);
2. a hold step starting here takes its new disturbance values;
3. output samples record the value *before* any jump;
4. every exchange firing here samples its messages, in agent order, from the
   values before any jump;
5. every message due here (sampled now when ``delta = 0``) is applied, all at
   once against the values before the jump (one synchronous jump, ``j + 1``);
6. output samples (and the jump record) record the value *after* the jump.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .disturbances import BlockStream

__all__ = ["Clock", "Dropouts", "FireSchedule", "Instant", "Key", "SampleSource", "Timeline"]

Key = tuple[int, float]

HOLD, SAMPLE, FIRE, APPLY = 0, 1, 2, 3


@dataclass(frozen=True)
class Clock:
    """Conversions between times and keys ``(k, o)`` for the period ``T``.

    Examples
    --------
    >>> c = Clock(0.1, 1e-13)
    >>> c.split(0.3), c.join((3, 0.0)) == 3 * 0.1
    ((3, 0.0), True)
    >>> round(c.step((2, 0.05), (3, 0.0)), 12)
    0.05
    """

    period: float
    tol: float

    def normalize(self, k: int, o: float) -> Key:
        """Bring ``o`` into ``[0, T)`` (snapping offsets within ``tol`` of 0 or ``T``)."""
        T = self.period
        if not 0.0 <= o < T:
            q = math.floor(o / T)
            k, o = k + q, o - q * T
        if o >= T - self.tol:
            return k + 1, 0.0
        if o < self.tol:
            return k, 0.0
        return k, o

    def split(self, t: float) -> Key:
        """Key of time ``t``."""
        q = t / self.period
        r = round(q)
        if abs(q - r) * self.period <= self.tol:
            return int(r), 0.0
        k = math.floor(q)
        return self.normalize(k, t - k * self.period)

    def join(self, key: Key) -> float:
        """Time of ``key``."""
        return key[0] * self.period + key[1]

    def step(self, a: Key, b: Key) -> float:
        """``t(b) - t(a)``, computed from the offsets."""
        if a[0] == b[0]:
            return b[1] - a[1]
        return (b[0] - a[0]) * self.period + (b[1] - a[1])


class FireSchedule:
    """Exchange instants of every agent (nominal, or with jitter).

    Parameters
    ----------
    clock : Clock
    p : int
        Number of agents.
    timer0 : float
        Initial timer value in ``[0, T)``.
    jitter : float
        Half-width ``eps`` of the interval window (0: all agents fire together).
    stream : BlockStream, optional
        ``U[-1, 1]`` draws, one ``(1, p)`` block per exchange round (jitter only).
    offsets, drifts : ndarray (p,), optional
        Per-agent clocks: agent ``i``'s ``r``-th exchange moves by
        ``offsets[i] + drifts[i] T (r + 1)`` (intervals ``T (1 + drift_i)``).
    """

    def __init__(self, clock: Clock, p: int, timer0: float, jitter: float,
                 stream: BlockStream | None, offsets: NDArray[np.float64] | None = None,
                 drifts: NDArray[np.float64] | None = None) -> None:
        self.clock, self.p, self.jitter, self.stream = clock, p, jitter, stream
        self.base = clock.normalize(0, clock.period - timer0)
        self._sum = np.zeros(p)
        self._round = np.zeros(p, dtype=np.int64)
        self._off = np.zeros(p) if offsets is None else np.asarray(offsets, dtype=float)
        self._drift = np.zeros(p) if drifts is None else np.asarray(drifts, dtype=float)
        #: agents fire at their own instants (jitter, or per-agent clock offset / drift)
        self.asynchronous = jitter > 0 or offsets is not None or drifts is not None
        self._next: list[Key] = [self._key(i, 0) for i in range(p)] if self.asynchronous \
            else []
        self._done = 0

    def _key(self, i: int, r: int) -> Key:
        if self.stream is not None:
            self._sum[i] += float(self.stream.get(r)[0, 0, i])
        # clock model: offset o_i, intervals T (1 + drift_i) (plus the jitter draws)
        extra = self._off[i] + self._drift[i] * self.clock.period * (r + 1)
        return self.clock.normalize(self.base[0] + r,
                                    self.base[1] + extra + self.jitter * self._sum[i])

    def window(self, k: int) -> list[tuple[Key, int, int]]:
        """``(key, agent, round)`` of the exchanges whose key lies in period window ``k``."""
        if not self.asynchronous:
            r = k - self.base[0]
            if r < 0:
                return []
            self._done = r + 1
            key = (k, self.base[1])
            return [(key, i, r) for i in range(self.p)]
        out = []
        for i in range(self.p):
            while self._next[i][0] == k:
                out.append((self._next[i], i, int(self._round[i])))
                self._round[i] += 1
                self._next[i] = self._key(i, int(self._round[i]))
        if self.stream is not None:
            self.stream.release(int(self._round.min()))
        return out

    def min_round(self) -> int:
        """Smallest round any agent has still to fire."""
        if not self.asynchronous:
            return self._done
        return int(self._round.min())


class Dropouts:
    """Which agents are silent at a time: ``silent(t)[j]`` for windows ``[start, stop)``.

    Times within ``tol`` of a window end count as that end (instants are only
    known to rounding).

    Examples
    --------
    >>> d = Dropouts([(1, 2.0, 4.0)], 3)
    >>> d.silent(3.0).tolist(), d.silent(4.0).tolist()
    ([False, True, False], [False, False, False])
    """

    def __init__(self, windows: Sequence[tuple[int, float, float]], p: int,
                 tol: float = 0.0) -> None:
        self.windows = tuple(windows)
        self.p = p
        self.tol = tol

    def __bool__(self) -> bool:
        return bool(self.windows)

    def silent(self, t: float) -> NDArray[np.bool_]:
        """Boolean mask of the agents that send nothing at time ``t``."""
        out = np.zeros(self.p, dtype=bool)
        for j, start, stop in self.windows:
            if start - self.tol <= t < stop - self.tol:
                out[j] = True
        return out


class SampleSource:
    """Output instants: a grid of ``per_period`` points per period, or given times.

    Parameters
    ----------
    clock : Clock
    end : Key
        Last instant (always sampled in grid mode).
    per_period : int, optional
        Grid mode: samples at ``k T + q T / per_period``, plus ``end``.
    times : sequence of float, optional
        Explicit mode: exactly these times (sorted, ``0 <= t <= duration``).
    ends_only : bool
        Only ``t = 0`` and ``end``.
    """

    def __init__(self, clock: Clock, end: Key, *, per_period: int | None = None,
                 times: Iterable[float] | None = None, ends_only: bool = False) -> None:
        self.clock, self.end = clock, end
        self.per_period = per_period
        if ends_only:
            keys = [(0, 0.0), end]
        elif times is not None:
            keys = [clock.split(float(t)) for t in times]
        else:
            keys = None
        self._keys = None if keys is None else sorted(set(keys))
        self._pos = 0
        if per_period is not None:
            self._offsets = np.arange(per_period) * (clock.period / per_period)
            self._grid = tuple(self._offsets.tolist())

    def offsets(self, k: int) -> tuple[float, ...]:
        """Offsets of :meth:`window` ``k`` (the grid's own tuple before the last window)."""
        if self._keys is None and k < self.end[0]:
            return self._grid
        return tuple(key[1] for key in self.window(k))

    def window(self, k: int) -> list[Key]:
        """Sample keys in period window ``k`` (not after ``end``)."""
        if self._keys is not None:
            out = []
            while self._pos < len(self._keys) and self._keys[self._pos][0] == k:
                out.append(self._keys[self._pos])
                self._pos += 1
            return out
        out = [(k, float(o)) for o in self._offsets
               if (k, float(o)) <= self.end]
        if k == self.end[0] and self.end not in out:
            out.append(self.end)
        return out


@dataclass(slots=True)
class Instant:
    """Everything that happens at one instant (keys within ``tol`` merged)."""

    key: Key
    t: float
    hold: int | None = None
    sample: bool = False
    fires: list[tuple[int, int]] = field(default_factory=list)
    applies: list[Any] = field(default_factory=list)


class Timeline:
    """Iterate over the instants of ``[0, end]`` in order; applications are pushed on the fly.

    Parameters
    ----------
    clock : Clock
    end : Key
    fires : FireSchedule
    samples : SampleSource
    hold_step : float, optional
        Hold-step length ``h`` (``T / h`` integer); ``None`` for no hold steps.
    on_window : callable, optional
        Called with ``k`` at the start of every period window (progress).
    """

    def __init__(self, clock: Clock, end: Key, fires: FireSchedule, samples: SampleSource,
                 hold_step: float | None = None,
                 on_window: Callable[[int], None] | None = None) -> None:
        self.clock, self.end, self.fires, self.samples = clock, end, fires, samples
        self.on_window = on_window
        self._heap: list[tuple[int, float, int, int, Any]] = []
        self._seq = 0
        if hold_step is None:
            self._holds: NDArray[np.float64] | None = None
            self.per_period = 0
        else:
            self.per_period = round(clock.period / hold_step)
            self._holds = np.arange(self.per_period, dtype=np.float64) * float(hold_step)

    def _push(self, key: Key, kind: int, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (key[0], key[1], kind, self._seq, payload))

    def push_apply(self, key: Key, payload: Any) -> None:
        """Schedule the application of a batch of messages at ``key``."""
        self._push(key, APPLY, payload)

    def _group(self, k: int) -> Instant:
        heap, clock = self._heap, self.clock
        first = heapq.heappop(heap)
        group = [first]
        while heap and heap[0][0] == k and clock.step(
                (k, first[1]), (k, heap[0][1])) <= clock.tol:
            group.append(heapq.heappop(heap))
        state = [e for e in group if e[2] != SAMPLE]
        key = (k, (state[0] if state else first)[1])
        inst = Instant(key, clock.join(key))
        for _, _, kind, _, payload in group:
            if kind == HOLD:
                inst.hold = payload
            elif kind == SAMPLE:
                inst.sample = True
            elif kind == FIRE:
                inst.fires.append(payload)
            else:
                inst.applies.append(payload)
        return inst

    def __iter__(self) -> Iterator[Instant]:
        clock, end = self.clock, self.end
        for k in range(end[0] + 1):
            if self.on_window is not None:
                self.on_window(k)
            if self._holds is not None:
                base = k * self.per_period
                for m, o in enumerate(self._holds):
                    self._push((k, float(o)), HOLD, base + m)
            for key in self.samples.window(k):
                self._push(key, SAMPLE, None)
            for key, i, r in self.fires.window(k):
                self._push(key, FIRE, (i, r))
            while self._heap and self._heap[0][0] == k:
                inst = self._group(k)
                gap = clock.step(inst.key, end)
                if gap < -clock.tol:
                    return
                if inst.hold is not None and gap <= clock.tol:
                    inst.hold = None  # no hold step starts at the end of the horizon
                yield inst
