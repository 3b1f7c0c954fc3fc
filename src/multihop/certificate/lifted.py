"""Lifted comparison matrices: block norms of exact powers ``M^s`` of the monodromy.

The cascade rung compares block norms ``b_a(k) = |P_a^{1/2} x_a(kT^+)|``
through ``H_ab = |P_a^{1/2} M_ab P_b^{-1/2}|``. Each period of the comparison
adds the norms of the paths of length one, so alignment between errors that
reach a block along different paths within a few periods is lost. With the
exact powers ``M^s`` (sparse products: ``M`` only couples an agent with its
in-neighbours, so ``M^s`` couples agents ``s`` hops apart) and
``G_s = [|P_a^{1/2} (M^s)_ab P_b^{-1/2}|]_ab``, submultiplicativity of the
spectral norm gives, entrywise,

    b(m q + s) <= G_q^m G_s b(0),   G_q^m G_s <= H^(m q + s),

so the lifted sequences ``diag(psi) G_q^m G_s diag(mu)`` (one per residue
``s = 0..q-1``) bound the same quantities as ``diag(psi) H^k diag(mu)``, with
every cancellation within ``q`` periods kept exactly. ``G_q`` is lower
triangular in level order (a power of a block lower-triangular matrix) with
diagonal ``|P_a^{1/2} D_a^q P_a^{-1/2}| <= |D_a|_a^q``, so the tail vectors of
:mod:`.cascade` apply to it.

The price is fill: ``G_q`` has a block pair for every pair of blocks at most
``q`` hops apart, each needing one small spectral norm. :func:`choose_lift`
picks the largest ``q`` whose block pairs fit a budget.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..blockflow import spectral_norms
from .schur import Sequence, tails

__all__ = ["Lift", "block_norm_matrix", "choose_lift", "lifted_powers"]

Array = NDArray[np.float64]

#: padded entries of small blocks whose norms are computed at once
_CHUNK = 4_000_000


def choose_lift(adjacency: sp.csr_array, blocks_per_agent: NDArray[np.generic],
                block_size: int, *,
                budget: float = 3e7, q_max: int = 32) -> int:
    """Largest ``q <= q_max`` whose lifted block pairs cost at most ``budget`` entries.

    ``adjacency``: agent coupling pattern (``p x p``, with the diagonal);
    ``blocks_per_agent``: number of non-empty ``(agent, hop)`` blocks per agent;
    cost of ``q``: the sum over ``s <= q`` of the padded entries
    ``pairs(s) * block_size^2`` of the block pairs of ``M^s``.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> ring = sp.csr_array(np.eye(6) + np.roll(np.eye(6), 1, axis=1))
    >>> choose_lift(ring, np.full(6, 2), 4, budget=2000)
    2
    """
    p = adjacency.shape[0]
    pattern = adjacency.astype(bool).astype(np.float64).tocsr()
    reach = sp.eye_array(p, format="csr")
    nbk = np.asarray(blocks_per_agent, dtype=float)
    cost, q = 0.0, 1
    for s in range(1, q_max + 1):
        reach = (pattern @ reach).tocsr()
        reach.data[:] = 1.0
        pairs = float(nbk @ (reach @ nbk))
        cost += pairs * block_size**2
        if cost > budget:
            return max(q, 1)
        q = s
    return q


def block_norm_matrix(Y: sp.csr_array, rows: list[NDArray[np.int64]], Ph: list[Array],
                      Pmh: list[Array], *, _scales: tuple[sp.csr_array, sp.csr_array] | None = None
                      ) -> sp.csr_array:
    """``[|P_a^{1/2} Y_ab P_b^{-1/2}|_2]_ab`` over the non-zero block pairs of ``Y``.

    ``rows``: positions (in ``Y``'s order) of each block; the norms are
    rigorous upper bounds (:func:`multihop.blockflow.spectral_norms`).
    """
    nb = len(rows)
    sizes = np.array([len(r) for r in rows], dtype=np.int64)
    if nb == 0:
        return sp.csr_array((0, 0))
    idx = np.concatenate(rows)
    blk = np.repeat(np.arange(nb), sizes)
    loc = np.concatenate([np.arange(k) for k in sizes])
    PhB, PmhB = _scales if _scales is not None else _block_scales(Ph, Pmh)
    Z = (PhB @ Y[idx][:, idx] @ PmhB).tocoo()
    keep = Z.data != 0
    r, c, v = Z.row[keep], Z.col[keep], Z.data[keep]
    key = blk[r].astype(np.int64) * nb + blk[c]
    uniq, inv = np.unique(key, return_inverse=True)
    nmax = int(sizes.max())
    out = np.empty(uniq.size)
    per = max(1, _CHUNK // (nmax * nmax))
    order = np.argsort(inv, kind="stable")
    inv_s, lr, lc, vs = inv[order], loc[r][order], loc[c][order], v[order]
    bounds = np.searchsorted(inv_s, np.arange(0, uniq.size + per, per))
    for k in range(bounds.size - 1):
        lo, hi = bounds[k], bounds[k + 1]
        if lo == hi:
            continue
        first = k * per
        n_here = min(per, uniq.size - first)
        stack = np.zeros((n_here, nmax, nmax))
        stack[inv_s[lo:hi] - first, lr[lo:hi], lc[lo:hi]] = vs[lo:hi]
        out[first:first + n_here] = spectral_norms(stack)
    return sp.csr_array((out, (uniq // nb, uniq % nb)), shape=(nb, nb))


def _block_scales(Ph: list[Array], Pmh: list[Array]) -> tuple[sp.csr_array, sp.csr_array]:
    return (sp.block_diag([sp.csr_array(x) for x in Ph], format="csr"),
            sp.block_diag([sp.csr_array(x) for x in Pmh], format="csr"))


def lifted_powers(M: sp.csr_array, rows: list[NDArray[np.int64]], Ph: list[Array],
                  Pmh: list[Array], q: int) -> list[sp.csr_array]:
    """``[G_0, G_1, ..., G_q]``: block norm matrices of ``M^0 = I, M, ..., M^q``.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> M = sp.csr_array(np.array([[0.5, 0.0], [1.0, 0.5]]))
    >>> rows = [np.array([0]), np.array([1])]
    >>> I = [np.eye(1), np.eye(1)]
    >>> G = lifted_powers(M, rows, I, I, 2)
    >>> np.round(G[2].toarray(), 6).tolist()
    [[0.25, 0.0], [1.0, 0.25]]
    """
    ne = M.shape[0]
    Y = sp.eye_array(ne, format="csr")
    scales = _block_scales(Ph, Pmh)
    out = [block_norm_matrix(Y, rows, Ph, Pmh, _scales=scales)]
    for _ in range(q):
        Y = (M @ Y).tocsr()
        Y.eliminate_zeros()
        out.append(block_norm_matrix(Y, rows, Ph, Pmh, _scales=scales))
    return out


class Lift:
    """The lifted comparison of one design: ``G_0..G_q`` and its sequences.

    Parameters
    ----------
    G : list of sparse (nb, nb)
        :func:`lifted_powers` output, ``q = len(G) - 1 >= 1``.
    Ph, Pmh : list of ndarray
        The block norms ``P_a^{1/2}``, ``P_a^{-1/2}`` it was computed with.
    M : sparse, optional
        The monodromy itself (agent-major), to propagate inputs exactly for
        ``s < q`` periods (:meth:`exact_sequences`).
    """

    def __init__(self, G: list[sp.csr_array], Ph: list[Array], Pmh: list[Array],
                 M: sp.csr_array | None = None) -> None:
        self.G = G
        self.q = len(G) - 1
        self.Ph = Ph
        self.Pmh = Pmh
        self.M = M

    def sequences(self, psi: Array, B: sp.csr_array, growth: float = 1.0) -> list[Sequence]:
        """``diag(psi) (g^q G_q)^m (g^s G_s) B`` for ``s = 0..q-1`` (``g = growth``).

        Together they bound ``diag(psi) (g H)^k B`` for every ``k = m q + s``.
        """
        return self.exact_sequences(
            psi, [(self.G[s] @ B).tocsr() for s in range(self.q)], growth)

    def exact_sequences(self, psi: Array, Bs: list[sp.csr_array],
                        growth: float = 1.0) -> list[Sequence]:
        """``diag(psi) (g^q G_q)^m B_s`` for ``s = 0..q-1``, ``B_s`` the block norms of ``M^s X``.

        With ``B_s >= [|(M^s X)_{a,g}|_a]`` (the input propagated exactly for
        ``s`` periods), they bound the responses ``k = m q + s`` of ``X``.
        """
        q = self.q
        Gq = (self.G[q] * growth**q).tocsr()
        Gqt, z, zt, th = tails(Gq)
        return [Sequence(Gq, Gqt, psi, (sp.csr_array(Bs[s]) * growth**s).tocsr(), z, zt, th)
                for s in range(q)]

    def resolvent_exact(self, betas: list[Array]) -> Array:
        """``(I - G_q)^{-1} sum_{s<q} beta_s`` (``beta_s``: input norms after ``s`` periods)."""
        nb = betas[0].size
        x = spsolve_triangular((sp.eye_array(nb, format="csr") - self.G[self.q]).tocsr(),
                               sum(betas, np.zeros(nb)), lower=True)
        return np.maximum(np.asarray(x, dtype=float), 0.0)
