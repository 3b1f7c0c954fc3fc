"""Certify the observer *as stored*: the dropped hop pattern and rounding as a perturbation.

Lemma 1 of the paper makes ``A_eps`` and ``J_eps`` block lower triangular by
hop. That holds for the exact multi-hop decomposition; the observer that is
actually run is defined by the gains and bases *as stored*, in floating point.
Two things separate them:

* the blocks above the hop pattern (``W_{i,r}^T A_cl W_{i,s}`` and
  ``N_{i,j,r} W_{j,r-1}^T W_{i,s}``, ``s > r``): rounding level for a fresh
  design, anything at all for a hand-edited design file
  (:attr:`multihop.ErrorDynamics.structure_residual`);
* the rounding of the arithmetic itself, which matters when the gains or the
  transient are huge (long periods with fast modes): a relative error ``u``
  of an entry of ``J`` is an absolute perturbation ``u |J|``, and the
  transient amplifies it.

The rungs that use the transition matrices (``direct``, ``lyapunov``) run on
the full stored closed loop (:attr:`multihop.ErrorDynamics.full`); the rungs
that rely on the hop pattern (``cascade``, ``paper``) run on its triangular
part. Either way the rung's constants are then carried to the stored system
by the lemma below, or the certificate is refused; rounding is guarded.

Lemma (hybrid small gain)
-------------------------
Let the model the rung certified have flow ``F`` (per agent, ``E_s =
expm(F s)``), jump ``J`` at ``t_k = kT`` and constants ``kappa, gamma_C,
gamma_D`` at rate ``r`` (``|eps(t)| <= kappa e^{-r t} |eps(0)|`` from just
after a jump), and let the true system be ``F + dF``, ``J + dJ`` with
``|dF| <= a``, ``|dJ| <= b``. From any start time ``σ`` the model's
transition satisfies ``|Phi(t, σ)| <= kbar e^{-r (t - σ)}`` with ``theta =
sup_{u <= T} e^{r u} |E_u|`` and ``kbar = max(theta, kappa |J| theta)``
(flow to the next jump, the jump, then the certified bound). Variation of
constants gives

    eps(t) = Phi(t, 0) eps(0) + int_0^t Phi(t, s) dF eps(s) ds
             + sum_{t_k <= t} Phi(t, t_k^+) dJ eps(t_k^-),

so for ``0 <= ρ < r``, with ``X(t) = sup_{τ <= t} e^{ρ τ} |eps(τ)|``,
``X(t) <= kappa |eps(0)| + g(ρ) X(t)`` where

    g(ρ) = kbar a / (r - ρ) + kappa b / (1 - e^{-(r - ρ) T}).

If ``g(ρ) < 1``: the perturbed system has rate ``ρ`` and transient
``kappa / (1 - g(ρ))``; the disturbance responses (zero initial error) obey
the same inequality at ``ρ = 0``: ``gamma / (1 - g(0))``. Both are rigorous
for the perturbation bounds.

Choices
-------
* ``a`` and ``b`` are the blocks the hop pattern drops, computed from the
  stored gains and bases (zero for the rungs that run on the full closed
  loop); they are carried rigorously, rate and constants.
* The rung runs at ``r = r0 + δ0`` with ``δ0 = min(1e-6 r0, margin / 2)``
  (``margin``: how far the spectral radius is below ``e^{-r0 T}``), so that
  the requested rate ``r0`` itself is kept (``ρ = r0``) when the dropped part
  is at rounding level; the constants change by about ``1e-6`` relative.
  Otherwise the largest ``ρ < r0`` with ``g(ρ) <= 1/2`` is certified, and the
  certificate says by how much the rate was lowered; when no ``ρ > 0`` works,
  it is refused, naming the worst block.
* Rounding is a *guard*, not carried in the rate: like every rung, the
  certificate is of the observer that the stored numbers define exactly,
  computed in floating point. A perturbation ``Δ_k`` of each period's map
  with ``|Δ_k| <= beta = 2 k u |J| |E_T|`` (``k`` the longest row of ``J``,
  at least ``n``; ``u`` the unit roundoff; a backward-error model, not
  interval arithmetic) enters the discrete form of the same lemma with loop
  gain ``kappa beta / (1 - e^{-r T})`` at rate 0. When it exceeds 1/2 with
  ``kappa`` the transient estimate of :mod:`multihop.precision` (a lower bound
  of the true transient: a loose rung must not refuse a sound design),
  perturbations at rounding level could destroy stability itself, the
  observer run in double precision is not the one certified, and the
  certificate is refused ("rounding alone defeats the certificate").
  :func:`multihop.conditioning` applies the same estimate at design time.
  Carrying ``beta`` in the rate was tried and rejected: on a near-defective
  design (a transient ``1e14``) it lowered a certified 0.99 to 0.45, far below
  what perturbations of that size can do to the spectrum.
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
    theta : float
        ``sup_{u <= T} e^{r u} |E_u|`` of the model's flow.
    jump_norm : float
        ``|J|`` of the model (upper bound).
    """

    flow: float
    jump: float
    theta: float
    jump_norm: float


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
    """Bounds ``a``, ``b`` between ``model`` (what a rung certified) and the stored design.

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
    theta = math.exp(rate * T) * float(sup_flow_norm(flows, T).max(initial=1.0))
    if model is ed and not ed.is_full and ed.upper_flow is not None:
        dflow = float(spectral_norms(ed.upper_flow).max(initial=0.0))
        djump = _sparse_norm(ed.upper_jump_sparse) if ed.upper_jump_sparse is not None else 0.0
    else:
        dflow = djump = 0.0
    return Perturbation(dflow, djump, theta, _sparse_norm(model.J_sparse))


def loop_gain(pert: Perturbation, kappa: float, rate: float, rho: float, T: float) -> float:
    """``g(ρ)`` of the lemma for a rung certified at ``rate`` (``inf`` if ``ρ >= rate``)."""
    d = rate - rho
    if d <= 0:
        return math.inf if (pert.flow or pert.jump) else 0.0
    kbar = max(pert.theta, kappa * pert.jump_norm * pert.theta)
    return kbar * pert.flow / d + kappa * pert.jump / -math.expm1(-d * T)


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
    from ..precision import REFUSE_RISK, rounding_risk

    T = ed.design.period
    risk, transient, beta = rounding_risk(ed.design, ed)
    if not risk <= REFUSE_RISK:
        raise CertificateError(_rounding_refusal(ed, risk, transient, beta))
    g0 = loop_gain(pert, kappa, rate_run, 0.0, T)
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
            raise CertificateError(_refusal(ed, kappa, g0))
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


def _refusal(ed: ErrorDynamics, kappa: float, g0: float) -> str:
    return (f"the stored design departs from the hop pattern of Lemma 1"
            f" ({describe_worst(ed)}) more than the certificate can absorb (kappa"
            f" {kappa:.3g}, loop gain {g0:.3g} >= {MAX_LOOP_GAIN:g} at every rate): redesign"
            " with `multihop design`")


def _rounding_refusal(ed: ErrorDynamics, risk: float, transient: float, beta: float) -> str:
    T = ed.design.period
    return (f"rounding alone defeats the certificate: the transient {transient:.3g} times the"
            f" rounding level {beta:.3g} of a period's map gives a loop gain {risk:.3g} > 0.5"
            f" even at rate 0 (`multihop.conditioning`): the gains are too large for double"
            f" precision at period T = {T:g}; use a shorter period or a lower rate (`multihop"
            " design` prints the longest safe period)")


def structure_problem(ed: ErrorDynamics) -> str | None:
    """One line naming the worst block when ``structure_residual > STRUCTURE_RTOL``, else None."""
    if not ed.structure_residual > STRUCTURE_RTOL:
        return None
    return (f"the stored design is not hop-triangular ({describe_worst(ed)} > tolerance"
            f" {STRUCTURE_RTOL:g}): its bases W are not a multi-hop decomposition of this"
            " plant and network; redesign with `multihop design`")
