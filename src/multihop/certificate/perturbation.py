"""Certify the observer *as stored*: the dropped hop pattern and rounding as a perturbation.

Lemma 1 of the paper makes ``A_eps`` and ``J_eps`` block lower triangular by
hop. That holds for the exact multi-hop decomposition; the observer that is
actually run is defined by the gains and bases *as stored*, in floating point.
Two things separate them:

* the blocks above the hop pattern (``W_{i,r}^T A_cl W_{i,s}`` and
  ``N_{i,j,r} W_{j,r-1}^T W_{i,s}``, ``s > r``): rounding level for a fresh
  design, anything at all for a hand-edited design file
  (:attr:`multihop.ErrorDynamics.structure_residual`);
* the rounding of the arithmetic itself, which matters when the gains are
  huge (long periods with fast modes): a relative error ``u`` of an entry of
  ``J`` is an absolute perturbation ``u |J|``, and the transient ``kappa``
  amplifies it.

The rungs that use the transition matrices (``direct``, ``lyapunov``) run on
the full stored closed loop (:attr:`multihop.ErrorDynamics.full`); the rungs
that rely on the hop pattern (``cascade``, ``paper``) run on its triangular
part. Either way the rung's constants are then carried to the stored system,
with its rounding, by the lemma below, or the certificate is refused.

Lemma (hybrid small gain)
-------------------------
Let the model the rung certified have flow ``F`` (per agent, ``E_s =
expm(F s)``), jump ``J`` at ``t_k = kT`` and constants ``kappa, gamma_C,
gamma_D`` at rate ``r`` (``|eps(t)| <= kappa e^{-r t} |eps(0)|`` from just
after a jump), and let the true system be ``F + dF``, ``J + dJ`` with
``|dF| <= a``, ``|dJ| <= b``, and moreover each period's map
``J E_T`` perturbed by some ``Δ_k`` with ``|Δ_k| <= beta`` (rounding). From
any start time ``σ`` the model's transition satisfies
``|Phi(t, σ)| <= kbar e^{-r (t - σ)}`` with ``theta = sup_{u <= T} e^{r u}
|E_u|`` and ``kbar = max(theta, kappa |J| theta)`` (flow to the next jump,
the jump, then the certified bound). Variation of constants gives

    eps(t) = Phi(t, 0) eps(0) + int_0^t Phi(t, s) dF eps(s) ds
             + sum_{t_k <= t} Phi(t, t_k^+) (dJ eps(t_k^-) + Δ_k eps(t_{k-1}^+)),

so for ``0 <= ρ < r``, with ``X(t) = sup_{τ <= t} e^{ρ τ} |eps(τ)|``,
``X(t) <= kappa |eps(0)| + g(ρ) X(t)`` where

    g(ρ) = kbar a / (r - ρ) + kappa (b + beta e^{ρ T}) / (1 - e^{-(r - ρ) T}).

If ``g(ρ) < 1``: the perturbed system has rate ``ρ`` and transient
``kappa / (1 - g(ρ))``; the disturbance responses (zero initial error) obey
the same inequality at ``ρ = 0``: ``gamma / (1 - g(0))``. Both are rigorous
for the perturbation bounds.

Choices
-------
* The rung runs at ``r = r0 + δ0`` with ``δ0 = min(1e-6 r0, margin / 2)``
  (``margin``: how far the spectral radius is below ``e^{-r0 T}``), so that
  the requested rate ``r0`` itself is kept (``ρ = r0``) when the perturbation
  is at rounding level; the constants change by about ``1e-6`` relative.
* Otherwise the largest ``ρ < r0`` with ``g(ρ) <= 1/2`` is certified, and
  the certificate says by how much the rate was lowered; when no ``ρ > 0``
  works, it is refused, naming the worst block (or the rounding level).
* ``a`` and ``b`` are the blocks the hop pattern drops, computed from the
  stored gains and bases (zero for the rungs that run on the full closed
  loop); they are carried rigorously, rate and constants.
* Rounding is a *guard*, not carried in the rate: like every rung, the
  certificate is of the observer the stored numbers define exactly, computed
  in floating point. ``beta = 2 k u |J| |E_T|`` models the rounding of one
  period's map (``k`` the longest row of ``J``, at least ``n``; ``u`` the unit
  roundoff; a backward-error model, not interval arithmetic). When the lemma
  with ``beta`` cannot keep even rate 0 (``g(0) > 1/2``), perturbations at
  rounding level could destroy stability itself, the observer as run in
  double precision is not the one certified, and the certificate is refused
  ("rounding alone defeats the certificate"). Carrying ``beta`` in the rate
  as well was tried: on near-defective designs (a transient ``1e14``) it
  lowered a certified 0.99 to 0.45, far below what the pseudospectrum allows.
* The dropped pattern part is accepted only while
  ``structure_residual <= STRUCTURE_RTOL`` (relative to the matrices' scale):
  above it the structured rungs refuse (the bases are not a multi-hop
  decomposition), and only the rungs that run on the full closed loop may
  certify it, after the stored monodromy's spectral radius is checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from ..gains import STRUCTURE_RTOL

__all__ = ["STRUCTURE_RTOL", "Absorbed", "Perturbation", "absorb", "perturbation",
           "structure_problem"]

#: unit roundoff of double precision
UNIT_ROUNDOFF = float(np.finfo(float).eps) / 2
#: largest loop gain accepted by the small-gain step (constants grow by at most 2x)
MAX_LOOP_GAIN = 0.5


@dataclass(frozen=True)
class Perturbation:
    """Bounds on what separates the certified model from the observer as stored.

    Attributes
    ----------
    flow : float
        ``a >= |dF|``: the dropped flow blocks (largest over agents; spectral norm).
    jump : float
        ``b >= |dJ|``: the dropped jump blocks (bounded by ``sqrt(|.|_1 |.|_inf)``).
    rounding : float
        ``beta``: the rounding model's bound on the error of one period's map.
    theta : float
        ``sup_{u <= T} e^{r u} |E_u|`` of the model's flow.
    jump_norm : float
        ``|J|`` of the model (upper bound).
    flow_norm : float
        ``|E_T|`` of the model (largest over agents).
    """

    flow: float
    jump: float
    rounding: float
    theta: float
    jump_norm: float
    flow_norm: float


@dataclass(frozen=True)
class Absorbed:
    """Constants of the stored observer after the small-gain step.

    Attributes
    ----------
    rate, kappa, gamma_c, gamma_d : float
        The certificate of the stored observer.
    loop_gain : float
        ``g(rate)``; the constants were divided by ``1 - g``.
    loop_gain_disturbance : float
        ``g(0)``, used for ``gamma_C``, ``gamma_D``.
    perturbation : Perturbation
    note : str or None
        Why the rate was lowered, when it was.
    """

    rate: float
    kappa: float
    gamma_c: float
    gamma_d: float
    loop_gain: float
    loop_gain_disturbance: float
    perturbation: Perturbation
    note: str | None


def _sparse_norm(X: sp.csr_array) -> float:
    """``sqrt(|X|_1 |X|_inf) >= |X|_2`` for a sparse matrix."""
    if X.nnz == 0:
        return 0.0
    A = abs(X)
    return math.sqrt(float(A.sum(axis=0).max()) * float(A.sum(axis=1).max())) * (1 + 1e-12)


def perturbation(ed: ErrorDynamics, model: ErrorDynamics, rate: float) -> Perturbation:
    """Bounds ``a``, ``b``, ``beta`` between ``model`` (what a rung certified) and the design.

    Parameters
    ----------
    ed : ErrorDynamics
        Lemma 1's matrices of the design (hop pattern imposed).
    model : ErrorDynamics
        ``ed`` itself (structured rungs) or ``ed.full``.
    rate : float
        The rate the rung ran at (for ``theta``).

    Returns
    -------
    Perturbation
    """
    T = ed.design.period
    flows = np.asarray(model.agent_flow)
    J = model.J_sparse
    jnorm = _sparse_norm(J)
    row_len = int(np.diff(J.indptr).max(initial=1)) if J.nnz else 1
    k = max(row_len, flows.shape[-1] if flows.ndim == 3 else 1)
    sup_E = float(sup_flow_norm(flows, T).max(initial=1.0))
    E_T = float(spectral_norms(model.agent_flows(np.array([T]))[0]).max(initial=1.0))
    theta = math.exp(rate * T) * sup_E
    if model is ed and not ed.is_full and ed.upper_flow is not None:
        dflow = float(spectral_norms(ed.upper_flow).max(initial=0.0))
        djump = _sparse_norm(ed.upper_jump_sparse) if ed.upper_jump_sparse is not None else 0.0
    else:
        dflow = djump = 0.0
    beta = 2 * k * UNIT_ROUNDOFF * jnorm * E_T
    return Perturbation(dflow, djump, beta, theta, jnorm, E_T)


def loop_gain(pert: Perturbation, kappa: float, rate: float, rho: float, T: float,
              rounding: bool = False) -> float:
    """``g(ρ)`` of the lemma for a rung certified at ``rate`` (``inf`` if ``ρ >= rate``).

    With ``rounding=False`` only the dropped blocks (``a``, ``b``) count; with
    ``rounding=True`` the rounding model ``beta`` is added.
    """
    beta = pert.rounding if rounding else 0.0
    d = rate - rho
    if d <= 0:
        return math.inf if (pert.flow or pert.jump or beta) else 0.0
    kbar = max(pert.theta, kappa * pert.jump_norm * pert.theta)
    return (kbar * pert.flow / d
            + kappa * (pert.jump + beta * math.exp(rho * T)) / -math.expm1(-d * T))


def absorb(ed: ErrorDynamics, pert: Perturbation, rate_run: float, rate_wanted: float,
           kappa: float, gamma_c: float, gamma_d: float) -> Absorbed:
    """Carry a rung's constants to the stored observer (see the module's lemma).

    Parameters
    ----------
    ed : ErrorDynamics
    pert : Perturbation
    rate_run : float
        The rate the rung ran at.
    rate_wanted : float
        The rate to certify (``<= rate_run``), kept when the loop gain allows.
    kappa, gamma_c, gamma_d : float
        The rung's constants.

    Returns
    -------
    Absorbed

    Raises
    ------
    CertificateError
        Rounding alone could destroy stability (the rounding guard), or no
        positive rate has a loop gain ``<= 1/2`` for the dropped blocks.
    """
    T = ed.design.period
    g_round = loop_gain(pert, kappa, rate_run, 0.0, T, rounding=True)
    g0 = loop_gain(pert, kappa, rate_run, 0.0, T)
    if not g_round <= MAX_LOOP_GAIN:
        raise CertificateError(_refusal(ed, pert, kappa, g_round,
                                        rounding=not g0 > MAX_LOOP_GAIN / 2))
    g = loop_gain(pert, kappa, rate_run, rate_wanted, T)
    rho, note = rate_wanted, None
    if not g <= MAX_LOOP_GAIN:
        # largest ρ with g(ρ) <= 1/2 (g decreases as ρ decreases): bisection
        lo, hi = 0.0, rate_wanted
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            if loop_gain(pert, kappa, rate_run, mid, T) <= MAX_LOOP_GAIN:
                lo = mid
            else:
                hi = mid
        rho = lo
        g = loop_gain(pert, kappa, rate_run, rho, T)
        if not rho > 0:
            raise CertificateError(_refusal(ed, pert, kappa, g0, rounding=False))
        note = (f"the rate was lowered from {rate_wanted:.6g} to {rho:.6g} to carry the"
                f" certificate to the observer as stored ({describe_worst(ed)}; loop gain"
                f" {g:.3g}, docs/theory.md 'what is certified')")
    return Absorbed(rho, kappa / (1 - g), gamma_c / (1 - g0), gamma_d / (1 - g0), g, g0,
                    pert, note)


def describe_worst(ed: ErrorDynamics) -> str:
    """``agent 'x', hop r: its flow/jump is coupled to hop s by v`` for the worst block."""
    if ed.worst_block is None:
        return "no block dropped"
    i, r, s, part, v = ed.worst_block
    name = ed.design.decomposition.agents[i].name
    return (f"agent {name!r}, hop {r}: its {part} is coupled to hop {s} by {v:.3g},"
            f" relative residual {ed.structure_residual:.3g}")


def _refusal(ed: ErrorDynamics, pert: Perturbation, kappa: float, g0: float,
             rounding: bool) -> str:
    if not rounding:
        return (f"the stored design departs from the hop pattern of Lemma 1"
                f" ({describe_worst(ed)})"
                f" more than the certificate can absorb (kappa {kappa:.3g}, loop gain"
                f" {g0:.3g} >= {MAX_LOOP_GAIN:g} at every rate): redesign with"
                " `multihop design`")
    T = ed.design.period
    return (f"rounding alone defeats the certificate: kappa {kappa:.3g} times the rounding"
            f" level {pert.rounding:.3g} of a period's map (|J| = {pert.jump_norm:.3g},"
            f" |E_T| = {pert.flow_norm:.3g})"
            f" gives a loop gain {g0:.3g} >= {MAX_LOOP_GAIN:g} even at rate 0: the gains are"
            f" too large for double precision at period T = {T:g}; use a shorter period or a"
            " lower rate (`multihop design` prints the longest safe period)")


def structure_problem(ed: ErrorDynamics) -> str | None:
    """One line naming the worst block when ``structure_residual > STRUCTURE_RTOL``, else None."""
    if not ed.structure_residual > STRUCTURE_RTOL:
        return None
    return (f"the stored design is not hop-triangular ({describe_worst(ed)} > tolerance"
            f" {STRUCTURE_RTOL:g}): its bases W are not a multi-hop decomposition of this"
            " plant and network; redesign with `multihop design`")
