"""Exact periodic stationary covariance of the observer's error under random noise.

The error ``e_i = x - xhat_i`` of the observer *as stored* (its gains, not a
truncation of them) obeys, between exchanges (paper eq. 7),

    de_i/dt = F_i e_i + d_0 - B_i d_i,    F_i = A - W_{i,0} L_i C_i,  B_i = W_{i,0} L_i,

and at an exchange (eq. 8, :meth:`multihop.simulation.ObserverMatrices.jump`)

    e_i+ = e_i - sum_{j in N_i} G_ij (e_i - e_j + w_ij),
    G_ij = sum_r W_{i,r} N_{i,j,r} W_{j,r-1}^T.

With ``e = col_i e_i`` (agent-major, ``p n`` entries), the flow matrix
``F = blockdiag_i F_i`` never couples agents, the jump ``e+ = J e - G w`` does.
The noise is zero-mean and white in time; only its covariance matters.

Held noise (the simulator's)
----------------------------
``d_0`` and ``d_i`` are constant on each hold step ``[g h, (g + 1) h)`` and
drawn independently at every step (:mod:`multihop.simulation.disturbances`),
with covariances ``S_0`` and ``S_i``; ``w_ij`` is drawn once per message with
covariance ``S_ij``. The exchanges fall on the hold grid (``T = N h``). Over
one hold step, from the augmented generator ``[[F_i, I], [0, 0]]``,

    e_i((g+1) h) = Phi_i e_i(g h) + Gamma_i (d_0 - B_i d_i),
    Phi_i = expm(F_i h),  Gamma_i = int_0^h expm(F_i s) ds,

so the step adds ``Q[i, k] = Gamma_i S_0 Gamma_k^T + [i = k] Gamma_i B_i S_i B_i^T Gamma_i^T``
to the covariance: the process noise is common to all agents and correlates
them, the measurement noise does not.

White noise
-----------
``d_0`` and ``d_i`` white with intensities ``Q_0`` and ``R_i``: over the period
the noise adds ``Q[i, k] = int_0^T expm(F_i s) (Q_0 + [i = k] B_i R_i B_i^T)
expm(F_k s)^T ds``, from Van Loan's block exponential
``expm([[-F_i, Q], [0, F_k^T]] T) = [[., M], [0, .]]``, ``Q[i, k] = expm(F_i T) M``,
one small ``2n`` exponential per pair of agents.

Periodic stationary solution
----------------------------
Just before an exchange, ``P- = M P- M^T + Q_T`` with the monodromy
``M = expm(F T) J`` and ``Q_T = expm(F T) Q_w expm(F T)^T + Q_period``, ``Q_w =
blockdiag_i sum_j G_ij S_ij G_ij^T``; solved by
:func:`scipy.linalg.solve_discrete_lyapunov` (unique as the spectral radius of
``M`` is below one). Just after, ``P+ = J P- J^T + Q_w``. The flow does not
couple agents, so the per-agent blocks ``P_ii(t)`` over the period follow from
``P+_ii`` alone, step by step.

Time average
------------
Over a hold step from ``P_ii``, ``int_0^h tr P_ii(s) ds = tr(blockdiag(P_ii, S_ii) Z_i)``
with ``Z_i = int_0^h expm(X_i s)^T E^T E expm(X_i s) ds``, ``X_i = [[F_i, I], [0, 0]]``,
``E = [I, 0]`` and ``S_ii = S_0 + B_i S_i B_i^T`` (Van Loan again): the average
is exact. With white noise the per-agent ``tr P_ii(t)`` is analytic over the
period and is averaged by composite Gauss-Legendre quadrature (16 nodes a
panel, panels of ``|F_i| s <= 1/2``: error far below rounding in practice).

Cost
----
``O((p n)^3)`` for the Lyapunov equation (dense Schur method), ``O(p^2 n^3)``
for the noise over a period, ``O(p n^3)`` for the rest. Above
:data:`EXACT_LIMIT` error states the exact solution is refused with its cost
and :func:`stationary_monte_carlo` gives an estimate with a confidence
interval instead.

References
----------
C. F. Van Loan, "Computing integrals involving the matrix exponential",
IEEE TAC 23(3), 1978. The observer: Bertollo et al., eqs. (7)-(8)
(/work/shared/paper/distributed-hybrid-observer.tex).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .exceptions import InvalidInputError, MultihopError
from .gains import ObserverDesign
from .noise_covariance import NoiseCovariance, entry_variance
from .simulation.engine import ObserverMatrices

__all__ = ["EXACT_LIMIT", "NoiseCovariance", "StationaryError", "StationaryLimitError",
           "entry_variance", "stationary", "stationary_monte_carlo"]

Array = NDArray[np.float64]

#: largest number of error states ``p n`` solved exactly by default (100 agents, n = 16)
EXACT_LIMIT = 2000

#: largest ``p n`` for which the monodromy's eigenvalues are computed to check stability
#: (above it, the solution's definiteness and residual are checked instead: same verdict
#: for every mode the noise excites, at a fraction of the cost)
EIG_CHECK_LIMIT = 800

#: interior points per hold step at which the peak over the period is searched
PEAK_POINTS = 4


class StationaryLimitError(InvalidInputError):
    """The exact stationary covariance would be too costly (its cost is in the message)."""


@dataclass(frozen=True)
class StationaryError:
    """Periodic stationary second moments of the error ``e_i = x - xhat_i``.

    Attributes
    ----------
    rms : float
        ``sqrt(mean_i <|e_i|²>)``, ``<.>`` the average over a period.
    rms_agents : ndarray, shape (p,)
        ``sqrt(<E|e_i|²>)`` per agent.
    peak : float
        ``sqrt(max_t mean_i E|e_i(t)|²)`` over the period.
    peak_agents : ndarray, shape (p,)
        ``sqrt(max_t E|e_i(t)|²)`` per agent.
    before_jump, after_jump : ndarray, shape (p n, p n)
        Covariance of ``e = col_i e_i`` just before / after an exchange
        (``None`` for a Monte Carlo estimate).
    phases : ndarray, shape (K,)
        Times after an exchange (in ``[0, T]``) of :attr:`mean_square`.
    mean_square : ndarray, shape (K, p)
        ``E|e_i|²`` at :attr:`phases` (hold boundaries and interior points;
        ``phases[0] = 0`` is just after the exchange, ``phases[-1] = T`` just before).
    method : str
        ``"exact"`` or ``"monte-carlo"``.
    interval : tuple of float or None
        95 % confidence interval of :attr:`rms` (Monte Carlo only).
    seconds : float
        Wall time of the computation.
    notes : tuple of str
        What was assumed or estimated.
    """

    rms: float
    rms_agents: Array
    peak: float
    peak_agents: Array
    before_jump: Array | None
    after_jump: Array | None
    phases: Array
    mean_square: Array
    method: str
    interval: tuple[float, float] | None = None
    seconds: float = 0.0
    notes: tuple[str, ...] = field(default=())

    def to_dict(self, names: Sequence[str] | None = None) -> dict[str, Any]:
        """Plain JSON-able summary (the ``rms`` block of ``multihop certify --noise``)."""
        names = list(names) if names is not None else [str(k) for k in range(len(self.rms_agents))]
        return {"rms": self.rms, "peak": self.peak, "method": self.method,
                "rms_agents": dict(zip(names, map(float, self.rms_agents), strict=True)),
                "peak_agents": dict(zip(names, map(float, self.peak_agents), strict=True)),
                "interval": None if self.interval is None else list(self.interval),
                "seconds": self.seconds, "notes": list(self.notes)}


@dataclass(frozen=True)
class _Loop:
    """The closed loop as the simulator runs it: flow per agent, jump per edge."""

    F: Array          # (p, n, n)
    B: Array          # (p, n, m)
    G: Array          # (E, n, n)
    recv: NDArray[np.int64]
    send: NDArray[np.int64]
    T: float

    @property
    def p(self) -> int:
        return int(self.F.shape[0])

    @property
    def n(self) -> int:
        return int(self.F.shape[1])

    def jump(self) -> Array:
        """Dense ``J`` (``p n x p n``, agent-major)."""
        p, n = self.p, self.n
        J = np.eye(p * n)
        for e in range(self.G.shape[0]):
            i, j = int(self.recv[e]), int(self.send[e])
            J[i * n:(i + 1) * n, i * n:(i + 1) * n] -= self.G[e]
            J[i * n:(i + 1) * n, j * n:(j + 1) * n] += self.G[e]
        return J

    def jump_noise(self, noise: NoiseCovariance) -> Array:
        """``Q_w`` per receiver, ``(p, n, n)`` (block diagonal)."""
        out = np.zeros((self.p, self.n, self.n))
        for e in range(self.G.shape[0]):
            i = int(self.recv[e])
            out[i] += self.G[e] @ noise.communication[e] @ self.G[e].T
        return out


def _loop(design: ObserverDesign) -> _Loop:
    mats = ObserverMatrices.from_design(design)
    return _Loop(np.ascontiguousarray(mats.A[None] - mats.K), np.asarray(mats.B),
                 np.asarray(mats.G), np.asarray(mats.receivers), np.asarray(mats.senders),
                 design.period)


def _measurement_cov(loop: _Loop, noise: NoiseCovariance) -> Array:
    """``B_i S_i B_i^T`` per agent, ``(p, n, n)``."""
    out = np.zeros((loop.p, loop.n, loop.n))
    for i, S in enumerate(noise.measurement):
        Bi = loop.B[i, :, :S.shape[0]]
        out[i] = Bi @ S @ Bi.T
    return out


def _check(design: ObserverDesign, noise: NoiseCovariance) -> None:
    sc = design.scenario
    if not isinstance(noise, NoiseCovariance):
        raise InvalidInputError.at_field(f"must be a multihop.NoiseCovariance (e.g."
                                f" NoiseCovariance.from_scenario(scenario)); got"
                                f" {type(noise).__name__}", "noise")
    E = sum(len(v) for v in sc.in_neighbours)
    if noise.process.shape != (sc.n, sc.n) or len(noise.measurement) != sc.p \
            or len(noise.communication) != E \
            or any(S.shape != (a.m, a.m) for S, a in zip(noise.measurement, sc.agents,
                                                           strict=True)):
        raise InvalidInputError.at_field("was built for another scenario (its sizes do not"
                                f" match n = {sc.n}, p = {sc.p}, {E} edges); build it from"
                                " this design's scenario", "noise")
    if noise.hold_step is not None:
        N = sc.network.period / noise.hold_step
        if abs(N - round(N)) > 1e-9 * max(1.0, N):
            raise InvalidInputError(f"`network.period` = {sc.network.period} is not a multiple"
                                    f" of the hold step {noise.hold_step}", "hold_step")


def estimate_seconds(p: int, n: int) -> float:
    """Rough wall time of the exact solution (``O((p n)^3)``; 1 GFlop/s, a slow core)."""
    return 40.0 * (p * n) ** 3 / 1e9 + 2e-7 * p * p * n ** 3


def stationary(design: ObserverDesign, noise: NoiseCovariance, *,
               exact_limit: int = EXACT_LIMIT) -> StationaryError:
    """Exact periodic stationary covariance of the error, its time-averaged RMS and its peak.

    Parameters
    ----------
    design : ObserverDesign
        The gains as stored (the full closed loop the simulator runs).
    noise : NoiseCovariance
        Second moments of ``d_0``, ``d_i`` (held or white) and ``w_ij``.
    exact_limit : int
        Largest ``p n`` solved exactly; above it :class:`StationaryLimitError`
        names the cost (use :func:`stationary_monte_carlo` instead).

    Returns
    -------
    StationaryError

    Raises
    ------
    InvalidInputError
        ``noise`` of another scenario, a period not a multiple of the hold step.
    StationaryLimitError
        ``p n > exact_limit``.
    MultihopError
        The closed loop is not stable (no stationary covariance).

    Notes
    -----
    See the module docstring: Van Loan integrals for the flow, the exchange
    noise at the jump, a discrete Lyapunov equation for the monodromy, then the
    per-agent blocks propagated over the period.

    Examples
    --------
    >>> from multihop import design, examples
    >>> d = design(examples.paper())
    >>> nz = NoiseCovariance.from_scenario(d.scenario, process=0.0179, measurement=0.0179,
    ...                                    communication=0.01, kind="gaussian")
    >>> st = stationary(d, nz)
    >>> 0.003 < st.rms < 0.005, st.peak >= st.rms, st.rms_agents.shape
    (True, True, (4,))
    """
    _check(design, noise)
    p, n = design.scenario.p, design.scenario.n
    if p * n > exact_limit:
        raise StationaryLimitError(
            f"the exact stationary covariance has p n = {p * n} error states (more than"
            f" exact_limit = {exact_limit}); it would cost about"
            f" {estimate_seconds(p, n):.0f} s and {8 * (p * n) ** 2 * 6 / 1e9:.1f} GB; raise"
            " exact_limit, or use stationary_monte_carlo(design, noise) for an estimate with"
            " a confidence interval", "exact_limit")
    t0 = time.perf_counter()
    loop = _loop(design)
    if noise.hold_step is None:
        res = _white(loop, noise)
    else:
        res = _held(loop, noise, float(noise.hold_step))
    return _finish(res, time.perf_counter() - t0)


@dataclass(frozen=True)
class _Raw:
    before: Array
    after: Array
    phases: Array
    ms: Array
    average: Array
    notes: tuple[str, ...]


def _finish(r: _Raw, seconds: float) -> StationaryError:
    avg = np.maximum(r.average, 0.0)
    ms = np.maximum(r.ms, 0.0)
    return StationaryError(
        rms=float(np.sqrt(avg.mean())), rms_agents=_ro(np.sqrt(avg)),
        peak=float(np.sqrt(ms.mean(axis=1).max())), peak_agents=_ro(np.sqrt(ms.max(axis=0))),
        before_jump=_ro(r.before), after_jump=_ro(r.after), phases=_ro(r.phases),
        mean_square=_ro(ms), method="exact", seconds=seconds, notes=r.notes)


def _solve(loop: _Loop, PhiT: Array, QT: Array, Qw: Array) -> tuple[Array, Array]:
    """``P-`` and ``P+`` from the monodromy, the period noise and the jump noise."""
    J = loop.jump()
    M = _left_blockdiag(PhiT, J)
    if M.shape[0] <= EIG_CHECK_LIMIT:
        rho = float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0
        if not rho < 1.0:
            raise MultihopError(f"the closed loop is not stable (monodromy spectral radius"
                                f" {rho:.6g} >= 1): there is no stationary covariance")
    Qtot = QT + _left_blockdiag(PhiT, _left_blockdiag(PhiT, _bd(Qw)).T).T
    Qtot = 0.5 * (Qtot + Qtot.T)
    P = sla.solve_discrete_lyapunov(M, Qtot)
    P = 0.5 * (P + P.T)
    if M.shape[0] > EIG_CHECK_LIMIT:
        # large: no eigenvalues (as costly as the solve); an excited mode with |lambda| >= 1
        # would make P indefinite (v* P v (1 - |lambda|^2) = v* Q v), so check P and the residual
        scale = max(float(np.abs(Qtot).max(initial=0.0)), 1e-300)
        res = float(np.abs(M @ P @ M.T + Qtot - P).max(initial=0.0))
        low = float(sla.eigvalsh(P, subset_by_index=[0, 0])[0])
        if not (res <= 1e-6 * max(scale, float(np.abs(P).max())) and low >= -1e-9 * float(
                np.abs(P).max(initial=0.0))):
            raise MultihopError("the closed loop is not stable (the stationary covariance is"
                                f" indefinite: smallest eigenvalue {low:.3g}, residual"
                                f" {res:.3g}): there is no stationary covariance")
    Pp = J @ P @ J.T + _bd(Qw)
    return P, 0.5 * (Pp + Pp.T)


def _held(loop: _Loop, noise: NoiseCovariance, h: float) -> _Raw:
    p, n, T = loop.p, loop.n, loop.T
    N = round(T / h)
    # one hold step: [Phi_i, Gamma_i] from expm([[F_i, I], [0, 0]] h)
    X = np.zeros((p, 2 * n, 2 * n))
    X[:, :n, :n] = loop.F
    X[:, :n, n:] = np.eye(n)
    E = sla.expm(X * h)
    Phi, Gam = E[:, :n, :n], E[:, :n, n:]
    S0 = noise.process
    Sm = _measurement_cov(loop, noise)
    # noise over a period: low-rank common part (d_0) and per-agent part (d_i)
    U = np.empty((N, p, n, n))       # Phi_i^q Gamma_i
    Pq = np.broadcast_to(np.eye(n), (p, n, n)).copy()
    Dm = np.zeros((p, n, n))
    for q in range(N):
        U[N - 1 - q] = Pq @ Gam
        Dm += U[N - 1 - q] @ Sm @ np.swapaxes(U[N - 1 - q], -1, -2)
        Pq = Phi @ Pq
    PhiT = Pq                                      # Phi_i^N = expm(F_i T)
    V = U.transpose(1, 2, 0, 3).reshape(p * n, N * n)   # rows: agent-major error
    if np.any(S0):
        L0 = _sqrt_psd(S0)
        Vs = (V.reshape(p * n, N, n) @ L0).reshape(p * n, N * n)
        QT = Vs @ Vs.T
    else:
        QT = np.zeros((p * n, p * n))
    QT += _bd(Dm)
    Qw = loop.jump_noise(noise)
    P, Pp = _solve(loop, PhiT, QT, Qw)
    # per-agent blocks through the period, exact averages per hold step
    Sii = S0[None] + Sm
    Z = _step_gram(loop.F, h)                            # (p, 2n, 2n)
    Pii = np.stack([Pp[i * n:(i + 1) * n, i * n:(i + 1) * n] for i in range(p)])
    Qs = Gam @ Sii @ np.swapaxes(Gam, -1, -2)
    taus = h * np.arange(1, PEAK_POINTS + 1) / (PEAK_POINTS + 1)
    Xi = sla.expm(X[None] * taus[:, None, None, None])   # (K, p, 2n, 2n)
    phases = [0.0]
    ms = [np.trace(Pii, axis1=1, axis2=2)]
    total = np.zeros(p)
    for q in range(N):
        total += np.einsum("pab,pba->p", Pii, Z[:, :n, :n]) \
            + np.einsum("pab,pba->p", Sii, Z[:, n:, n:])
        for k, tau in enumerate(taus):
            Ph, Gm = Xi[k, :, :n, :n], Xi[k, :, :n, n:]
            Pt = Ph @ Pii @ np.swapaxes(Ph, -1, -2) + Gm @ Sii @ np.swapaxes(Gm, -1, -2)
            phases.append(q * h + tau)
            ms.append(np.trace(Pt, axis1=1, axis2=2))
        Pii = Phi @ Pii @ np.swapaxes(Phi, -1, -2) + Qs
        phases.append((q + 1) * h)
        ms.append(np.trace(Pii, axis1=1, axis2=2))
    notes = (f"held noise: h = {h:g}, {N} hold steps a period; exact time average; peak over"
             f" {PEAK_POINTS} interior points a hold step",)
    return _Raw(P, Pp, np.array(phases), np.array(ms), total / T, notes)


def _step_gram(F: Array, h: float) -> Array:
    """``int_0^h expm(X s)^T E^T E expm(X s) ds`` per agent, ``X = [[F, I], [0, 0]]``."""
    p, n = F.shape[0], F.shape[1]
    k = 2 * n
    X = np.zeros((p, k, k))
    X[:, :n, :n] = F
    X[:, :n, n:] = np.eye(n)
    C = np.zeros((p, 2 * k, 2 * k))
    C[:, :k, :k] = -np.swapaxes(X, -1, -2)
    C[:, :n, k:k + n] = np.eye(n)                  # E^T E = diag(I, 0)
    C[:, k:, k:] = X
    Ec = sla.expm(C * h)
    Z = np.swapaxes(Ec[:, k:, k:], -1, -2) @ Ec[:, :k, k:]
    return 0.5 * (Z + np.swapaxes(Z, -1, -2))


def _white(loop: _Loop, noise: NoiseCovariance) -> _Raw:
    p, n, T = loop.p, loop.n, loop.T
    Q0 = noise.process
    Rm = _measurement_cov(loop, noise)
    PhiT = sla.expm(loop.F * T)
    QT = np.zeros((p * n, p * n))
    # pairwise Van Loan: Q[i, k] = expm(F_i T) (top-right of expm([[-F_i, Q], [0, F_k^T]] T))
    for i in range(p):
        ks = np.arange(i, p)
        C = np.zeros((ks.size, 2 * n, 2 * n))
        C[:, :n, :n] = -loop.F[i]
        C[:, :n, n:] = Q0
        C[0, :n, n:] += Rm[i]
        C[:, n:, n:] = np.swapaxes(loop.F[ks], -1, -2)
        Ec = sla.expm(C * T)
        blk = PhiT[i] @ Ec[:, :n, n:]                  # (len(ks), n, n)
        for a, kk in enumerate(ks.tolist()):
            QT[i * n:(i + 1) * n, kk * n:(kk + 1) * n] = blk[a]
            QT[kk * n:(kk + 1) * n, i * n:(i + 1) * n] = blk[a].T
    Qw = loop.jump_noise(noise)
    P, Pp = _solve(loop, PhiT, QT, Qw)
    Pii = np.stack([Pp[i * n:(i + 1) * n, i * n:(i + 1) * n] for i in range(p)])
    Qii = Q0[None] + Rm
    fn = float(max(np.linalg.norm(loop.F, 2, axis=(1, 2)).max(initial=0.0), 1e-12))
    panels = max(1, math.ceil(fn * T / 0.5))
    x, w = np.polynomial.legendre.leggauss(16)
    edges = np.linspace(0.0, T, panels + 1)
    taus = np.concatenate([a + (b - a) * (x + 1) / 2 for a, b in itertools.pairwise(edges)])
    wts = np.concatenate([(b - a) / 2 * w for a, b in itertools.pairwise(edges)])
    times = np.concatenate([[0.0], taus, [T]])
    ms = np.empty((times.size, p))
    for k, tau in enumerate(times):
        C = np.zeros((p, 2 * n, 2 * n))
        C[:, :n, :n] = -loop.F
        C[:, :n, n:] = Qii
        C[:, n:, n:] = np.swapaxes(loop.F, -1, -2)
        Ec = sla.expm(C * tau)
        Ph = np.swapaxes(Ec[:, n:, n:], -1, -2)
        Nt = Ph @ Ec[:, :n, n:]
        ms[k] = np.trace(Ph @ Pii @ np.swapaxes(Ph, -1, -2) + Nt, axis1=1, axis2=2)
    avg = (wts[:, None] * ms[1:-1]).sum(axis=0) / T
    notes = (f"white noise: time average by Gauss-Legendre, {panels} panel(s) of 16 nodes",)
    return _Raw(P, Pp, times, ms, avg, notes)


def _left_blockdiag(D: Array, X: Array) -> Array:
    """``blockdiag(D) @ X`` for ``D`` of shape ``(p, n, n)`` and ``X`` of ``p n`` rows."""
    p, n = D.shape[0], D.shape[1]
    return (D @ X.reshape(p, n, -1)).reshape(p * n, -1)


def _bd(D: Array) -> Array:
    return sla.block_diag(*D) if D.shape[0] else np.zeros((0, 0))


def _sqrt_psd(S: Array) -> Array:
    w, V = np.linalg.eigh(S)
    return V * np.sqrt(np.maximum(w, 0.0))


def _ro(a: NDArray[Any]) -> Array:
    out = np.ascontiguousarray(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def stationary_monte_carlo(design: ObserverDesign, noise: NoiseCovariance, *, runs: int = 200,
                           periods: int | None = None, seed: int = 0) -> StationaryError:
    """Monte Carlo estimate of :func:`stationary`, with a 95 % confidence interval.

    Runs the error recursion of the simulator (same flow and jump maps) from
    zero error, with Gaussian held noise of the given covariances, discards a
    burn-in of ``5 / (rate T)`` periods and averages ``E|e_i|²`` over the
    recorded hold boundaries. The interval comes from the spread between runs.

    Parameters
    ----------
    design : ObserverDesign
    noise : NoiseCovariance
        Held noise only (a white-noise Monte Carlo needs a time step of its own).
    runs : int
        Independent runs.
    periods : int, optional
        Recorded periods after the burn-in (default ``max(20, burn-in)``).
    seed : int
        Seed of :func:`numpy.random.default_rng`.

    Returns
    -------
    StationaryError
        ``method = "monte-carlo"``, ``interval`` set, no covariance matrices.

    Examples
    --------
    >>> from multihop import design, examples
    >>> d = design(examples.paper())
    >>> nz = NoiseCovariance.held(d.scenario, 0.01, 1e-4, 1e-4, 1e-6)
    >>> mc = stationary_monte_carlo(d, nz, runs=20, periods=20)
    >>> mc.interval[0] < mc.rms < mc.interval[1]
    True
    """
    _check(design, noise)
    if noise.hold_step is None:
        raise InvalidInputError("stationary_monte_carlo needs held noise (NoiseCovariance.held"
                                " or from_scenario); white noise has no hold step", "noise")
    t0 = time.perf_counter()
    loop = _loop(design)
    p, n, T, h = loop.p, loop.n, loop.T, float(noise.hold_step)
    N = round(T / h)
    burn = max(1, math.ceil(5.0 / max(design.rate * T, 1e-9)))
    periods = max(20, burn) if periods is None else int(periods)
    X = np.zeros((p, 2 * n, 2 * n))
    X[:, :n, :n] = loop.F
    X[:, :n, n:] = np.eye(n)
    Ex = sla.expm(X * h)
    Phi, Gam = Ex[:, :n, :n], Ex[:, :n, n:]
    rng = np.random.default_rng(seed)
    L0 = _sqrt_psd(noise.process)
    Lm = [_sqrt_psd(S) for S in noise.measurement]
    Lw = [_sqrt_psd(S) for S in noise.communication]
    e = np.zeros((runs, p, n))
    acc = np.zeros((runs, p))
    count = 0
    ms_phase = np.zeros((N + 1, p))
    for k in range(burn + periods):
        rec = k >= burn
        if rec:
            ms_phase[0] += (e ** 2).sum(-1).mean(0)
        for q in range(N):
            d0 = rng.standard_normal((runs, n)) @ L0.T
            u = np.repeat(d0[:, None, :], p, axis=1)
            for i, L in enumerate(Lm):
                if L.shape[0]:
                    di = rng.standard_normal((runs, L.shape[0])) @ L.T
                    u[:, i] -= di @ loop.B[i, :, :L.shape[0]].T
            e = np.einsum("pab,rpb->rpa", Phi, e) + np.einsum("pab,rpb->rpa", Gam, u)
            if rec:
                sq = (e ** 2).sum(-1)
                acc += sq
                count += 1
                ms_phase[q + 1] += sq.mean(0)
        # exchange: e_i+ = e_i - sum_j G_ij (e_i - e_j + w_ij)
        w = np.stack([rng.standard_normal((runs, n)) @ L.T for L in Lw], axis=1) \
            if Lw else np.zeros((runs, 0, n))
        diff = e[:, loop.recv] - e[:, loop.send] + w
        corr = np.einsum("eab,reb->rea", loop.G, diff)
        delta = np.zeros_like(e)
        np.add.at(delta, (slice(None), loop.recv), corr)  # type: ignore[arg-type]  # numpy stubs reject a (slice, array) index in ufunc.at
        e = e - delta
    per_run = acc / count                                 # (runs, p)
    msr = per_run.mean(axis=1)
    mean = float(msr.mean())
    se = float(msr.std(ddof=1) / math.sqrt(runs)) if runs > 1 else math.inf
    lo, hi = max(mean - 1.96 * se, 0.0), mean + 1.96 * se
    ms_phase /= periods
    return StationaryError(
        rms=math.sqrt(mean), rms_agents=_ro(np.sqrt(per_run.mean(axis=0))),
        peak=float(np.sqrt(ms_phase.mean(axis=1).max())),
        peak_agents=_ro(np.sqrt(ms_phase.max(axis=0))), before_jump=None, after_jump=None,
        phases=_ro(h * np.arange(N + 1)), mean_square=_ro(ms_phase), method="monte-carlo",
        interval=(math.sqrt(lo), math.sqrt(hi)), seconds=time.perf_counter() - t0,
        notes=(f"Monte Carlo: {runs} runs, {burn} periods of burn-in, {periods} recorded;"
               " Gaussian samples of the given covariances; 95 % interval from the"
               " spread between runs",))
