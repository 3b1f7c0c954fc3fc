"""``kalman``: the centralised Kalman–Bucy filter with every sensor (the lower bound).

Filter
------
A fusion centre sees every output continuously, ``y = C x + d`` with
``C = col_i C_i`` over the agents with a sensor, and runs

    dxhat/dt = A xhat + K (y - C xhat),    K = P C^T R^{-1},

with ``P`` the stabilising solution of the filter Riccati equation
``A P + P A^T + Q - P C^T R^{-1} C P = 0`` (steady-state gain, as
:func:`control.lqe`). Tuning: ``Q = Cov(d_0) h`` and
``R = blockdiag_i Cov(d_i) h``, the intensities of white noise with the
low-frequency spectrum of the held disturbances
(:class:`~._common.NoiseCovariances`).

Initial transient: the filter starts from ``P(0) = P_0`` (:func:`~._common.initial_covariance`)
and follows the Riccati differential equation, one step of the exact
Möbius map ``P <- (Θ21 + Θ22 P)(Θ11 + Θ12 P)^{-1}``, ``Θ = expm([[-A^T, C^T R^{-1} C],
[Q, A]] h)``, per hold step, with the gain ``K = P C^T R^{-1}`` of the step's
start held on the step (refreshed whenever it has moved by :data:`GAIN_RTOL`
relative to the steady-state gain), until the gain is within
:data:`GAIN_RTOL` of the steady-state one; from then on the steady-state
filter runs. Without this
transient a filter tuned to small process noise would spend the run
forgetting its initial error, and would not be the lower bound it is.

Simulation: on every hold step the disturbances are constant, so plant and
filter are advanced exactly by the augmented exponential of
``(x, xhat, d_0, d)`` (Van Loan; :class:`~._common.HeldSystem`).
Communication: continuous, so no finite rate (``None``).

References
----------
R. E. Kalman, R. S. Bucy, "New results in linear filtering and prediction
theory", J. Basic Eng. 83 (1961) 95-108.
C. F. Van Loan, "Computing integrals involving the matrix exponential",
IEEE Trans. Autom. Control 23 (1978) 395-404.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ._common import (
    HeldSystem,
    MethodRun,
    Problem,
    Realisation,
    Traffic,
    abscissa,
    initial_covariance,
    march,
)

__all__ = ["KalmanBucy", "kalman_bucy", "run"]

Array = NDArray[np.float64]

NAME = "kalman"

#: the held gain is refreshed when the Riccati gain has moved by this much (relative to the
#: steady-state gain), and the steady-state filter takes over within it
GAIN_RTOL = 1e-4


@dataclass(frozen=True)
class KalmanBucy:
    """Steady-state Kalman–Bucy filter of a problem.

    Attributes
    ----------
    C : ndarray, shape (m, n)
        Stacked outputs of the sensing agents.
    sensing : tuple of int
        The agents whose outputs are stacked, in order.
    Q, R : ndarray
        Process and measurement intensities.
    P : ndarray, shape (n, n)
        Steady-state error covariance.
    K : ndarray, shape (n, m)
        ``P C^T R^{-1}``.
    abscissa : float
        Spectral abscissa of ``A - K C`` (< 0: stable).
    """

    C: Array
    sensing: tuple[int, ...]
    Q: Array
    R: Array
    P: Array
    K: Array
    abscissa: float


def kalman_bucy(pb: Problem) -> KalmanBucy:
    """The steady-state filter of ``pb`` (covariances from its disturbance model).

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.baselines._common import build_problem
    >>> from multihop.simulation import Overrides
    >>> pb = build_problem(example_scenario("paper"), 1,
    ...                    Overrides(duration=0.2, process=0.02, measurement=0.02))
    >>> kb = kalman_bucy(pb)
    >>> kb.K.shape, bool(kb.abscissa < 0)
    ((4, 4), True)
    """
    sc = pb.scenario
    sensing = tuple(i for i, a in enumerate(sc.agents) if a.m > 0)
    n = sc.n
    C = np.vstack([sc.agents[i].C for i in sensing]) if sensing else np.zeros((0, n))
    Q = pb.covariances.process_intensity + 1e-12 * np.eye(n)
    R = pb.covariances.measurement_intensity(sensing)
    A = sc.plant.A
    P = sla.solve_continuous_are(A.T, C.T, Q, R)
    K = np.linalg.solve(R, C @ P).T
    return KalmanBucy(C, sensing, Q, R, P, K, abscissa(A - K @ C))


def _held(A: Array, K: Array, C: Array) -> HeldSystem:
    return HeldSystem(A, (K @ C)[None], (A - K @ C)[None], K[None])


def _simulate(pb: Problem, kb: KalmanBucy, real: Realisation) -> Array:
    sc = pb.scenario
    n, m = sc.n, kb.C.shape[0]
    A, C = sc.plant.A, kb.C
    steady = _held(A, kb.K, C)
    offs = np.cumsum([0] + [sc.agents[i].m for i in kb.sensing])
    h = pb.hold_step
    Rinv_C = np.linalg.solve(kb.R, C)
    H = np.block([[-A.T, C.T @ Rinv_C], [kb.Q, A]])
    Th = sla.expm(H * h)
    scale = max(float(np.linalg.norm(kb.K)), 1e-300)
    state: dict[str, Any] = {"P": initial_covariance(pb), "done": False, "sys": steady,
                             "K": np.full_like(kb.K, np.inf)}

    def flow(xh: Array, g: int) -> Array:
        d = np.zeros((real.runs, 1, m))
        for k, i in enumerate(kb.sensing):
            d[:, 0, offs[k]:offs[k + 1]] = real.dm[:, g, i, : sc.agents[i].m]
        if not state["done"]:
            P = state["P"]
            K = (Rinv_C @ P).T
            if np.linalg.norm(K - kb.K) <= GAIN_RTOL * scale:
                state["done"], state["sys"] = True, steady
            elif np.linalg.norm(K - state["K"]) > GAIN_RTOL * scale:
                state["sys"], state["K"] = _held(A, K, C), K
            state["P"] = np.linalg.solve((Th[:n, :n] + Th[:n, n:] @ P).T,
                                         (Th[n:, :n] + Th[n:, n:] @ P).T).T
        return state["sys"].step(xh, real.x[:, g], real.d0[:, g], d, h)[0]

    xh0 = np.broadcast_to(pb.xhat0.mean(axis=0), (real.runs, 1, n))
    return march(pb, real, xh0, flow, lambda xh, g, r: xh)


def run(pb: Problem) -> MethodRun:
    """Run the filter on the problem's noisy runs and its noise-free run."""
    kb = kalman_bucy(pb)
    stable = kb.abscissa < 0
    return MethodRun(
        NAME, _simulate(pb, kb, pb.noisy), _simulate(pb, kb, pb.nominal), Traffic.continuous(),
        bool(stable), None if stable else "A - K C is not Hurwitz (the plant is not detectable"
        " from all the sensors together)",
        {"abscissa": kb.abscissa, "trace_P": float(np.trace(kb.P))},
        -kb.abscissa if kb.abscissa < 0 else None)
