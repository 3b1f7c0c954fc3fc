"""Direct certificate from the exact hybrid transition matrices (no Lyapunov function).

Notation: ``E_s = expm(A_eps s)`` (computed agent by agent), the post-jump
monodromy ``M = J_eps E_T``, and ``t = kT + s`` with ``s in [0, T]`` the time
since the ``k``-th jump (``s = T`` is the value just before the next jump). The
noise-free error is ``eps(t) = E_s M^k eps(0)``; the disturbances add

    d:  int_0^s E_{s-σ} R d dσ  +  sum_{k'} E_s M^{k'} J E_{T-σ} R d  (earlier periods)
    w:  sum_{k'} E_s M^{k'} S w_{k-k'}                                  (earlier jumps)

Constants (rate ``r`` chosen as in :func:`multihop.certificate.certify`):

* ``kappa = sup_t |Phi(t, 0)| e^{r t} = sup_{k, s} |E_s M^k| e^{r (kT + s)}``;
* ``gamma_D = sup_s sum_k |E_s M^k S|``;
* ``gamma_C = sup_s [ int_0^T |E_u R| du + sum_k int_0^T |E_s M^k J E_u R| du ]``.

Since ``|int K(τ) d(τ) dτ| <= int |K(τ)| dτ sup|d|`` these are upper bounds on
the induced L∞→L∞ gains (Euclidean norms of the stacked ``d`` and ``w``).

Rigour
------
*Infinite horizon.* Let ``K0`` be the first ``k >= 1`` with
``q = |M^{K0}| e^{r K0 T} <= 1/2``. For ``k = m K0 + j``,
``|E_s M^k| e^{r(kT+s)} <= |E_s M^j| e^{r(jT+s)} q^m``, so the sup over all
``k`` is attained for ``k < K0``: the ``kappa`` search is exact, not truncated.
For the sums, ``sum_{i>=0} |M^i| <= C_M := sum_{j<K0} |M^j| / (1 - |M^{K0}|)``,
so the tail after ``N`` terms is at most ``theta2 C_M |M^{N} X|`` (``X = S``, or
``T theta2 |R| |M^N J|`` for ``d``); summation stops when that tail is below
``tail_rtol`` of the sum, and the tail bound is *added*.

*Between grid points.* For ``s in [s_j, s_j + h]``,
``|E_s Y| <= e^{mu+ h} |E_{s_j} Y|`` with ``mu+ = max(0, mu(A_eps))`` (logarithmic
norm), and ``e^{r s} <= e^{r s_j} e^{r h}``. Inside the integrals over ``u``
the exponential sits between two matrices, so the cell
``[u_i, u_i + h]`` is bounded by a Taylor expansion with a convex first-order
part: ``K(u_i + δ) = K_i + δ K'_i + ρ(δ)``, ``K'_i = X E_{u_i} A R``,
``|ρ(δ)| <= δ²/2 |X E_{u_i}| e^{mu+ h} |A² R|``. The norm of the affine part is
convex in ``δ``, so the trapezoid rule over-estimates its integral:
``int_cell |K| <= h/2 (|K_i| + |K_i + h K'_i|) + h³/6 |X E_{u_i}| e^{mu+ h} |A² R|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errordyn import ErrorDynamics

__all__ = ["DirectConstants", "direct_constants"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DirectConstants:
    """Constants of the direct certificate and where they were attained."""

    kappa: float
    gamma_c: float
    gamma_d: float
    K0: int
    periods_d: int
    periods_w: int
    theta2: float
    t_kappa: float
    grid: int


def _norms(stack: Array) -> Array:
    """Spectral norms of a stack of matrices (..., a, b), rounded up.

    Through the smaller Gram matrix (``sqrt(lambda_max(X^T X))``, accurate to a
    few ulps for the largest singular value), inflated by ``1 + 1e-10`` so that
    rounding never makes a bound smaller.
    """
    a, b = stack.shape[-2:]
    if a == 0 or b == 0:
        return np.zeros(stack.shape[:-2])
    G = np.swapaxes(stack, -1, -2) @ stack if b <= a else stack @ np.swapaxes(stack, -1, -2)
    lam = np.linalg.eigvalsh(G)[..., -1]
    return np.sqrt(np.maximum(lam, 0.0)) * (1 + 1e-10)


class _BlockFlow:
    """``E_s = expm(A_eps s)`` kept as ``p`` blocks of ``n x n`` (agent-major order).

    The flow never couples agents, so ``E_s Y`` costs ``p n^2`` per column of
    ``Y`` instead of ``(n p)^2``.
    """

    def __init__(self, ed: ErrorDynamics, times: Array) -> None:
        p = len(ed.design.decomposition.agents)
        self.perm = np.concatenate([ed.agent_indices(i) for i in range(p)])
        n = ed.size // p
        self.p, self.n = p, n
        A = np.asarray(ed.A_eps)[np.ix_(self.perm, self.perm)]
        blocks = np.stack([A[i * n:(i + 1) * n, i * n:(i + 1) * n] for i in range(p)])
        import scipy.linalg as sla

        self.E = np.stack([np.stack([sla.expm(b * t) for b in blocks]) for t in times])

    def apply(self, k: int | slice, Y: Array) -> Array:
        """``E_{s_k} Y`` for ``Y`` (..., ne, m) in agent-major order -> (K?, ..., ne, m)."""
        E = self.E[k]
        Yb = Y.reshape(*Y.shape[:-2], self.p, self.n, Y.shape[-1])
        if E.ndim == 3:
            out = np.einsum("pab,...pbm->...pam", E, Yb)
        else:
            out = np.einsum("kpab,...pbm->k...pam", E, Yb)
        return out.reshape(*out.shape[:-3], self.p * self.n, Y.shape[-1])

    def dense(self, k: int) -> Array:
        """``E_{s_k}`` as a dense matrix in agent-major order."""
        import scipy.linalg as sla

        return sla.block_diag(*self.E[k])


def direct_constants(
    ed: ErrorDynamics, rate: float, *, grid: int | None = None, tail_rtol: float = 1e-4,
    max_periods: int = 200_000,
) -> DirectConstants:
    """Compute ``kappa``, ``gamma_C``, ``gamma_D`` from the transition matrices.

    Parameters
    ----------
    ed : ErrorDynamics
    rate : float
        Certified rate ``r``; must satisfy ``rho(M) < exp(-r T)``.
    grid : int, optional
        Grid cells per period for ``s`` (``2 grid`` cells for ``u``). Default
        32, reduced to 16 or 8 for large networks (the bounds stay rigorous,
        only the inflation between points grows).
    tail_rtol : float
        Stop a sum when the tail bound is below this fraction of it.
    max_periods : int
        Give up (``ValueError``) if ``|M^k| e^{r k T}`` does not drop below 1/2.
    """
    T = ed.design.period
    ne = ed.size
    nd = ed.R.shape[1]
    if grid is None:
        grid = 32 if ne * nd <= 2_000 else 16 if ne * nd <= 20_000 else 8
    h = T / grid
    s = np.linspace(0.0, T, grid + 1)
    F = _BlockFlow(ed, s)
    perm = F.perm
    Aeps = np.asarray(ed.A_eps)[np.ix_(perm, perm)]
    J = np.asarray(ed.J_eps)[np.ix_(perm, perm)]
    R = np.asarray(ed.R)[perm]
    S = np.asarray(ed.S)[perm]
    mu_plus = max(0.0, float(np.linalg.eigvalsh((Aeps + Aeps.T) / 2)[-1])) if ne else 0.0
    infl = math.exp(mu_plus * h)
    theta2 = float(_norms(F.E).max()) * infl  # |E_s| = max over agents' blocks
    M = J @ F.dense(grid)

    # --- kappa: exact sup over k < K0 (see module notes) ---
    X = np.eye(ne)
    kappa, t_kappa, Msum = 0.0, 0.0, 0.0
    k = 0
    while True:
        vals = _norms(F.apply(slice(None), X)) * np.exp(rate * (k * T + s))
        jmax = int(np.argmax(vals))
        if vals[jmax] > kappa:
            kappa, t_kappa = float(vals[jmax]), float(k * T + s[jmax])
        nX = float(_norms(X))
        if k >= 1 and nX * math.exp(rate * k * T) <= 0.5:
            K0, MK0 = k, nX
            break
        Msum += nX
        X = M @ X
        k += 1
        if k > max_periods:
            raise ValueError(
                f"|M^k| e^(rate k T) did not fall below 1/2 within {max_periods} periods: the"
                f" rate {rate:g} is not certifiable for these gains")
    kappa *= math.exp((mu_plus + rate) * h)
    C_M = Msum / (1.0 - MK0)

    # --- gamma_D: sup_s sum_k |E_s M^k S| ---
    gamma_d, periods_w = 0.0, 0
    if S.size:
        acc = np.zeros(grid + 1)
        Z = S.copy()
        while True:
            acc += _norms(F.apply(slice(None), Z))
            periods_w += 1
            Z = M @ Z
            tail = theta2 * C_M * float(_norms(Z))
            if tail <= tail_rtol * acc.max() or periods_w > max_periods:
                break
        gamma_d = infl * float(acc.max()) + tail

    # --- gamma_C: cells of length hu = h / 2 in u, trapezoid + remainder ---
    gamma_c, periods_d = 0.0, 0
    if R.size:
        nu = 2 * grid
        hu = T / nu
        Fu = _BlockFlow(ed, np.linspace(0.0, T, nu + 1)[:-1])
        infl_u = math.exp(mu_plus * hu)
        AR = Aeps @ R
        A2R = float(_norms(Aeps @ AR))
        ER = Fu.apply(slice(None), R)  # K(u_i) for X = I: (nu, ne, nd)
        I0 = hu * infl_u * float(_norms(ER).sum())  # >= int_0^s |E_u R| du
        Z = J @ ER  # M^k J E_{u_i} R
        Zp = J @ Fu.apply(slice(None), AR)  # its derivative in u: M^k J E_{u_i} A R
        Y = J.copy()  # M^k J
        acc = np.zeros(grid + 1)
        rem = 0.0
        normR = float(_norms(R))
        while True:
            # convexity of |K_i + δ K'_i| in δ: trapezoid over-estimates its integral
            left = _norms(F.apply(slice(None), Z))  # (grid+1, nu)
            right = _norms(F.apply(slice(None), Z + hu * Zp))
            acc += (hu / 2) * (left + right).sum(axis=1)
            # Taylor remainder |K''| <= |E_s M^k J E_{u_i}| e^{mu+ hu} |A^2 R|, over nu cells
            rem += nu * hu**3 / 6 * theta2 * theta2 * infl_u * A2R * float(_norms(Y))
            periods_d += 1
            Z = M @ Z
            Zp = M @ Zp
            Y = M @ Y
            tail = theta2 * C_M * T * theta2 * normR * float(_norms(Y))
            if tail <= tail_rtol * max(acc.max(), 1e-300) or periods_d > max_periods:
                break
        gamma_c = I0 + infl * float(acc.max()) + rem + tail
    return DirectConstants(kappa, gamma_c, gamma_d, K0, periods_d, periods_w, theta2, t_kappa,
                           grid)
