"""Loewner-order primitives of the jitter certificates: top eigenvalues, upper bounds, metrics.

Every bound of :mod:`.jitterframe` and :mod:`.jitterhead` iterates quadratic
forms ``Y -> M^T Y M`` over a set of maps and merges the results into one
form above all of them. ``Y + (C - Y)_+`` (the positive part of the
difference) is above ``Y`` and ``C``; so is ``T^{-T} U T^{-1}`` with ``U`` that
merge of ``T^T Y T`` and ``T^T C T``, for every invertible ``T`` (a congruence
keeps the order). The merge is exact where one form is above the other, and
tight where the forms are near multiples of one metric ``P``: merged in the
coordinates of ``P`` (``T = P^{-1/2}``), forms close to the nominal map's own
Lyapunov metric lose little at each merge.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

__all__ = ["Metric", "contraction_metric", "lambda_max", "loewner_upper", "merge_metric"]

Array = NDArray[np.float64]


def lambda_max(Y: Array) -> Array:
    """Batched ``lambda_max`` of symmetric PSD matrices, inflated for rounding.

    Examples
    --------
    >>> import numpy as np
    >>> float(lambda_max(np.diag([1.0, 3.0])[None])[0]) >= 3.0
    True
    """
    if Y.shape[-1] == 0:
        return np.zeros(Y.shape[0])
    Y = (Y + np.swapaxes(Y, -1, -2)) / 2
    return np.maximum(np.linalg.eigvalsh(Y)[..., -1], 0.0) * (1 + 1e-10) + 1e-300


def loewner_upper(Y: Array, C: Array) -> Array:
    """``Y + (C - Y)_+``: above both ``Y`` and ``C`` (batched).

    Examples
    --------
    >>> import numpy as np
    >>> Y, C = np.diag([2.0, 0.0]), np.diag([0.0, 1.0])
    >>> bool(np.allclose(loewner_upper(Y, C), np.diag([2.0, 1.0])))
    True
    """
    D = C - Y
    w, V = np.linalg.eigh((D + np.swapaxes(D, -1, -2)) / 2)
    w = np.maximum(w, 0.0)
    if not np.any(w):
        return Y
    return Y + (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)


def contraction_metric(NT: Array) -> tuple[Array, Array]:
    """A metric ``P`` in which ``NT`` nearly contracts (``P = sum rho0^{-2m} NT^m^T NT^m``),
    and ``P^{-1/2}``; the identity where ``NT`` does not contract.

    Examples
    --------
    >>> import numpy as np
    >>> NT = np.array([[0.5, 10.0], [0.0, 0.5]])
    >>> P, Pm = contraction_metric(NT)
    >>> bool(np.linalg.eigvalsh(NT.T @ P @ NT - P).max() < 0)   # it contracts in P
    True
    """
    N = NT.shape[0]
    rho = float(np.max(np.abs(np.linalg.eigvals(NT)))) if N else 0.0
    if not rho < 1:
        return np.eye(N), np.eye(N)
    rho0 = math.sqrt(max(rho, 1e-3))
    P = sla.solve_discrete_lyapunov((NT / rho0).T, np.eye(N))
    P = (P + P.T) / 2
    w, V = np.linalg.eigh(P)
    if not w[0] > 0:
        return np.eye(N), np.eye(N)
    P = P / w[0]
    w = w / w[0]
    return P, (V / np.sqrt(w)) @ V.T


#: ``(T, T^{-1}, margin)``: merge coordinates ``T^T Y T`` and the relative margin that
#: covers the rounding of the change of coordinates
Metric = tuple[Array, Array, float]


def merge_metric(P: Array, forms: bool) -> Metric:
    """Merge coordinates for quadratic forms (``forms``: ``T = P^{-1/2}``) or for Gram
    matrices of products (``T = P^{1/2}``), with the rounding margin of the change."""
    w, V = np.linalg.eigh((P + P.T) / 2)
    w = np.maximum(w, 1e-300)
    Ph, Pm = (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T
    cond = float(w.max() / w.min())
    margin = 1e-12 + 1e-14 * cond
    return (Pm, Ph, margin) if forms else (Ph, Pm, margin)


def merge(Y: Array, C: Array, metric: Metric | None = None) -> Array:
    """An upper bound of ``Y`` and ``C`` (batched), merged in ``metric``'s coordinates."""
    if metric is None:
        return loewner_upper(Y, C)
    T, Ti, _ = metric
    return np.swapaxes(Ti, -1, -2) @ loewner_upper(T.T @ Y @ T, T.T @ C @ T) @ Ti
