"""Lyapunov rung: a well-conditioned quadratic ``V`` with tight, verified bounds.

``V(eps, tau) = |P^{1/2} E_{T - tau} eps|`` (``tau``: time since the last
jump, ``E_s = expm(A_eps s)``). Along the flow ``d/dt (E_{T-tau} eps) =
E_{T-tau} R d``, so ``dV/dt <= c_C |d|`` with ``c_C = max_s |P^{1/2} E_s R|``;
at a jump ``V+ <= eta V- + c_D |w|`` with ``c_D = |P^{1/2} E_T S|``, provided
``Phi^T P Phi <= eta^2 P`` (``Phi = E_T J_eps``). With
``c1 |eps| <= V <= c2 |eps|`` (``c2 = max_s |P^{1/2} E_s|``,
``1/c1 = max_s |E_{-s} P^{-1/2}|``): ``kappa = c2 / (c1 eta)``,
``gamma_C = T c_C / (c1 (1 - eta))``, ``gamma_D = c_D / (c1 (1 - eta))``.

Rigour
------
* ``P`` solves a Lyapunov equation in per-hop scaled coordinates (the scale
  minimising ``cond(P)``); the inequality the argument needs is then
  **verified**: ``eta_P = |P^{1/2} Phi P^{-1/2}|`` is computed (rounded up)
  and must not exceed ``eta_used``, otherwise the rung fails.
* Maxima over ``s`` on a grid: ``|P^{1/2} E_{s_j + δ}| <= |P^{1/2} E_{s_j}| phi(h)``
  and ``|E_{-s_j - δ} P^{-1/2}| <= phi_-(h) |E_{-s_j} P^{-1/2}|``.
* ``c_C``: ``E_δ`` sits between ``P^{1/2} E_{s_j}`` and ``R``, so
  ``P^{1/2} E_{s_j} E_δ R = K + δ K' + ρ`` with ``K = P^{1/2} E_{s_j} R``,
  ``K' = P^{1/2} E_{s_j} A R``, ``|ρ| <= δ²/2 |P^{1/2} E_{s_j}| phi(h) |A² R|``;
  the affine part's norm is convex in ``δ`` so its max is at an end point.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .paper import flow_extremes, lyapunov_matrix
from .result import LyapunovDetails

__all__ = ["lyapunov_constants"]

Array = NDArray[np.float64]


def _best_P(ed: ErrorDynamics, Phi: Array, eta: float) -> tuple[Array, float]:
    hop = np.empty(ed.size)
    for _, r, a, b in ed.blocks:
        hop[a:b] = r
    best: tuple[float, Array] | None = None
    for c in (1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0):
        try:
            P = lyapunov_matrix(Phi, eta, c ** (-hop))
            if not np.all(np.isfinite(P)):
                continue
            lam = np.linalg.eigvalsh(P)
        except (np.linalg.LinAlgError, ValueError):
            continue
        if lam[0] > 0 and np.all(np.isfinite(lam)):
            cond = float(lam[-1] / lam[0])
            if best is None or cond < best[0]:
                best = (cond, P)
    if best is None:
        raise CertificateError("no positive definite Lyapunov matrix found in double"
                               " precision; use method='direct' or 'cascade'")
    return best[1], best[0]


def lyapunov_constants(ed: ErrorDynamics, eta_used: float, grid: int = 64,
                       ) -> tuple[float, float, float, LyapunovDetails]:
    """Constants of the Lyapunov rung at ``eta_used`` (the LMI verified first)."""
    T = ed.design.period
    Phi = ed.monodromy()
    P, _ = _best_P(ed, Phi, eta_used)
    w, V = np.linalg.eigh(P)
    Ph = (V * np.sqrt(w)) @ V.T
    Pmh = (V / np.sqrt(w)) @ V.T
    eta_P = float(spectral_norms(Ph @ Phi @ Pmh))
    # the factorisation itself: |P^{1/2} P^{-1/2} - I| measures its rounding
    fact_err = float(spectral_norms(Ph @ Pmh - np.eye(ed.size)))
    eta_P *= (1 + 4 * fact_err) * (1 + 1e-10)
    if not eta_P <= eta_used:
        raise CertificateError(
            f"the Lyapunov inequality Phi^T P Phi <= eta^2 P does not hold for the P found"
            f" (|P^(1/2) Phi P^(-1/2)| = {eta_P:.6g} > eta = {eta_used:.6g}); use"
            " method='direct' or 'cascade'")
    eta = eta_used
    h = T / grid
    s = np.linspace(0.0, T, grid + 1)
    E = [ed.dense_blocks(x) for x in ed.agent_flows(s)]
    Ei = [ed.dense_blocks(x) for x in ed.agent_flows(-s)]
    phi = float(sup_flow_norm(ed.agent_flow, h).max(initial=1.0))
    phim = float(sup_flow_norm(-np.asarray(ed.agent_flow), h).max(initial=1.0))
    PhE = [Ph @ X for X in E]
    c2 = float(spectral_norms(np.stack(PhE)).max()) * phi
    c1 = 1.0 / (float(spectral_norms(np.stack([X @ Pmh for X in Ei])).max()) * phim)
    cC = 0.0
    R = np.asarray(ed.R)
    if R.size:
        A = np.asarray(ed.A_eps)
        AR = A @ R
        A2R = float(spectral_norms(A @ AR))
        K = np.stack([X @ R for X in PhE])
        Kp = np.stack([X @ AR for X in PhE])
        ends = np.maximum(spectral_norms(K), spectral_norms(K + h * Kp))
        remainder = h**2 / 2 * spectral_norms(np.stack(PhE)) * phi * A2R
        cC = float((ends + remainder).max())
    S = np.asarray(ed.S)
    cD = float(spectral_norms(PhE[-1] @ S)) if S.size else 0.0
    th1, th2 = flow_extremes(ed, grid)
    kappa = c2 / (c1 * eta)
    return (kappa, T * cC / (c1 * (1 - eta)), cD / (c1 * (1 - eta)),
            LyapunovDetails(P, c1, c2, cC, cD, th1, th2, eta_P, grid))
