"""The one result type of every certificate method, with typed per-method details."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["CascadeDetails", "Certificate", "CombinedDetails", "DirectDetails",
           "LyapunovDetails", "PaperDetails", "WorstCase"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DirectDetails:
    """How the exact (``"direct"``) rung reached its constants.

    Attributes
    ----------
    periods_kappa : int
        Periods searched for ``kappa`` (the search is exact: beyond them
        ``|(e^{rate T} M)^k| < 1`` makes every later value smaller).
    periods_d, periods_w : int
        Terms summed for ``gamma_c`` / ``gamma_d`` before the rigorous tail
        bound was added.
    grid : int
        Grid cells per period of the sup over the time since a jump.
    inflation : float
        Rigorous inflation factor of the norms between grid points.
    t_kappa : float
        Time (seconds) at which the sup defining ``kappa`` was reached.
    """

    periods_kappa: int
    periods_d: int
    periods_w: int
    grid: int
    inflation: float
    t_kappa: float


@dataclass(frozen=True)
class CascadeDetails:
    """How the structured (``"cascade"``) rung reached its constants.

    Attributes
    ----------
    blocks : int
        Non-empty ``(agent, hop)`` blocks of the comparison system.
    couplings : int
        Its non-zero off-diagonal entries.
    contraction : float
        Largest diagonal entry of the rate-weighted comparison matrix (below 1).
    periods : int
        Periods iterated before the tail bounds took over.
    grid : int
        Grid cells per period of the sup over the time since a jump.
    conversion : float
        Largest ``sqrt(cond(P_ir))`` of the block norms.
    lift : int
        Periods ``q`` of the exact powers ``M^q`` in the lifted comparison
        (:mod:`multihop.certificate.lifted`; 1: not lifted).
    """

    blocks: int
    couplings: int
    contraction: float
    periods: int
    grid: int
    conversion: float
    lift: int = 1


@dataclass(frozen=True)
class LyapunovDetails:
    """Constants of the Lyapunov rung (``V = |P^{1/2} expm(A_eps (T - tau)) eps|``).

    The names follow :mod:`multihop.certificate.lyapunov` (``E_s =
    expm(A_eps s)``).

    Attributes
    ----------
    P : ndarray, shape (N, N)
        The Lyapunov matrix (``Phi^T P Phi <= eta^2 P``).
    c1, c2 : float
        ``c1 |eps| <= V <= c2 |eps|``: ``c2 = max_s |P^{1/2} E_s|``,
        ``1/c1 = max_s |E_{-s} P^{-1/2}|``.
    c_C : float
        ``max_s |P^{1/2} E_s R|``: the growth of ``V`` per unit of ``|d|``.
    c_D : float
        ``|P^{1/2} E_T S|``: the jump of ``V`` per unit of ``|w|``.
    theta1, theta2 : float
        Rigorous bounds of the min / max of ``|expm(±A_eps s)|`` on ``[0, T]``.
    eta_verified : float
        The contraction ``|P^{1/2} Phi P^{-1/2}|`` actually verified for the
        ``P`` used (at most ``eta_used``).
    grid : int
        Grid cells per period of the maxima over ``s``.
    """

    P: Array = field(repr=False)
    c1: float
    c2: float
    c_C: float
    c_D: float
    theta1: float
    theta2: float
    eta_verified: float
    grid: int


@dataclass(frozen=True)
class PaperDetails:
    """Constants of Proposition 1 / Theorem 1 of the paper.

    The formulas are in :mod:`multihop.certificate.paper`.

    Attributes
    ----------
    P : ndarray, shape (N, N)
        The Lyapunov matrix of Proposition 1.
    c1, c2 : float
        ``sqrt(lambda_min(P)) theta1`` and ``sqrt(lambda_max(P)) theta2``.
    M : float
        ``lambda_max theta2 / (sqrt(lambda_min) theta1)``.
    c_C, c_D : float
        ``M |R|`` and ``M |S|``.
    theta1, theta2 : float
        ``1 / max_s |expm(-A_eps s)|`` and ``max_s |expm(A_eps s)|`` on ``[0, T]``.
    grid : int
        Grid cells per period of the maxima over ``s``.
    """

    P: Array = field(repr=False)
    c1: float
    c2: float
    M: float
    c_C: float
    c_D: float
    theta1: float
    theta2: float
    grid: int


@dataclass(frozen=True)
class CombinedDetails:
    """The best rigorous value of each constant over several rungs (same rate).

    Valid because each constant bounds its own part of the (linear) error
    response.

    Attributes
    ----------
    sources : dict of str to str
        ``"kappa"``, ``"gamma_c"``, ``"gamma_d"`` -> the rung (method) that
        gave it.
    """

    sources: dict[str, str]


Details = DirectDetails | CascadeDetails | LyapunovDetails | PaperDetails | CombinedDetails


@dataclass(frozen=True)
class Certificate:
    """Constants of the ISS bound of Theorem 1.

    ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_c ||d||_inf + gamma_d ||w||_inf``
    for every initial error and all disturbances (``|d|``, ``|w|``: sup over
    time of the Euclidean norm of the stacked vectors; ``e`` stacked over agents).

    Attributes
    ----------
    method : str
        ``"direct"``, ``"cascade"``, ``"lyapunov"``, ``"paper"`` or
        ``"best"`` (best constant per part over the rungs computed).
    rate : float
        Certified exponential rate ``-ln(eta_used) / T``.
    requested_rate : float
        The alpha asked for.
    eta : float
        Spectral radius of the monodromy ``Phi`` (from its triangular structure).
    eta_used : float
        ``exp(-rate T)`` (``>= eta``).
    kappa, gamma_c, gamma_d : float
        Constants of the bound.
    details : DirectDetails | CascadeDetails | LyapunovDetails | PaperDetails | CombinedDetails
        Method-specific diagnostics.
    notes : tuple of str
        Human-readable remarks (the method in words, why the rate is lower ...).
    kind : str
        ``"worst-case"``: the bound holds for every trajectory.
    covers : dict
        Network imperfections covered (``{}``: the ideal network of the paper).
    seconds : float
        Wall time spent computing this certificate.
    estimated_seconds : float or None
        What the rung's cost model predicted (``None`` where none applies).
    """

    method: str
    rate: float
    requested_rate: float
    eta: float
    eta_used: float
    kappa: float
    gamma_c: float
    gamma_d: float
    details: Details
    notes: tuple[str, ...] = ()
    kind: str = "worst-case"
    covers: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    estimated_seconds: float | None = None

    def bound(
        self, t: float | Array, e0: float, d_inf: float = 0.0, w_inf: float = 0.0
    ) -> float | Array:
        """Evaluate the ISS bound at time(s) ``t`` for ``|e(0)| = e0``, ``|d|∞``, ``|w|∞``.

        Examples
        --------
        >>> c = Certificate("direct", 1.0, 1.0, 0.9, 0.9, 2.0, 3.0, 4.0,
        ...                 CombinedDetails({}))
        >>> round(c.bound(0.0, 1.0, 0.1, 0.1), 12)
        2.7
        """
        t = np.asarray(t, dtype=float)
        val = self.kappa * np.exp(-self.rate * t) * e0 + self.gamma_c * d_inf \
            + self.gamma_d * w_inf
        return float(val) if val.ndim == 0 else val

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (no ``inf``/``nan``: ``None``); matrices left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "details":
                continue
            out[f.name] = _plain(getattr(self, f.name))
        det = {k: _plain(v) for k, v in asdict(self.details).items()
               if not isinstance(v, np.ndarray)}
        out["details"] = det
        out["notes"] = list(self.notes)
        return out


def _plain(v: Any) -> Any:
    if isinstance(v, bool | str) or v is None:
        return v
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True)
class WorstCase:
    """Achieved worst cases (lower bounds) for the three parts of the ISS bound.

    Attributes
    ----------
    kappa : float
        Largest ``|e(t)| e^{rate t} / |e(0)|`` reached from the worst initial
        error found.
    gamma_c : float
        Largest error per unit of ``||d||_inf`` (process and measurement noise).
    gamma_d : float
        Largest error per unit of ``||w||_inf`` (communication noise).
    t_kappa : float
        Time (seconds) at which ``kappa`` was reached.
    horizon : int
        Powers of the monodromy used (periods searched, plus one).
    """

    kappa: float
    gamma_c: float
    gamma_d: float
    t_kappa: float
    horizon: int
