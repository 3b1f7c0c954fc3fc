"""ISS certificates (Theorem 1, paper Sec. VI): a ladder of three rigorous methods.

All methods return a :class:`Certificate` with the certified ``rate`` and the
constants of ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C |d| + gamma_D |w|``:

``"paper"``
    The recipe of Proposition 1 / Theorem 1, kept for reference (honest about
    the radius, see below). Very conservative.
``"lyapunov"``
    ``V = sqrt(eps^T Pbar(tau) eps)`` with ``P`` well conditioned (Lyapunov
    equation in per-hop scaled coordinates, the scaling chosen to minimise
    ``cond(P)``) and the tight bounds ``|grad V| <= sqrt(lambda_max(Pbar))``.
``"direct"`` (default)
    No Lyapunov function: ``kappa = sup_t |Phi(t,0)| e^{rate t}`` and the
    induced gains from the exact transition matrices (:mod:`multihop.direct`).
    The tightest; within a few percent of the worst case found for the initial
    and the communication parts (:mod:`multihop.tightness`).

The rate
--------
Every method certifies the same rate (see "Where the paper is not honest").

Recipe (Proposition 1 and the proof of Theorem 1)
-------------------------------------------------
``V(eps, tau) = sqrt(eps^T expm(A_eps^T (T-tau)) P expm(A_eps (T-tau)) eps)``
with ``Phi^T P Phi <= eta'^2 P``, ``Phi = expm(A_eps T) J_eps``. Then

* ``c1 = sqrt(lambda_min(P)) theta1``, ``c2 = sqrt(lambda_max(P)) theta2`` with
  ``theta2 = max_{s in [0,T]} |expm(A_eps s)|`` and
  ``theta1 = 1 / max_{s in [0,T]} |expm(-A_eps s)|``;
* ``M = lambda_max theta2 / (sqrt(lambda_min) theta1)`` (the paper's gradient
  bound), ``c_C = M |R|``, ``c_D = M |S|``;
* ``kappa = c2 / (c1 eta')``, ``gamma_C = T c_C / (c1 (1 - eta'))``,
  ``gamma_D = c_D / (c1 (1 - eta'))``, and the certified rate is
  ``-ln(eta') / T``.

Where the paper is not honest
-----------------------------
*The radius.* A ``P > 0`` with ``Phi^T P Phi < eta^2 P`` (strict, as the paper
writes) exists only for ``eta > rho(Phi)``; with ``<=`` it exists for
``eta = rho`` only when the eigenvalues of modulus ``rho`` are semisimple. The
paper's own example (consensus radius exactly ``exp(-alpha T)`` on every hop)
has Jordan chains at the radius. We therefore use
``eta' = exp(-alpha T)`` when ``rho <= exp(-alpha T) / (1 + slack)`` and
``eta' = rho (1 + slack)`` otherwise (``slack`` default 1e-2), so the certified
rate may be *below* the requested one; a warning says so. ``P`` is the
solution of ``(Phi/eta')^T P (Phi/eta') - P = -I``, which then satisfies the
strict inequality.

*Max over tau on a grid.* ``theta1, theta2`` are maxima over ``[0, T]``. We
evaluate ``|expm(B s_k)|`` on ``K`` grid points ``s_k = k h`` and bound between
them rigorously: for ``s in [s_k, s_k + h]``,
``|expm(B s)| <= |expm(B s_k)| exp(max(mu(B), 0) h)`` with ``mu`` the
logarithmic 2-norm ``lambda_max((B + B^T)/2)``. The flow does not couple
agents, so ``|expm(A_eps s)| = max_i |expm((A - W_{i,0} L_i C_i) s)|``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .design import ObserverDesign
from .errordyn import ErrorDynamics, error_dynamics

__all__ = ["METHODS", "Certificate", "certified_rate", "certify", "certify_all",
           "max_expm_norm"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Certificate:
    """Constants of the ISS bound.

    ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_c ||d||_inf + gamma_d ||w||_inf``.

    Attributes
    ----------
    method : str
        How the constants were obtained: ``"direct"``, ``"lyapunov"`` or
        ``"paper"`` (see the module notes); ``notes[0]`` says it in words.
    rate : float
        Certified exponential rate ``-ln(eta_used) / T``.
    requested_rate : float
        The alpha asked for.
    eta : float
        Spectral radius of ``Phi`` (from its triangular structure).
    eta_used : float
        The ``eta'`` of the Lyapunov inequality (``>= eta``).
    kappa, gamma_c, gamma_d : float
        Constants of the bound (``|d|``, ``|w|``: sup over time of the
        Euclidean norm of the stacked vectors).
    P : ndarray
        Lyapunov matrix (None for methods without one).
    c1, c2, M, theta1, theta2, c_C, c_D : float
        Intermediate constants of Proposition 1 (NaN where a method has none).
    grid_points : int
        Grid used for the maxima over ``tau`` (with the rigorous inflation).
    notes : tuple of str
        Human-readable remarks (e.g. why the certified rate is lower).
    """

    method: str
    rate: float
    requested_rate: float
    eta: float
    eta_used: float
    kappa: float
    gamma_c: float
    gamma_d: float
    P: Array | None
    c1: float
    c2: float
    M: float
    theta1: float
    theta2: float
    c_C: float
    c_D: float
    grid_points: int
    notes: tuple[str, ...]

    def bound(
        self, t: float | Array, e0: float, d_inf: float = 0.0, w_inf: float = 0.0
    ) -> float | Array:
        """Evaluate the ISS bound at time(s) ``t`` for ``|e(0)| = e0``, ``|d|∞``, ``|w|∞``.

        Examples
        --------
        >>> c = Certificate("x", 1.0, 1.0, 0.9, 0.9, 2.0, 3.0, 4.0, None, 1, 1, 1, 1, 1, 1, 1,
        ...                 8, ())
        >>> round(c.bound(0.0, 1.0, 0.1, 0.1), 12)
        2.7
        """
        t = np.asarray(t, dtype=float)
        val = self.kappa * np.exp(-self.rate * t) * e0 + self.gamma_c * d_inf \
            + self.gamma_d * w_inf
        return float(val) if val.ndim == 0 else val

    def as_dict(self) -> dict[str, object]:
        """Scalars of the certificate, for JSON output."""
        keys = ("method", "rate", "requested_rate", "eta", "eta_used", "kappa", "gamma_c",
                "gamma_d", "c1", "c2", "M", "theta1", "theta2", "c_C", "c_D", "grid_points")
        out: dict[str, object] = {
            k: (v if isinstance(v, str) else float(v) if k != "grid_points" else int(v))
            for k in keys for v in [getattr(self, k)]
        }
        out["notes"] = list(self.notes)
        return out


def max_expm_norm(B: Array, T: float, grid: int = 64) -> float:
    """Rigorous upper bound on ``max_{s in [0, T]} |expm(B s)|_2``.

    Evaluates on ``grid + 1`` points and inflates by ``exp(max(mu(B), 0) h)``,
    ``mu`` the logarithmic 2-norm, which bounds the growth between points.

    Examples
    --------
    >>> round(max_expm_norm(np.array([[-1.0]]), 1.0), 9)
    1.0
    >>> round(max_expm_norm(np.array([[1.0]]), 1.0), 3) >= round(math.e, 3)
    True
    """
    if B.size == 0:
        return 1.0
    h = T / grid
    step = sla.expm(B * h)
    E = np.eye(B.shape[0])
    best = 1.0
    for _ in range(grid):
        E = E @ step
        best = max(best, float(np.linalg.norm(E, 2)))
    mu = float(np.max(np.linalg.eigvalsh((B + B.T) / 2)))
    # E accumulates products: inflate a little for the rounding of repeated products too
    return float(best * math.exp(max(mu, 0.0) * h) * (1 + 64 * grid * np.finfo(float).eps))


METHODS = ("direct", "lyapunov", "paper")


def certified_rate(design: ObserverDesign, *, slack: float = 1e-2,
                   dynamics: ErrorDynamics | None = None) -> float:
    """The rate every method of :func:`certify` certifies for this design (no constants).

    Examples
    --------
    >>> import warnings
    >>> from multihop.scenario import example_scenario
    >>> from multihop.design import design as make_design
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     round(certified_rate(make_design(example_scenario("paper"))), 4)
    0.9005
    """
    ed = error_dynamics(design) if dynamics is None else dynamics
    eta_used, _ = _choose_rate(ed, design.rate, slack)
    return -math.log(eta_used) / design.period


def _choose_rate(ed: ErrorDynamics, alpha: float, slack: float) -> tuple[float, list[str]]:
    """``eta'`` of the module notes and the remarks explaining it."""
    T = ed.design.period
    target = math.exp(-alpha * T)
    rho = ed.eta
    if rho * (1 + slack) <= target:
        return target, []
    eta_used = rho * (1 + slack)
    if eta_used >= 1:
        raise ValueError(f"the error dynamics are not stable (spectral radius {rho:.6g})")
    return eta_used, [
        f"spectral radius {rho:.6g} of the monodromy is not below exp(-rate*T) ="
        f" {target:.6g} with margin: eta' = {eta_used:.6g} is used, so the certified"
        f" rate {-math.log(eta_used) / T:.6g} is below the requested {alpha:g}"
    ]


def _flow_bounds(design: ObserverDesign, grid: int) -> tuple[float, float]:
    """``theta1, theta2`` of Proposition 1 (rigorous maxima over ``[0, T]``)."""
    sc, T = design.scenario, design.period
    th2 = th_inv = 1.0
    for i, ag in enumerate(design.decomposition.agents):
        Acl = sc.plant.A - ag.W[0] @ design.L[i] @ sc.agents[i].C
        th2 = max(th2, max_expm_norm(Acl, T, grid))
        th_inv = max(th_inv, max_expm_norm(-Acl, T, grid))
    return 1.0 / th_inv, th2


def _lyapunov_P(Phi: Array, eta: float, D: Array) -> Array:
    """``P = D Pt D`` with ``(Phit/eta)^T Pt (Phit/eta) - Pt = -I``, ``Phit = D Phi D^-1``."""
    Phit = (D[:, None] * Phi) / D[None, :]
    Pt = sla.solve_discrete_lyapunov((Phit / eta).T, np.eye(Phi.shape[0]))
    P = D[:, None] * ((Pt + Pt.T) / 2) * D[None, :]
    return (P + P.T) / 2


def _paper(design, ed, eta_used, grid):  # type: ignore[no-untyped-def]
    T = design.period
    P = _lyapunov_P(ed.monodromy(), eta_used, np.ones(ed.size))
    lam = np.linalg.eigvalsh(P)
    lam_m, lam_M = float(lam[0]), float(lam[-1])
    if not lam_m > 0:
        raise ValueError(
            "the Lyapunov matrix P is not positive definite in double precision"
            f" (lambda_min = {lam_m:.3g}); the paper's recipe breaks down on this network:"
            " use method='direct'")
    th1, th2 = _flow_bounds(design, grid)
    c1, c2 = math.sqrt(lam_m) * th1, math.sqrt(lam_M) * th2
    M = lam_M * th2 / (math.sqrt(lam_m) * th1)
    nR = float(np.linalg.norm(ed.R, 2)) if ed.R.size else 0.0
    nS = float(np.linalg.norm(ed.S, 2)) if ed.S.size else 0.0
    cC, cD = M * nR, M * nS
    return dict(kappa=c2 / (c1 * eta_used), gamma_c=T * cC / (c1 * (1 - eta_used)),
                gamma_d=cD / (c1 * (1 - eta_used)), P=P, c1=c1, c2=c2, M=M, theta1=th1,
                theta2=th2, c_C=cC, c_D=cD)


def _lyapunov(design, ed, eta_used, grid):  # type: ignore[no-untyped-def]
    Phi = ed.monodromy()
    hop = np.empty(ed.size)
    for _, r, a, b in ed.blocks:
        hop[a:b] = r
    best = None
    for c in (1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0):
        D = c ** (-hop)
        try:
            P = _lyapunov_P(Phi, eta_used, D)
            if not np.all(np.isfinite(P)):
                continue
            lam = np.linalg.eigvalsh(P)
        except (np.linalg.LinAlgError, ValueError):
            continue
        if lam[0] > 0 and np.all(np.isfinite(lam)):
            cond = lam[-1] / lam[0]
            if best is None or cond < best[0]:
                best = (cond, P)
    if best is None:
        raise ValueError("no positive definite Lyapunov matrix found in double precision;"
                         " use method='direct'")
    P = best[1]
    try:
        return _lyapunov_constants(design, ed, eta_used, grid, P)
    except np.linalg.LinAlgError as err:
        raise ValueError(f"the Lyapunov certificate failed numerically ({err});"
                         " use method='direct'") from err


def _lyapunov_constants(design, ed, eta_used, grid, P):  # type: ignore[no-untyped-def]
    T = design.period
    w, V = np.linalg.eigh(P)
    Ph = (V * np.sqrt(w)) @ V.T  # P^{1/2}
    Pmh = (V / np.sqrt(w)) @ V.T  # P^{-1/2}
    h = T / grid
    s = np.linspace(0.0, T, grid + 1)
    E = [ed.flow_matrix(x) for x in s]
    Einv = [ed.flow_matrix(-x) for x in s]
    A = np.asarray(ed.A_eps)
    mu_p = max(0.0, float(np.linalg.eigvalsh((A + A.T) / 2)[-1]))
    mu_m = max(0.0, float(np.linalg.eigvalsh(-(A + A.T) / 2)[-1]))
    # Pbar(tau) = E_s^T P E_s with s = T - tau; E_{s_j + δ} = E_{s_j} E_δ, |E_δ| <= e^{mu+ h}
    c2 = max(float(np.linalg.norm(Ph @ X, 2)) for X in E) * math.exp(mu_p * h)
    inv = max(float(np.linalg.norm(X @ Pmh, 2)) for X in Einv) * math.exp(mu_m * h)
    c1 = 1.0 / inv
    cC = (max(float(np.linalg.norm(Ph @ X @ ed.R, 2)) for X in E) * math.exp(mu_p * h)
          if ed.R.size else 0.0)
    # the jump lands at tau = 0: |grad V(., 0)^T S w| <= |Pbar(0)^{1/2} S| |w|
    cD = float(np.linalg.norm(Ph @ E[-1] @ ed.S, 2)) if ed.S.size else 0.0
    th1, th2 = _flow_bounds(design, grid)
    return dict(kappa=c2 / (c1 * eta_used), gamma_c=T * cC / (c1 * (1 - eta_used)),
                gamma_d=cD / (c1 * (1 - eta_used)), P=P, c1=c1, c2=c2, M=c2, theta1=th1,
                theta2=th2, c_C=cC, c_D=cD)


def _direct(design, ed, eta_used, grid):  # type: ignore[no-untyped-def]
    from .direct import direct_constants

    rate = -math.log(eta_used) / design.period
    dc = direct_constants(ed, rate, grid=grid)
    nan = math.nan
    return dict(kappa=dc.kappa, gamma_c=dc.gamma_c, gamma_d=dc.gamma_d, P=None, c1=nan,
                c2=nan, M=nan, theta1=nan, theta2=dc.theta2, c_C=nan, c_D=nan,
                grid_points=dc.grid)


_RUNGS = {"paper": (_paper, 64), "lyapunov": (_lyapunov, 64), "direct": (_direct, None)}


def certify(
    design: ObserverDesign,
    *,
    method: str = "direct",
    slack: float = 1e-2,
    grid: int | None = None,
    dynamics: ErrorDynamics | None = None,
) -> Certificate:
    """ISS certificate (Theorem 1) for a designed observer.

    Parameters
    ----------
    design : ObserverDesign
    method : {"direct", "lyapunov", "paper"}
        See the module notes; ``"direct"`` is the tightest.
    slack : float
        Relative margin above the spectral radius when it reaches the requested
        ``exp(-rate T)`` (see the module notes).
    grid : int, optional
        Grid points per period for the maxima over ``tau`` (default 64; for
        ``"direct"`` 32, fewer on large networks); always with a rigorous bound
        between the points.
    dynamics : ErrorDynamics, optional
        Reuse precomputed Lemma-1 matrices.

    Returns
    -------
    Certificate

    Raises
    ------
    ValueError
        Unknown method, or a method that breaks down numerically (the message
        says which method to use instead).

    Examples
    --------
    >>> import warnings
    >>> from multihop.scenario import example_scenario
    >>> from multihop.design import design as make_design
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     obs = make_design(example_scenario("paper"))
    ...     paper, direct = certify(obs, method="paper"), certify(obs)
    >>> direct.rate == paper.rate < 1.0   # the paper's radius is defective
    True
    >>> direct.kappa < paper.kappa / 100
    True
    """
    if method not in _RUNGS:
        raise ValueError(f"unknown certificate method {method!r}; available:"
                         f" {', '.join(METHODS)}")
    if not slack > 0:
        raise ValueError(f"`slack` must be > 0; got {slack}")
    ed = error_dynamics(design) if dynamics is None else dynamics
    T, alpha = design.period, design.rate
    eta_used, notes = _choose_rate(ed, alpha, slack)
    fn, default_grid = _RUNGS[method]
    consts = fn(design, ed, eta_used, grid or default_grid)
    grid_points = int(consts.pop("grid_points", grid or default_grid))
    rate = -math.log(eta_used) / T
    if notes:
        warnings.warn(notes[-1], stacklevel=2)
    labels = {"paper": "paper: Proposition 1 / Theorem 1 (reference)",
              "lyapunov": "lyapunov: well-conditioned P, tight gradient bounds",
              "direct": "direct: exact transition matrices"}
    return Certificate(method=method, rate=rate, requested_rate=alpha, eta=ed.eta,
                       eta_used=eta_used, grid_points=grid_points,
                       notes=(labels[method], *notes), **consts)


def certify_all(design: ObserverDesign, **kwargs: object) -> dict[str, Certificate]:
    """Every method that succeeds, keyed by name (failures are left out, with a warning)."""
    ed = error_dynamics(design)
    out = {}
    for m in METHODS:
        try:
            out[m] = certify(design, method=m, dynamics=ed, **kwargs)  # type: ignore[arg-type]
        except ValueError as err:
            warnings.warn(f"certificate method {m!r} failed: {err}", stacklevel=2)
    return out
