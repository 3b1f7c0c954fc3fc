"""Batched kernels of the synchronous path: the flow and the jump over all agents and edges.

Two implementations of one interface (used by :mod:`.fused`):

* :class:`RowKernels` (``deterministic=True``): layout ``(runs, p, n)``, the
  engine's own :meth:`Discretisation.flow <multihop.simulation.engine.Discretisation.flow>`
  and :meth:`ObserverMatrices.jump <multihop.simulation.engine.ObserverMatrices.jump>`
  (``numpy.einsum``), one step at a time. Every output element is summed in
  an order that does not depend on the number of runs, so a run in a batch is
  *bitwise* the same run alone, and the result is bitwise the event queue's.
* :class:`BlasKernels` (default): runs as rows, every product a BLAS call
  through :func:`numpy.matmul` on strided views of the ``(runs, p, n)``
  arrays (``(p, R, k)`` with leading dimension ``p k``, no copies):

  - flow ``xhat_i <- [xhat_i, d_i] [Ad_i, Bdi_i]^T + [x, d_0] [Bx_i, Bd0_i]^T``
    as ``(p, R, n + m) @ (p, n + m, n)`` and one ``(R, 2n) @ (2n, p n)``
    product for the input shared by every agent;
  - jump: each agent's own estimate and its ``d`` in-neighbours' messages
    gathered side by side, ``(p, R, (d + 1) n) @ (p, (d + 1) n, n)`` with
    ``[I - sum_j G_ij, G_i1, ..., G_id]^T`` (in-degrees below the largest
    padded with zero blocks); with a loss mask, the masked differences
    ``ok (m_ij - xhat_i)`` against ``[G_i1, ..., G_id]^T``;
  - ``L >= 2`` consecutive hold steps with no record or jump in between are
    one *composed* step: ``(x, xhat, d_0^(1..L), d_i^(1..L))`` maps linearly
    to the state after them, and the composed blocks (computed once per tuple
    of step lengths, by pushing unit inputs through the exact step maps) are
    applied as three products. Between two exchanges of a noisy run that is
    one flow instead of ``T / h``.

Reproducibility
---------------
BLAS does not promise the same summation order for every number of rows:
on this machine's OpenBLAS, ``matmul`` of a single row goes through ``dgemv``
and, from inner dimensions of a few hundred on, ``dgemm`` blocks differently
for different row counts (``tests/test_fused.py`` records this). With
:class:`BlasKernels` a run in a batch therefore equals the same run alone
only to rounding: the tests bound the relative difference by ``1e-13`` of the
state's scale on 100 periods of the paper's example and of random networks;
it stays at rounding level because every map is applied with the same
matrices, only the order of the additions differs. ``deterministic=True``
gives the bitwise guarantee at einsum speed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..caching import kept, table
from .engine import Discretisation, ObserverMatrices

__all__ = ["BlasKernels", "Kernels", "RowKernels", "Step"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: one pending flow step: (length, held d_0 (R, n) or None, held d_i (R, p, m) or None)
Step = tuple[float, "Array | None", "Array | None"]

#: composed maps kept at most (tuples of step lengths)
COMPOSED_CACHE = 16

#: smallest batch for which consecutive hold steps are always composed into one map
COMPOSE_MIN_RUNS = 16

#: below that batch, compose only while the composed shared block ``(L + 1) n x p n``
#: takes at most this many bytes (it is then read from cache; larger, the steps are faster)
COMPOSE_SMALL_BYTES = 1024**2


class RowKernels:
    """The engine's einsum maps, layout ``(runs, p, n)``: bitwise the event queue's result.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.gains import design
    >>> mats = ObserverMatrices.from_design(design(example_scenario("paper")))
    >>> k = RowKernels(mats, Discretisation(mats, held=False))
    >>> x, xh = k.flow(np.ones((2, 4)), k.state(np.zeros((2, 4, 4))), 0.1, None, None)
    >>> k.rows(k.jump(xh, None, None)).shape
    (2, 4, 4)
    """

    deterministic = True

    def __init__(self, mats: ObserverMatrices, disc: Discretisation) -> None:
        self.mats, self.disc = mats, disc
        self._all = np.arange(mats.edges, dtype=np.int64)

    def state(self, xhat: Array) -> Array:
        """Internal layout of estimates given as ``(runs, p, n)``."""
        return xhat

    def rows(self, xh: Array) -> Array:
        """Estimates as ``(runs, p, n)`` (a view where possible)."""
        return xh

    def flow(self, x: Array, xh: Array, s: float, d0: Array | None,
             dm: Array | None) -> tuple[Array, Array]:
        """Exact flow over ``s`` with the held disturbances ``d0`` (R, n), ``dm`` (R, p, m)."""
        return self.disc.flow(x, xh, s, d0, dm)

    def flow_steps(self, x: Array, xh: Array, steps: Sequence[Step]) -> tuple[Array, Array]:
        """The pending steps one after the other."""
        for s, d0, dm in steps:
            x, xh = self.disc.flow(x, xh, s, d0, dm)
        return x, xh

    def flow_many(self, x: Array, xh: Array, lengths: Sequence[float], d0: Array | None,
                  dm: Array | None) -> tuple[Array, Array]:
        """The flows over each of ``lengths`` from one state: ``(S, R, n)``, ``(S, R, p, n)``.

        One exact flow per length, in order (bitwise those flows; ``0``: the state).
        """
        out = [self.disc.flow(x, xh, s, d0, dm) if s else (x, xh) for s in lengths]
        return np.stack([a for a, _ in out]), np.stack([b for _, b in out])

    def jump(self, xh: Array, w: Array | None, ok: BoolArray | None) -> Array:
        """Every agent's jump, messages ``xhat_j + w_ij`` (w: (R, E, n)), ``ok``: (R, E)."""
        mats = self.mats
        msgs = xh[:, mats.senders]
        if w is not None:
            msgs = msgs + w
        return mats.jump(xh, self._all, msgs, ok)


class BlasKernels:
    """BLAS products on the runs-as-rows layout (see the module notes).

    Parameters
    ----------
    mats : ObserverMatrices
    disc : Discretisation
        Its exact step maps (and its cache and counter) are used; only the
        order of the products differs.
    compose : bool
        Apply ``L >= 2`` consecutive steps as one composed map when the batch
        has at least :data:`COMPOSE_MIN_RUNS` runs, or its shared block
        ``(L + 1) n x p n`` is at most :data:`COMPOSE_SMALL_BYTES` (for a few
        runs a larger block costs more memory traffic than the steps).
    """

    deterministic = False

    def __init__(self, mats: ObserverMatrices, disc: Discretisation,
                 compose: bool = True) -> None:
        self.mats, self.disc, self.compose = mats, disc, compose
        pre = kept(mats, _jump_blocks)
        (self._slot, self._recv_pos, self._deg, self._uniform, self._GT_edges,
         self._GT_all) = pre
        self._counted: set[tuple[float, ...]] = set()
        held = disc.held
        self._maps: dict[float, tuple[Array, Array, Array]] = table(mats, "blas", held)
        self._composed: dict[tuple[float, ...], tuple[Array, Array, Array]] = \
            table(mats, "composed", held)
        self._many: dict[tuple[float, ...], tuple[Array, Array, Array]] = \
            table(mats, "many", held)

    # -- layout ------------------------------------------------------------------------
    def state(self, xhat: Array) -> Array:
        """Internal layout of estimates given as ``(runs, p, n)``: the same (any strides)."""
        return xhat

    def rows(self, xh: Array) -> Array:
        """Estimates as ``(runs, p, n)`` (possibly a transposed view of ``(p, runs, n)``)."""
        return xh

    # -- flow --------------------------------------------------------------------------
    def _step_maps(self, s: float) -> tuple[Array, Array, Array]:
        hit = self._maps.get(s)
        if hit is not None:
            self.disc.maps(s)  # counts the step length (a cache hit)
        else:
            m = self.disc.maps(s)
            p, n = m.Ad.shape[:2]
            own = np.concatenate([m.Ad, m.Bdm], axis=-1) if self.disc.held else m.Ad
            c = np.ascontiguousarray
            hit = (c(own.transpose(0, 2, 1)), c(m.Bu.reshape(p * n, -1).T), c(m.plant.T))
            if len(self._maps) >= COMPOSED_CACHE:
                self._maps.pop(next(iter(self._maps)))
            self._maps[s] = hit
        return hit

    @staticmethod
    def _apply(v: Array, u: Array, maps: tuple[Array, Array, Array]) -> tuple[Array, Array]:
        """``xhat_i <- v_i own_i^T + u shared^T``, ``x <- u plant^T``; ``v`` (R, p, k)."""
        ownT, sharedT, plantT = maps
        R, p, _ = v.shape
        out = (u @ sharedT).reshape(R, p, -1)
        out += np.matmul(v.transpose(1, 0, 2), ownT).transpose(1, 0, 2)
        return u @ plantT, out

    def flow(self, x: Array, xh: Array, s: float, d0: Array | None,
             dm: Array | None) -> tuple[Array, Array]:
        """Exact flow over ``s``; ``d0`` (R, n), ``dm`` (R, p, m) held (``None``: noise-free)."""
        maps = self._step_maps(s)
        if not self.disc.held:
            return self._apply(xh, x, maps)
        assert d0 is not None
        assert dm is not None
        return self._apply(np.concatenate([xh, dm], axis=-1), np.concatenate([x, d0], axis=-1),
                           maps)

    def flow_many(self, x: Array, xh: Array, lengths: Sequence[float], d0: Array | None,
                  dm: Array | None) -> tuple[Array, Array]:
        """The flows over each of ``lengths`` from one state: ``(S, R, n)``, ``(S, R, p, n)``.

        The step maps of every length side by side: three products for all of
        them (the output samples of a stretch, :class:`.fused.Records`) instead
        of three per length. A length ``0`` gives the state itself.
        """
        S, R = len(lengths), x.shape[0]
        if S == 1:                                # one sample: the flow itself
            px, pxh = self.flow(x, xh, lengths[0], d0, dm) if lengths[0] else (x, xh)
            return px[None], pxh[None]
        ownT, sharedT, plantT = self._many_maps(tuple(lengths))
        if self.disc.held:
            assert d0 is not None
            assert dm is not None
            v, u = np.concatenate([xh, dm], axis=-1), np.concatenate([x, d0], axis=-1)
        else:
            v, u = xh, x
        p, n = self.mats.p, self.mats.n
        out = (u @ sharedT).reshape(R, S, p, n)
        out += np.matmul(v.transpose(1, 0, 2), ownT).reshape(p, R, S, n).transpose(1, 2, 0, 3)
        return (u @ plantT).reshape(R, S, n).transpose(1, 0, 2), out.transpose(1, 0, 2, 3)

    def _many_maps(self, lengths: tuple[float, ...]) -> tuple[Array, Array, Array]:
        """The step maps of ``lengths`` side by side (a length 0: the identity), kept."""
        for s in set(lengths):
            if s:
                self.disc.maps(s)                 # counts the step lengths used
        hit = self._many.get(lengths)
        if hit is None:
            p, n = self.mats.p, self.mats.n
            k = n + (self.mats.own_width if self.disc.held else 0)
            ku = 2 * n if self.disc.held else n
            own, shared, plant = [], [], []
            for s in lengths:
                if s:
                    o, sh, pl = self._step_maps(s)
                else:                             # the state itself: exact, ones and zeros
                    o = np.zeros((p, k, n))
                    o[:, :n] = np.eye(n)
                    sh, pl = np.zeros((ku, p * n)), np.zeros((ku, n))
                    pl[:n] = np.eye(n)
                own.append(o)
                shared.append(sh.reshape(ku, p, n))
                plant.append(pl)
            c = np.ascontiguousarray
            hit = (c(np.concatenate(own, axis=-1)),                      # (p, k, S n)
                   c(np.stack(shared, axis=1).reshape(ku, -1)),          # (ku, S p n)
                   c(np.concatenate(plant, axis=-1)))                    # (ku, S n)
            if len(self._many) >= COMPOSED_CACHE:
                self._many.pop(next(iter(self._many)))
            self._many[lengths] = hit
        return hit

    def flow_steps(self, x: Array, xh: Array, steps: Sequence[Step]) -> tuple[Array, Array]:
        """The pending steps, as one composed map when there are several."""
        if len(steps) == 1 or not self.compose or (
                x.shape[0] < COMPOSE_MIN_RUNS
                and 8 * (len(steps) + 1) * self.mats.n ** 2 * self.mats.p > COMPOSE_SMALL_BYTES):
            for s, d0, dm in steps:
                x, xh = self.flow(x, xh, s, d0, dm)
            return x, xh
        maps = self._composed_maps(tuple(s for s, _, _ in steps))
        if not self.disc.held:
            return self._apply(xh, x, maps)
        R, p, n = xh.shape
        if R < COMPOSE_MIN_RUNS:                  # a few runs: the copies are small
            u = np.concatenate([x, *(d0 for _, d0, _ in steps)], axis=-1)  # type: ignore[misc]
            v = np.concatenate([xh, *(dm for _, _, dm in steps)], axis=-1)  # type: ignore[misc]
            return self._apply(v, u, maps)
        L = len(steps)
        u = np.empty((R, n * (L + 1)))
        u[:, :n] = x
        gather(u[:, n:].reshape(R, L, n), [d0 for _, d0, _ in steps])  # type: ignore[misc]
        m = steps[0][2].shape[-1]                                    # type: ignore[union-attr]
        v = np.empty((R, p, n + L * m))
        v[:, :, :n] = xh
        gather(v[:, :, n:].reshape(R, p, L, m), [dm for _, _, dm in steps])  # type: ignore[misc]
        return self._apply(v, u, maps)

    def _composed_maps(self, lengths: tuple[float, ...]) -> tuple[Array, Array, Array]:
        if lengths not in self._counted:          # count the step lengths used
            self._counted.add(lengths)
            for s in set(lengths):
                self.disc.maps(s)
        hit = self._composed.get(lengths)
        if hit is None:
            hit = self._compose(lengths)
            if len(self._composed) >= COMPOSED_CACHE:
                self._composed.pop(next(iter(self._composed)))
            self._composed[lengths] = hit
        return hit

    def _compose(self, lengths: tuple[float, ...]) -> tuple[Array, Array, Array]:
        """Blocks of the composed step, by pushing unit inputs through the exact step maps.

        The map is linear in ``(x, xhat_i, d_0^(l), d_i^(l))`` and agents do not
        couple during a flow, so one batch of unit "runs" gives every agent's
        response at once: ``n`` for ``x``, ``n`` for ``xhat`` (all agents'
        ``c``-th entry set together), ``n`` and ``m`` per step for the held values.
        Column order: ``u = [x, d_0^(1), ..., d_0^(L)]``, ``v_i = [xhat_i, d_i^(1), ...]``.
        """
        mats, disc = self.mats, self.disc
        n, p, L = mats.n, mats.p, len(lengths)
        m = mats.own_width if disc.held else 0
        du = n if disc.held else 0
        nb = 2 * n + L * (du + m)
        eye = np.eye(nb)
        x = eye[:, :n].copy()
        xh = np.repeat(eye[:, n:2 * n][:, None, :], p, axis=1)
        col = 2 * n
        for s in lengths:
            d0 = dm = None
            if disc.held:
                d0 = eye[:, col:col + n]
                dm = np.repeat(eye[:, col + n:col + n + m][:, None, :], p, axis=1)
                col += n + m
            x, xh = disc.flow(x, xh, s, d0, dm)
        shared = np.r_[0:n, [2 * n + q * (du + m) + c for q in range(L) for c in range(du)]]
        own = np.r_[n:2 * n, [2 * n + q * (du + m) + du + c for q in range(L)
                              for c in range(m)]].astype(np.int64)
        c = np.ascontiguousarray
        return (c(xh[own].transpose(1, 0, 2)),                          # (p, n + L m, n)
                c(xh[shared].reshape(shared.size, p * n)),               # ((L + 1) n, p n)
                c(x[shared]))                                            # ((L + 1) n, n)

    # -- jump --------------------------------------------------------------------------
    def jump(self, xh: Array, w: Array | None, ok: BoolArray | None) -> Array:
        """Every agent's jump; ``w`` (R, E, n) communication noise, ``ok`` (R, E) delivered.

        One product per agent over its stacked inputs: noise-free and lossless
        ``[xhat_i, m_1, ..., m_d] [(I - sum_j G_ij), G_i1, ..., G_id]^T``; with a
        loss mask ``xhat_i + [ok_1 (m_1 - xhat_i), ...] [G_i1, ...]^T``.
        """
        mats = self.mats
        if mats.edges == 0:
            return xh
        R, p, n = xh.shape
        d = self._deg
        g = xh[:, self._slot]                                    # (R, p, d + 1, n)
        if w is not None:
            if self._uniform:
                g[:, :, 1:] += w.reshape(R, p, d, n)
            else:
                recv, pos = self._recv_pos
                g[:, recv, 1 + pos] += w
        if ok is None:
            v = g.reshape(R, p, (d + 1) * n)
            return np.matmul(v.transpose(1, 0, 2), self._GT_all).transpose(1, 0, 2)
        diff = g[:, :, 1:] - xh[:, :, None, :]
        mask = np.zeros((R, p, d), dtype=bool)
        recv, pos = self._recv_pos
        mask[:, recv, pos] = ok
        diff *= mask[..., None]
        v = diff.reshape(R, p, d * n)
        return xh + np.matmul(v.transpose(1, 0, 2), self._GT_edges).transpose(1, 0, 2)


def gather(dst: Array, views: Sequence[Array]) -> None:
    """``dst[..., l, :] = views[l]`` for every ``l``: a run of equally spaced views in one copy.

    The held values of consecutive hold steps are rows of one noise chunk
    (:meth:`.disturbances.BlockStream.get`), equally spaced in memory: such a
    run is one strided view of the chunk, copied at once, instead of one small
    copy per step (each a loop over the short trailing axes). The values are
    copied, never computed: the result is the same as copying view by view.
    """
    L = len(views)
    axis = dst.ndim - 2
    l0 = 0
    def owner(v: Array) -> Any:
        return v if v.base is None else v.base

    def same(v: Array, a: Array) -> bool:
        return owner(v) is owner(a) and v.strides == a.strides and v.shape == a.shape

    step = 0
    while l0 < L:
        a = views[l0]
        addr = a.__array_interface__["data"][0]
        l1 = l0 + 1
        if l1 < L and same(views[l1], a):
            step = views[l1].__array_interface__["data"][0] - addr
            while l1 < L and same(views[l1], a) \
                    and views[l1].__array_interface__["data"][0] == addr + (l1 - l0) * step:
                l1 += 1
        if l1 - l0 >= 2:
            run = np.lib.stride_tricks.as_strided(
                a, (*a.shape[:-1], l1 - l0, a.shape[-1]),
                (*a.strides[:-1], step, a.strides[-1]), writeable=False)
            dst[(slice(None),) * axis + (slice(l0, l1),)] = run
        else:
            dst[(slice(None),) * axis + (l0,)] = a
        l0 = l1


def _jump_blocks(mats: ObserverMatrices) -> tuple[Any, ...]:
    """Slots and stacked ``G`` blocks of :meth:`BlasKernels.jump` (cached per matrices)."""
    n, p, E = mats.n, mats.p, mats.edges
    recv, send = mats.receivers, mats.senders
    deg = np.bincount(recv, minlength=p) if E else np.zeros(p, np.int64)
    d = int(deg.max(initial=0))
    # slot 0: the agent itself; slots 1..d: its in-edges, padded with itself (zero block)
    slot = np.repeat(np.arange(p)[:, None], d + 1, axis=1)
    pos = np.zeros(E, dtype=np.int64)
    if E:
        starts = np.r_[0, np.cumsum(deg)[:-1]]
        pos = np.arange(E) - starts[recv]
        slot[recv, 1 + pos] = send
    GT = np.zeros((p, d + 1, n, n))
    GT[recv, 1 + pos] = mats.G.transpose(0, 2, 1)
    edges = np.ascontiguousarray(GT[:, 1:].reshape(p, d * n, n))
    GT[:, 0] = np.eye(n) - GT[:, 1:].sum(axis=1)   # (I - sum_j G_ij)^T
    return (slot, (recv, pos), d, bool(E) and bool(np.all(deg == d)), edges,
            np.ascontiguousarray(GT.reshape(p, (d + 1) * n, n)))


Kernels = RowKernels | BlasKernels
