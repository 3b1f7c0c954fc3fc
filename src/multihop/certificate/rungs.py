"""The certificate rungs as small registered objects: name, label, cost, constants.

A rung is a :class:`Rung`: its ``name`` (``--method``), a one-line
``label``, whether it runs on the full closed loop as stored
(``full_model``) or relies on the hop pattern (then the ladder carries the
dropped part, :mod:`.perturbation`), a cost ``estimate`` and ``run``, which
returns typed :class:`Constants`. The built-in rungs are listed, tightest
first, in :data:`RUNGS`; :func:`register` adds one (it then appears in
``certify(method=name)``, ``certify_all`` and ``multihop certify --method all``).
Adding a rung touches its own module and this registry.

Examples
--------
>>> [r.name for r in rungs()]
['direct', 'cascade', 'lyapunov', 'paper']
>>> rung("direct").full_model
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .cascade import cascade_constants
from .direct import DIRECT_LIMIT, direct_constants, direct_grid
from .lyapunov import lyapunov_constants
from .paper import paper_constants

__all__ = ["RUNGS", "Constants", "Rung", "register", "rung", "rungs", "unregister"]

Progress = Callable[[float], None]


@dataclass(frozen=True)
class Constants:
    """What a rung returns: the constants of Theorem 1 at its rate, and how.

    Attributes
    ----------
    kappa, gamma_c, gamma_d : float
        ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C ||d|| + gamma_D ||w||``.
    details : object
        The rung's typed details (:class:`~multihop.certificate.DirectDetails`, ...).
    """

    kappa: float
    gamma_c: float
    gamma_d: float
    details: Any


@dataclass(frozen=True)
class Rung:
    """One certificate rung.

    Attributes
    ----------
    name : str
        ``method=`` name.
    label : str
        One line for the certificate's notes.
    full_model : bool
        Runs on :attr:`multihop.ErrorDynamics.full` (never needs the hop pattern).
    estimate : callable
        ``estimate(ed, rate) -> seconds`` (``inf`` beyond its size limit).
    run : callable
        ``run(ed, rate, grid, progress) -> Constants``.
    """

    name: str
    label: str
    full_model: bool
    estimate: Callable[[ErrorDynamics, float], float]
    run: Callable[[ErrorDynamics, float, int | None, Progress], Constants]


def _dense_guard(name: str, ed: ErrorDynamics) -> None:
    if ed.size > DIRECT_LIMIT:
        raise CertificateError(f"the {name} rung is dense and limited to n p <= {DIRECT_LIMIT}"
                               f" error states (here {ed.size}); use method='cascade'")


def _direct_estimate(ed: ErrorDynamics, rate: float) -> float:
    """Seconds of the direct rung: ``0.1 + c (grid + 8) K (n p / 16)^1.65`` (CPU).

    ``K`` estimates the periods the rung will sum (the kappa search runs until
    ``|(e^{rT} M)^k| < 1``, each sum until its tail is ``1e-4`` of it):
    ``K = 3 (ln kappa + ln 1e4) / -ln(rho e^{rT}) + 3 depth``, with ``rho`` the
    spectral radius and ``kappa`` the largest ``|(e^{rT} M)^k|`` over the first
    periods (dense products, only up to 400 error states; 1 beyond). ``grid``
    is the grid the rung will use (:func:`~multihop.certificate.direct.direct_grid`).
    ``c = 0.9e-5`` s was fitted on the hard cases of ``benchmarks.certificate_hard``
    on a 2-core machine, one BLAS thread (CPU seconds).
    """
    ne = ed.size
    if ne > DIRECT_LIMIT:
        return math.inf
    T = ed.design.period
    depth = ed.design.decomposition.max_hop + 2
    full = ed.full
    grid, _ = direct_grid(full, rate)
    q = ed.eta * math.exp(rate * T)
    decay = -math.log(q) if 0 < q < 1 else 1e-3
    kappa = 1.0
    if ne <= 400:
        import numpy as np

        M = np.asarray(full.J_sparse @ full.flow_matrix(T)) * math.exp(rate * T)
        X = np.eye(ne)
        for _ in range(min(12, 2 * depth + 4)):
            X = M @ X
            nx = float(np.linalg.norm(X, 2))
            if not math.isfinite(nx):
                break
            kappa = max(kappa, nx)
    periods = min(3 * (math.log(kappa) + math.log(1e4)) / decay + 3 * depth, 60_000)
    return 0.1 + 0.9e-5 * (grid + 8) * periods * (ne / 16) ** 1.65


def _direct_run(ed: ErrorDynamics, rate: float, grid: int | None, progress: Progress
                ) -> Constants:
    return Constants(*direct_constants(ed, rate, grid=grid, progress=progress))


def _cascade_estimate(ed: ErrorDynamics, rate: float) -> float:
    depth = ed.design.decomposition.max_hop + 2
    return 0.5 + 2e-6 * ed.J_sparse.nnz * depth + 1e-4 * ed.p * depth


def _cascade_run(ed: ErrorDynamics, rate: float, grid: int | None, progress: Progress
                 ) -> Constants:
    return Constants(*cascade_constants(ed, rate, grid=grid, progress=progress))


def _dense_estimate(factor: float) -> Callable[[ErrorDynamics, float], float]:
    def est(ed: ErrorDynamics, rate: float) -> float:
        ne = ed.size
        return math.inf if ne > DIRECT_LIMIT else 0.05 + 1.5e-8 * ne**3 * factor
    return est


def _lyapunov_run(ed: ErrorDynamics, rate: float, grid: int | None, progress: Progress
                  ) -> Constants:
    _dense_guard("lyapunov", ed)
    return Constants(*lyapunov_constants(ed, math.exp(-rate * ed.design.period), grid or 64))


def _paper_run(ed: ErrorDynamics, rate: float, grid: int | None, progress: Progress
               ) -> Constants:
    _dense_guard("paper", ed)
    return Constants(*paper_constants(ed, math.exp(-rate * ed.design.period), grid or 64))


#: the built-in rungs, tightest first
RUNGS: tuple[Rung, ...] = (
    Rung("direct", "direct: exact transition matrices", True, _direct_estimate, _direct_run),
    Rung("cascade", "cascade: block comparison system on (agent, hop) blocks (sparse)", False,
         _cascade_estimate, _cascade_run),
    Rung("lyapunov", "lyapunov: well-conditioned P, verified LMI, tight gradient bounds", True,
         _dense_estimate(8), _lyapunov_run),
    Rung("paper", "paper: Proposition 1 / Theorem 1 (reference)", False, _dense_estimate(2),
         _paper_run),
)

_REGISTRY: dict[str, Rung] = {r.name: r for r in RUNGS}


def rungs() -> tuple[Rung, ...]:
    """Every registered rung, the built-in ones first (tightest first), then the added ones."""
    return tuple(_REGISTRY.values())


def rung(name: str) -> Rung:
    """The rung called ``name``.

    Raises
    ------
    CertificateError
        No such rung.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise CertificateError(f"unknown certificate method {name!r}; available: auto, all,"
                               f" {', '.join(_REGISTRY)}") from None


def register(new: Rung) -> None:
    """Add a rung (after the built-in ones); its name must be new.

    Raises
    ------
    CertificateError
        The name is taken, or is ``auto`` / ``all``.
    """
    if new.name in _REGISTRY or new.name in ("auto", "all", "best"):
        raise CertificateError(f"a certificate method called {new.name!r} exists already")
    _REGISTRY[new.name] = new


def unregister(name: str) -> None:
    """Remove an added rung (the built-in ones stay)."""
    if name in {r.name for r in RUNGS}:
        raise CertificateError(f"the built-in rung {name!r} cannot be removed")
    _REGISTRY.pop(name, None)
