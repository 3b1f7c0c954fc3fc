"""Block-diagonal matrix exponentials: the flow that never couples agents.

Between jumps every agent's observer error evolves on its own, so the flow of
the stacked error is block diagonal with one ``n x n`` block per agent. This
module computes those blocks for many step lengths in one batched
:func:`scipy.linalg.expm` call and bounds their norm *between* grid points
rigorously. It is the one place where per-agent exponentials are built for the
error dynamics (:mod:`multihop.errordyn`) and the certificates
(:mod:`multihop.certificate`).

Rigorous sup between grid points
--------------------------------
For ``s in [s_j, s_j + h]``, ``expm(B s) = expm(B δ) expm(B s_j)`` with
``δ <= h``, so ``|expm(B s) Y| <= phi(h) |expm(B s_j) Y|`` with
``phi(h) = sup_{δ in [0, h]} |expm(B δ)|``. :func:`sup_flow_norm` bounds
``phi(h)`` on a sub-grid fine enough that the logarithmic-norm inflation
``exp(mu(B) h / m)`` is at most ``exp(0.01)``; unlike the crude
``exp(mu(B) h)``, this stays near 1 when local gains (and so ``mu``) are large.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

__all__ = ["block_expm", "log_norm", "spectral_norms", "sup_flow_norm"]

Array = NDArray[np.float64]

#: relative inflation applied to every computed spectral norm (rounding of the SVD / Gram)
NORM_INFLATION = 1 + 1e-10
#: largest sub-grid used by :func:`sup_flow_norm`
MAX_SUBGRID = 4096


def block_expm(gen: Array, times: Array) -> Array:
    """``expm(gen_i t)`` for every block ``i`` and time ``t``.

    Parameters
    ----------
    gen : ndarray, shape (p, a, a)
        Generators of the blocks.
    times : ndarray, shape (K,)

    Returns
    -------
    ndarray, shape (K, p, a, a)

    Examples
    --------
    >>> E = block_expm(np.array([[[0.0, 1.0], [-1.0, 0.0]]]), np.array([0.0, np.pi]))
    >>> bool(np.allclose(E[1, 0], -np.eye(2)))
    True
    """
    gen = np.asarray(gen, dtype=float)
    times = np.asarray(times, dtype=float)
    p, a = gen.shape[0], gen.shape[-1]
    if a == 0 or p == 0 or times.size == 0:
        return np.zeros((times.size, p, a, a)) + np.eye(a)
    stack = gen[None] * times[:, None, None, None]
    return np.asarray(sla.expm(stack.reshape(-1, a, a))).reshape(times.size, p, a, a)


def spectral_norms(X: Array) -> Array:
    """Spectral norms of a stack ``(..., a, b)``, rounded up, without under- or overflow.

    Each matrix is divided by its largest entry before its (smaller) Gram
    matrix is formed, so tiny and huge matrices keep full relative accuracy
    (a plain ``sqrt(lambda_max(X^T X))`` underflows to 0 below ``1e-154``).

    Examples
    --------
    >>> float(spectral_norms(np.array([[1e-200, 0.0], [0.0, 3e-200]]))) / 3e-200 > 0.999
    True
    """
    X = np.asarray(X, dtype=float)
    a, b = X.shape[-2:]
    if a == 0 or b == 0:
        return np.zeros(X.shape[:-2])
    scale = np.max(np.abs(X), axis=(-2, -1))
    safe = np.where(scale > 0, scale, 1.0)
    Y = X / safe[..., None, None]
    G = np.swapaxes(Y, -1, -2) @ Y if b <= a else Y @ np.swapaxes(Y, -1, -2)
    lam = np.linalg.eigvalsh(G)[..., -1]
    # eigvalsh is backward stable: |error| <= c * size * eps * |G|; |G| <= size for |Y| <= 1
    lam = lam + 8 * max(a, b) * np.finfo(float).eps * min(a, b)
    return np.sqrt(np.maximum(lam, 0.0)) * scale * NORM_INFLATION


def log_norm(B: Array) -> Array:
    """Logarithmic 2-norm ``lambda_max((B + B^T) / 2)`` of a stack ``(..., a, a)``."""
    B = np.asarray(B, dtype=float)
    if B.shape[-1] == 0:
        return np.zeros(B.shape[:-2])
    return np.linalg.eigvalsh((B + np.swapaxes(B, -1, -2)) / 2)[..., -1].astype(np.float64)


def sup_flow_norm(gen: Array, h: float) -> Array:
    """Rigorous upper bounds on ``sup_{δ in [0, h]} |expm(gen_i δ)|`` per block.

    Parameters
    ----------
    gen : ndarray, shape (p, a, a)
    h : float

    Returns
    -------
    ndarray, shape (p,)
        Each at least 1 (``δ = 0``).

    Examples
    --------
    >>> big = np.array([[[-1e4, 1e4], [0.0, -1.0]]])   # large gain: mu ~ 5e3
    >>> phi = float(sup_flow_norm(big, 0.01)[0])
    >>> 1.0 <= phi < 1.7 < math.exp(float(log_norm(big)[0]) * 0.01)
    True
    """
    gen = np.asarray(gen, dtype=float)
    p, a = gen.shape[0], gen.shape[-1]
    if a == 0 or p == 0 or h <= 0:
        return np.ones(p)
    mu = np.maximum(log_norm(gen), 0.0)
    m = int(min(MAX_SUBGRID, max(1, math.ceil(float(mu.max()) * h / 0.01))))
    step = np.asarray(sla.expm(gen * (h / m)))
    E = np.broadcast_to(np.eye(a), (p, a, a)).copy()
    best = np.ones(p)
    for _ in range(m):
        E = E @ step
        best = np.maximum(best, spectral_norms(E))
    # repeated products: a relative rounding error of at most ~ m a eps
    rounding = 1 + 4 * m * a * np.finfo(float).eps
    return best * np.exp(mu * h / m) * rounding
