"""Which rate a certificate can claim: the requested one whenever the spectrum allows.

Let ``rho`` be the spectral radius of the monodromy (from its diagonal blocks,
:mod:`multihop.errordyn`) and ``target = exp(-alpha T)``.

* ``rho < target``: the requested rate is certified (``eta_used = target``),
  however small the gap. No slack is taken: the exact rungs only need
  ``rho(e^{alpha T} M) < 1``.
* ``rho >= target`` (up to a relative ``1e-9``, the rounding of the diagonal
  blocks' eigenvalues): the requested rate is not reachable with a quadratic
  Lyapunov function when the radius is defective (the paper's own targets,
  equal radii on consecutive hops), so ``eta_used = rho (1 + slack)`` is used,
  capped at ``(1 + rho) / 2`` so that a stable design is never refused.
* ``rho >= 1``: not stable, :class:`CertificateError`.
"""

from __future__ import annotations

import math

import numpy as np

from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from ..gains import ObserverDesign

__all__ = ["DEFAULT_SLACK", "choose_rate", "design_radius"]

#: relative margin above a spectral radius that reaches the requested rate
DEFAULT_SLACK = 1e-2
#: relative tolerance to decide ``rho >= exp(-alpha T)`` (eigenvalue rounding)
RADIUS_RTOL = 1e-9


def design_radius(design: ObserverDesign) -> float:
    """Spectral radius of the monodromy from the design's diagnostics alone (``O(p)``).

    The monodromy is block triangular with diagonal blocks ``expm(Abar_{i,0} T)``,
    the consensus matrices ``Abar_{i,r}`` and ``expm(W_{i,l_i+1}^T A W_{i,l_i+1} T)``,
    whose radii the design and the decomposition already hold; this equals
    :attr:`multihop.ErrorDynamics.eta` without assembling any matrix.
    """
    T = design.period
    cands = [math.exp(a * T) for a in design.local_abscissa if np.isfinite(a)]
    cands += [r for row in design.consensus_radius for r in row]
    cands += [math.exp(max(z.real for z in ag.unobservable_eigenvalues) * T)
              for ag in design.decomposition.agents if len(ag.unobservable_eigenvalues)]
    return max(cands, default=0.0)


def choose_rate(ed: ErrorDynamics | ObserverDesign, alpha: float,
                slack: float = DEFAULT_SLACK) -> tuple[float, list[str]]:
    """``eta_used`` and the remarks explaining it (empty when the requested rate holds).

    Parameters
    ----------
    ed : ErrorDynamics or ObserverDesign
        Lemma 1's matrices, or the design (its radius is then computed
        without building them).
    alpha : float
        Requested rate.
    slack : float
        Relative margin above the spectral radius ``rho`` when ``rho`` reaches
        ``exp(-alpha T)``: ``eta_used = min(rho (1 + slack), (1 + rho) / 2)``.

    Returns
    -------
    eta_used : float
        The contraction per period the certificate uses.
    notes : list of str
        Why ``eta_used`` is above ``exp(-alpha T)`` (empty otherwise).

    Raises
    ------
    CertificateError
        ``slack`` not positive, or a spectral radius not below 1.

    Examples
    --------
    >>> from multihop import design, error_dynamics, examples
    >>> ed = error_dynamics(design(examples.paper(consensus="paper")))
    >>> eta, notes = choose_rate(ed, 1.0)
    >>> round(eta / ed.eta, 6), len(notes)     # the paper's radius: 1 % slack
    (1.01, 1)
    """
    if not slack > 0:
        raise CertificateError(f"`slack` must be > 0; got {slack}")
    if isinstance(ed, ErrorDynamics):
        T, rho = ed.design.period, ed.eta
    else:
        T, rho = ed.period, design_radius(ed)
    target = math.exp(-alpha * T)
    if not math.isfinite(rho) or rho >= 1:
        raise CertificateError(
            f"the error dynamics are not stable (spectral radius {rho:.6g} of the monodromy"
            " is not below 1): check Property 1 of the design")
    if rho < target * (1 - RADIUS_RTOL):
        return target, []
    eta_used = min(rho * (1 + slack), (1 + rho) / 2)
    return eta_used, [
        f"spectral radius {rho:.6g} of the monodromy reaches exp(-rate*T) = {target:.6g}:"
        f" eta' = {eta_used:.6g} is used, so the certified rate"
        f" {-math.log(eta_used) / T:.6g} is below the requested {alpha:g} (leave `consensus`"
        " out, or use radii below exp(-rate*T), to certify the requested rate)"
    ]
