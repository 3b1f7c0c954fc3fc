"""Worst cases on large networks: matrix-free power iterations on the sparse error system.

The dense search of :mod:`.tightness` forms every ``M^k``; here only products
with ``M = J_eps E_T`` and ``M^T`` (sparse, ``O((p + |E|) n^2)`` each) are used,
so the search scales like the certificate's cascade rung. Every value returned
is *achieved* by an explicit initial error or disturbance sequence (a lower
bound on the truth), so ``certified / found >= 1`` for a valid certificate.

* ``kappa``: ``max_k e^{rate kT} |M^k v|`` over the periods, from random
  starts, then power iterations ``v <- (M^T)^k M^k v`` at the best ``k``
  (and its neighbours), evaluated just after the jumps (``s = 0``) and just
  before the next ones (``s = T``).
* ``gamma_D``: for an output direction ``u`` at the end of ``N`` periods,
  ``w_k = G_k^T u / |G_k^T u|`` with ``G_k = M^{N-k} S`` (one backward sweep),
  then ``u <- sum_k G_k w_k`` (one forward sweep), a few times.
* ``gamma_C``: the same with ``d`` held constant over each period (kernel
  ``J int_0^T E_u R du``, exact per agent through an augmented exponential).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errordyn import ErrorDynamics
from .result import WorstCase

__all__ = ["worst_case_sparse"]

Array = NDArray[np.float64]


def _operators(ed: ErrorDynamics) -> tuple[sp.csr_array, sp.csr_array, Array]:
    """``M = J E_T`` (sparse), ``E_T`` (block diagonal, eps order) and ``int_0^T E_u du`` blocks."""
    T = ed.design.period
    p, n = ed.p, ed.design.scenario.n
    order = np.asarray(ed.agent_order)
    E_T = ed.agent_flows(np.array([T]))[0]
    aug = np.zeros((p, 2 * n, 2 * n))
    aug[:, :n, :n] = ed.agent_flow
    aug[:, :n, n:] = np.eye(n)
    G = np.asarray(sla.expm(aug * T))[:, :n, n:]         # int_0^T E_u du per agent
    rows = np.repeat(order, n, axis=1).reshape(-1)
    cols = np.tile(order, (1, n)).reshape(-1)
    ET = sp.csr_array((E_T.reshape(-1), (rows, cols)), shape=(ed.size, ed.size))
    Gam = sp.csr_array((G.reshape(-1), (rows, cols)), shape=(ed.size, ed.size))
    M = (ed.J_sparse @ ET).tocsr()
    return M, ET, (ed.J_sparse @ Gam @ ed.R_sparse).tocsr().toarray() \
        if ed.size * ed.R_sparse.shape[1] <= 5e7 else (ed.J_sparse @ Gam @ ed.R_sparse).tocsr()


def worst_case_sparse(ed: ErrorDynamics, rate: float, *, horizon: int | None = None,
                      iters: int = 12, seed: int = 0) -> WorstCase:
    """Matrix-free lower bounds of ``kappa``, ``gamma_C``, ``gamma_D`` (see module notes)."""
    T = ed.design.period
    M, ET, JGR = _operators(ed)
    Mt = M.T.tocsr()
    rng = np.random.default_rng(seed)
    depth = ed.design.decomposition.max_hop + 2
    K = horizon if horizon is not None else 6 * depth + 40
    # --- kappa: scan the periods with a few random starts ---
    V = rng.standard_normal((ed.size, 4))
    V /= np.linalg.norm(V, axis=0)
    growth = np.zeros(K + 1)
    X = V.copy()
    for k in range(K + 1):
        growth[k] = float(np.max(np.linalg.norm(X, axis=0))) * math.exp(rate * k * T)
        X = M @ X
    cand = sorted({int(np.argmax(growth)), *range(0, min(K, 3 * depth) + 1, max(1, depth // 2))})
    best, t_best = 1.0, 0.0
    for k in cand:
        v = V[:, 0].copy()
        for _ in range(iters):
            y = v
            for _ in range(k):
                y = M @ y
            for sflag, Y in ((0.0, y), (T, ET @ y)):
                val = float(np.linalg.norm(Y)) * math.exp(rate * (k * T + sflag))
                if val > best:
                    best, t_best = val, k * T + sflag
            z = y
            for _ in range(k):
                z = Mt @ z
            nz = np.linalg.norm(z)
            if nz == 0:
                break
            v = z / nz
    # --- gamma_D and gamma_C: adjoint fixed-point iterations at the end of K periods ---
    def induced(B: Array | sp.csr_array) -> float:
        if B.shape[1] == 0:
            return 0.0
        u = rng.standard_normal(ed.size)
        u /= np.linalg.norm(u)
        val = 0.0
        for _ in range(iters):
            g = []
            z = u
            for _ in range(K):
                g.append(np.asarray(B.T @ z).ravel())
                z = Mt @ z
            norms = np.array([np.linalg.norm(x) for x in g])
            val = max(val, float(norms.sum()))
            resp = np.zeros(ed.size)
            for k in range(K - 1, -1, -1):  # forward: sum_k M^k B w_k
                w = g[k] / norms[k] if norms[k] > 0 else g[k]
                resp = M @ resp + np.asarray(B @ w).ravel()
            nr = np.linalg.norm(resp)
            val = max(val, float(nr))
            if nr == 0:
                break
            u = resp / nr
        return val

    gd = induced(ed.S_sparse) if ed.S_sparse.nnz else 0.0
    gc = induced(JGR) if ed.R_sparse.nnz else 0.0
    return WorstCase(best, gc, gd, t_best, K)
