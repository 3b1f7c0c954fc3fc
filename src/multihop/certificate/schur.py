"""Norms of non-negative comparison sequences by a weighted Schur test (cascade rung).

The cascade rung bounds the error by non-negative matrices of the form
``X_k = diag(psi) H^k B`` (``H`` the sparse comparison matrix, ``B`` the block
norms of the input). It needs ``sup_k |X_k|_2`` (``kappa``) or
``sum_k |X_k|_2`` (the gains). No ``X_k`` is ever formed: only products of
``H`` and ``H^T`` with vectors.

Weighted Schur test
-------------------
For ``X >= 0`` and any positive ``u``, ``v``,

    |X|_2^2 <= max_i (X v)_i / u_i * max_j (X^T u)_j / v_j

(Cauchy-Schwarz on ``sum_ij X_ij |x_i| |y_j|`` split as
``sqrt(X_ij v_j / u_i) |x_i| * sqrt(X_ij u_i / v_j) |y_j|``). ``u = v = 1`` is
Schur's test; ``v`` the leading right singular vector of ``X`` and
``u = X v`` make it exact (Perron-Frobenius; with ``u = X v`` the test reads
``|X|_2^2 <= max_j (X^T X v)_j / v_j``, the Collatz-Wielandt bound). Every
``(u, v)`` gives a rigorous bound, so the rung evaluates Schur's test for every
``k`` (one product with ``H`` and one with ``H^T`` per period), then replaces
the terms that matter by the Collatz-Wielandt bound after a few power
iterations, for all those ``k`` at once, within a work budget.

Tails
-----
Given ``z > 0`` with ``H z <= theta z`` (``theta < 1``) and ``zt > 0`` with
``H^T zt <= theta zt``, for ``k >= K``
``max_i (X_k v)_i / u_i <= theta^(k-K) max(H^K B v / z) max(psi z / u)`` and
``max_j (X_k^T u)_j / v_j <= theta^(k-K) max(H^(T K) (psi u) / zt) max(B^T zt / v)``,
so the bound of every later term is at most ``theta^(k-K)`` times the product
of the square roots: the iteration stops once that is below the sup found
(``sup``) or a small fraction of the sum (``sum``), and adds the tail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..exceptions import CertificateError

__all__ = ["Sequence", "nonneg_norm", "tail_vector", "tails", "weighted_norms"]

Array = NDArray[np.float64]

#: relative safety factor on every bound (rounding of the sparse products)
_ROUND = 1 + 1e-10
#: operations the Collatz-Wielandt refinement may spend per horizon extension of a
#: :func:`weighted_norms` call (shared by its sequences)
_WORK = 3e8


@dataclass(frozen=True)
class Sequence:
    """``X_k = diag(psi) H^k B`` for ``k >= 0``, with tail vectors of ``H``.

    Attributes
    ----------
    H, Ht : sparse (nb, nb)
        The non-negative comparison matrix and its transpose (CSR).
    psi : ndarray (nb,)
        Output weights (``>= 0``).
    B : sparse or ndarray (nb, m)
        Non-negative input matrix.
    z, zt : ndarray (nb,)
        Positive vectors with ``H z <= theta z`` and ``H^T zt <= theta zt``.
    theta : float
        Contraction factor of the tails, ``< 1``.
    """

    H: sp.csr_array
    Ht: sp.csr_array
    psi: Array
    B: sp.csr_array
    z: Array
    zt: Array
    theta: float


def tail_vector(H: sp.csr_array, lower: bool) -> tuple[float, Array]:
    """``theta < 1`` and ``z > 0`` with ``H z <= theta z`` (``H`` triangular, diag < 1)."""
    nb = H.shape[0]
    dmax = float(H.diagonal().max(initial=0.0))
    theta = (1 + dmax) / 2
    Mmat = (sp.eye_array(nb, format="csr") - H / theta).tocsr()
    z = spsolve_triangular(Mmat, np.ones(nb), lower=lower)
    z = np.maximum(np.asarray(z, dtype=np.float64), 1.0)
    # verify (rounding): take the smallest theta' >= theta that holds
    ratio = float(np.max((H @ z) / z))
    theta = max(theta, ratio * (1 + 1e-12))
    if not theta < 1:
        raise CertificateError("the comparison system is not contractive at this rate")
    return theta, z


def tails(H: sp.csr_array) -> tuple[sp.csr_array, Array, Array, float]:
    """``H^T``, ``z``, ``zt`` and ``theta`` of a lower-triangular comparison matrix ``H``.

    ``H z <= theta z`` and ``H^T zt <= theta zt`` (:func:`tail_vector`), the
    pieces a :class:`Sequence` on ``H`` needs besides its weights.
    """
    Ht = H.T.tocsr()
    th1, z = tail_vector(H, lower=True)
    th2, zt = tail_vector(Ht, lower=False)
    return Ht, z, zt, max(th1, th2)


#: below this many blocks, dense products are faster than sparse ones
_DENSE = 256


def _ops(s: Sequence) -> tuple[Any, Any, Any, Any]:
    """``H, H^T, B, B^T`` as dense arrays when small (scipy.sparse overhead), else sparse."""
    if s.H.shape[0] <= _DENSE and s.B.shape[1] <= _DENSE:
        B = s.B.toarray() if sp.issparse(s.B) else np.asarray(s.B)
        return s.H.toarray(), s.Ht.toarray(), B, B.T.copy()
    return s.H, s.Ht, s.B, s.B.T.tocsr()


def _apply(ops: tuple[Any, ...], psi: Array, V: Array, ks: NDArray[np.int64]) -> Array:
    """Columns ``X_{ks[c]} V[:, c]`` (``ks`` sorted in decreasing order)."""
    H, _, B, _ = ops
    A = np.asarray(B @ V, dtype=np.float64)
    for t in range(1, int(ks[0]) + 1 if ks.size else 1):
        c = int(np.searchsorted(-ks, -t, side="right"))    # columns with ks >= t
        A[:, :c] = H @ A[:, :c]
    return psi[:, None] * A


def _apply_t(ops: tuple[Any, ...], psi: Array, U: Array, ks: NDArray[np.int64]) -> Array:
    """Columns ``X_{ks[c]}^T U[:, c]``."""
    _, Ht, _, Bt = ops
    C = psi[:, None] * U
    for t in range(1, int(ks[0]) + 1 if ks.size else 1):
        c = int(np.searchsorted(-ks, -t, side="right"))
        C[:, :c] = Ht @ C[:, :c]
    return np.asarray(Bt @ C, dtype=np.float64)


def _collatz(s: Sequence, ks: NDArray[np.int64], iters: int,
             ops: tuple[Any, ...] | None = None) -> Array:
    """Collatz-Wielandt bounds of ``|X_k|_2`` for every ``k`` of ``ks`` at once.

    ``|X|_2^2 = rho(X^T X) <= max_j (X^T X v)_j / v_j`` for any ``v > 0``; the
    weighted Schur test with ``u = X v``. Power iterations improve ``v``;
    every iterate gives a rigorous bound and the smallest is kept.
    """
    m = s.B.shape[1]
    ops = _ops(s) if ops is None else ops
    V = np.ones((m, ks.size))
    best = np.full(ks.size, math.inf)
    for _ in range(iters + 1):
        G = _apply_t(ops, s.psi, _apply(ops, s.psi, V, ks), ks)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(G > 0, G / V, 0.0).max(axis=0)
        new = np.minimum(best, np.sqrt(ratio))
        if np.all(new >= best * (1 - 1e-3)):
            best = new
            break
        best = new
        top = G.max(axis=0)
        top[~(top > 0)] = 1.0
        V = np.maximum(G / top, 1e-14)
    return best


class _Profile:
    """Schur bounds of ``|X_k|`` (``u = v = 1``) and tail factors, extended on demand.

    ``tails[k]`` bounds every term ``k' >= k`` divided by ``theta^(k'-k)``.
    """

    def __init__(self, s: Sequence) -> None:
        self.ops = _ops(s)
        self.H, self.Ht, B, self.Bt = self.ops
        self.s = s
        self.a = np.asarray(B @ np.ones(s.B.shape[1]), dtype=np.float64)
        self.c = np.asarray(s.psi, dtype=np.float64).copy()
        self.zr = float(np.max(s.psi * s.z))
        self.ztr = float(np.max(np.asarray(self.Bt @ s.zt)))
        self.best = np.empty(0)
        self.tails = np.empty(0)
        self.refined = np.empty(0, dtype=bool)

    def extend(self, horizon: int) -> None:
        k0 = self.best.size
        if horizon <= k0:
            return
        out = np.empty(horizon - k0)
        tails = np.empty(horizon - k0)
        s, a, c = self.s, self.a, self.c
        for j in range(horizon - k0):
            r = float(np.max(s.psi * a))
            col = float(np.max(np.asarray(self.Bt @ c)))
            out[j] = math.sqrt(r * col)
            tails[j] = math.sqrt(float(np.max(a / s.z)) * self.zr * float(np.max(c / s.zt))
                                 * self.ztr)
            a = np.asarray(self.H @ a)
            c = np.asarray(self.Ht @ c)
        self.a, self.c = a, c
        self.best = np.concatenate([self.best, out])
        self.tails = np.concatenate([self.tails, tails])
        self.refined = np.concatenate([self.refined, np.zeros(horizon - k0, dtype=bool)])


def nonneg_norm(X: sp.csr_array, iters: int = 30) -> float:
    """Rigorous upper bound of ``|X|_2`` for a non-negative matrix (Collatz-Wielandt).

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> X = sp.csr_array(np.array([[1.0, 2.0], [0.0, 3.0]]))
    >>> bool(np.linalg.norm(X.toarray(), 2) <= nonneg_norm(X) <= 1.001 * 3.702)
    True
    """
    nb, m = X.shape
    if nb == 0 or m == 0 or X.nnz == 0:
        return 0.0
    Z = sp.csr_array((nb, nb))
    s = Sequence(Z, Z, np.ones(nb), sp.csr_array(X), np.ones(nb), np.ones(nb), 0.5)
    schur = math.sqrt(float(np.max(X.sum(axis=0))) * float(np.max(X.sum(axis=1))))
    return min(schur, float(_collatz(s, np.array([0]), iters)[0])) * _ROUND


def _refine(prof: _Profile, mode: str, refine: int, iters: int, work: float = 3e8) -> None:
    """Replace the terms that matter by their Collatz-Wielandt bounds (in place).

    ``sup``: the largest term first, then every term still above the largest
    refined one. ``sum``: the largest terms, up to ``refine`` of them. A term
    ``k`` costs about ``2 k iters nnz(H)`` operations; the terms are taken in
    order until ``work`` is spent (the others keep Schur's bound). Terms the
    profile marks as refined are skipped; the new ones are marked.
    """
    s, best, refined = prof.s, prof.best, prof.refined
    if iters <= 0 or refine <= 0 or best.size == 0:
        return
    unit = 2.0 * iters * max(s.H.nnz + s.B.nnz, 1)
    if mode == "sup":
        k0 = int(np.argmax(best))
        if not refined[k0]:
            best[k0] = min(best[k0], float(_collatz(s, np.array([k0]), iters, prof.ops)[0]))
            refined[k0] = True
            work -= unit * (k0 + 1)
        pick = np.flatnonzero(~refined & (best > best[k0]))
        pick = pick[np.argsort(-best[pick], kind="stable")][:refine - 1]
    else:
        pick = np.flatnonzero(~refined)
        pick = pick[np.argsort(-best[pick], kind="stable")][:refine]
    cost = np.cumsum(unit * (pick + 1.0))
    pick = pick[cost <= max(work, 0.0)]
    ks = np.sort(pick)[::-1].astype(np.int64)
    if ks.size:
        best[ks] = np.minimum(best[ks], _collatz(s, ks, iters, prof.ops))
        refined[ks] = True


def weighted_norms(seqs: list[Sequence], mode: str, *, tail_rtol: float = 1e-4,
                   max_periods: int = 1_000_000, refine: int = 512,
                   iters: int = 30) -> tuple[float, int]:
    """``sup`` or ``sum`` over every sequence and every ``k`` of bounds of ``|X_k|_2``.

    Parameters
    ----------
    seqs : list of Sequence
        The sequences; ``sup`` takes the sup over all of them and all ``k``,
        ``sum`` adds the sums of the sequences.
    mode : {"sup", "sum"}
    tail_rtol : float
        ``sum``: stop once the tail is below this fraction of the sum.
    max_periods : int
        Cap on the horizon (the tail bound then covers the rest).
    refine : int
        Number of terms (the largest) refined by the Collatz-Wielandt bound.
    iters : int
        Power iterations of that refinement.

    Returns
    -------
    value : float
        Rigorous upper bound.
    horizon : int
        Largest number of periods iterated.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> H = sp.csr_array(np.array([[0.5, 0.0], [2.0, 0.5]]))
    >>> z = np.array([1.0, 8.0]); zt = np.array([8.0, 1.0])  # H z <= 0.75 z
    >>> s = Sequence(H, H.T.tocsr(), np.ones(2), sp.csr_array(np.eye(2)), z, zt, 0.75)
    >>> value, _ = weighted_norms([s], "sup")
    >>> exact = max(np.linalg.norm(np.linalg.matrix_power(H.toarray(), k), 2)
    ...             for k in range(60))
    >>> bool(exact <= value <= 1.01 * exact)
    True
    """
    if mode not in ("sup", "sum"):
        raise ValueError(f"mode must be 'sup' or 'sum', not {mode!r}")
    total, horizon_used = 0.0, 0
    for s in seqs:
        nb, m = s.B.shape
        if nb == 0 or m == 0 or s.B.nnz == 0:
            continue
        horizon = 16
        prof = _Profile(s)
        while True:
            prof.extend(horizon)
            best, tail = prof.best, prof.tails
            _refine(prof, mode, refine, iters, work=_WORK / len(seqs))
            if mode == "sup":
                val = float(best.max())
                done = np.flatnonzero(tail <= val)
            else:
                # terms from k on sum to at most tail_k / (1 - theta)
                csum = np.concatenate([[0.0], np.cumsum(best)])
                done = np.flatnonzero(tail / (1 - s.theta) <= tail_rtol * csum[1:])
            if done.size or horizon >= max_periods:
                break
            horizon = min(2 * horizon, max_periods)
        stop = int(done[0]) if done.size else horizon - 1
        if mode == "sup":
            total = max(total, float(best[:stop + 1].max()), float(tail[stop]))
        else:
            total += float(best[:stop].sum()) + float(tail[stop]) / (1 - s.theta)
        horizon_used = max(horizon_used, stop + 1)
    return total * _ROUND, horizon_used
