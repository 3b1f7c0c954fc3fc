"""Exact rung: constants from the hybrid transition matrices (no Lyapunov function).

Notation: ``E_s = expm(A_eps s)`` (agent by agent), the post-jump monodromy
``M = J_eps E_T``, ``N = e^{r T} M`` and ``t = kT + s`` with ``s in [0, T]``.
The noise-free error is ``eps(t) = E_s M^k eps(0)``; the disturbances add

    d:  int_0^s E_{s-σ} R d dσ  +  sum_{k'} E_s M^{k'} J int_0^T E_{T-σ} R d dσ
    w:  sum_{k'} E_s M^{k'} S w_{k-k'}

Constants:

* ``kappa = sup_{k, s} e^{r s} |E_s N^k|``;
* ``gamma_D = sup_s sum_k |E_s M^k S|``;
* ``gamma_C = sup_s [ int_0^T |E_u R| du + sum_k int_0^T |E_s M^k J E_u R| du ]``.

Rigour
------
*Scaled powers.* ``N^k`` is propagated, never ``M^k`` alone, so nothing
underflows however long the search; norms divide by the largest entry first
(:func:`multihop.blockflow.spectral_norms`).

*Infinite horizon.* Let ``K0 >= 1`` be the first ``k`` with ``q = |N^{K0}| < 1``
(checked with the upper bound ``sqrt(|X|_1 |X|_inf)``). For ``k = m K0 + j``,
``|E_s N^k| <= |E_s N^j| q^m``: the sup over all ``k`` is attained for
``k < K0`` and the search is exact. For the sums,
``sum_i |M^i| <= C_M = sum_{j<K0} |M^j| / (1 - |M^{K0}|)`` bounds the tail
after ``L`` terms by ``theta2 C_M |M^L X|``, which is added.

*Between grid points.* For ``s in [s_j, s_j + h]``,
``|E_s Y| <= phi(h) |E_{s_j} Y|`` with ``phi(h) = sup_{δ<=h} |E_δ|`` computed
rigorously (:func:`multihop.blockflow.sup_flow_norm`), and
``e^{r s} <= e^{r s_j} e^{r h}``. Inside the ``u`` integrals the exponential
sits between two matrices: the cell ``[u_i, u_i + hu]`` is bounded by the
convex first-order part (trapezoid over-estimates it) plus the Taylor
remainder ``hu^3/6 |X E_{u_i}| phi(hu) |A_eps^2 R|``.

*Pruning.* A grid point is evaluated exactly only when the cheap bound
``sqrt(sum_i |E_{i,s}|^2 |X_i|^2)`` (agent row blocks ``X_i``) could beat the
best value so far; late, small terms of the sums use that cheap bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from ._common import FlowGrid, between, cheap_norm, flow_grid, norm, row_block_norms
from .result import DirectDetails

__all__ = ["DIRECT_LIMIT", "direct_constants", "direct_grid"]

Array = NDArray[np.float64]

#: largest ``n p`` the exact rung accepts (dense ``(n p)^2`` matrices)
DIRECT_LIMIT = 2000
#: largest ``n p`` for the Gram (Cauchy-Schwarz) bound of gamma_C (an ``(n p)^2`` sum per cell)
GRAM_LIMIT = 200


def direct_grid(ed: ErrorDynamics, rate: float, grid: int | None = None) -> tuple[int, int]:
    """``(grid, base_grid)``: the cells per period the direct rung will use, and its base.

    The base is 32 cells (16 above 64 error states); strongly non-normal local
    flows (large gains) refine it while ``sup_{δ<=h} |E_δ| > 1.1`` (within a
    cost cap), very non-normal small ones by the interpolation test; above 64
    error states the grid is coarsened while the inflation barely grows. A
    given ``grid`` is used as it is. :func:`multihop.certificate.rungs` uses
    this for the rung's cost estimate.
    """
    ne = ed.size
    T = ed.design.period
    if grid is not None:
        return grid, grid
    grid = 32 if ne <= 64 else 16
    base_grid = grid
    # strongly non-normal local flows (large gains) inflate the bound between grid
    # points: refine while sup_{δ<=h} |E_δ| > 1.1, within a cost cap
    cap = max(grid, int(1e6 / max(ne, 1) ** 2))
    while grid < cap and float(sup_flow_norm(ed.agent_flow, T / grid).max()) > 1.1:
        grid *= 2
    if ne <= 64 and float(sup_flow_norm(ed.agent_flow, T / grid).max()) > 1.1:
        # very non-normal: cells are bounded by interpolation (_common.between), whose
        # remainder decides how fine the grid must be
        grid = _interp_grid(ed, base_grid, grid)
    if ne > 64:  # exact norms are expensive: coarsen while the inflation barely grows
        def infl(g: int) -> float:
            return float(sup_flow_norm(ed.agent_flow, T / g).max()) * math.exp(rate * T / g)
        ref = infl(grid)
        while grid > 4 and infl(grid // 2) <= 1.02 * ref:
            grid //= 2
    return grid, base_grid


def _progress_noop(_: float) -> None:
    return None


def direct_constants(
    ed: ErrorDynamics, rate: float, *, grid: int | None = None, tail_rtol: float = 1e-4,
    max_periods: int = 20_000, progress: Callable[[float], None] = _progress_noop,
) -> tuple[float, float, float, DirectDetails]:
    """``kappa``, ``gamma_C``, ``gamma_D`` from the exact transition matrices.

    Parameters
    ----------
    ed : ErrorDynamics
    rate : float
        Certified rate ``r``; requires ``rho(M) < exp(-r T)``.
    grid : int, optional
        Grid cells per period (default 32, 16 above 500 error states).
    tail_rtol : float
        Stop a sum when its rigorous tail bound is below this fraction of it.
    max_periods : int
        Give up (:class:`CertificateError`) if ``|N^k|`` stays above 1.
    progress : callable
        Called with the fraction done (0..1).
    """
    ne = ed.size
    if ne > DIRECT_LIMIT:
        raise CertificateError(f"the direct rung is limited to n p <= {DIRECT_LIMIT} error"
                               f" states (here {ne}); use method='cascade'")
    T = ed.design.period
    p = ed.p
    grid, base_grid = direct_grid(ed, rate, grid)
    fg = flow_grid(ed, grid)
    perm = fg.perm
    s, phi, h = fg.s, fg.phi, fg.h
    J = ed.J_sparse[perm][:, perm].tocsr()
    A = ed.A_sparse[perm][:, perm].tocsr()
    R = ed.R_sparse[perm].toarray()
    S = ed.S_sparse[perm].toarray()
    E_T = fg.E[-1]
    blkE = spectral_norms(fg.E)                  # (grid+1, p)
    theta2 = float(blkE.max()) * phi

    def M_times(X: Array) -> Array:
        """``M X`` for ``X`` of shape (ne, m) or a stack (c, ne, m)."""
        if X.ndim == 3:
            c, _, m = X.shape
            flat = np.moveaxis(X, 0, 1).reshape(ne, c * m)
            return np.moveaxis(M_times(flat).reshape(ne, c, m), 1, 0)
        n = ne // p
        Y = np.matmul(E_T, X.reshape(p, n, X.shape[-1])).reshape(ne, X.shape[-1])
        return np.asarray(J @ Y)

    weight = np.exp(rate * s)
    small = ne <= 64  # batched exact norms at every grid point are cheap
    # very non-normal local flows (the grid cap kept phi above 1.1): bound between grid
    # points by interpolation with |A_eps^2 E_s Y| (_common.between), not phi alone
    A2_times = _a2_times(ed)
    interp = small and phi > 1.1
    blk_w = blkE * weight[:, None]              # e^{r s_j} |E_{i, s_j}|
    # --- kappa over scaled powers X = N^k ---
    growth = math.exp(rate * T)
    X = np.eye(ne)
    kappa, t_kappa = 0.0, 0.0
    Msum = 0.0  # sum_{j<K0} |M^j|
    k = 0
    if small:
        kappa, t_kappa, Msum, K0, MK0 = _kappa_batched(fg, M_times, rate, T, max_periods,
                                                       A2_times if interp else None)
        Msum += MK0  # removed again below
    # sup_{δ <= s_j} |E_δ| (rigorous: grid maxima times the inflation) for |E_s X| <= it |X|
    theta_upto = np.maximum.accumulate(blkE.max(axis=1)) * phi
    while not small:
        rb = row_block_norms(X, p)               # (p,)
        ub = np.sqrt(((blk_w * rb[None]) ** 2).sum(axis=1))  # cheap bound per grid point
        if ub.max() > kappa:
            ub = np.minimum(ub, weight * theta_upto * norm(X))
        for j in np.argsort(-ub):
            if ub[j] <= kappa:
                break
            val = float(weight[j]) * norm(fg.apply_one(int(j), X))
            if val > kappa:
                kappa, t_kappa = val, k * T + float(s[j])
        nX = 1.0
        if k >= 1:
            nX = cheap_norm(X)  # an upper bound: stopping a little later is still exact
        Msum += nX * math.exp(-rate * k * T)
        if k >= 1 and nX < 1:
            K0, MK0 = k, nX * math.exp(-rate * k * T)
            break
        X = M_times(X) * growth
        k += 1
        if k % 16 == 0:
            progress(min(0.3, 0.3 * k / 400))
        if k > max_periods or not np.all(np.isfinite(X)):
            raise CertificateError(
                f"|(e^(rate T) M)^k| did not fall below 1 within {max_periods} periods: the"
                f" rate {rate:g} is too close to the spectral radius for the direct rung")
    Msum -= MK0  # the loop added |M^{K0}| too
    if not small:  # (the batched search bounds the cells itself)
        kappa *= phi * math.exp(rate * h)
    C_M = Msum / (1.0 - MK0)
    progress(0.35)

    def summed(Z0: Array, step: Callable[[Array], Array], tail_of: Callable[[Array], float],
               exact_terms: int) -> tuple[Array, float, int]:
        """``sum_k`` of per-grid-point norms of ``E_s (M^k Z0)``, plus the tail bound."""
        acc = np.zeros(grid + 1)
        Z = Z0
        terms = 0
        while True:
            # |E_s Z| <= min(row-block bound, sup_{δ<=s}|E_δ| |Z|); exact per grid point only
            # where the term still matters (> 0.1 % of the sum so far)
            nz = cheap_norm(Z) if terms >= exact_terms else norm(Z)
            ub = np.minimum(np.sqrt(((blkE * row_block_norms(Z, p)[None]) ** 2).sum(axis=1)),
                            theta_upto * nz)
            need = np.flatnonzero(ub > 1e-3 * acc) if terms else np.arange(acc.size)
            vals = ub
            if need.size:
                vals = ub.copy()
                vals[need] = np.minimum(ub[need], spectral_norms(
                    np.stack([fg.apply_one(int(j), Z) for j in need])))
            acc += vals
            terms += 1
            Z = step(Z)
            tail = tail_of(Z)
            if tail <= tail_rtol * max(float(acc.max()), 1e-300) or terms > max_periods:
                return acc, tail, terms
            if terms % 16 == 0:
                progress(0.35 + 0.3 * min(1.0, terms / 400))

    # periods whose terms are evaluated exactly when that is expensive: a few hop depths
    short_terms = 2 * (ed.design.decomposition.max_hop + 2) + 8
    exact_terms = max_periods if small else short_terms
    # --- gamma_D ---
    gamma_d, periods_w = 0.0, 0
    if S.size:
        if small:
            acc, acc2, tail, periods_w = _summed_batched(
                fg, M_times, S, theta2 * C_M, tail_rtol, max_periods,
                A2_times if interp else None)
            gamma_d = float(between(fg, acc, acc2).max()) + tail
        else:
            acc, tail, periods_w = summed(
                S, M_times, lambda Z: theta2 * C_M * cheap_norm(Z), exact_terms)
            gamma_d = phi * float(acc.max()) + tail
    progress(0.65)
    # --- gamma_C ---
    gamma_c, periods_d = 0.0, 0
    if R.size:
        # coarser grids for the double (s, u) grid: still rigorous, 4x cheaper
        gs = max(4, base_grid // 2)
        fgc = flow_grid(ed, gs)
        blkEc = spectral_norms(fgc.E)
        nu = base_grid
        hu = T / nu
        fu = flow_grid(ed, nu, np.linspace(0.0, T, nu + 1)[:-1])
        phi_u = fu.phi
        AR = np.asarray(A @ R)
        A2R = norm(np.asarray(A @ AR))
        ER = fu.apply(R)                               # (nu, ne, nd): E_{u_i} R
        I0 = hu * phi_u * float(spectral_norms(ER).sum())  # >= int_0^s |E_u R| du
        Jd = J.toarray()
        Z = np.matmul(Jd, ER)                          # M^k J E_{u_i} R (k = 0)
        Zp = np.matmul(Jd, fu.apply(AR))               # its derivative in u
        Y = Jd.copy()
        acc = np.zeros(gs + 1)
        rem = 0.0
        normR = norm(R)
        gram = ne <= GRAM_LIMIT
        Q = np.zeros((ne, ne)) if gram else None
        W = 0.0
        # with the Gram bound, late periods need no exact norms per grid point
        exact_c = min(exact_terms, short_terms) if gram else exact_terms
        # exact cell Gramians (no Taylor remainder): on small networks, and wherever the
        # remainder of the point rule matters (large local gains)
        # (every period where the remainder matters, the short horizon otherwise)
        stiff = nu * hu**3 / 6 * theta2 * theta2 * phi_u * A2R * cheap_norm(Jd) > 1e-2 * I0
        cells = _CellGram(fu, Jd, R, A, hu, max_periods + 1 if stiff else exact_c,
                          A2_times if interp else None) \
            if gram and (ne <= 64 or stiff) else None
        while True:
            if periods_d < exact_c:
                lf = spectral_norms(fgc.apply_stack(Z))            # (gs+1, nu)
                rt = spectral_norms(fgc.apply_stack(Z + hu * Zp))
                acc += (hu / 2) * (lf + rt).sum(axis=1)
                w_l, w_r = lf[0], rt[0]                            # s_0 = 0: |Z_i|, |Z_i + hu Z'_i|
            else:  # small late terms: |E_s| (|Z_i| + hu |Z'_i|) per cell
                zn = spectral_norms(Z) + hu * spectral_norms(Zp)          # (nu,)
                acc += hu * blkEc.max(axis=1) * float(zn.sum())
                w_l = w_r = zn if gram else None
            if Q is not None:
                for X, w in ((Z, w_l), (Z + hu * Zp, w_r)):
                    wt = np.maximum(np.asarray(w, dtype=float), 1e-300)
                    F = (X / np.sqrt(wt)[:, None, None]).transpose(1, 0, 2).reshape(ne, -1)
                    Q += (hu / 2) * (F @ F.T)
                    W += (hu / 2) * float(wt.sum())
            nY = cheap_norm(Y)  # remainder and tail are small corrections: a cheap bound
            rem += nu * hu**3 / 6 * theta2 * theta2 * phi_u * A2R * nY
            if cells is not None:
                cells.add(periods_d, M_times, acc, rem)
            periods_d += 1
            Z = M_times(Z)
            Zp = M_times(Zp)
            Y = M_times(Y)
            tail = theta2 * C_M * T * theta2 * normR * cheap_norm(Y)
            if tail <= 10 * tail_rtol * max(float(acc.max()), 1e-300) \
                    or periods_d > max_periods:
                break
            if periods_d % 4 == 0:
                progress(0.65 + 0.3 * min(1.0, periods_d / 200))
        main = float(acc.max())
        if Q is not None:
            main = min(main, _gram_bound(fgc, Q, W))
        gamma_c = I0 + fgc.phi * main + rem + tail
        if cells is not None:
            gamma_c = min(gamma_c, cells.bound(fg, acc, rem) + tail)
    progress(1.0)
    inflation = phi * math.exp(rate * h)
    return kappa, gamma_c, gamma_d, DirectDetails(K0, periods_d, periods_w, grid, inflation,
                                                  t_kappa)


class _CellGram:
    """gamma_C from exact Gramians of the integration cells (Cauchy-Schwarz twice).

    For a cell ``tau in [tau_c, tau_c + hu]`` of a past period,
    ``E_tau R = E_{tau_c} E_δ R`` and Cauchy-Schwarz in ``δ`` gives
    ``int |R^T E_δ^T X^T y| dδ <= sqrt(hu y^T X Q_h X^T y)`` with the exact cell
    Gramian ``Q_h = int_0^hu E_δ R R^T E_δ^T dδ`` and ``X = E_s M^k J E_{tau_c}``;
    a weighted Cauchy-Schwarz over the cells and periods then gives
    ``sqrt(W lambda_max(E_s Q E_s^T))`` as in :func:`_gram_bound`. No Taylor
    remainder: the bound stays sane when ``|A_eps^2 R|`` is huge (large
    local gains). Periods from ``periods`` on are left to the point rule
    (``acc`` and ``rem`` after them are added); the current period is
    ``sum_c sqrt(hu) |E_{v_c} F|`` with ``Q_h <= F F^T``.
    """

    def __init__(self, fu: FlowGrid, Jd: Array, R: Array, A: object, hu: float,
                 periods: int, A2_times: Callable[[Array], Array] | None = None) -> None:
        Ad = np.asarray(A.toarray())                       # type: ignore[attr-defined]
        F = _gram_factor(_cell_gramian(Ad, R, hu))        # (ne, r): Q_h <= F F^T
        EF = fu.apply(F)                                   # (nu, ne, r): E_{tau_c} F
        self.hu = hu
        self.I0 = math.sqrt(hu) * float(spectral_norms(EF).sum())
        self.Z = np.matmul(Jd, EF)                         # M^k J E_{tau_c} F, k = 0
        ne = Jd.shape[0]
        self.Q = np.zeros((ne, ne))
        self.W = 0.0
        self.periods = periods
        self.acc0: Array | None = None
        self.rem0 = 0.0
        self.A2_times = A2_times

    def add(self, k: int, M_times: Callable[[Array], Array], acc: Array, rem: float) -> None:
        """Add period ``k`` (call before the point rule's ``acc``/``rem`` of period ``k + 1``)."""
        if k >= self.periods:
            return
        w = np.maximum(math.sqrt(self.hu) * spectral_norms(self.Z), 1e-300)   # (nu,)
        ne = self.Z.shape[1]
        X = (self.Z / np.sqrt(w)[:, None, None]).transpose(1, 0, 2).reshape(ne, -1)
        self.Q += self.hu * (X @ X.T)
        self.W += float(w.sum())
        if k + 1 == self.periods:
            self.acc0, self.rem0 = acc.copy(), rem
        else:
            self.Z = M_times(self.Z)

    def bound(self, fgc: FlowGrid, acc: Array, rem: float) -> float:
        """The current period, the Gram part and the point rule's later periods."""
        late = 0.0
        if self.acc0 is not None:
            late = fgc.phi * float((acc - self.acc0).max()) + (rem - self.rem0)
        return self.I0 + _gram_sup(fgc, self.Q, self.W, self.A2_times) + late


def _cell_gramian(A: Array, R: Array, h: float) -> Array:
    """``int_0^h e^{A δ} R R^T e^{A^T δ} dδ`` by Van Loan on short sub-cells, then doubling.

    Van Loan's block exponential contains ``e^{-A h}``: sub-cells with
    ``|A| h0 <= 1`` keep it well conditioned, and
    ``Q_{2h} = Q_h + e^{A h} Q_h e^{A^T h}`` (a sum of positive semidefinite
    terms) doubles them back to ``h``.
    """
    ne = A.shape[0]
    nA = float(spectral_norms(A)) if ne else 0.0
    m = max(0, math.ceil(math.log2(max(nA * h, 1.0))))
    h0 = h / 2**m
    B = np.zeros((2 * ne, 2 * ne))
    B[:ne, :ne] = -A
    B[:ne, ne:] = R @ R.T
    B[ne:, ne:] = A.T
    V = np.asarray(sla.expm(B * h0))
    Qh = V[ne:, ne:].T @ V[:ne, ne:]
    Eh = np.asarray(sla.expm(A * h0))
    for _ in range(m):
        Qh = Qh + Eh @ Qh @ Eh.T
        Eh = Eh @ Eh
    return (Qh + Qh.T) / 2


def _gram_factor(Q: Array) -> Array:
    """``F`` with ``F F^T >= Q`` (rounding of ``Q`` and of the decomposition covered)."""
    w, V = np.linalg.eigh(Q)
    top = float(np.abs(w).max(initial=0.0))
    # eigh is backward stable; a margin of size * eps * |Q| (and the negative part) on every
    # eigenvalue makes F F^T dominate Q
    w = np.maximum(w, 0.0) + 16 * Q.shape[0] * np.finfo(float).eps * top + float(
        np.maximum(-w, 0.0).max(initial=0.0))
    keep = w > 0
    return V[:, keep] * np.sqrt(w[keep])


def _gram_sup(fg: FlowGrid, Q: Array, W: float,
              A2_times: Callable[[Array], Array] | None) -> float:
    """``sup_s`` over every ``s`` (not only the grid) of the bound of :func:`_gram_bound`.

    ``sqrt(y^T E_s Q E_s^T y) = |Q^{1/2} E_s^T y|``, so ``sqrt(lambda_max)`` is the
    norm ``|E_s Q^{1/2}|`` and :func:`._common.between` applies (with
    ``|A_eps^2 E_s Q^{1/2}|`` from ``A_eps^2 Q A_eps^{2T}``).
    """
    v = _gram_lams(fg, Q)
    a = None
    if A2_times is not None:
        Q2 = A2_times(A2_times(Q).T)                # A^2 Q (A^2)^T (Q symmetric)
        a = _gram_lams(fg, Q2)
    return math.sqrt(W) * float(between(fg, v, a).max()) * (1 + 1e-9)


def _gram_lams(fg: FlowGrid, Q: Array) -> Array:
    """``sqrt(lambda_max(E_{s_j} Q E_{s_j}^T))`` at every grid point (rounded up)."""
    E = fg.E
    K, p, n, _ = E.shape
    ne = p * n
    Qs = (Q + Q.T) / 2
    L = np.matmul(E, Qs.reshape(p, n, ne)[None]).reshape(K, ne, p, n)
    G = np.matmul(L.transpose(0, 2, 1, 3), E.transpose(0, 1, 3, 2)).transpose(0, 2, 1, 3)
    G = G.reshape(K, ne, ne)
    G = (G + G.transpose(0, 2, 1)) / 2
    lam = np.linalg.eigvalsh(G)[:, -1]
    lam = lam + 1e-12 * np.abs(np.trace(G, axis1=1, axis2=2)) + 1e-300
    return np.sqrt(np.maximum(lam, 0.0))


def _gram_bound(fg: FlowGrid, Q: Array, W: float) -> float:
    """``sup_j sqrt(W lambda_max(E_{s_j} Q E_{s_j}^T))`` (rounded up): the Cauchy-Schwarz bound.

    For points ``X_i`` with weights ``c_i`` (trapezoid) and any ``w_i > 0``,
    ``sum_i c_i |X_i^T E^T y| <= sqrt(sum_i c_i w_i) sqrt(y^T E Q E^T y)`` with
    ``Q = sum_i c_i X_i X_i^T / w_i``; ``w_i = |X_i|`` makes it never larger
    than ``sum_i c_i |E X_i|`` up to the alignment of the ``X_i``, and equal
    when they all point the same way.
    """
    return math.sqrt(W) * float(_gram_lams(fg, Q).max()) * (1 + 1e-9)


def _a2_times(ed: ErrorDynamics) -> Callable[[Array], Array]:
    """``X -> A_eps^2 X`` for agent-major rows, ``X`` of shape (..., n p, m)."""
    A2b = np.matmul(ed.agent_flow, ed.agent_flow)
    p, n = ed.p, ed.design.scenario.n

    def times(X: Array) -> Array:
        Xb = X.reshape(*X.shape[:-2], p, n, X.shape[-1])
        return np.matmul(A2b, Xb).reshape(X.shape)

    return times


def _interp_grid(ed: ErrorDynamics, lo: int, hi: int, rtol: float = 0.05) -> int:
    """Coarsest grid (``lo`` doubled, at most ``hi``) on which :func:`._common.between`
    loses at most ``rtol`` on the first powers ``M^k``, ``k <= 2`` (tightness only)."""
    T = ed.design.period
    perm = np.asarray(ed.agent_order).reshape(-1)
    M = (ed.J_eps @ ed.flow_matrix(T))[np.ix_(perm, perm)]
    Y = np.stack([np.eye(ed.size), M, M @ M])
    A2Y = _a2_times(ed)(Y)
    g = lo
    while g < hi:
        fg = flow_grid(ed, g)
        v = spectral_norms(fg.apply_stack(Y))
        a = spectral_norms(fg.apply_stack(A2Y))
        if float((between(fg, v, a) / np.maximum(v[:-1], v[1:])).max()) <= 1 + rtol:
            return g
        g *= 2
    return hi


def _kappa_batched(fg: FlowGrid, M_times: Callable[[Array], Array], rate: float, T: float,
                   max_periods: int, A2_times: Callable[[Array], Array] | None = None,
                   chunk: int = 32) -> tuple[float, float, float, int, float]:
    """The kappa search of :func:`direct_constants`, ``chunk`` periods per batched call.

    The kappa returned covers every ``s`` (the cells between grid points are bounded by
    :func:`._common.between`, with ``A2_times`` if given).
    """
    ne = fg.perm.size
    chunk = max(1, min(chunk, int(4e6 // (fg.s.size * ne * ne))))
    weight = np.exp(rate * fg.s)
    growth = math.exp(rate * T)
    X = np.eye(ne)
    kappa, t_kappa, Msum = 0.0, 0.0, 0.0
    k0 = 0
    while k0 <= max_periods:
        stack = []
        for _ in range(chunk):
            stack.append(X)
            X = M_times(X) * growth
        St = np.stack(stack)                                   # N^k, k = k0 .. k0+chunk-1
        v = spectral_norms(fg.apply_stack(St))                 # (grid+1, chunk)
        a = spectral_norms(fg.apply_stack(A2_times(St))) if A2_times is not None else None
        # sup over the cell [s_j, s_{j+1}] of e^{r s} |E_s N^k| <= e^{r s_{j+1}} between()
        vals = between(fg, v, a) * weight[1:, None]
        j, c = np.unravel_index(int(np.argmax(vals)), vals.shape)
        if vals[j, c] > kappa:
            kappa, t_kappa = float(vals[j, c]), (k0 + int(c)) * T + float(fg.s[j])
        A = np.abs(St)
        cheap = np.sqrt(A.sum(axis=1).max(axis=1) * A.sum(axis=2).max(axis=1)) * (1 + 1e-12)
        exact = spectral_norms(St)
        nX = np.minimum(cheap, exact)
        for m in range(chunk):
            k = k0 + m
            Msum += float(nX[m]) * math.exp(-rate * k * T)
            if k >= 1 and nX[m] < 1:
                return kappa, t_kappa, Msum - float(nX[m]) * math.exp(-rate * k * T), k, \
                    float(nX[m]) * math.exp(-rate * k * T)
        k0 += chunk
        if not np.all(np.isfinite(X)):
            break
    raise CertificateError(
        f"|(e^(rate T) M)^k| did not fall below 1 within {max_periods} periods: the rate"
        f" {rate:g} is too close to the spectral radius for the direct rung")


def _summed_batched(fg: FlowGrid, M_times: Callable[[Array], Array], Z0: Array,
                    tail_coef: float, tail_rtol: float, max_periods: int,
                    A2_times: Callable[[Array], Array] | None = None, chunk: int = 32,
                    ) -> tuple[Array, Array | None, float, int]:
    """``sum_k |E_s M^k Z0|`` per grid point, ``chunk`` terms per batched call, plus the tail.

    Also ``sum_k |A_eps^2 E_s M^k Z0|`` if ``A2_times`` is given (else ``None``).
    """
    acc = np.zeros(fg.s.size)
    acc2 = np.zeros(fg.s.size) if A2_times is not None else None
    chunk = max(1, min(chunk, int(4e6 // (fg.s.size * Z0.size))))
    Z = Z0
    terms = 0
    while True:
        stack = []
        for _ in range(chunk):
            stack.append(Z)
            Z = M_times(Z)
        St = np.stack(stack)
        acc += spectral_norms(fg.apply_stack(St)).sum(axis=1)
        if acc2 is not None and A2_times is not None:
            acc2 += spectral_norms(fg.apply_stack(A2_times(St))).sum(axis=1)
        terms += chunk
        tail = tail_coef * norm(Z)
        if tail <= tail_rtol * max(float(acc.max()), 1e-300) or terms > max_periods:
            return acc, acc2, tail, terms
