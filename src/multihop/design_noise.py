"""Noise-aware gains: Property 1 at the requested rate, the stationary RMS error minimised.

Property 1 fixes only where the spectra of ``Abar_{i,0}`` and ``Abar_{i,r}``
lie; it leaves a large freedom in the gains. ``objective = "noise"`` spends it
on accuracy for the declared noise (:class:`~multihop.NoiseCovariance`).

Parametrisation (every member meets Property 1 by construction)
---------------------------------------------------------------
* **Local gains** (agent ``i``, the observable block ``O_{i,0}``): the
  rate-shifted filter Riccati equation of
  ``(W_{i,0}^T A W_{i,0} - a I, C_i W_{i,0})`` with process intensity
  ``exp(s_i) W_{i,0}^T Q_0 W_{i,0} + q_floor I`` and measurement intensity
  ``R_i``, ``L_i = P C^T R_i^{-1}``. Its closed loop has abscissa below the
  shift ``a = -(1 + margin) rate``, whatever ``s_i``: ``s_i = 0`` is the
  Kalman-Bucy gain of the block when that is fast enough (a heuristic: the
  block's error also feeds the hops of the agents downstream).
* **Consensus gains** (agent ``i``, hop ``r``): the target ``Gamma = g E``,
  ``E = expm(W_{i,r}^T A W_{i,r} T)`` scaled to the radius
  ``g rho(E) <= b``, or ``g I``, and the weighted least-squares left inverse
  ``[N_{i,j,r}]_j = (I - E^{-1} Gamma) (Cbar^T Omega Cbar)^{-1} Cbar^T Omega``,
  ``Omega = blockdiag_j(omega_{i,j,r} I)``: every solution of
  ``E (I - N Cbar) = Gamma`` with these weights, trusting each neighbour's
  block in proportion to ``omega`` (its precision, the heuristic). The radius
  ``g`` lies in ``[0, b]``, ``b = exp(-(1 + margin) rate T)`` below the
  paper's bound, so the certified rate is the requested one.

Descent
-------
The parameters ``(s_i, g_{i,r}, log omega_{i,j,r})`` start from the Kalman
local gains, the deadbeat-free midpoint ``g = b / 2`` and equal weights, and
are improved by L-BFGS-B on the exact stationary RMS error of
:func:`multihop.stationary` (bounded ``g``), with its exact gradient: the
adjoint periodic Lyapunov equation gives it in the loop's matrices
(:mod:`multihop.noise_gradient`), the chain rule carries it to the parameters
(:meth:`_Space.value_and_gradient`). White noise, or a loop too large for the
adjoint sweep, falls back to finite differences. The
result is compared with the default design and never returned worse: the
stationary RMS of the output is at most the default's. The method is a local
descent on a non-convex objective (a heuristic); its optimality is not
claimed, only its constraints.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so
from numpy.typing import NDArray

from .decomposition import Decomposition
from .exceptions import InvalidInputError, MultihopError
from .gains import (
    NOISE_MARGIN,
    ConsensusGain,
    ObserverDesign,
    assemble_design,
    design,
    register_objective,
    resolve_targets,
)
from .model import Scenario
from .noise_gradient import ADJOINT_LIMIT, stationary_gradient
from .simulation.engine import ObserverMatrices
from .stationary_covariance import NoiseCovariance, stationary

__all__ = ["NoiseDesignReport", "noise_design"]

Array = NDArray[np.float64]

#: relative margin kept below Property 1's bounds (abscissa and radius)
MARGIN = NOISE_MARGIN

#: how the descent may get its gradient (:func:`noise_design`'s ``gradient``)
GRADIENTS = ("adjoint", "finite-differences")

#: seconds allowed to the descent by default
DEFAULT_BUDGET = 120.0


class _OutOfBudget(Exception):
    """The descent's time budget is spent (caught by :func:`noise_design`)."""


@dataclass(frozen=True)
class NoiseDesignReport:
    """How the noise design went.

    Attributes
    ----------
    rms_default : float
        Stationary RMS error of the default design.
    rms_initial : float
        Of the starting point (Kalman local gains, weighted consensus).
    rms : float
        Of the returned design.
    evaluations : int
        Stationary solutions computed by the descent.
    seconds : float
    kept_default : bool
        True when the descent did not beat the default (the default is returned).
    out_of_budget : bool
        True when the descent stopped because its time ``budget`` was spent.
    gradient : str
        ``"adjoint"`` (exact, :mod:`multihop.noise_gradient`) or
        ``"finite-differences"`` (white noise, a loop too large for the adjoint
        sweep, or asked for).
    """

    rms_default: float
    rms_initial: float
    rms: float
    evaluations: int
    seconds: float
    kept_default: bool
    out_of_budget: bool = False
    gradient: str = "adjoint"


@dataclass(frozen=True)
class _Hop:
    agent: int
    hop: int
    senders: tuple[int, ...]
    widths: tuple[int, ...]
    E: Array
    Einv: Array
    Cbar: Array
    rhoE: float


class _Space:
    """The parametrised family of designs of one scenario."""

    def __init__(self, sc: Scenario, noise: NoiseCovariance, margin: float) -> None:
        rate_sc = dataclasses.replace(sc, design=dataclasses.replace(sc.design, objective="rate"))
        base = design(rate_sc)
        self.sc, self.dec = sc, base.decomposition
        rate, T = base.rate, base.period
        # Property 1 is the constraint; the default's local_abscissa / consensus_radius are not
        self.shift = -(1.0 + margin) * rate
        self.bmax = math.exp(-(1.0 + margin) * rate * T)
        self.targets = dataclasses.replace(base.targets, local_abscissa=self.shift,
                                           consensus_radius=self.bmax)
        # the default gains, on the caller's scenario (so a saved design matches it)
        self.default = assemble_design(sc, self.dec, base.L, base.N, targets=self.targets)
        h = noise.hold_step
        scale = 1.0 if h is None else float(h)
        self.Q0 = noise.process * scale
        self.R = [S * scale for S in noise.measurement]
        A = sc.plant.A
        self.local: list[tuple[Array, Array, Array] | None] = []
        for i, ag in enumerate(self.dec.agents):
            W0 = ag.W[0]
            if W0.shape[1] == 0:
                self.local.append(None)
                continue
            self.local.append((W0.T @ A @ W0, sc.agents[i].C @ W0, W0))
        self.hops: list[_Hop] = []
        for i, ag in enumerate(self.dec.agents):
            nbrs = sc.in_neighbours[i]
            for r in range(1, ag.hops + 1):
                Wr = ag.W[r]
                blocks = [self.dec.agents[j].W[r - 1] for j in nbrs]
                Cbar = np.vstack([b.T @ Wr for b in blocks]) if blocks \
                    else np.zeros((0, Wr.shape[1]))
                E = sla.expm(Wr.T @ A @ Wr * T)
                rho = float(np.max(np.abs(np.linalg.eigvals(E)))) if E.size else 0.0
                self.hops.append(_Hop(i, r, tuple(nbrs), tuple(b.shape[1] for b in blocks), E,
                                      np.linalg.inv(E) if E.size else E, Cbar, rho))
        self.n_local = len(self.local)
        self.n_hops = len(self.hops)
        self.n_weights = sum(len(hp.senders) for hp in self.hops)

    @property
    def size(self) -> int:
        return self.n_local + self.n_hops + self.n_weights

    def start(self) -> Array:
        return np.concatenate([np.zeros(self.n_local), np.full(self.n_hops, 0.5),
                               np.zeros(self.n_weights)])

    def bounds(self) -> list[tuple[float, float]]:
        return ([(-12.0, 12.0)] * self.n_local + [(0.0, 1.0)] * self.n_hops
                + [(-8.0, 8.0)] * self.n_weights)

    def _L(self, i: int, s: float) -> Array:
        return self._local_gain(i, s)[0]

    def _local_gain(self, i: int, s: float) -> tuple[Array, Array]:
        """``L_i`` at ``s_i = s`` and its derivative ``dL_i / ds`` (exact)."""
        loc = self.local[i]
        m = self.sc.agents[i].m
        if loc is None:
            return np.zeros((0, m)), np.zeros((0, m))
        Abar, Ct, W0 = loc
        n0 = Abar.shape[0]
        U, sv, _ = sla.svd(Ct, full_matrices=False)
        k = int(np.sum(sv > 1e-9 * (sv[0] if sv.size else 1.0)))
        Uk = U[:, :k]
        Cr = Uk.T @ Ct
        Rr = Uk.T @ self.R[i] @ Uk
        floor = 1e-9 * max(1.0, float(np.trace(Rr)) / max(k, 1))
        Rr = Rr + floor * np.eye(k)
        Qr = math.exp(s) * (W0.T @ self.Q0 @ W0)
        Qr = 0.5 * (Qr + Qr.T)
        dQ = Qr.copy()                                  # d/ds of exp(s) W0^T Q0 W0
        level = float(np.trace(Qr)) / n0
        if level > 1e-12:                               # the floor follows the trace
            dQ = dQ + 1e-9 * level * np.eye(n0)
        Qr = Qr + 1e-9 * max(level, 1e-12) * np.eye(n0)
        As = Abar - self.shift * np.eye(n0)
        P = sla.solve_continuous_are(As.T, Cr.T, Qr, Rr)
        Rinv = np.linalg.inv(Rr)
        # d/ds of the Riccati solution: Acl dP + dP Acl^T + dQ = 0, Acl = As - P Cr^T R^-1 Cr
        Acl = As - P @ Cr.T @ Rinv @ Cr
        dP = sla.solve_continuous_lyapunov(Acl, -dQ)
        return P @ Cr.T @ Rinv @ Uk.T, dP @ Cr.T @ Rinv @ Uk.T

    def build(self, theta: Array) -> ObserverDesign:
        Ls = tuple(_ro(self._L(i, float(theta[i]))) for i in range(self.n_local))
        gains: list[list[ConsensusGain]] = [[] for _ in self.dec.agents]
        g_all = theta[self.n_local:self.n_local + self.n_hops]
        w_all = theta[self.n_local + self.n_hops:]
        k = 0
        for hp, g in zip(self.hops, g_all, strict=True):
            nr = hp.E.shape[0]
            ws = w_all[k:k + len(hp.senders)]
            k += len(hp.senders)
            if nr == 0:
                gains[hp.agent] += [ConsensusGain(hp.agent, j, hp.hop, _ro(np.zeros((0, w))))
                                    for j, w in zip(hp.senders, hp.widths, strict=True)]
                continue
            Gam = float(g) * self.bmax * (hp.E / hp.rhoE if hp.rhoE > 0 else np.eye(nr))
            om = np.concatenate([np.full(w, math.exp(float(x))) for x, w
                                 in zip(ws, hp.widths, strict=True)])
            CtO = hp.Cbar.T * om
            Nstack = (np.eye(nr) - hp.Einv @ Gam) @ np.linalg.solve(CtO @ hp.Cbar, CtO)
            off = np.cumsum([0, *hp.widths])
            for q, j in enumerate(hp.senders):
                gains[hp.agent].append(ConsensusGain(hp.agent, j, hp.hop,
                                                     _ro(Nstack[:, off[q]:off[q + 1]])))
        Ns = tuple(tuple(sorted(gs, key=lambda c: (c.hop, self.sc.in_neighbours[c.agent]
                                                    .index(c.sender)))) for gs in gains)
        return assemble_design(self.sc, self.dec, Ls, Ns, targets=self.targets)


    def value_and_gradient(self, theta: Array, noise: NoiseCovariance) -> tuple[float, Array]:
        """Stationary RMS of :meth:`build` ``(theta)`` and its exact gradient in ``theta``.

        The gradient in the loop's matrices comes from the adjoint Lyapunov
        equation (:func:`multihop.noise_gradient.stationary_gradient`), then the
        chain rule: ``F_i = A - W_{i,0} L_i C_i``, ``G_ij = sum_r W_{i,r} N_{i,j,r}
        W_{j,r-1}^T``, the Riccati sensitivity of ``L_i`` in ``s_i``, and the
        closed-form derivatives of the weighted left inverse in ``g`` and ``omega``.
        """
        d = self.build(theta)
        mt = ObserverMatrices.from_design(d)
        lg = stationary_gradient(np.asarray(mt.A)[None] - mt.K, np.asarray(mt.B),
                                 np.asarray(mt.G), mt.receivers, mt.senders, d.period, noise)
        rms = math.sqrt(max(lg.mean_square, 0.0))
        grad = np.zeros(self.size)
        for i in range(self.n_local):
            loc = self.local[i]
            if loc is None:
                continue
            ag = self.sc.agents[i]
            gB = lg.B[i, :, :ag.m] - lg.F[i] @ ag.C.T       # F_i = A - B_i C_i, B_i = W0 L_i
            grad[i] = float(np.sum((loc[2].T @ gB) * self._local_gain(i, float(theta[i]))[1]))
        pos = {(int(i), int(j)): e for e, (i, j) in enumerate(zip(mt.receivers, mt.senders,
                                                                 strict=True))}
        g_all = theta[self.n_local:self.n_local + self.n_hops]
        w_all = theta[self.n_local + self.n_hops:]
        k = 0
        for h, (hp, g) in enumerate(zip(self.hops, g_all, strict=True)):
            ws = w_all[k:k + len(hp.senders)]
            k0, k = k, k + len(hp.senders)
            nr = hp.E.shape[0]
            if nr == 0:
                continue
            Wr = self.dec.agents[hp.agent].W[hp.hop]
            gN = np.hstack([Wr.T @ lg.G[pos[hp.agent, j]] @ self.dec.agents[j].W[hp.hop - 1]
                            for j in hp.senders])
            Ehat = hp.E / hp.rhoE if hp.rhoE > 0 else np.eye(nr)
            om = np.concatenate([np.full(w, math.exp(float(x))) for x, w
                                 in zip(ws, hp.widths, strict=True)])
            CtO = hp.Cbar.T * om
            H = CtO @ hp.Cbar
            K = np.linalg.solve(H, CtO)
            pre = np.eye(nr) - hp.Einv @ (float(g) * self.bmax * Ehat)
            grad[self.n_local + h] = float(np.sum(gN * (-(hp.Einv @ (self.bmax * Ehat)) @ K)))
            # dK = H^{-1} Cbar^T dOmega (I - Cbar K)
            gK = pre.T @ gN
            diag = np.einsum("ab,ba->a", (np.eye(K.shape[1]) - hp.Cbar @ K) @ gK.T,
                             np.linalg.solve(H, hp.Cbar.T))
            off = np.cumsum([0, *hp.widths])
            for q in range(len(hp.senders)):
                grad[self.n_local + self.n_hops + k0 + q] = float(
                    om[off[q]] * diag[off[q]:off[q + 1]].sum()) if hp.widths[q] else 0.0
        return rms, grad / (2.0 * rms) if rms > 0 else grad


def noise_design(scenario: Scenario, noise: NoiseCovariance | None = None, *,
                 margin: float = MARGIN, maxiter: int = 60, budget: float = DEFAULT_BUDGET,
                 progress: Callable[[int, float], None] | None = None,
                 gradient: str = "adjoint") -> tuple[ObserverDesign, NoiseDesignReport]:
    """Gains meeting Property 1 at the requested rate that minimise the stationary RMS error.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request (``rate``).
    noise : NoiseCovariance, optional
        The noise to design for (default: the scenario's
        ``[simulation.disturbances]``, :meth:`NoiseCovariance.from_scenario`).
    margin : float
        Relative margin below Property 1's bounds: local abscissa
        ``<= -(1 + margin) rate``, consensus radius ``<= exp(-(1 + margin) rate T)``.
    maxiter : int
        Iterations of the descent (0: the starting point, no descent).
    budget : float
        Seconds allowed to the descent; it stops with the best point so far
        when they are spent (each iteration costs one stationary solution per
        parameter, :attr:`NoiseDesignReport.evaluations` counts them).
    progress : callable, optional
        Called with ``(evaluations, rms)`` after each improvement.
    gradient : {"adjoint", "finite-differences"}
        How the descent gets its gradient: exact, from the adjoint periodic
        Lyapunov equation (one forward and one backward sweep per iteration,
        whatever the number of parameters), or by finite differences (one
        stationary solution per parameter). The adjoint needs held noise and
        ``N (p n)^2 <= ADJOINT_LIMIT``; otherwise finite differences are used
        (:attr:`NoiseDesignReport.gradient` says which).

    Returns
    -------
    design : ObserverDesign
        Meets Property 1; its stationary RMS is at most the default design's.
    report : NoiseDesignReport

    Raises
    ------
    InvalidInputError
        No noise at all (nothing to design for), a bad ``margin``.

    Examples
    --------
    >>> from multihop import examples, stationary
    >>> sc = examples.paper()
    >>> nz = NoiseCovariance.from_scenario(sc, process=0.0179, measurement=0.0179,
    ...                                    communication=0.01, kind="gaussian")
    >>> d, rep = noise_design(sc, nz, maxiter=5)
    >>> d.meets_property1, rep.rms <= rep.rms_default
    (True, True)
    """
    if not (isinstance(margin, int | float) and 0 < margin < 1):
        raise InvalidInputError.at_field(f"must lie in (0, 1); got {margin!r}", "margin")
    if gradient not in GRADIENTS:
        raise InvalidInputError.at_field(f"must be one of {', '.join(GRADIENTS)}; got"
                                f" {gradient!r}", "gradient")
    if noise is None:
        noise = NoiseCovariance.from_scenario(scenario)
    if not (np.any(noise.process) or any(np.any(S) for S in noise.measurement)
            or any(np.any(S) for S in noise.communication)):
        raise InvalidInputError(
            "the noise design needs noise to design for, and every declared noise is zero:"
            " set simulation.disturbances.process / measurement / communication (and kind)",
            "simulation.disturbances")
    t0 = time.perf_counter()
    resolve_targets(scenario.design, scenario.network.period)
    space = _Space(scenario, noise, float(margin))
    method = gradient
    if noise.hold_step is None or round(scenario.network.period / noise.hold_step) * (
            scenario.p * scenario.n) ** 2 > ADJOINT_LIMIT:
        method = "finite-differences"
    count = [0]
    best: dict[str, object] = {"f": math.inf, "x": None}
    deadline = t0 + float(budget)
    failed = (1e6, np.zeros(space.size))

    def keep(theta: Array, f: float) -> None:
        if f < best["f"]:  # type: ignore[operator]
            best["f"], best["x"] = f, theta.copy()
            if progress is not None:
                progress(count[0], f)

    def tick() -> None:
        if count[0] > 1 and time.perf_counter() > deadline:
            raise _OutOfBudget
        count[0] += 1

    def objective(theta: Array) -> float:
        tick()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                f = stationary(space.build(theta), noise).rms
        except (MultihopError, np.linalg.LinAlgError, ValueError):
            return 1e6
        keep(theta, f)
        return f * 1e3  # scaled: L-BFGS-B's tolerances are absolute

    def with_gradient(theta: Array) -> tuple[float, Array]:
        tick()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                f, g = space.value_and_gradient(theta, noise)
        except (MultihopError, np.linalg.LinAlgError, ValueError):
            return failed
        keep(theta, f)
        return f * 1e3, g * 1e3

    f_default = stationary(space.default, noise).rms
    x0 = space.start()
    f0 = objective(x0) / 1e3
    stopped = False
    if maxiter > 0 and space.size:
        try:
            if method == "adjoint":
                so.minimize(with_gradient, x0, method="L-BFGS-B", jac=True,
                            bounds=space.bounds(), options={"maxiter": int(maxiter)})
            else:
                so.minimize(objective, x0, method="L-BFGS-B", bounds=space.bounds(),
                            options={"maxiter": int(maxiter), "eps": 1e-4})
        except _OutOfBudget:
            stopped = True
    xb = best["x"]
    kept = not (best["f"] < f_default and xb is not None)  # type: ignore[operator]
    out = space.default if kept else space.build(xb)  # type: ignore[arg-type]
    rms = f_default if kept else float(best["f"])  # type: ignore[arg-type]
    return out, NoiseDesignReport(f_default, f0, rms, count[0], time.perf_counter() - t0, kept,
                                  stopped, method)


def _ro(a: Array) -> Array:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def _noise_objective(scenario: Scenario, decomposition: Decomposition | None) -> ObserverDesign:
    """``[design] objective = "noise"`` in :func:`multihop.design`."""
    del decomposition  # the noise design decomposes the scenario itself
    return noise_design(scenario)[0]


register_objective("noise", _noise_objective)
