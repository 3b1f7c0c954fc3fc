"""The stacked path: small networks as one LTI recursion on the whole state.

For a small network the cost of a period is the number of numpy calls, not
the flops: the batched per-agent kernels (:mod:`.kernels`) spend a few calls
on the flow and a few on the jump, each on ``p`` blocks of ``n x n``. Here the
state is stacked, ``z = (x, xhat_1, ..., xhat_p)`` of size ``N = n (p + 1)``,
and every map is one dense matrix:

* a flow over ``c`` hold steps of length ``h`` with the disturbances held on
  each: ``z <- F^c z + sum_l F^(c-1-l) G u_l``, where ``F`` (``N x N``) and
  ``G`` (``N x (n + p m)``, the columns of ``u = (d_0, d_1, ..., d_p)``) are
  the exact step maps of :class:`.engine.Discretisation` over ``h``, stacked;
  noise-free, one flow of length ``s`` is ``z <- F_s z``;
* the jump: ``z <- J z + J_w w`` with ``J = I + sum_e (E_s - E_r) G_e`` over
  the edges ``e = (r <- s)`` and ``J_w`` the ``G_e`` of each message's noise;
* a period (jump to jump): ``z+_(k+1) = M z+_k + b_k`` with ``M = J F^q`` and
  ``b_k = J Gamma_q u_k + J_w w_k`` (``Gamma_q = [F^(q-1) G, ..., G]``, the
  ``q`` hold steps of the period side by side).

With noise, the forcing ``b_k`` of a block of periods is one product over all
of them and the recursion one ``(runs, N) @ (N, N)`` product per period.
Noise-free, ``z+_k = M^k z+_0``: the powers are applied by doubling,
``[z, ..., M^(c-1) z] -> [M^c z, ..., M^(2c-1) z]`` with ``M^c`` kept, so
``log2(K)`` products of growing width replace ``K`` matrix-vector products
(``record="final"``: binary powers, ``log2(K)`` matrix-vector products). The
states just before the jumps (``F^q z+_k + Gamma_q u_k``) are one product over
the block afterwards, by blocks (a flow does not couple the agents). The
composed matrices are computed once per design
and schedule (:func:`multihop.caching.table`); they are products of the exact
step maps, so the states equal those of :class:`.kernels.BlasKernels` to
rounding (``tests/test_stacked.py``).

The default recording (``record="all"``, and ``"samples"``) on the default
output grid: the jumps as above, then each sample is the exact flow from the
last jump (or ``z_0``): ``A z+_k + B (u_g, ..., u_(g+c))`` over the ``c`` hold
steps since the jump and the partial step to the sample, with their held
values (noise-free ``F_s z+_k``). The walk of :class:`.fused.SyncLoop` over
the same windows (:func:`.fused.window_instants`: samples within ``Clock.tol``
of an exchange are its records, of a hold step at it) gives, once per
schedule, the record times and the steps and held values of each sample; the
samples of every jump with the same steps (the whole periods alike) are then
two block products for all of them. The records at the jumps are bitwise
those of ``record="jumps"``, the samples equal the per-agent path's to
rounding. The held values are read a second time: a noisy run keeps them all
(at most :data:`SAMPLED_HELD_BYTES`, else the per-agent kernels take it).

Chosen by :func:`use_stacked` for the default kernels (never with
``deterministic=True``, whose bitwise contract is :class:`.kernels.RowKernels`'),
a synchronous schedule without loss masks, dropouts, triggers, delay
compensation or known inputs, ``record="jumps"`` or ``"final"`` (or the default
grid), exchanges and the end on the hold grid, ``N <= STACKED_MAX``
and at most ``STACKED_RUNS`` runs (the measured crossover, ``python -m
benchmarks.issue24``: beyond it the dense ``N x N`` products cost more than the
per-agent blocks).
"""

from __future__ import annotations

from itertools import pairwise
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..caching import table
from .fused import window_instants
from .plan import LoopOutput, RunPlan

__all__ = ["STACKED_MAX", "STACKED_RUNS", "StackedLoop", "use_stacked"]

Array = NDArray[np.float64]

#: largest stacked state ``N = n (p + 1)`` of the stacked path: about the measured crossover
#: with the per-agent kernels for one run (``python -m benchmarks.issue24``, the table "Which
#: path" of ``benchmarks/RESULTS.md``; noisy runs cross first)
STACKED_MAX = 256

#: most runs of a chunk on the stacked path: a batch of runs is a matrix product for the
#: per-agent kernels too, and from a few runs on their block products do fewer flops
STACKED_RUNS = 4

#: most bytes of held values the output grid keeps on the stacked path (a longer noisy run
#: takes its samples on the per-agent kernels, whose deferred samples are bounded too)
SAMPLED_HELD_BYTES = 32 * 1024**2

#: runs of samples of one jump taken apart with held noise (each with the hold steps it uses)
SPLIT = 3

#: bytes of the held values of one block of periods (the noise is gathered a block at a time)
BLOCK_BYTES = 4 * 1024**2


def use_stacked(plan: RunPlan, deterministic: bool) -> bool:
    """True when the synchronous ``plan`` runs on the stacked path (see the module notes).

    Parameters
    ----------
    plan : RunPlan
        A chunk of runs on the synchronous schedule (no jitter, no delay).
    deterministic : bool
        The ``deterministic`` of :func:`~.runner.simulate`: never the stacked path.

    Returns
    -------
    bool

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.simulation.engine import ObserverMatrices
    >>> from multihop.simulation.plan import RunOptions
    >>> from multihop.simulation.settings import Overrides, resolve_settings
    >>> sc = example_scenario("paper")
    >>> obs = design(sc)
    >>> plan = RunPlan.build(resolve_settings(sc, Overrides(duration=1.0)), obs,
    ...                      ObserverMatrices.cached(obs), RunOptions(None, "jumps"), runs=1)
    >>> use_stacked(plan, False), use_stacked(plan, True)
    (True, False)
    """
    mats = plan.mats
    if deterministic or mats.n * (mats.p + 1) > STACKED_MAX or plan.runs > STACKED_RUNS:
        return False
    if plan.bar is not None:
        return False
    if plan.record not in ("jumps", "final"):
        if plan.samples.per_period is None:
            return False             # samples: the default grid (_sampled), not given times
        if plan.hold is not None:    # the samples read every held value again: bounded
            steps = round(plan.clock.join(plan.end) / plan.hold) + 1
            if 8 * plan.runs * steps * (mats.n + mats.p * mats.own_width) > SAMPLED_HELD_BYTES:
                return False
    if (plan.loss is not None or _silences(plan) or plan.trigger is not None
            or plan.compensate is not None or plan.delay != 0 or mats.q
            or plan.fires.asynchronous):
        return False
    h = plan.hold
    if h is None:
        return True
    tol = plan.clock.tol
    return all(abs(o - round(o / h) * h) <= tol for o in (plan.fires.base[1], plan.end[1]))


def _silences(plan: RunPlan) -> bool:
    """True when a dropout window of ``plan`` overlaps ``[0, duration]`` (else it does nothing)."""
    tol, end = plan.clock.tol, plan.clock.join(plan.end)
    return any(stop > start and start - tol <= end and stop - tol > 0
               for _, start, stop in plan.dropouts.windows)


class _Maps(NamedTuple):
    """Stacked maps of one flow segment: ``z <- z @ FT + u @ GT`` (``GT`` None noise-free)."""

    FT: Array
    GT: Array | None


class _Period(NamedTuple):
    """One period jump to jump: ``z+ <- z+ @ MT + u @ BT + w @ JwT``, before the jump by ``flow``.

    ``xrow`` (n, N) and ``own`` (p, n, n) are the blocks of ``flow.FT`` that are not
    zero: the plant's state feeds every block, each agent's estimate only its own.
    """

    MT: Array
    BT: Array | None
    flow: _Maps
    xrow: Array
    own: Array


class _Layout(NamedTuple):
    """Where the records of the output grid come from (:meth:`StackedLoop._layout`).

    ``t``, ``j``: record times and jump counts; ``jumps``: the number of jumps;
    ``jump_slots`` the records of the jumps, taken from the rows ``jump_rows``
    of the recursion's records (``1 + 2 i`` before jump ``i``, ``2 + 2 i`` after
    it); ``groups``: ``(steps, rows, slots)``, the samples at ``steps`` (S,)
    from each base row (G,) (``0``: ``t = 0``), into the records ``slots`` (G, S).
    """

    t: tuple[float, ...]
    j: tuple[int, ...]
    jumps: int
    jump_slots: NDArray[np.int64]
    jump_rows: NDArray[np.int64]
    groups: tuple[tuple[Any, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]], ...]


def _groups(by_row: dict[int, list[tuple[int, tuple[float, ...], float, tuple[int, ...]]]]
            ) -> tuple[tuple[Any, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]], ...]:
    """The samples of :meth:`StackedLoop._layout` grouped by their steps.

    Base states whose samples have the same steps (pending lengths and
    partial step, in order) are one group: ``(keys, rows (G,), slots (G, S),
    holds (G, C))``, ``holds`` the held steps of the longest sample (each
    sample's are the first ones of them: the hold steps since its jump, in
    order; ``-1``: nothing held yet, the zero row).
    """
    acc: dict[Any, tuple[list[int], list[list[int]], list[tuple[int, ...]]]] = {}
    for r, items in by_row.items():
        if not items:
            continue
        keys = tuple((lengths, s) for _, lengths, s, _ in items)
        used = max((u for *_, u in items), key=len)
        if any(u != used[:len(u)] for *_, u in items):   # one sequence of hold steps per base
            raise AssertionError("stacked layout: samples of one base hold different steps")
        g = acc.setdefault(keys, ([], [], []))
        g[0].append(r)
        g[1].append([slot for slot, *_ in items])
        g[2].append(used)
    return tuple((keys, np.array(rows, dtype=np.int64), np.array(slots, dtype=np.int64),
                  np.array(holds, dtype=np.int64).reshape(len(rows), -1))
                 for keys, (rows, slots, holds) in acc.items())


class StackedLoop:
    """The stacked recursion of a :class:`~.plan.RunPlan` (see the module notes).

    Parameters
    ----------
    plan : RunPlan
        A plan for which :func:`use_stacked` holds; only read.
    """

    def __init__(self, plan: RunPlan) -> None:
        self.plan = plan
        mats = plan.mats
        self.n, self.p = mats.n, mats.p
        self.N = mats.n * (mats.p + 1)
        self.held = plan.hold is not None
        self.mw = mats.own_width if self.held else 0
        self.nu = mats.n + mats.p * self.mw
        self._memo: dict[tuple[object, ...], object] = table(mats, "stacked", self.held)
        self._kept: list[Array] | None = None      # held values read (the output grid's)

    # -- matrices ----------------------------------------------------------------------
    def _step(self, s: float) -> _Maps:
        """The stacked exact step over ``s`` (held values as columns ``(d_0, d_1, ..., d_p)``)."""
        hit = self._memo.get(("step", s))
        if hit is not None:
            self.plan.disc.maps(s)                  # counts the step length
            return hit  # type: ignore[return-value]
        m = self.plan.disc.maps(s)
        n, p, N, mw = self.n, self.p, self.N, self.mw
        F = np.zeros((N, N))
        F[:n, :n] = m.plant[:, :n]
        idx = np.arange(p)
        F4 = F[n:].reshape(p, n, p + 1, n)
        F4[:, :, 0] = m.Bu[:, :, :n]
        F4[idx, :, idx + 1] = m.Ad
        G = None
        if self.held:
            G = np.zeros((N, self.nu))
            G[:n, :n] = m.plant[:, n:]
            G[n:, :n] = m.Bu[:, :, n:].reshape(p * n, n)
            own = np.zeros((p, n, p, mw))               # agent i's d_i feeds its own rows
            own[idx, :, idx] = m.Bdm
            G[n:, n:] = own.reshape(p * n, p * mw)
        out = _Maps(np.ascontiguousarray(F.T), None if G is None else np.ascontiguousarray(G.T))
        self._memo["step", s] = out
        return out

    def _held(self, c: int) -> _Maps:
        """``c`` hold steps composed: ``z <- F^c z + [F^(c-1) G, ..., G] (u_1, ..., u_c)``."""
        h = self.plan.hold
        assert h is not None
        one = self._step(h)
        hit = self._memo.get(("held", h, c))
        if hit is not None:
            return hit  # type: ignore[return-value]
        assert one.GT is not None
        FT, GT = one.FT, one.GT
        P = np.eye(self.N)                              # (F^l)^T, l = 0 .. c - 1
        cols = []
        for _ in range(c):
            cols.append(GT @ P)                         # (F^l G)^T
            P = P @ FT
        out = _Maps(np.ascontiguousarray(P), np.ascontiguousarray(np.concatenate(cols[::-1])))
        self._memo["held", h, c] = out
        return out

    def _flow(self, c: int, s: float) -> _Maps:
        """The flow of a segment: ``c`` hold steps (held), else one step of length ``s``."""
        return self._held(c) if self.held else self._step(s)

    def _jump(self) -> tuple[Array, Array]:
        """``J^T`` and ``J_w^T`` (messages' noise ``w`` as ``(E n)`` columns, edge order)."""
        hit = self._memo.get(("jump",))
        if hit is not None:
            return hit  # type: ignore[return-value]
        mats, n, N = self.plan.mats, self.n, self.N
        E = mats.edges
        J = np.eye(N)
        Jw = np.zeros((N, E * n))
        for e in range(E):
            r = slice(n * (1 + int(mats.receivers[e])), n * (2 + int(mats.receivers[e])))
            s = slice(n * (1 + int(mats.senders[e])), n * (2 + int(mats.senders[e])))
            J[r, r] -= mats.G[e]
            J[r, s] += mats.G[e]
            Jw[r, e * n:(e + 1) * n] = mats.G[e]
        out = (np.ascontiguousarray(J.T), np.ascontiguousarray(Jw.T))
        self._memo["jump",] = out
        return out

    def _period(self, c: int, s: float) -> _Period:
        key = ("period", self.plan.hold, c, s)
        flow = self._flow(c, s)
        hit = self._memo.get(key)
        if hit is not None:
            return hit  # type: ignore[return-value]
        JT, _ = self._jump()
        n, p = self.n, self.p
        ar = np.arange(1, p + 1)
        out = _Period(np.ascontiguousarray(flow.FT @ JT),
                      None if flow.GT is None else np.ascontiguousarray(flow.GT @ JT), flow,
                      np.ascontiguousarray(flow.FT[:n]),
                      np.ascontiguousarray(flow.FT.reshape(p + 1, n, p + 1, n)[ar, :, ar]))
        self._memo[key] = out
        return out

    # -- main loop ---------------------------------------------------------------------
    def run(self) -> LoopOutput:
        """Records, jump times, ``sup |d|^2`` and counters, as :class:`.fused.SyncLoop`."""
        it = self.plan
        R, n, p = it.runs, self.n, self.p
        if it.record in ("jumps", "final"):
            Z, t, j, jumps = self._loop(it.record == "jumps")
            X, XH = np.ascontiguousarray(Z[:, :, :n]), Z[:, :, n:].reshape(R, len(t), p, n)
        else:                                      # the output grid (see _sampled)
            X, XH, t, j, jumps = self._sampled()
        K = len(jumps)
        E = it.mats.edges
        return LoopOutput(t, j, X, XH, jumps, self.dmax, E * K,
                          np.full(R, E * K, dtype=np.int64), self.wmax)

    def _loop(self, keep: bool, final: bool = True
              ) -> tuple[Array, list[float], list[int], list[float]]:
        """The recursion: records ``Z`` (R, size, N), their times and jump counts, the jumps.

        ``keep``: ``t = 0``, before / after every jump and the final time (unless
        a jump is at it); else the final time (or before / after a jump there).
        ``final=False`` leaves the record of the final time unset (the output
        grid takes it as a sample, with the step of its own walk).
        """
        it = self.plan
        clock, R, n, p, N = it.clock, it.runs, self.n, self.p, self.N
        T, tol, end, base = clock.period, clock.tol, it.end, it.fires.base
        # jumps at (base[0] + k, f), k = 0 .. K - 1, as long as they are not after the end
        f = base[1]
        K = max(0, end[0] - base[0] + (1 if clock.step((end[0], f), end) >= -tol else 0))
        h = it.hold
        q = 0 if h is None else round(T / h)
        tail = clock.step((base[0] + K - 1, f), end) if K else clock.step((0, 0.0), end)
        at_end = K > 0 and abs(tail) <= tol       # a jump at the final time
        # records: t = 0, before / after every jump, the final time (record="final": the
        # final time, or before / after a jump there)
        first = 0 if keep else K - 1
        size = (1 + 2 * K if keep else 2 if at_end else 0) + (0 if at_end else 1)
        Z = np.empty((R, size, N))
        x0, xh0 = it.initial                       # per-run states, or the spec's
        z = np.empty((R, N))
        z[:, :n] = np.asarray(it.settings.spec.x0 if x0 is None else x0, dtype=float)
        xh = np.asarray(it.settings.spec.xhat0 if xh0 is None else xh0, dtype=float)
        z[:, n:] = xh.reshape(-1, p * n)
        if keep:
            Z[:, 0] = z
        self.dmax, self.wmax = np.zeros(R), np.zeros(R)
        g = 0                                      # next hold step
        zm = z                                     # the state before the last jump so far
        if K:                                      # t = 0 to the first jump
            z, g = self._advance(z, base[0] * q + (0 if h is None else round(f / h)),
                                 clock.step((0, 0.0), base), g)
            zm = z
            JT, JwT = self._jump()
            w = self._noise(0, 1)
            z = zm @ JT if w is None else zm @ JT + w[:, 0] @ JwT
            if keep:
                Z[:, 1], Z[:, 2] = zm, z
        k = 1
        while k < K:                               # whole periods, in blocks (bounded memory)
            nb = max(1, min(K - k, 256, BLOCK_BYTES // max(1, 8 * R * q * self.nu)))
            z, zm, before, after, g = self._periods(z, nb, k, q, g, keep)
            if before is not None:
                Z[:, 1 + 2 * k:1 + 2 * (k + nb):2] = before
                Z[:, 2 + 2 * k:2 + 2 * (k + nb):2] = after
            it.comm.release(k)
            k += nb
        if at_end:
            if not keep:
                Z[:, 0], Z[:, 1] = zm, z
        elif final:
            cf = 0 if h is None else end[0] * q + round(end[1] / h) - g
            Z[:, -1], g = self._advance(z, cf, tail, g)
        # the plant does not jump: its records after a jump are those before it, bitwise
        # (the recursion's own x after a jump, M z or a power of M, differs in the last bits)
        if keep and K:
            Z[:, 2:2 + 2 * K:2, :n] = Z[:, 1:1 + 2 * K:2, :n]
        elif at_end:
            Z[:, 1, :n] = Z[:, 0, :n]
        fo, eo = self._offset(f, q), self._offset(end[1], q)
        jumps = (np.arange(base[0], base[0] + K) * T + min(fo, f)).tolist()
        t = np.empty(size)
        j = np.empty(size, dtype=np.int64)
        if keep or at_end:
            lo = 1 if keep else 0
            m = 2 * (K - first)
            t[lo:lo + m] = np.repeat(np.array(jumps[first:]), 2)
            j[lo:lo + m] = (np.arange(m) + 1) // 2 + first
        if keep:
            t[0], j[0] = 0.0, 0
        if not at_end:
            t[-1], j[-1] = end[0] * T + eo, K
        return Z, t.tolist(), j.tolist(), jumps

    # -- the output grid -----------------------------------------------------------
    def _sampled(self) -> tuple[Array, Array, list[float], list[int], list[float]]:
        """The default recording: the jumps' recursion, then every sample from its jump.

        A sample at ``t`` after jump ``k`` is the exact flow from ``z+_k`` (or
        ``z_0``): over the hold steps since the jump, with their held values,
        and the partial step to ``t`` (noise-free: one step ``s = t - t_k``),
        ``A z+_k + B (u_g, ..., u_(g+c))``. The samples of every base state with
        the same steps are two products for all of them (:meth:`_flows`). Times,
        jump counts, steps and held values of each record follow
        :meth:`_layout`, the walk of :class:`.fused.SyncLoop`. Returns ``x``
        (R, K, n), ``xhat`` (R, K, p, n), the times, jump counts and jumps.
        """
        held = self.held
        self._kept = [] if held else None
        try:
            Zj, _, _, jumps = self._loop(True, final=held)   # held: every hold step read
            U = None
            if held:
                assert self._kept is not None
                U = np.concatenate([*self._kept, np.zeros((self.plan.runs, 1, self.nu))],
                                   axis=1)                    # the last row: nothing held yet
        finally:
            self._kept = None
        lay = self._layout()
        if len(jumps) != lay.jumps:                # one schedule, two walks: never apart
            raise AssertionError(f"stacked layout: {lay.jumps} jumps, the loop {len(jumps)}")
        R, n, p = Zj.shape[0], self.n, self.p
        X = np.empty((R, len(lay.t), n))
        XH = np.empty((R, len(lay.t), p, n))
        Zs = Zj[:, lay.jump_rows]
        X[:, lay.jump_slots] = Zs[:, :, :n]
        XH[:, lay.jump_slots] = Zs[:, :, n:].reshape(R, -1, p, n)
        for keys, rows, slots, holds in lay.groups:
            S = len(keys)
            # held: a sample uses the hold steps since its jump, the later ones of a period
            # more; in SPLIT runs of samples, each with the held values it can use
            cuts = [0, S] if U is None else sorted({0, S, *(S * i // SPLIT
                                                            for i in range(1, SPLIT))})
            Zb = Zj[:, rows]
            for lo, hi in pairwise(cuts):
                C = 0 if U is None else 1 + max(len(ln) for ln, _ in keys[lo:hi])
                x, xh = self._flows(Zb, keys[lo:hi], None if U is None else U[:, holds[:, :C]])
                flat = slots[:, lo:hi].reshape(-1)
                X[:, flat] = x.reshape(R, -1, n)
                XH[:, flat] = xh.reshape(p, R, -1, n).transpose(1, 2, 0, 3)
        return X, XH, list(lay.t), list(lay.j), jumps

    def _layout(self) -> _Layout:
        """Where every record of the output grid comes from (kept per schedule).

        The walk of :meth:`.fused.SyncLoop.run` over the same windows
        (:func:`.fused.window_instants`): the record times, the jump counts, the
        rows of :meth:`_loop`'s records (``keep``) of the jump records, and each
        sample's base row, the hold steps pending since it, the partial step
        and the held values (the steps of :class:`.fused.Records`).
        """
        it = self.plan
        clock, end, samples, h = it.clock, it.end, it.samples, it.hold
        key = ("layout", it.record, clock, end, it.fires.base, samples.per_period, h)
        hit = self._memo.get(key)
        if hit is not None:
            return hit  # type: ignore[return-value]
        T, base = clock.period, it.fires.base
        q = 0 if h is None else round(T / h)
        holds = () if h is None else tuple(float(o) for o in np.arange(q) * h)
        rec_jumps = it.record != "samples"
        t: list[float] = []
        j: list[int] = []
        jslots: list[int] = []
        jrows: list[int] = []
        # per base row: its samples (slot, pending lengths, partial step, held steps)
        by_row: dict[int, list[tuple[int, tuple[float, ...], float, tuple[int, ...]]]] = {}
        cur, row, nj, hcur = (0, 0.0), 0, 0, -1
        pending: list[tuple[float, int]] = []

        def sample(k: int, offsets: tuple[float, ...]) -> None:
            at = by_row.setdefault(row, [])
            lengths = tuple(ln for ln, _ in pending)
            used = (*(g for _, g in pending), hcur) if h is not None else ()
            for o in offsets:
                to = (k - cur[0], o)
                at.append((len(t), lengths,
                           it.step((0, cur[1]), to) if to != (0, cur[1]) else 0.0, used))
                t.append(k * T + o)
                j.append(nj)

        for k in range(end[0] + 1):
            lead, events = window_instants(holds, samples.offsets(k),
                                           base[1] if k >= base[0] else None, clock.tol)
            sample(k, lead)
            for o, m, smp, fire, after in events:
                g = None if m is None else k * q + m
                if k == end[0]:
                    gap = clock.step((k, o), end)
                    if gap < -clock.tol:
                        break
                    if g is not None and gap <= clock.tol:
                        g = None
                if (fire or g is not None) and (k, o) != cur:
                    pending.append((it.step(cur, (k, o)), hcur))
                    cur = (k, o)
                if g is not None:
                    hcur = g
                if fire:
                    if smp or rec_jumps:           # before and after the jump
                        jslots += [len(t), len(t) + 1]
                        jrows += [1 + 2 * nj, 2 + 2 * nj]
                        t += [k * T + o] * 2
                        j += [nj, nj + 1]
                    nj += 1
                    row, pending = 2 * nj, []
                elif smp:                          # a sample at a hold step
                    after = (o, *after)
                if after:
                    sample(k, after)
        out = _Layout(tuple(t), tuple(j), nj, np.array(jslots, dtype=np.int64),
                      np.array(jrows, dtype=np.int64), _groups(by_row))
        if len(self._memo) < 512:
            self._memo[key] = out
        return out

    def _flows(self, Z: Array, keys: tuple[tuple[tuple[float, ...], float], ...],
               U: Array | None) -> tuple[Array, Array]:
        """The samples ``A z + B u`` of states ``Z`` (R, G, N) at ``keys``, by blocks.

        ``keys``: per sample, the pending hold-step lengths and the partial
        step; ``U`` (R, G, C, nu): the held values of the hold steps each base
        state's samples use, in order (``None``: nothing held). Returns the
        plant's part (R G, S, n) and the agents' (p, R G, S, n). The maps of
        every sample side by side (kept per ``keys``): the plant's rows from
        ``(x, d_0's)`` as one product; agent ``i``'s from ``(x, xhat_i, d_0's,
        d_i's)`` alone (a flow does not couple the agents), one batched product.
        """
        for lengths, s in keys:
            for ln in (*lengths, s):
                if ln:
                    self.plan.disc.maps(ln)        # counts the step lengths used
        C = 0 if U is None else U.shape[2]
        hit: tuple[Array, Array] | None = self._memo.get(("many", keys, C))  # type: ignore[assignment]
        if hit is None:
            hit = self._sample_maps(keys, C)
            self._memo["many", keys, C] = hit
        plant_T, agents_T = hit
        n, p = self.n, self.p
        R, G = Z.shape[:2]
        S = len(keys)
        RG = R * G
        mw = self.mw
        x = Z[:, :, :n].reshape(RG, n)
        xh = Z[:, :, n:].reshape(RG, p, n).transpose(1, 0, 2)
        if U is None:
            vx, v = x, np.empty((p, RG, 2 * n))
            v[:, :, :n] = x
            v[:, :, n:] = xh
        else:
            d0 = U[..., :n].reshape(RG, C * n)
            vx = np.concatenate([x, d0], axis=1)
            dm = U[..., n:].reshape(RG, C, p, mw).transpose(2, 0, 1, 3).reshape(p, RG, C * mw)
            v = np.concatenate([np.broadcast_to(vx, (p, RG, n + C * n)), xh, dm], axis=-1)
        return ((vx @ plant_T).reshape(RG, S, n), np.matmul(v, agents_T).reshape(p, RG, S, n))

    def _sample_maps(self, keys: tuple[tuple[tuple[float, ...], float], ...],
                     C: int) -> tuple[Array, Array]:
        """The maps of :meth:`_flows`: rows ``x, d_0's``, and ``x, d_0's, xhat_i, d_i's``.

        Per sample the composed flow ``A`` and the forcing ``B_l`` of each held
        value, from the exact step maps: ``z <- z F^T + u G^T`` per pending
        step, then the partial one.
        """
        n, p, N, mw, nu = self.n, self.p, self.N, self.mw, self.nu
        ar = np.arange(1, p + 1)
        plant = np.zeros((n + C * n, len(keys) * n))
        agents = np.zeros((p, 2 * n + C * (n + mw), len(keys) * n))
        for c, (lengths, s) in enumerate(keys):
            P = np.eye(N)                                   # A^T
            Bs: list[Array] = []                            # B_l^T, (nu, N)
            for ln in (*lengths, s):
                if ln:
                    mp = self._step(ln)
                    P = P @ mp.FT
                    Bs = [B @ mp.FT for B in Bs]
                    if self.held:
                        assert mp.GT is not None
                        Bs.append(mp.GT)
                elif self.held:
                    Bs.append(np.zeros((nu, N)))            # a partial step of 0
            cols = slice(c * n, (c + 1) * n)
            P4 = P.reshape(p + 1, n, p + 1, n)
            plant[:n, cols] = P4[0, :, 0]
            agents[:, :n, cols] = P4[0, :, ar]
            e = n + C * n                                   # rows: x, d_0's, xhat_i, d_i's
            agents[:, e:e + n, cols] = P4[ar, :, ar]
            for b, B in enumerate(Bs):
                B0 = B[:n].reshape(n, p + 1, n)             # d_0 feeds every block
                plant[n + b * n:n + (b + 1) * n, cols] = B0[:, 0]
                agents[:, n + b * n:n + (b + 1) * n, cols] = B0[:, 1:].transpose(1, 0, 2)
                Bm = B[n:].reshape(p, mw, p + 1, n)          # d_i feeds its own block only
                agents[:, e + n + b * mw:e + n + (b + 1) * mw, cols] = Bm[np.arange(p), :, ar]
        return np.ascontiguousarray(plant), np.ascontiguousarray(agents)

    def _offset(self, o: float, q: int) -> float:
        """The key of the instant at offset ``o``: a hold-step start within ``tol`` of it, if any.

        Instants within ``Clock.tol`` are one instant keyed by its first event
        (:meth:`.fused.SyncLoop._instants`): a record's time is that key's.
        """
        h = self.plan.hold
        if h is None:
            return o
        m = round(o / h)
        start = float(m * h)                       # the offsets of np.arange(q) * h
        return start if m < q and abs(start - o) <= self.plan.clock.tol else o

    def _periods(self, z: Array, nb: int, k: int, q: int, g: int,
                 keep: bool) -> tuple[Array, Array, Array | None, Array | None, int]:
        """Periods ``k .. k + nb - 1`` (jump to jump) from ``z`` just after jump ``k - 1``.

        Returns the state after the last, before it, the states before and after
        every jump of the block (``keep``; else ``None``) and the next hold step.
        """
        R, N = z.shape
        per = self._period(q, self.plan.clock.period)
        U = None
        if self.held:
            U = self._inputs(g, g + nb * q).reshape(R, nb, q * self.nu)
            g += nb * q
        w = self._noise(k, k + nb)
        b = None                                   # the forcing of every period: one product
        if U is not None:
            assert per.BT is not None
            b = U @ per.BT
        if w is not None:
            b = self._messages(w, b)
        FT, GT = per.flow
        if b is None:                              # noise-free: powers of M, no recursion
            if not keep:
                y = self._pow(z, nb - 1)           # after jump k + nb - 2
                zm = y @ FT
                return zm @ self._jump()[0], zm, None, None, g
            V = self._powers(z, nb)                # (nb + 1, R, N): z, M z, ..., M^nb z
            before = self._flow_many(V[:-1].transpose(1, 0, 2), per)
            return V[-1], before[:, -1], before, V[1:].transpose(1, 0, 2), g
        else:
            zp = np.empty((nb, R, N))
            prev = z
            for i in range(nb):                    # the recursion: one product per period
                np.matmul(prev, per.MT, out=zp[i])
                zp[i] += b[:, i]
                prev = zp[i]
            after = zp.transpose(1, 0, 2)          # (R, nb, N)
            if not keep:
                zm = (z if nb == 1 else after[:, -2]) @ FT
                if U is not None:
                    assert GT is not None
                    zm = zm + U[:, -1] @ GT
                return after[:, -1], zm, None, None, g
        # the states before the jumps, in one structured product (flows do not couple agents)
        before = self._flow_many(np.concatenate([z[:, None], after[:, :-1]], axis=1), per)
        if U is not None:
            assert GT is not None
            before += U @ GT
        return after[:, -1], before[:, -1], before, after, g

    def _messages(self, w: Array, b: Array | None) -> Array:
        """``b + w J_w^T`` for the messages' noise ``w`` (R, K, E n), edge by edge.

        ``J_w`` has one ``n x n`` block per edge (in the receiver's rows): the
        products are taken per edge and summed per receiver, not as one dense
        ``(E n) x N`` product that is mostly zeros.
        """
        mats, n, p = self.plan.mats, self.n, self.p
        R, K = w.shape[:2]
        E = mats.edges
        corr = np.matmul(w.reshape(R * K, E, n).transpose(1, 0, 2),
                         mats.G.transpose(0, 2, 1))              # (E, R K, n): G_e w_e
        recv = mats.receivers
        deg = np.bincount(recv, minlength=p)
        if np.all(deg == deg[0]):                                 # edges grouped by receiver
            into = corr.reshape(p, int(deg[0]), R * K, n).sum(axis=1)
        else:
            into = np.zeros((p, R * K, n))
            np.add.at(into, recv, corr)
        out = np.zeros((R, K, self.N)) if b is None else b
        out[:, :, n:] += into.transpose(1, 0, 2).reshape(R, K, p * n)
        return out

    def _powers(self, z: Array, nb: int) -> Array:
        """``z, M z, M^2 z, ..., M^nb z`` as (nb + 1, R, N): doubling, one product per power of two.

        ``[z, ..., M^(c-1) z] -> [M^c z, ..., M^(2c-1) z]`` with ``M^c`` (kept per
        design): ``log2(nb)`` products of growing width instead of ``nb``
        matrix-vector products, each bounded by its call and by reading ``M``.
        """
        R, N = z.shape
        V = np.empty((nb + 1, R, N))
        V[0] = z
        done, j = 1, 0
        while done < nb + 1:
            c = min(done, nb + 1 - done)
            np.matmul(V[:c].reshape(c * R, N), self._power_T(j),
                      out=V[done:done + c].reshape(c * R, N))
            done, j = done + c, j + 1
        return V

    def _pow(self, z: Array, e: int) -> Array:
        """``M^e z`` by binary powers (``record='final'``)."""
        j = 0
        while e:
            if e & 1:
                z = z @ self._power_T(j)
            e >>= 1
            j += 1
        return z

    def _power_T(self, j: int) -> Array:
        """``(M^(2^j))^T`` of the period map (kept per design and schedule)."""
        key = ("power", self.plan.clock.period, j)
        hit = self._memo.get(key)
        if hit is None:
            if j == 0:
                hit = self._period(0, self.plan.clock.period).MT
            else:
                prev = self._power_T(j - 1)
                hit = np.ascontiguousarray(prev @ prev)
            self._memo[key] = hit
        return hit  # type: ignore[return-value]

    def _flow_many(self, Z: Array, per: _Period) -> Array:
        """``Z @ F^T`` for states ``Z`` (R, K, N) by blocks: the ``x`` rows and each agent's."""
        n, p = self.n, self.p
        R, K, N = Z.shape
        out = Z[:, :, :n].reshape(R * K, n) @ per.xrow            # x feeds every block
        xh = Z[:, :, n:].reshape(R * K, p, n).transpose(1, 0, 2)     # (p, RK, n)
        out[:, n:] += np.matmul(xh, per.own).transpose(1, 0, 2).reshape(R * K, p * n)
        return out.reshape(R, K, N)

    def _advance(self, z: Array, c: int, s: float, g: int) -> tuple[Array, int]:
        """Flow ``z`` over ``c`` hold steps from hold step ``g`` (held), or over ``s``."""
        if self.held:
            if c == 0:
                return z, g
            mp = self._held(c)
            U = self._inputs(g, g + c)
            assert mp.GT is not None
            return z @ mp.FT + U.reshape(z.shape[0], -1) @ mp.GT, g + c
        return (z @ self._step(s).FT if s else z), g

    def _inputs(self, lo: int, hi: int) -> Array:
        """Held values of hold steps ``lo .. hi - 1`` as (R, hi - lo, nu); updates ``sup |d|^2``."""
        it = self.plan
        d0 = it.proc.span(lo, hi)[:, :, 0]                        # (R, L, n)
        dm = it.meas.span(lo, hi)                                  # (R, L, p, mw)
        sq = np.sum(d0 * d0, axis=-1) + np.sum(dm * dm, axis=(2, 3))
        self.dmax = np.maximum(self.dmax, sq.max(axis=1))
        it.proc.release(hi)
        it.meas.release(hi)
        R, L = d0.shape[:2]
        out = np.concatenate([d0, dm.reshape(R, L, -1)], axis=-1)
        if self._kept is not None:                 # the output grid reads them again
            self._kept.append(out)
        return out

    def _noise(self, r0: int, r1: int) -> Array | None:
        """Communication noise of rounds ``r0 .. r1 - 1`` (R, rounds, E n); keeps ``sup |w|^2``."""
        it = self.plan
        if not (it.comm.active and it.mats.edges):
            return None
        w = it.comm.span(r0, r1)                                   # (R, K, E, n)
        self.wmax = np.maximum(self.wmax, np.sum(w * w, axis=-1).sum(axis=-1).max(axis=1))
        return w.reshape(w.shape[0], r1 - r0, -1)
