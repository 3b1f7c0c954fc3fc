"""Is double precision enough for this design? Gain size, rounding level, the longest safe period.

Long periods with fast modes make the consensus gains and the transient huge:
a fast stable mode of a hop's subspace gives ``N_{i,j,r} ~ e^{|λ| T}``, a fast
unstable one a transient ``~ e^{λ T}`` per hop. Rounding perturbs every stored
or computed entry of the jump by about ``u |N|`` (``u`` the unit roundoff),
and the transient amplifies that perturbation; past about ``1`` it can
destroy the hop-triangular structure the certificate relies on, and the
observer that is actually run is no longer the one designed (its monodromy
may even be unstable). :func:`multihop.certify` decides this rigorously
(:mod:`multihop.certificate.perturbation`); this module *estimates* it at
design time, cheaply, to tell the user early and what to change.

Estimate
--------
The certificate refuses when ``kappa beta / (1 - e^{-r T})`` exceeds 1/2
(:mod:`multihop.certificate.perturbation`, ``beta = 2 k u |J| |E_T|`` the
rounding of one period's map): perturbations at rounding level could then
destroy stability itself.
At design time ``kappa`` is estimated by ``transient``: on networks with
``n p <= DENSE_ESTIMATE`` error states the largest ``e^{r k T} |M^k|`` over
the first periods (a lower bound of the true transient, from the stored
monodromy ``M`` and the flows at eight points of each period); beyond,
``prod_r max(1, max_i |E_{i,r}| max(1, |N_{i,r}|))`` over the hops
(``E_{i,r} = expm(W_{i,r}^T A W_{i,r} T)``), the growth of one period through
each hop of the cascade. ``risk = transient beta e^{r T} /
(r T)``; the design is called safe when ``risk <= SAFE_RISK``, which is where
the certificate keeps the requested rate if the estimate is right. It is an
estimate, not a bound: :func:`multihop.certify` is the judge, and refuses
with one line what it cannot carry.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errordyn import ErrorDynamics, error_dynamics
from .gains import ObserverDesign, design

__all__ = ["REFUSE_RISK", "SAFE_RISK", "Conditioning", "conditioning", "rounding_risk"]

#: estimated risk above which :func:`multihop.certify` refuses ("rounding alone defeats ...")
REFUSE_RISK = 0.5
#: largest estimated risk called safe (ten times below where the certificate refuses:
#: the transient estimate is a lower bound)
SAFE_RISK = 0.05
#: largest ``n p`` for which the transient is estimated from the dense monodromy
DENSE_ESTIMATE = 400
UNIT_ROUNDOFF = float(np.finfo(float).eps) / 2


@dataclass(frozen=True)
class Conditioning:
    """How far double precision is from destroying the design's structure.

    Attributes
    ----------
    gain : float
        Largest gain norm ``max(|L_i|, |N_{i,j,r}|)``.
    rounding : float
        ``beta = 2 k u |J| |E_T|``: the rounding level of one period's map.
    transient : float
        Estimated transient amplification (module docstring).
    risk : float
        ``transient beta / (1 - e^{-r T})``.
    safe : bool
        ``risk <= SAFE_RISK``.
    period : float
        The design's period.
    safe_period : float or None
        The longest period (found by bisection on re-designs) whose risk is
        safe, when this one is not; ``None`` when safe or when none was found.
    lower_rate_safe : bool or None
        Whether half the rate is safe at this period (``None`` when safe).
    """

    gain: float
    rounding: float
    transient: float
    risk: float
    safe: bool
    period: float
    safe_period: float | None = None
    lower_rate_safe: bool | None = None

    @property
    def message(self) -> str:
        """One line for the user (empty when safe)."""
        if self.safe:
            return ""
        fixes = []
        if self.safe_period is not None:
            fixes.append(f"a period <= {self.safe_period:.3g} s (--set"
                         f" network.period={self.safe_period:.3g})")
        if self.lower_rate_safe:
            fixes.append("a lower rate (half the rate is safe)")
        fix = "; use " + " or ".join(fixes) if fixes else "; shorten the period"
        return (f"the gains are ill-conditioned for double precision at T = {self.period:g} s:"
                f" largest gain {self.gain:.3g}, rounding level {self.rounding:.3g}, estimated"
                f" transient {self.transient:.3g} (risk {self.risk:.3g} > {SAFE_RISK:g});"
                f" rounding alone may destroy the certified structure, and `certify` refuses"
                f" what it cannot carry{fix}")


def _estimate(obs: ObserverDesign, dynamics: ErrorDynamics | None = None
              ) -> tuple[float, float, float]:
    """``gain``, ``beta`` and the transient estimate of the module docstring."""
    sc, dec = obs.scenario, obs.decomposition
    A, T, n, r = sc.plant.A, obs.period, sc.n, obs.rate
    gain = max([1.0, *(float(np.linalg.norm(L, 2)) for L in obs.L if L.size),
                *(float(np.linalg.norm(g.gain, 2)) for row in obs.N for g in row
                  if g.gain.size)])
    if n * sc.p <= DENSE_ESTIMATE:
        ed = (error_dynamics(obs) if dynamics is None else dynamics).full
        J = ed.J_sparse
        absJ = abs(J)
        jnorm = math.sqrt(float(absJ.sum(axis=0).max()) * float(absJ.sum(axis=1).max()))
        E = ed.agent_flows(np.array([T]))[0]
        E_T = max(1.0, max(float(np.linalg.norm(e, 2)) for e in E))
        k = max(n, int(np.diff(J.indptr).max(initial=1)))
        beta = 2 * k * UNIT_ROUNDOFF * jnorm * E_T
    else:  # no Lemma-1 matrices: |J| <= 1 + 2 sum_j |N_ijr| per agent, E_T per agent
        jnorm = 1.0 + 2.0 * max(
            (sum(float(np.linalg.norm(g.gain, 2)) for g in row if g.gain.size) for row in obs.N),
            default=0.0)
        E_T = 1.0
        for i, ag in enumerate(dec.agents):
            Acl = A - (ag.W[0] @ obs.L[i] @ sc.agents[i].C if obs.L[i].size else 0.0)
            E_T = max(E_T, float(np.linalg.norm(sla.expm(Acl * T), 2)))
        k = n * (1 + max((len(sc.in_neighbours[i]) for i in range(sc.p)), default=0))
        beta = 2 * k * UNIT_ROUNDOFF * jnorm * E_T
    if n * sc.p <= DENSE_ESTIMATE:
        M = np.asarray(J @ ed.dense_blocks(E)) * math.exp(r * T)
        s = np.linspace(0.0, T, 9)[1:]
        Es = [ed.dense_blocks(x) * math.exp(r * t) for x, t in zip(ed.agent_flows(s), s,
                                                                    strict=True)]
        X = np.eye(ed.size)
        transient = 1.0
        for _ in range(2 * (dec.max_hop + 2) + 8):
            for Y in Es:  # inside the period: e^{r (kT + s)} |E_s M^k|
                transient = max(transient, float(np.linalg.norm(Y @ X, 2)))
            X = M @ X
            if not np.all(np.isfinite(X)):
                return gain, beta, math.inf
        return gain, beta, transient
    per_hop = np.ones(dec.max_hop + 2)
    for i, ag in enumerate(dec.agents):
        for h in range(ag.hops + 2):
            Wr = ag.W[h]
            if not Wr.shape[1]:
                continue
            gs = [g.gain for g in obs.N[i] if g.hop == h and g.gain.size]
            nr = float(np.linalg.norm(np.hstack(gs), 2)) if gs else 0.0
            growth = float(np.linalg.norm(sla.expm(Wr.T @ A @ Wr * T), 2))
            per_hop[h] = max(per_hop[h], growth * max(1.0, nr))
    return gain, beta, float(np.prod(per_hop))


def _risk(obs: ObserverDesign, beta: float, transient: float) -> float:
    return transient * beta / -math.expm1(-obs.rate * obs.period)


def rounding_risk(obs: ObserverDesign, dynamics: ErrorDynamics | None = None
                  ) -> tuple[float, float, float]:
    """``(risk, transient, beta)`` of the module docstring for a design.

    ``dynamics``: the design's Lemma-1 matrices, if already built.

    :func:`multihop.certify` refuses a design whose risk exceeds
    :data:`REFUSE_RISK`; :func:`conditioning` calls it safe below
    :data:`SAFE_RISK`.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> risk, transient, beta = rounding_risk(design(example_scenario("paper")))
    >>> risk < SAFE_RISK, transient >= 1
    (True, True)
    """
    _, beta, transient = _estimate(obs, dynamics)
    return _risk(obs, beta, transient), transient, beta


def _risk_at(obs: ObserverDesign, period: float, rate: float | None = None) -> float:
    sc = obs.scenario
    new = sc.replace(network=dataclasses.replace(sc.network, period=period), simulation=None)
    if rate is not None:
        new = new.replace(design=dataclasses.replace(new.design, rate=rate))
    try:
        d = design(new)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return math.inf
    _, beta, transient = _estimate(d)
    return _risk(d, beta, transient)


def conditioning(obs: ObserverDesign, *, search: bool = True) -> Conditioning:
    """Estimate whether rounding can destroy the design's structure, and what helps.

    Parameters
    ----------
    obs : ObserverDesign
        The design.
    search : bool
        When unsafe, re-design at shorter periods (bisection, about 12
        designs) for the longest safe one, and at half the rate.

    Returns
    -------
    Conditioning

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> c = conditioning(design(example_scenario("paper")))
    >>> c.safe, c.message
    (True, '')
    """
    gain, rounding, transient = _estimate(obs)
    risk = _risk(obs, rounding, transient)
    T = obs.period
    if risk <= SAFE_RISK or not math.isfinite(T):
        return Conditioning(gain, rounding, transient, risk, True, T)
    safe_T: float | None = None
    lower: bool | None = None
    if search:
        lo, hi = 0.0, T
        for _ in range(12):
            mid = 0.5 * (lo + hi) if lo > 0 else hi / 4
            if _risk_at(obs, mid) <= SAFE_RISK:
                lo = mid
            else:
                hi = mid
            if lo == 0 and hi < T * 1e-4:
                break
        safe_T = lo if lo > 0 else None
        lower = _risk_at(obs, T, rate=obs.rate / 2) <= SAFE_RISK
    return Conditioning(gain, rounding, transient, risk, False, T, safe_T, lower)
