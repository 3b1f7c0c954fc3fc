"""Search for bad cases: how close is a certificate to what the error can really do?

Three searches, each returning an *achieved* value (a lower bound on the true
worst case, obtained by exact linear propagation with Lemma 1's matrices):

* **initial condition**: ``max_t |Phi(t,0) v| e^{r t}`` with ``v`` the top
  right singular vector of ``Phi(t*, 0)`` at the worst ``t*`` on a grid over
  ``horizon`` periods — the worst ``|e(t)| e^{rt} / |e(0)|`` actually reached;
* **communication noise**: at ``t = N T + s``, the response to
  ``w_k = G_k^T u / |G_k^T u|`` (``|w_k| = 1``), ``G_k`` the kernel of jump
  ``k``, with ``u`` improved by the fixed-point iteration
  ``u <- sum_k G_k G_k^T u / |G_k^T u|`` (which increases
  ``sum_k |G_k^T u|``, the gain for that output direction);
* **process / measurement noise**: the same with ``d`` held constant on cells
  of length ``T / grid`` (kernels from the exact zero-order hold).

The ratios certified / achieved are at least 1 for a valid certificate; close
to 1 means the certificate is tight.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..errordyn import ErrorDynamics
from .result import WorstCase
from .tightness_sparse import worst_case_sparse

__all__ = ["WorstCase", "worst_case"]

Array = NDArray[np.float64]


def _best_direction(G: Array, iters: int = 50) -> float:
    """``max_{|u|=1} sum_k |G_k^T u|`` from below, for a stack ``G`` (K, ne, m)."""
    if G.size == 0:
        return 0.0
    flat = G.transpose(1, 0, 2).reshape(G.shape[1], -1)
    u = np.linalg.svd(flat, full_matrices=False)[0][:, 0]
    best = 0.0
    for _ in range(iters):
        proj = np.einsum("kem,e->km", G, u)  # G_k^T u
        nrm = np.linalg.norm(proj, axis=1)
        val = float(nrm.sum())
        best = max(best, val)
        w = proj / np.where(nrm > 0, nrm, 1.0)[:, None]
        resp = np.einsum("kem,km->e", G, w)  # the error produced by w
        best = max(best, float(np.linalg.norm(resp)))
        nu = np.linalg.norm(resp)
        if nu == 0:
            break
        u_new = resp / nu
        if np.linalg.norm(u_new - u) < 1e-12:
            break
        u = u_new
    return best


#: largest ``n p`` searched with dense transition matrices
DENSE_SEARCH_LIMIT = 200


def worst_case(ed: ErrorDynamics, rate: float, *, horizon: int | None = None,
               grid: int = 64) -> WorstCase:
    """Search for the worst initial error and the worst bounded disturbances.

    Parameters
    ----------
    ed : ErrorDynamics
        Lemma 1's matrices of the design (:func:`multihop.error_dynamics`).
    rate : float
        The rate ``r`` of the certificate being tested.
    horizon : int, optional
        Periods searched; default: until ``|M^k| e^{rkT}`` (the initial part)
        and ``|M^k|`` (the disturbance parts) fall below 1e-4 of their peak,
        at most 300 (a truncated search still gives lower bounds).
    grid : int
        Grid points per period.

    Returns
    -------
    WorstCase

    Notes
    -----
    Above :data:`DENSE_SEARCH_LIMIT` error states the matrix-free search of
    :mod:`.tightness_sparse` is used instead (same meaning, weaker ``gamma_C``
    search: ``d`` held per period).
    """
    if ed.size > DENSE_SEARCH_LIMIT:
        return worst_case_sparse(ed, rate, horizon=horizon)
    T = ed.design.period
    ne = ed.size
    s = np.linspace(0.0, T, grid + 1)
    E = np.stack([ed.flow_matrix(x) for x in s])
    J = np.asarray(ed.J_eps)
    M = J @ E[-1]
    # powers of M until they are negligible
    X = np.eye(ne)
    powers = [X]
    peak = 1.0
    limit = horizon if horizon is not None else 300
    for k in range(1, limit + 1):
        X = M @ X
        powers.append(X)
        n = float(np.linalg.norm(X, 2))
        peak = max(peak, n * math.exp(rate * k * T))
        if horizon is None and n * math.exp(rate * k * T) < 1e-4 * peak and n < 1e-4:
            break
    P = np.stack(powers)  # (K, ne, ne)
    K = P.shape[0]
    # initial condition
    best, tk = 0.0, 0.0
    for k in range(K):
        vals = np.linalg.norm(E @ P[k], ord=2, axis=(-2, -1)) * np.exp(rate * (k * T + s))
        j = int(np.argmax(vals))
        if vals[j] > best:
            best, tk = float(vals[j]), k * T + s[j]
    # disturbances: search a few phases s_j (every grid/8 points, always s = 0 and T)
    phases = sorted(set(range(0, grid + 1, max(1, grid // 8))) | {grid})
    S = np.asarray(ed.S)
    gd = 0.0
    if S.size:
        PS = P @ S  # (K, ne, nw)
        for j in phases:
            gd = max(gd, _best_direction(E[j] @ PS))
    # process and measurement noise, held on cells of length h
    R = np.asarray(ed.R)
    gc = 0.0
    if R.size:
        h = T / grid
        nd = R.shape[1]
        aug = np.zeros((ne + nd, ne + nd))
        aug[:ne, :ne] = ed.A_eps
        aug[:ne, ne:] = R
        Gam = sla.expm(aug * h)[:ne, ne:]  # int_0^h E_v R dv
        # a cell starting at a = i h contributes E_{T - a - h} Gam at the period's end
        cells_end = J @ np.stack([E[grid - i - 1] @ Gam for i in range(grid)])  # (grid,ne,nd)
        past = np.einsum("kab,ibc->kiac", P, cells_end).reshape(-1, ne, nd)
        for j in phases:
            current = [E[j - i - 1] @ Gam for i in range(j)]  # cells before s_j
            G = E[j] @ past
            if current:
                G = np.concatenate([np.stack(current), G])
            gc = max(gc, _best_direction(G))
    return WorstCase(best, gc, gd, tk, K)
