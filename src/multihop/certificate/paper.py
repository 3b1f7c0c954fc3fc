"""The paper's own recipe (Proposition 1 / Theorem 1), kept for reference.

``V(eps, tau) = sqrt(eps^T expm(A_eps^T (T-tau)) P expm(A_eps (T-tau)) eps)``
with ``(Phi/eta')^T P (Phi/eta') - P = -I``, ``Phi = expm(A_eps T) J_eps``;
``c1 = sqrt(lambda_min(P)) theta1``, ``c2 = sqrt(lambda_max(P)) theta2`` with
``theta2 = max_s |expm(A_eps s)|``, ``theta1 = 1 / max_s |expm(-A_eps s)|``;
``M = lambda_max theta2 / (sqrt(lambda_min) theta1)``, ``c_C = M |R|``,
``c_D = M |S|``; ``kappa = c2 / (c1 eta')``,
``gamma_C = T c_C / (c1 (1 - eta'))``, ``gamma_D = c_D / (c1 (1 - eta'))``.
The maxima over ``s`` use a grid with the rigorous inflation of
:mod:`multihop.blockflow`. Very conservative (10^2-10^7 times the worst case).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .result import PaperDetails

__all__ = ["flow_extremes", "lyapunov_matrix", "paper_constants"]

Array = NDArray[np.float64]


def flow_extremes(ed: ErrorDynamics, grid: int) -> tuple[float, float]:
    """``theta1, theta2``: rigorous bounds of ``min``/``max`` of ``|expm(±A_eps s)|`` on [0, T]."""
    T = ed.design.period
    s = np.linspace(0.0, T, grid + 1)
    h = T / grid
    E = spectral_norms(ed.agent_flows(s))
    Ei = spectral_norms(ed.agent_flows(-s))
    th2 = float(E.max()) * float(sup_flow_norm(ed.agent_flow, h).max(initial=1.0))
    inv = float(Ei.max()) * float(sup_flow_norm(-np.asarray(ed.agent_flow), h).max(initial=1.0))
    return 1.0 / inv, th2


def lyapunov_matrix(Phi: Array, eta: float, D: Array) -> Array:
    """``P = D Pt D`` with ``(Phit/eta)^T Pt (Phit/eta) - Pt = -I``, ``Phit = D Phi D^-1``."""
    Phit = (D[:, None] * Phi) / D[None, :]
    Pt = sla.solve_discrete_lyapunov((Phit / eta).T, np.eye(Phi.shape[0]))
    P = D[:, None] * ((Pt + Pt.T) / 2) * D[None, :]
    return (P + P.T) / 2


def paper_constants(ed: ErrorDynamics, eta_used: float, grid: int = 64,
                    ) -> tuple[float, float, float, PaperDetails]:
    """Constants of the paper's recipe at ``eta' = eta_used``."""
    T = ed.design.period
    P = lyapunov_matrix(ed.monodromy(), eta_used, np.ones(ed.size))
    lam = np.linalg.eigvalsh(P)
    lam_m, lam_M = float(lam[0]), float(lam[-1])
    if not lam_m > 0 or not math.isfinite(lam_M):
        raise CertificateError(
            "the Lyapunov matrix P is not positive definite in double precision"
            f" (lambda_min = {lam_m:.3g}); the paper's recipe breaks down on this network:"
            " use method='direct' or 'cascade'")
    th1, th2 = flow_extremes(ed, grid)
    c1, c2 = math.sqrt(lam_m) * th1, math.sqrt(lam_M) * th2
    M = lam_M * th2 / (math.sqrt(lam_m) * th1)
    nR = float(spectral_norms(ed.R)) if ed.R.size else 0.0
    nS = float(spectral_norms(ed.S)) if ed.S.size else 0.0
    cC, cD = M * nR, M * nS
    kappa = c2 / (c1 * eta_used)
    return (kappa, T * cC / (c1 * (1 - eta_used)), cD / (c1 * (1 - eta_used)),
            PaperDetails(P, c1, c2, M, cC, cD, th1, th2, grid))
