"""``kim-shim``: a continuous-communication distributed observer, emulated with sample-and-hold.

Continuous observer (Kim, Shim, Cho, CDC 2016 type)
---------------------------------------------------
    dxhat_i/dt = A xhat_i + W_{i,0} L_i (y_i - C_i xhat_i) + gamma sum_{j in N_i} (xhat_j - xhat_i),

the local injection on the locally observable subspace (the gains ``L_i`` of
the hybrid design, so the local poles are the same) plus a diffusive
coupling of strength ``gamma`` (the paper's weighting ``M_i`` taken as
``I``). Its error obeys ``de/dt = (blockdiag_i(A - K_i) - gamma L (x) I) e`` with
``L`` the in-degree Laplacian.

Rate-matched coupling: ``gamma`` is the smallest value of the geometric grid
:data:`GAMMA_GRID` for which that matrix has spectral abscissa ``<= -rate``
(the hybrid observer's requested rate); if none reaches it, the one with the
smallest abscissa (reported).

Emulation at period ``T``
-------------------------
Agents only hear each other at the exchange instants: ``xhat_j`` is replaced
by the last message ``xhat_j(kT) + w_ij``, held constant (zero-order hold)
until the next one; before the first message the coupling is off. The
variant ``kim-shim-predictive`` extrapolates each message with the model
instead, ``e^{A (t - kT)} (xhat_j(kT) + w_ij)`` (model-based hold), which is
consistent (no error floor without disturbances) but can lose stability when
the extrapolation horizon ``T`` grows. The
per-agent flow with the held input is integrated exactly
(:class:`~._common.HeldSystem`). Stability of the emulation is that of the
monodromy matrix over one period (with ``x = 0``), and its consistency that
of the forcing by a moving plant (:func:`forcing_gain`): ``stable`` means the
noise-free error converges, i.e. the radius is ``< 1`` *and* the hold leaves no
steady error on the plant's lasting modes. :attr:`KimShim.max_period` is the largest
period, found by
scanning and bisection, below which every period is stable. The held
neighbour values lag ``x`` by up to ``T``, so even without disturbances the
error keeps a floor of order ``gamma T |dx/dt|``: the emulation is not
consistent, unlike the hybrid observer, whose jump only ever adds
consistent information.

Messages: per edge and round, the ``n`` floats of ``xhat_j``.

References
----------
T. Kim, H. Shim, D. D. Cho, "Distributed Luenberger observer design",
Proc. 55th IEEE CDC (2016) 6928-6933.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..gains import ObserverDesign
from ..simulation import ObserverMatrices
from . import imperfect
from ._common import (
    HeldSystem,
    MethodRun,
    Problem,
    Realisation,
    Traffic,
    abscissa,
    march,
    per_period_rate,
)
from ._common import spectral_radius as _rho

__all__ = ["FORCING_TOL", "GAMMA_GRID", "KimShim", "design_kim_shim", "forcing_gain",
           "monodromy_radius", "run"]

Array = NDArray[np.float64]

NAME = "kim-shim"
#: the variant with model-based hold
PREDICTIVE = "kim-shim-predictive"

#: forcing gain (steady error per unit state) below which the emulation counts as consistent
FORCING_TOL = 1e-8

#: candidate coupling gains
GAMMA_GRID = tuple(float(v) for v in np.geomspace(1e-2, 1e3, 51))


@dataclass(frozen=True)
class KimShim:
    """Coupling gain, continuous abscissa, emulation radius and maximum period."""

    gamma: float
    abscissa: float
    radius: float
    max_period: float
    reaches_rate: bool
    forcing: float


def _laplacian(pb: Problem) -> Array:
    p = pb.scenario.p
    Lap = np.zeros((p, p))
    for i, j in zip(pb.receivers, pb.senders, strict=True):
        Lap[i, i] += 1.0
        Lap[i, j] -= 1.0
    return Lap


def _system(pb: Problem, mats: ObserverMatrices, gamma: float,
            hold: str = "zoh") -> HeldSystem:
    A = mats.A
    n, p = mats.n, mats.p
    deg = np.diag(_laplacian(pb))
    D = A[None] - mats.K - gamma * deg[:, None, None] * np.eye(n)[None]
    U = np.broadcast_to(gamma * np.eye(n), (p, n, n)).copy()
    return HeldSystem(A, mats.K, D, mats.B, U, A if hold == "model" else None)


def _error_map(pb: Problem, mats: ObserverMatrices, gamma: float, T: float, hold: str
               ) -> tuple[Array, Array, Array]:
    """``Psi`` (the error's period map with ``x = 0``), the step map's rows and its ``Bu``."""
    n, p = mats.n, mats.p
    row, _ = _system(pb, mats, gamma, hold).maps(T)
    m = mats.B.shape[2]
    Psi = np.zeros((p * n, p * n))
    for i in range(p):
        Psi[i * n:(i + 1) * n, i * n:(i + 1) * n] = row[i, :, n:2 * n]
    Bu = row[:, :, 3 * n + m:]
    for i, j in zip(pb.receivers, pb.senders, strict=True):
        Psi[i * n:(i + 1) * n, j * n:(j + 1) * n] += Bu[i]
    return Psi, row, Bu


def monodromy_radius(pb: Problem, mats: ObserverMatrices, gamma: float, T: float,
                     hold: str = "zoh") -> float:
    """Spectral radius of ``xhat(kT) -> xhat((k+1)T)`` with ``x = 0`` and no disturbance."""
    return _rho(_error_map(pb, mats, gamma, T, hold)[0])


def forcing_gain(pb: Problem, mats: ObserverMatrices, gamma: float, T: float,
                 hold: str = "zoh") -> float:
    """Steady error per unit plant state that the hold leaves on the plant's lasting modes.

    Over one period, in ``(x, e)`` coordinates, ``x+ = Phi x`` and
    ``e_i+ = Psi_e e + Xi_i x`` with ``Xi_i = Phi - Bx_i - Ad_i - deg_i Bu_i``
    (``Bx_i``, ``Ad_i``, ``Bu_i`` the blocks of the method's own step map):
    ``Xi = 0`` is consistency (a zero error stays zero on a moving plant). On a
    plant mode ``Phi v = lambda v`` with ``|lambda| >= 1`` the error tends to
    ``(lambda I - Psi_e)^{-1} Xi v lambda^k``; the result is the largest
    ``|(lambda I - Psi_e)^{-1} Xi v| / |v|`` (0: the noise-free error converges;
    ``inf``: ``Psi_e`` itself is not stable).

    Parameters
    ----------
    pb : Problem
        The comparison problem (network, Laplacian).
    mats : ObserverMatrices
        The hybrid design's matrices (its local gains are used).
    gamma : float
        Coupling gain.
    T : float
        Exchange period.
    hold : {"zoh", "model"}
        Sample-and-hold or model-based hold.

    Returns
    -------
    float
    """
    n, p = mats.n, mats.p
    Psi, row, Bu = _error_map(pb, mats, gamma, T, hold)
    if _rho(Psi) >= 1:
        return math.inf
    Phi = sla.expm(mats.A * T)
    deg = np.diag(_laplacian(pb))
    Xi = np.vstack([Phi - row[i, :, :n] - row[i, :, n:2 * n] - deg[i] * Bu[i]
                    for i in range(p)]).astype(complex)
    lam, V = np.linalg.eig(Phi)
    gain = 0.0
    for k in np.flatnonzero(np.abs(lam) >= 1 - 1e-9):
        v = V[:, k] / np.linalg.norm(V[:, k])
        resp = np.linalg.solve(lam[k] * np.eye(p * n) - Psi, Xi @ v)
        gain = max(gain, float(np.linalg.norm(resp)))
    return gain


def _max_period(pb: Problem, mats: ObserverMatrices, gamma: float, hold: str) -> float:
    grid = np.geomspace(1e-4, 100.0, 49)
    stable = [monodromy_radius(pb, mats, gamma, float(T), hold) < 1 for T in grid]
    if not stable[0]:
        return 0.0
    if all(stable):
        return math.inf
    k = stable.index(False)
    lo, hi = float(grid[k - 1]), float(grid[k])
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if monodromy_radius(pb, mats, gamma, mid, hold) < 1:
            lo = mid
        else:
            hi = mid
    return lo


def design_kim_shim(pb: Problem, design: ObserverDesign, hold: str = "zoh") -> KimShim:
    """Choose ``gamma`` (rate-matched), then the emulation's radius and maximum period."""
    mats = ObserverMatrices.from_design(design)
    n, p = mats.n, mats.p
    base = np.zeros((p * n, p * n))
    for i in range(p):
        base[i * n:(i + 1) * n, i * n:(i + 1) * n] = mats.A - mats.K[i]
    Lk = np.kron(_laplacian(pb), np.eye(n))
    rate = pb.scenario.design.rate
    absc = [abscissa(base - g * Lk) for g in GAMMA_GRID]
    good = [k for k, a in enumerate(absc) if a <= -rate]
    k = good[0] if good else int(np.argmin(absc))
    gamma = GAMMA_GRID[k]
    return KimShim(gamma, absc[k], monodromy_radius(pb, mats, gamma, pb.period, hold),
                   _max_period(pb, mats, gamma, hold), bool(good),
                   forcing_gain(pb, mats, gamma, pb.period, hold))


def _simulate(pb: Problem, mats: ObserverMatrices, ks: KimShim, real: Realisation,
              hold: str) -> Array:
    sys = _system(pb, mats, ks.gamma, hold)
    recv, send = pb.receivers, pb.senders
    h = pb.hold_step
    deg = np.diag(_laplacian(pb))
    held: dict[str, Array | None] = {"u": np.broadcast_to(pb.xhat0 * deg[:, None],
                                 (real.runs, *pb.xhat0.shape)).copy()}
    # per edge, the last message received (a lost one leaves the previous value held)
    last = np.broadcast_to(pb.xhat0[recv], (real.runs, recv.size, pb.xhat0.shape[1])).copy()

    def exchange(xh: Array, g: int, r: int) -> Array:
        u = np.zeros_like(xh)
        if recv.size:
            msg = xh[:, send] + real.w[:, r]
            ok = real.arrived(r)
            if ok is None:
                last[...] = msg
            else:
                last[...] = np.where(ok[..., None], msg, _advance(last, r))
            np.add.at(u, (slice(None), recv), last)  # type: ignore[arg-type]  # numpy stubs reject a (slice, array) index in ufunc.at
        held["u"] = u
        return xh

    def _advance(values: Array, r: int) -> Array:
        """A held value at the next exchange (extrapolated over T with the model hold)."""
        if hold != "model" or r == 0:
            return values
        return values @ EA.T

    EA = sla.expm(mats.A * pb.period)

    def flow(xh: Array, g: int) -> Array:
        out, held["u"] = sys.step(xh, real.x[:, g], real.d0[:, g], real.dm[:, g], h,
                                  held["u"])
        return out

    xh0 = np.broadcast_to(pb.xhat0, (real.runs, *pb.xhat0.shape))
    if pb.schedule is not None:        # jitter or delay: each message at its own instant
        return imperfect.held(pb, real, xh0, sys, deg, hold == "model")
    return march(pb, real, xh0, flow, exchange)


def run(pb: Problem, design: ObserverDesign, hold: str = "zoh") -> MethodRun:
    """Tune and run the emulated observer (``design``: the hybrid design, for ``L_i``).

    ``hold="zoh"`` holds each message constant (method ``kim-shim``);
    ``hold="model"`` extrapolates it with ``e^{A (t - kT)}`` (``kim-shim-predictive``).
    """
    ks = design_kim_shim(pb, design, hold)
    mats = ObserverMatrices.from_design(design)
    reasons = []
    if ks.abscissa >= 0:
        reasons.append(f"no coupling gain makes the continuous observer stable (best"
                       f" abscissa {ks.abscissa:.4g})")
    what = "sample-and-hold" if hold == "zoh" else "model-based-hold"
    if ks.radius >= 1:
        reasons.append(f"{what} emulation unstable: T = {pb.period:g} exceeds the"
                       f" maximum period {ks.max_period:.4g} (monodromy radius"
                       f" {ks.radius:.4g})")
    elif ks.forcing > FORCING_TOL:
        reasons.append(f"the noise-free error does not converge: the {what} of the moving"
                       f" plant forces it (steady error up to {ks.forcing:.3g} |x| on the"
                       " plant's lasting modes)")
    own = per_period_rate(ks.radius, pb.period)
    if ks.reaches_rate and own is not None and own < pb.scenario.design.rate:
        reasons.append(f"the emulation's rate {own:.4g} is below the requested rate"
                       f" {pb.scenario.design.rate:g} (the continuous observer reaches it)")
    if not ks.reaches_rate:
        reasons.append(f"tuning cannot reach the requested rate {pb.scenario.design.rate:g}:"
                       f" the coupling grid (up to {GAMMA_GRID[-1]:g}) gives at best the"
                       f" continuous abscissa {ks.abscissa:.4g}")
    diag = {"gamma": ks.gamma, "abscissa": ks.abscissa, "radius": ks.radius,
            "max_period": ks.max_period, "reaches_rate": ks.reaches_rate,
            "forcing_gain": ks.forcing}
    stable = ks.abscissa < 0 and ks.radius < 1 and ks.forcing <= FORCING_TOL
    return MethodRun(
        NAME if hold == "zoh" else PREDICTIVE,
        _simulate(pb, mats, ks, pb.noisy, hold), _simulate(pb, mats, ks, pb.nominal, hold),
        Traffic.periodic([pb.scenario.n] * pb.receivers.size, pb.period), bool(stable),
        "; ".join(reasons) or None, diag, own)
