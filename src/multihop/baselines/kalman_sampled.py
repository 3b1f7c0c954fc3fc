"""``kalman-sampled``: a fusion centre receiving every ``y_i(kT)`` (communication-matched).

Filter
------
At each exchange instant ``t_k`` every agent with a sensor sends its sample
``y_i(t_k) = C_i x(t_k) + d_i`` (``m_i`` floats) to a fusion centre, which
runs the steady-state discrete-time Kalman filter of the sampled plant

    x_{k+1} = A_T x_k + v_k,    A_T = e^{AT},    Cov(v_k) = Q_T = int_0^T e^{As} Q e^{A^T s} ds,
    z_k = C x_k + d_k,          Cov(d_k) = R_T = blockdiag_i Cov(d_i),

``Q = Cov(d_0) h`` as for ``kalman``; ``Q_T`` by Van Loan's exponential of
``[[-A, Q], [0, A^T]] T``. Prior covariance ``P`` from the discrete Riccati
equation, gain ``K = P C^T (C P C^T + R_T)^{-1}``, update
``xhat+ = xbar + K (z - C xbar)``; between samples the estimate is predicted
exactly, ``xbar(t) = e^{A (t - t_k)} xhat+``. As for ``kalman``, the filter starts
from ``P_0`` (:func:`~._common.initial_covariance`) with the time-varying
gains of the Riccati recursion until they reach the steady-state gain.
The estimate lives at the centre (every agent is credited with it); the
messages counted are the uplink samples (the centre is assumed one hop from
every sensor; communication noise, defined on ``n``-vectors, is not applied
to them).

References
----------
R. E. Kalman, "A new approach to linear filtering and prediction problems",
J. Basic Eng. 82 (1960) 35-45.
C. F. Van Loan, "Computing integrals involving the matrix exponential",
IEEE Trans. Autom. Control 23 (1978) 395-404.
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
    initial_covariance,
    march,
    per_period_rate,
    spectral_radius,
)

__all__ = ["SampledKalman", "riccati_gains", "run", "sampled_kalman", "van_loan"]

Array = NDArray[np.float64]

NAME = "kalman-sampled"


def van_loan(A: Array, Q: Array, T: float) -> tuple[Array, Array]:
    """``(e^{AT}, int_0^T e^{As} Q e^{A^T s} ds)`` by Van Loan's method.

    Examples
    --------
    >>> Ad, Qd = van_loan(np.array([[-1.0]]), np.array([[2.0]]), 10.0)
    >>> round(float(Qd[0, 0]), 6)                # 2 (1 - e^{-20}) / 2
    1.0
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, Q, A.T
    E = sla.expm(M * T)
    Ad = E[n:, n:].T
    return Ad, Ad @ E[:n, n:]


@dataclass(frozen=True)
class SampledKalman:
    """Steady-state sampled Kalman filter.

    Attributes
    ----------
    Ad, Qd, Rd : ndarray
        ``e^{AT}``, ``Q_T``, ``R_T``.
    C : ndarray, shape (m, n)
    sensing : tuple of int
    P : ndarray, shape (n, n)
        Steady prior covariance.
    K : ndarray, shape (n, m)
    radius : float
        Spectral radius of ``(I - K C) A_T`` (< 1: stable).
    """

    Ad: Array
    Qd: Array
    Rd: Array
    C: Array
    sensing: tuple[int, ...]
    P: Array
    K: Array
    radius: float


def sampled_kalman(pb: Problem) -> SampledKalman:
    """The filter of ``pb`` (covariances from its disturbance model)."""
    sc = pb.scenario
    n = sc.n
    sensing = tuple(i for i, a in enumerate(sc.agents) if a.m > 0)
    C = np.vstack([sc.agents[i].C for i in sensing]) if sensing else np.zeros((0, n))
    Ad, Qd = van_loan(sc.plant.A, pb.covariances.process_intensity, pb.period)
    Qd = (Qd + Qd.T) / 2 + 1e-12 * np.eye(n)
    Rd = pb.covariances.stacked_measurement(sensing)
    P = sla.solve_discrete_are(Ad.T, C.T, Qd, Rd)
    K = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rd)
    return SampledKalman(Ad, Qd, Rd, C, sensing, P, K,
                         spectral_radius((np.eye(n) - K @ C) @ Ad))


def riccati_gains(f: SampledKalman, P0: Array, rounds: int) -> list[Array]:
    """Gains of the Riccati recursion from the prior ``P0``, until the steady-state gain.

    The last entry is ``f.K``; round ``r`` uses entry ``min(r, len - 1)``.
    """
    P, out = P0, []
    C, Ad, n = f.C, f.Ad, f.C.shape[1]
    for _ in range(rounds):
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + f.Rd)
        if np.linalg.norm(K - f.K) <= 1e-6 * max(float(np.linalg.norm(f.K)), 1e-300):
            break
        out.append(K)
        P = Ad @ ((np.eye(n) - K @ C) @ P) @ Ad.T + f.Qd
    out.append(f.K)
    return out


def _simulate(pb: Problem, f: SampledKalman, real: Realisation) -> Array:
    Phi = sla.expm(pb.scenario.plant.A * pb.hold_step)

    gains = riccati_gains(f, initial_covariance(pb), pb.rounds)

    def exchange(xh: Array, g: int, r: int) -> Array:
        z = np.concatenate([pb.measure(real, g, i) for i in f.sensing], axis=-1)
        K = gains[min(r, len(gains) - 1)]
        return xh + ((z - xh[:, 0] @ f.C.T) @ K.T)[:, None]

    xh0 = np.broadcast_to(pb.xhat0.mean(axis=0), (real.runs, 1, pb.scenario.n))
    if pb.schedule is not None:        # each sensor samples at its own (jittered) instants
        return imperfect.centre(pb, real, xh0, f.sensing, gains)
    return march(pb, real, xh0, lambda xh, g: xh @ Phi.T, exchange)


def run(pb: Problem) -> MethodRun:
    """Run the fusion centre on the problem's noisy runs and its noise-free run."""
    f = sampled_kalman(pb)
    stable = f.radius < 1
    sc = pb.scenario
    return MethodRun(
        NAME, _simulate(pb, f, pb.noisy), _simulate(pb, f, pb.nominal),
        Traffic.periodic([sc.agents[i].m for i in f.sensing], pb.period), bool(stable),
        None if stable else f"(I - K C) e^(AT) has spectral radius {f.radius:.4g} >= 1: the"
        " sampled plant is not detectable from the samples (pathological sampling?)",
        {"radius": f.radius, "trace_P": float(np.trace(f.P))},
        per_period_rate(f.radius, pb.period))
