"""Finer event frames: a receiver's decoupled components, the flowing input's exact image.

The event-frame certificate (:mod:`multihop.robust.jitterframe`) bounds each
receiving agent's jumping coordinates on its own timer and chains the
receivers along the reads. Two of its steps lose much where one agent's
coordinates are of different speeds, or where the flowing input decays slowly
against the intervals; this module supplies the finer pieces.

Components of a receiver
------------------------
Split agent ``i``'s jumping coordinates ``J_i`` into the connected components
``C_1, ..., C_q`` of the graph with an edge ``a - b`` where ``A_eps[a, b]``,
``A_eps[b, a]``, ``J_eps[a, b]`` or ``J_eps[b, a]`` is non-zero. No flow and no
jump couples two components, so each ``x_C`` is, with ``x_F``, a one-timer
system on agent ``i``'s timer, driven at its jumps by what it reads:
everything :mod:`.jitterframe` proves of one receiver holds of one component
(its bound holds for every admissible timer, so two components sharing one
timer lose nothing), with the reads taken between components. Whatever the
firing order, what ``C`` reads is a value that the read component takes at
that instant, bounded by that component's own certificate, so the route needs
the reads of *components* to be acyclic, which can hold where the reads of
agents are not. As ``|x_{J_i}|^2 = sum_C |x_C|^2``, the combination of
:mod:`.jitterframe` (the ``(1 + p)``-square form) is the same sum with one
term per component. Why it helps: the products of a component contract at
that component's own speed, where those of the whole receiver contract at
the slowest of its components, and a read coupling ``B`` that reaches only a
fast component is no longer summed over the slow one's products.

The flowing input's exact image
-------------------------------
Where no flowing coordinate drives component ``C`` in the flow
(``A_eps[C, F] = 0``), ``x_C`` flows on its own between its jumps and gains
``H x_F(t_k)``, ``H = J_eps[C, F]``, at its ``k``-th jump ``t_k``, which lies in
``W_k = [k (T - eps), k (T + eps)]`` (every interval, the first one too, lies
in ``[T - eps, T + eps]``). As ``x_F(t) = E_F(t) x_F(0)`` is autonomous, the
part of ``e^{r t} x_C(t)`` driven by ``x_F(0)`` after ``m`` jumps is
``sum_{k <= m} e^{r (t - t_k)} Phi_{m,k}(t) H e^{r t_k} E_F(t_k) x_F(0)``,
``Phi_{m,k}`` the component's own products over its last ``m - k`` intervals
and the current stretch, whose weighted norm is at most ``kappa_{m-k}``
(:mod:`.jitterframe`). So

    b = sup_m sum_{k=1}^m kappa_{m-k} h_k,  h_k = sup_{t in W_k} e^{r t} |H E_F(t)|,

against the cascade's ``mu f_{k-1}`` (``mu = sup e^{r tau} |H E_F(tau)|`` times
``f_{k-1} = sup e^{r t} |E_F(t)|`` over ``W_{k-1}``: ``h_k <= mu f_{k-1}``, as
``E_F(t_k) = E_F(tau_k) E_F(t_{k-1})``). ``h_k`` comes from a fine grid of
``[0, t_max]`` with ``|H E_F(t + d)| <= |H E_F(t)| e^{|A_F| d}``; beyond it,
and for ``m`` beyond the computed terms, the cascade's own bounds take over
(:func:`input_coefficient`).

References
----------
The paper (Lemma 1: the hop-triangular blocks).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .periodmap import ROUNDING

__all__ = ["IMAGE_SPAN", "components", "image_norms", "input_coefficient"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: the grid of ``e^{r t} |H E_F(t)|`` covers ``t`` up to this many periods
IMAGE_SPAN = 60
#: most grid points of that image
IMAGE_POINTS = 40000


def components(A: Array, J: Array, rows: Index) -> list[Index]:
    """The connected components of one receiver's jumping rows (module docstring).

    Parameters
    ----------
    A, J : ndarray (N, N)
        ``A_eps`` and ``J_eps``.
    rows : ndarray of int
        The receiver's jumping positions.

    Returns
    -------
    list of ndarray of int
        Sorted positions per component, in the order of their first position.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.diag([1.0, 2.0, 3.0]); A[2, 1] = 1.0
    >>> [c.tolist() for c in components(A, np.eye(3), np.arange(3))]
    [[0], [1, 2]]
    """
    rows = np.asarray(rows, dtype=np.int64)
    sub = (A[np.ix_(rows, rows)] != 0) | (J[np.ix_(rows, rows)] != 0)
    sub = sub | sub.T
    left = list(range(rows.size))
    out: list[Index] = []
    while left:
        todo, comp = [left[0]], {left[0]}
        while todo:
            a = todo.pop()
            for b in np.flatnonzero(sub[a]):
                if int(b) not in comp:
                    comp.add(int(b))
                    todo.append(int(b))
        out.append(np.sort(rows[sorted(comp)]))
        left = [k for k in left if k not in comp]
    return out


def image_norms(AF: Array, H: Array, T: float, eps: float, rate: float) -> Array:
    """``h_k = sup_{t in W_k} e^{r t} |H E_F(t)|`` for ``k = 1 ..`` while ``W_k`` lies in
    the grid (``W_k = [k (T - eps), k (T + eps)]``; module docstring).

    Parameters
    ----------
    AF : ndarray (f, f)
        The flow of the coordinates that never jump.
    H : ndarray (c, f)
        What a component's jump reads of them (``J_eps[C, F]``).
    T, eps : float
        The period and the jitter.
    rate : float
        The weight ``e^{rate t}``.

    Returns
    -------
    ndarray
        ``h_1, h_2, ...`` for the windows inside ``[0, IMAGE_SPAN T)``.

    Examples
    --------
    >>> import numpy as np
    >>> h = image_norms(np.array([[-1.0]]), np.array([[2.0]]), 1.0, 0.1, 0.0)
    >>> bool(abs(h[0] - 2 * np.exp(-0.9)) < 1e-2), bool(np.all(np.diff(h) < 0))
    (True, True)
    """
    nA = float(np.linalg.norm(AF, 2)) * ROUNDING if AF.size else 0.0
    t_max = IMAGE_SPAN * T
    G = int(min(IMAGE_POINTS, max(64, math.ceil(t_max * (nA + abs(rate)) / 0.004))))
    dt = t_max / G
    E1 = sla.expm(AF * dt)
    B = 64                                  # H E_1^{B i + j} = (H E_1^{B i}) E_1^j, batched
    Pj = np.empty((B, *AF.shape))
    Pj[0] = np.eye(AF.shape[0])
    for j in range(1, B):
        Pj[j] = Pj[j - 1] @ E1
    EB = Pj[-1] @ E1
    chunks, X = [], H.copy()
    for _ in range(G // B + 1):
        chunks.append(np.linalg.norm(X[None] @ Pj, 2, axis=(1, 2)) if X.size
                      else np.zeros(B))
        X = X @ EB
    vals = np.concatenate(chunks)[:G + 1]
    t = np.arange(G + 1) * dt
    # over [t_g, t_g + dt]: |H E_F(t_g + d)| <= |H E_F(t_g)| e^{|A_F| dt}, e^{r d} <= e^{|r| dt}
    cell = vals * np.exp(rate * t + (nA + abs(rate)) * dt) * ROUNDING
    # the powers are products of many factors: an absolute margin for their rounding too
    cell = cell + 1e-12 * float(cell.max(initial=0.0))
    out = []
    k = 1
    while k * (T + eps) < t_max:
        lo = math.floor(k * (T - eps) / dt)
        hi = math.ceil(k * (T + eps) / dt)
        out.append(float(cell[max(lo - 1, 0):hi + 1].max()))
        k += 1
    return np.array(out)


def input_coefficient(kap: list[float], K: int, q: float, h: Array, h_bound: list[float],
                      h_tail: float) -> float:
    """``b = sup_m sum_{k=1}^m kappa_{m-k} h_k`` (module docstring) with every tail bounded.

    Parameters
    ----------
    kap : list of float
        ``kappa_l`` of the component's own products, ``l < len(kap)``; beyond,
        ``kappa_{l + K} <= q kappa_l`` (``q < 1``).
    K : int
        Intervals after which every own product contracts by ``q``.
    q : float
        That contraction: every product of ``K`` own intervals has norm at most ``q``.
    h : ndarray
        ``h_k`` (:func:`image_norms`) for ``k = 1 .. len(h)``.
    h_bound : list of float
        Other upper bounds of ``h_k``, ``k = 1 .. M`` (the cascade's ``mu f_{k-1}``); the
        smaller is used, and these where ``h`` ends.
    h_tail : float
        An upper bound of ``sum_{k > M} h_k``.

    Examples
    --------
    >>> b = input_coefficient([1.0], 1, 0.5, np.array([1.0, 0.5]), [1.0, 1.0, 0.25], 0.25)
    >>> round(b, 6)   # m = 1, 2: 1; beyond: 0.25 + 0.25 + 0.25 and the tail 1 * 0.25
    1.0
    """
    M = len(h_bound)
    hk = np.array(h_bound, dtype=float)
    n = min(M, h.size)
    hk[:n] = np.minimum(hk[:n], h[:n])
    ks = list(kap)
    while len(ks) < M + K:
        ks.append(ks[-K] * q)
    ka = np.array(ks)
    best = 0.0
    for m in range(1, M + 1):   # sum_{k=1}^m kappa_{m-k} h_k
        best = max(best, float(np.dot(ka[m - np.arange(1, m + 1)], hk[:m])))
    # m > M: kappa_{m-k} <= kbar_{M-k} = sup_{l >= M-k} kappa_l (beyond M + K - 1:
    # geometric), and the terms k > M at most sup kappa times the tail of h
    kbar = np.array([float(ka[min(l, M):M + K].max()) for l in range(M)])
    late = float(np.dot(kbar[M - np.arange(1, M + 1)], hk)) + float(ka.max()) * h_tail
    return max(best, late) * ROUNDING
