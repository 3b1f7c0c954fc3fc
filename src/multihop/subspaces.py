"""Orthonormal bases of subspaces, with rank decisions that record their gaps.

Rank tolerance
--------------
Every rank decision keeps the singular values ``s_k > tol`` with

    tol = rtol * scale,

where ``scale`` is the natural size of the quantity being tested (the largest
singular value of ``C``, the 2-norm of ``A`` for a Krylov step, 1 for the sum
of orthonormal bases) and ``rtol`` defaults to :data:`DEFAULT_RTOL` = 1e-9,
well above the rounding level (``~n * eps``) and far below any physically
meaningful coupling. Each decision is returned as a :class:`RankDecision`
holding the smallest kept and the largest dropped singular value; a decision
is *ambiguous* when a singular value lies within a factor
:data:`AMBIGUITY_FACTOR` = 1e3 of the tolerance on either side, and a
:class:`~multihop.exceptions.NumericalWarning` is issued for it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .exceptions import NumericalWarning

__all__ = [
    "AMBIGUITY_FACTOR",
    "DEFAULT_RTOL",
    "RankDecision",
    "complement",
    "extend_basis",
    "observable_subspace",
]

DEFAULT_RTOL = 1e-9
AMBIGUITY_FACTOR = 1e3

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RankDecision:
    """One rank decision: what was decided and how clear-cut it was.

    Attributes
    ----------
    what : str
        Human-readable description (e.g. ``"agent '2' hop 1: new directions"``).
    rank : int
        Number of singular values kept.
    tol : float
        Absolute tolerance used.
    kept_min : float
        Smallest kept singular value (``inf`` if none kept).
    dropped_max : float
        Largest dropped singular value (0 if none dropped).
    """

    what: str
    rank: int
    tol: float
    kept_min: float
    dropped_max: float

    @property
    def gap(self) -> float:
        """Ratio ``kept_min / dropped_max`` (``inf`` when one side is empty)."""
        if self.dropped_max == 0 or math.isinf(self.kept_min):
            return math.inf
        return self.kept_min / self.dropped_max

    @property
    def ambiguous(self) -> bool:
        """True when a singular value is within ``AMBIGUITY_FACTOR`` of ``tol``."""
        near_kept = self.kept_min < self.tol * AMBIGUITY_FACTOR
        near_dropped = self.dropped_max > self.tol / AMBIGUITY_FACTOR
        return near_kept or near_dropped


def _decide(
    M: Array, scale: float, rtol: float, what: str
) -> tuple[Array, RankDecision]:
    """Orthonormal basis of ``range(M)`` with the rank decision."""
    n = M.shape[0]
    tol = rtol * max(scale, np.finfo(float).tiny)
    if M.shape[1] == 0:
        return np.zeros((n, 0)), RankDecision(what, 0, tol, math.inf, 0.0)
    U, s, _ = sla.svd(M, full_matrices=False)
    k = int(np.sum(s > tol))
    dec = RankDecision(
        what, k, tol, float(s[k - 1]) if k else math.inf, float(s[k]) if k < s.size else 0.0
    )
    if dec.ambiguous:
        warnings.warn(
            f"rank decision close to ambiguous ({what}): kept singular values down to"
            f" {dec.kept_min:.3g}, dropped up to {dec.dropped_max:.3g}, tolerance {tol:.3g}",
            NumericalWarning,
            stacklevel=3,
        )
    return np.ascontiguousarray(U[:, :k]), dec


def extend_basis(
    Q: Array, V: Array, *, rtol: float = DEFAULT_RTOL, scale: float = 1.0, what: str = "extend"
) -> tuple[Array, RankDecision]:
    """Orthonormal basis ``W`` of the part of ``range(V)`` orthogonal to ``range(Q)``.

    ``Q`` must have orthonormal columns. ``[Q, W]`` is then an orthonormal basis
    of ``range(Q) + range(V)``. The projection is applied twice
    (re-orthogonalisation) so that ``Q^T W`` is at rounding level.

    Examples
    --------
    >>> Q = np.eye(3)[:, :1]
    >>> W, dec = extend_basis(Q, np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]))
    >>> W.shape, dec.rank
    ((3, 1), 1)
    """
    R = V - Q @ (Q.T @ V)
    R = R - Q @ (Q.T @ R)
    W, dec = _decide(R, scale, rtol, what)
    if W.shape[1]:
        W = W - Q @ (Q.T @ W)
        W, _ = np.linalg.qr(W)
    return W, dec


def observable_subspace(
    C: Array, A: Array, *, rtol: float = DEFAULT_RTOL, what: str = "observable subspace"
) -> tuple[Array, tuple[RankDecision, ...]]:
    """Orthonormal basis of the observable subspace of ``(C, A)``.

    The observable subspace is ``range(O^T)`` with ``O`` the observability
    matrix, i.e. the smallest ``A^T``-invariant subspace containing the rows of
    ``C``. It is built as an orthogonal Krylov sequence (the observability
    staircase): start from ``range(C^T)`` and add the new directions of
    ``A^T Q`` until none is added. Never forms ``O`` itself.

    Returns
    -------
    Q : ndarray, shape (n, k)
        Orthonormal basis.
    decisions : tuple of RankDecision
        One per step (the row space of ``C``, then each Krylov step).

    Examples
    --------
    >>> A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    >>> observable_subspace(np.array([[1.0, 0.0]]), A)[0].shape
    (2, 2)
    """
    n = A.shape[0]
    cscale = float(np.linalg.norm(C, 2)) if C.size else 1.0
    Q, dec = _decide(C.T.copy(), cscale, rtol, f"{what}: rows of C")
    decisions = [dec]
    ascale = float(np.linalg.norm(A, 2)) or 1.0
    new = Q
    while new.shape[1] and Q.shape[1] < n:
        W, dec = extend_basis(Q, A.T @ new, rtol=rtol, scale=ascale,
                              what=f"{what}: Krylov step {len(decisions)}")
        decisions.append(dec)
        Q = np.hstack([Q, W])
        new = W
    return Q, tuple(decisions)


def complement(Q: Array) -> Array:
    """Orthonormal basis of the orthogonal complement of ``range(Q)``.

    ``Q`` must have orthonormal columns.

    Examples
    --------
    >>> complement(np.eye(3)[:, :2]).shape
    (3, 1)
    """
    n, k = Q.shape
    if k == 0:
        return np.eye(n)
    if k >= n:
        return np.zeros((n, 0))
    N = sla.null_space(Q.T, rcond=1e-8)
    if N.shape[1] != n - k:  # pragma: no cover - Q was not orthonormal
        raise ValueError("complement: Q must have orthonormal columns")
    return N
