"""Variants of the cascade rung's kappa for networks where no lift fits the budget.

Exact powers of the diagonal blocks with Euclidean couplings (a convolution
comparison) and the local (hop-0) blocks propagated exactly; both rigorous,
both tail-bounded by the P-norm comparison of :mod:`.cascade`.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..blockflow import spectral_norms

__all__ = ["kappa_convolution", "kappa_local_exact", "powers_by_size"]

Array = NDArray[np.float64]


def powers_by_size(mats: list[Array], left: list[Array] | None, L: int) -> Array:
    """``|D_a^i X_a|`` for ``i = 0..L`` (``X_a = I`` if ``left`` is None), grouped by shape."""
    out = np.zeros((L + 1, len(mats)))
    groups: dict[tuple[int, ...], list[int]] = {}
    for k, D in enumerate(mats):
        key: tuple[int, ...] = (D.shape[0],) if left is None else (D.shape[0], left[k].shape[1])
        groups.setdefault(key, []).append(k)
    for key, idx in groups.items():
        Ds = np.stack([mats[k] for k in idx])
        Y = np.broadcast_to(np.eye(key[0]), Ds.shape).copy() if left is None else \
            np.stack([left[k] for k in idx])
        for i in range(L + 1):
            out[i, idx] = spectral_norms(Y)
            Y = np.matmul(Ds, Y)
    return out


def kappa_convolution(D: list[Array], coup: list[Array], cr: NDArray[np.int64],
                       cc: NDArray[np.int64], psi: Array, psi_P: Array, Mu: Array,
                       Hw: sp.csr_array, z: Array, zt: Array, growth: float, horizon: int,
                       max_periods: int) -> tuple[float, int]:
    """``kappa`` from the exact-diagonal convolution comparison, with a P-norm tail.

    With Euclidean block norms ``b_a(k) = |x_a(kT^+)|``,
    ``b_a(k) <= g_a(k) u_a + sum_{j<k} sum_b K_ab(k-1-j) b_b(j)`` where
    ``g_a(i) = |D_a^i|`` and ``K_ab(i) = |D_a^i M_ab|`` (exact powers of the
    small diagonal blocks: no Lyapunov conversion loss), all weighted by
    ``e^{rate T}`` per period. ``b(k) <= B(k) u`` with ``B(k) >= 0``; Schur's
    test needs the row sums ``B(k) 1`` (this recursion with ``u = 1``) and the
    column sums ``B(k)^T psi`` (the transposed recursion ``y``, then
    ``B(k)^T psi = sum_i g(k - i) y(i)``: convolutions transpose with their
    order reversed). Beyond ``horizon`` the P-norm comparison ``H_w`` takes
    over from the bound at ``horizon`` (tail vectors ``z``, ``zt``); the
    horizon doubles until that tail is below the sup found.
    """
    nb = len(D)
    # weights growth^L must stay finite, and the recursion costs O(L^2): cap the horizon
    cap = int(min(512, max_periods, 600 / max(math.log(growth), 1e-12)))
    if horizon > cap:
        return math.inf, 0
    while True:
        L = horizon
        g = powers_by_size(D, None, L) * (growth ** np.arange(L + 1))[:, None]
        Kc = powers_by_size([D[a] for a in cr], coup, L) if len(cr) else np.zeros((L + 1, 0))
        Kc = Kc * (growth ** np.arange(1, L + 2))[:, None]
        mats = [sp.csr_array((Kc[i], (cr, cc)), shape=(nb, nb)) for i in range(L)]
        matsT = [m.T.tocsr() for m in mats]
        v = np.zeros((L + 1, nb))
        y = np.zeros((L + 1, nb))
        yt = np.zeros((L + 1, nb))
        best = 0.0
        w_tail = Mu * zt
        for k in range(L + 1):
            acc_v = g[k].copy()
            acc_y = psi.copy() if k == 0 else np.zeros(nb)
            acc_t = w_tail.copy() if k == 0 else np.zeros(nb)
            for i in range(k):
                acc_v += mats[i] @ v[k - 1 - i]
                acc_y += matsT[i] @ y[k - 1 - i]
                acc_t += matsT[i] @ yt[k - 1 - i]
            v[k], y[k], yt[k] = acc_v, acc_y, acc_t
            col = (g[k::-1] * y[:k + 1]).sum(axis=0)        # B(k)^T psi
            best = max(best, math.sqrt(float(np.max(psi * v[k])) * float(np.max(col))))
        # tail from k = L on, in the P-norms of the cascade
        colL = (g[L::-1] * yt[:L + 1]).sum(axis=0)         # B(L)^T (Mu zt)
        R = float(np.max(psi_P * z)) * float(np.max(Mu * v[L] / z))
        C = float(np.max(colL)) * float(np.max(psi_P / zt))
        tail = math.sqrt(R * C)
        if tail <= best or 2 * horizon > cap:
            return max(best, tail), L
        horizon *= 2


def kappa_local_exact(D: list[Array], coup: list[Array], cr: NDArray[np.int64],
                       cc: NDArray[np.int64], Ph: list[Array], Pmh: list[Array],
                       lvl0: NDArray[np.bool_], psi0: Array, psi_P: Array, Mu: Array,
                       Hw: sp.csr_array, z: Array, zt: Array, growth: float, horizon: int,
                       cap: int) -> float:
    """``kappa`` with the hop-0 blocks propagated exactly (Euclidean), the rest in P-norms.

    Level 0 is autonomous: ``x_b(k) = D_b^k x_b(0)``. It feeds the other blocks
    through ``F(m)_ab = e^{rate T (m+1)} |P_a^{1/2} M_ab D_b^m|``, so for the
    other blocks ``y(k+1) <= H'_w y(k) + F(k) u_0`` (``H'_w``: the comparison
    matrix without level 0). Schur's test on the map ``u -> b(k)`` needs its row
    sums (this recursion with ``u = 1``) and column sums (the transposed
    recursion, with ``sum_m F(m)^T (H'^T_w)^{k-1-m} psi`` for the level-0
    columns). From ``horizon`` on, the full P-norm comparison takes over from
    ``|P_b^{1/2} D_b^K|`` (level 0) and the bound reached (the rest), with the
    tail vectors ``z``, ``zt``; the horizon doubles until that tail is below
    the sup found.
    """
    nb = len(D)
    rest = ~lvl0
    keep = rest[cr] & rest[cc]
    from0 = rest[cr] & lvl0[cc]
    kept = np.asarray(Hw[cr[keep], cc[keep]], dtype=float).ravel() if keep.any() \
        else np.zeros(0)
    Hr = sp.csr_array((kept, (cr[keep], cc[keep])), shape=(nb, nb)) \
        + sp.diags_array(np.where(rest, Hw.diagonal(), 0.0))
    Hr = Hr.tocsr()
    Hrt = Hr.T.tocsr()
    a_idx, b_idx = cr[from0], cc[from0]
    sub = [coup[k] for k in np.flatnonzero(from0)]
    L0 = np.flatnonzero(lvl0)
    while True:
        K = min(horizon, cap)
        # F(m) entries, m = 0..K-1, and g_b(m) = |D_b^m|, |P_b^{1/2} D_b^K|
        Fv = np.zeros((K, len(sub)))
        Y = [Ph[a] @ x for a, x in zip(a_idx, sub, strict=True)]
        for m in range(K):
            Fv[m] = [float(spectral_norms(y)) for y in Y] if Y else []
            Fv[m] *= growth ** (m + 1)
            Y = [y @ D[b] for y, b in zip(Y, b_idx, strict=True)]
        g = np.zeros((K + 1, nb))
        gP = np.zeros(nb)
        for b in L0:
            X = np.eye(D[b].shape[0])
            for m in range(K + 1):
                g[m, b] = float(spectral_norms(X)) * growth**m
                if m < K:
                    X = D[b] @ X
            gP[b] = float(spectral_norms(Ph[b] @ X)) * growth**K
        F = [sp.csr_array((Fv[m], (a_idx, b_idx)), shape=(nb, nb)) for m in range(K)]
        Ft = [f.T.tocsr() for f in F]
        one0 = lvl0.astype(float)
        v = np.where(rest, Mu, 0.0)          # rows, non-level-0 part
        vs = []                               # (H'^T_w)^j psi, restricted to the rest
        w = np.where(rest, psi0, 0.0)
        best = 0.0
        for k in range(K + 1):
            vs.append(w)
            rows = np.where(lvl0, g[k], v)
            col_rest = np.where(rest, Mu * w, 0.0)
            col0 = psi0 * g[k] * one0
            for m in range(k):
                col0 = col0 + Ft[m] @ vs[k - 1 - m]
            col = np.where(lvl0, col0, col_rest)
            best = max(best, math.sqrt(float(np.max(psi0 * rows)) * float(np.max(col))))
            if k < K:
                v = Hr @ v + F[k] @ one0
                w = Hrt @ w
        # tail in the P-norms of the full cascade, from k = K
        rowsP = np.where(lvl0, gP, v)
        R = float(np.max(psi_P * z)) * float(np.max(rowsP / z))
        # B^P(K)^T zt: level-0 columns |P^{1/2} D^K| zt + sum_m F(m)^T (H'^T_w)^{K-1-m} zt
        wz = np.where(rest, zt, 0.0)
        hist = [wz]
        for _ in range(K):
            hist.append(Hrt @ hist[-1])
        colP0 = gP * zt * one0
        for m in range(K):
            colP0 = colP0 + Ft[m] @ hist[K - 1 - m]
        colP = np.where(lvl0, colP0, Mu * hist[K])
        C = float(np.max(colP)) * float(np.max(psi_P / zt))
        tail = math.sqrt(R * C)
        if tail <= best or cap <= K:
            return max(best, tail)
        horizon *= 2
