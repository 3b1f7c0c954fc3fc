"""``kcf``: the Kalman consensus filter of Olfati-Saber (CDC 2009), on the sampled plant.

Filter (Olfati-Saber 2009, Algorithm 1, with each node using its own sample)
----------------------------------------------------------------------------
At each exchange ``k`` node ``i`` has the prior ``xbar_i`` and covariance
``P_i``, receives ``xbar_j + w_ij`` from its in-neighbours and its sample
``z_i = C_i x + d_i``:

    M_i    = (P_i^{-1} + C_i^T R_i^{-1} C_i)^{-1}
    xhat_i = xbar_i + M_i C_i^T R_i^{-1} (z_i - C_i xbar_i)
             + gamma_i M_i sum_{j in N_i} (xbar_j + w_ij - xbar_i),
    gamma_i = eps / (1 + ||M_i||_F)
    P_i   <- A_T M_i A_T^T + Q_T,    xbar_i <- A_T xhat_i,

with ``A_T = e^{AT}``, ``Q_T`` and ``R_i = Cov(d_i)`` as for ``kalman-sampled``
and ``P_i(0) = P_0`` (:func:`~._common.initial_covariance`). Between
exchanges the prior is predicted exactly, ``e^{A (t - kT)} xhat_i``. Nodes
without a sensor have ``M_i = P_i``.

Consensus gain rule: the paper leaves ``eps > 0`` free (small). Here
``eps`` is the value of a geometric grid (:data:`EPS_GRID`) that minimises
the spectral radius of the error dynamics with the gains of the last round
(the fastest noise-free convergence the filter can reach), so that the
filter is tuned as well as its structure allows. The radius is reported;
``>= 1`` means unstable.

Messages: per edge and round, the ``n`` floats of ``xbar_j``.

References
----------
R. Olfati-Saber, "Kalman-consensus filter: optimality, stability, and
performance", Proc. 48th IEEE CDC (2009) 7036-7042.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from . import imperfect
from ._common import (
    MethodRun,
    Problem,
    Realisation,
    Traffic,
    exchange_update,
    initial_covariance,
    march,
    per_period_rate,
    spectral_radius,
)
from .kalman_sampled import van_loan

__all__ = ["EPS_GRID", "KCFGains", "kcf_gains", "run"]

Array = NDArray[np.float64]

NAME = "kcf"

#: candidate consensus constants ``eps``
EPS_GRID = tuple(float(v) for v in np.geomspace(1e-3, 1e2, 31))


@dataclass(frozen=True)
class KCFGains:
    """Gains of every round: ``K[r]`` (p, n, m), ``M[r]`` (p, n, n), and the chosen ``eps``.

    Round ``r`` uses entry ``min(r, len - 1)``.
    """

    K: tuple[Array, ...]
    M: tuple[Array, ...]
    eps: float
    radius: float


def _round_gains(pb: Problem, P: Array, Rs: list[Array]) -> tuple[Array, Array]:
    sc = pb.scenario
    p, n = sc.p, sc.n
    mw = max((a.m for a in sc.agents), default=0)
    K = np.zeros((p, n, mw))
    M = np.zeros((p, n, n))
    for i, ag in enumerate(sc.agents):
        H = ag.C
        if ag.m == 0:
            M[i] = P[i]
            continue
        S = H @ P[i] @ H.T + Rs[i]
        M[i] = P[i] - P[i] @ H.T @ np.linalg.solve(S, H @ P[i])
        K[i, :, : ag.m] = M[i] @ H.T @ np.linalg.inv(Rs[i])
    return K, M


def error_matrix(pb: Problem, K: Array, M: Array, eps: float) -> Array:
    """Prior error map of one round with frozen gains."""
    sc = pb.scenario
    n, p = sc.n, sc.p
    Ad = sla.expm(sc.plant.A * pb.period)
    B = np.zeros((p * n, p * n))
    gam = eps / (1 + np.linalg.norm(M, axis=(1, 2)))
    for i, ag in enumerate(sc.agents):
        B[i * n:(i + 1) * n, i * n:(i + 1) * n] = np.eye(n) - K[i, :, : ag.m] @ ag.C
    for i, j in zip(pb.receivers, pb.senders, strict=True):
        B[i * n:(i + 1) * n, i * n:(i + 1) * n] -= gam[i] * M[i]
        B[i * n:(i + 1) * n, j * n:(j + 1) * n] += gam[i] * M[i]
    return np.kron(np.eye(p), Ad) @ B


def kcf_gains(pb: Problem) -> KCFGains:
    """The covariance recursion of every node (data independent) and the chosen ``eps``."""
    sc = pb.scenario
    Ad, Qd = van_loan(sc.plant.A, pb.covariances.process_intensity, pb.period)
    Qd = (Qd + Qd.T) / 2
    Rs = [pb.covariances.measurement[i] + 1e-12 * np.eye(a.m) for i, a in enumerate(sc.agents)]
    P = np.broadcast_to(initial_covariance(pb), (sc.p, sc.n, sc.n)).copy()
    Ks, Ms = [], []
    for _ in range(max(pb.rounds, 1)):
        K, M = _round_gains(pb, P, Rs)
        Ks.append(K)
        Ms.append(M)
        P = np.einsum("ab,pbc,dc->pad", Ad, M, Ad) + Qd
        if len(Ms) > 1 and np.allclose(Ms[-1], Ms[-2], rtol=1e-10, atol=0):
            break
    radii = [spectral_radius(error_matrix(pb, Ks[-1], Ms[-1], e)) for e in EPS_GRID]
    best = int(np.argmin(radii))
    return KCFGains(tuple(Ks), tuple(Ms), EPS_GRID[best], radii[best])


def _simulate(pb: Problem, gains: KCFGains, real: Realisation) -> Array:
    sc = pb.scenario
    Phi = sla.expm(sc.plant.A * pb.hold_step)
    recv = pb.receivers

    def exchange(xh: Array, g: int, r: int) -> Array:
        q = min(r, len(gains.M) - 1)
        K, M = gains.K[q], gains.M[q]
        gam = gains.eps / (1 + np.linalg.norm(M, axis=(1, 2)))
        local = [K[i, :, : ag.m] for i, ag in enumerate(sc.agents)]
        return exchange_update(pb, real, xh, g, r, local, gam[recv, None, None] * M[recv])

    xh0 = np.broadcast_to(pb.xhat0, (real.runs, *pb.xhat0.shape))
    if pb.schedule is not None:        # jitter or delay: each agent at its own instants

        def local(k: int) -> list[Array]:
            K = gains.K[min(k, len(gains.M) - 1)]
            return [K[i, :, : ag.m] for i, ag in enumerate(sc.agents)]

        def edge(k: int) -> Array:
            M = gains.M[min(k, len(gains.M) - 1)]
            gam = gains.eps / (1 + np.linalg.norm(M, axis=(1, 2)))
            return gam[recv, None, None] * M[recv]

        return imperfect.consensus(pb, real, xh0, local, edge)
    return march(pb, real, xh0, lambda xh, g: xh @ Phi.T, exchange)


def run(pb: Problem) -> MethodRun:
    """Run the filter on the problem's noisy runs and its noise-free run."""
    gains = kcf_gains(pb)
    stable = gains.radius < 1
    return MethodRun(
        NAME, _simulate(pb, gains, pb.noisy), _simulate(pb, gains, pb.nominal),
        Traffic.periodic([pb.scenario.n] * pb.receivers.size, pb.period), bool(stable),
        None if stable else f"error dynamics with the last round's gains has spectral radius"
        f" {gains.radius:.4g} >= 1 for every eps", {"eps": gains.eps, "radius": gains.radius},
        per_period_rate(gains.radius, pb.period))
