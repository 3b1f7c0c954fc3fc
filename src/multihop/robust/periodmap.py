"""Exact period maps of synchronous exchanges under delay and Bernoulli loss.

With no jitter every agent samples at ``kT`` and applies at ``kT + delay``:
the error has an exact period map, and the certificate is the nominal exact
one (:mod:`multihop.certificate.direct`) on that map, so its constants tend
to the nominal ones as the imperfections go to 0.

Frame
-----
``x_k = e(kT + delay^+)`` (just after the ``k``-th application; ``x_0 =
e(delay) = E_delay e(0)``, no application at ``delay``, the first exchange is
at ``T``), ``E_s = expm(A_eps s)``. A message of the edge ``(i, j)`` gives
agent ``i`` the jump ``e_i+ = e_i(s + delay) + G_ij (e_j(s) - e_i(s +
delay))`` (``G_ij = sum_r W_ir N_ijr W_{j,r-1}^T``; with time stamps ``e_j(s)``
is replaced by ``expm(A delay) e_j(s)``), so with ``b_e`` the delivery of edge
``e`` at that round

    x_{k+1} = Q_L x_k,   Q_L = E_T + sum_e b_e Z_e,
    Z_e = (Dz_e E_delay + Gz_e) E_{T - delay},

``Dz_e = -G_ij`` at ``(i, i)``, ``Gz_e = G_ij`` at ``(i, j)`` (agent
coordinates of Lemma 1), and ``e(kT + delay + s) = E_s x_k`` for ``s in [0,
T)``; ``e(t) = E_t e(0)`` before ``delay``. Without loss ``Q = J E_T`` at
``delay = 0``: the nominal post-jump monodromy.

Mean square
-----------
With independent deliveries ``b_e ~ Bernoulli(1 - q)`` (independent of the
past), ``E|E_s x_k|^2 = x_0^T Lstar^k(E_s^T E_s) x_0`` for the positive map

    Lstar(Y) = Qbar^T Y Qbar + q (1 - q) sum_e Z_e^T Y Z_e,   Qbar = E[Q_L],

so ``kappa^2 = sup_{k, s} e^{2 r t} lambda_max(E_d^T Lstar^k(E_s^T E_s) E_d)``
is the exact worst mean-square transient (``q = 0``: ``|E_s Q^k E_d|^2``, the
worst-case certificate). *Infinite horizon*: if ``Lstar^{K0}(I) <= c I``
with ``c e^{2 r K0 T} < 1``, positivity and monotonicity of ``Lstar`` give
``Lstar^{j + m K0}(Y) <= lambda_max(Lstar^j(Y)) c^m I``: the terms beyond the
computed ones are bounded by the computed ones times a geometric factor.
*Between grid points* ``|E_{s + u} x| <= phi(h) |E_s x|``, ``phi(h) = sup_{u <=
h} |E_u|`` (:func:`multihop.blockflow.sup_flow_norm`).

Gains (L2(Omega) norms, Minkowski; each input is independent of the later
deliveries): a term ``X`` entering at an application with its deliveries
(``X_L = sum_e b_e X_e``) contributes ``sqrt(lambda_max(E_L[X_L^T Y X_L]))``
per unit, ``E_L[X_L^T Y X_L] = Xbar^T Y Xbar + q (1 - q) sum_e X_e^T Y X_e``:

* ``gamma_D``: ``X_e = S_e`` (the edge's noise ``w_ij``, its own columns);
* ``gamma_motion``: ``X_e = G_ij`` on the plant motion ``x(s) - x(s + delay)``
  (shared by every edge; with time stamps ``expm(A delay) x(s) - x(s + delay)``);
* ``gamma_C``: the flow input over ``[0, T - delay]`` enters through ``B_L =
  E_delay + sum_e b_e (Dz_e E_delay + Gz_e)`` as ``int |Y^{1/2} B_L E_u R| du``
  (cells with the remainder ``|(E_u - I) R| <= (e^{|A| h} - 1) |R|``), the last
  ``delay`` before an application through ``D_L``, and the current interval
  by ``int_0^s |E_u R| du``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError

__all__ = ["AUTO_LIMIT", "EXACT_LIMIT", "PeriodConstants", "PeriodMaps", "period_constants",
           "period_maps"]

Array = NDArray[np.float64]

#: largest ``n p`` for which the dense period maps are built
EXACT_LIMIT = 300
#: largest ``n p`` for which ``certify`` tries the period maps unasked: they cost about
#: ``(n p)^3 (edges + 1)`` per period and grid cell (measured: 2-3 s of CPU at 16 states,
#: 42 s (delay) and 138 s (loss) at 120 states, against 4-5 s for the block certificate)
AUTO_LIMIT = 64
#: periods iterated at most (the certificate gives up beyond: the block one stays)
MAX_PERIODS = 4000
#: largest ``n p`` whose mean-square rate is read from the ``(n p)^2``-square operator
KRON_LIMIT = 36
#: relative size of a sum's rigorous tail at which the sum stops
TAIL_RTOL = 1e-4
#: relative inflation of a computed bound for rounding (shared by the robust certificates)
ROUNDING = 1 + 1e-9
_INFL = ROUNDING


@dataclass(frozen=True)
class PeriodMaps:
    """The maps of one period in the post-application frame (see the module docstring).

    Attributes
    ----------
    T, delay, q : float
        Period, delay, loss probability.
    E_T, E_Tm, E_d : ndarray (N, N)
        ``E_T``, ``E_{T - delay}``, ``E_delay``.
    Z, Bz, Dz : list of ndarray (N, N)
        Per edge: increment of ``Q_L``, of ``B_L``, of ``D_L``.
    X : list of ndarray (N, n)
        Per edge: ``G_ij`` in agent ``i``'s rows (noise and motion inputs).
    R : ndarray (N, k)
        Flow disturbance matrix.
    flow : ndarray (p, n, n)
        Per-agent flow generators (for ``E_s`` on a grid).
    agent_order : ndarray (p, n)
        Positions of each agent's coordinates.
    J : ndarray (N, N)
        The nominal jump (every message delivered, no delay).
    """

    T: float
    delay: float
    q: float
    E_T: Array
    E_Tm: Array
    E_d: Array
    Z: list[Array]
    Bz: list[Array]
    Dz: list[Array]
    X: list[Array]
    R: Array
    flow: Array
    agent_order: NDArray[np.int64]
    J: Array

    @property
    def Qbar(self) -> Array:
        """``E[Q_L]``."""
        return self.E_T + (1 - self.q) * sum(self.Z, np.zeros_like(self.E_T))

    def flows(self, s: NDArray[np.floating[Any]]) -> Array:
        """``E_s`` (dense) for every ``s``: ``(len(s), N, N)``."""
        from ..blockflow import block_expm

        blk = block_expm(self.flow, np.asarray(s, dtype=float))
        N = self.E_T.shape[0]
        out = np.zeros((len(s), N, N))
        for i, idx in enumerate(self.agent_order):
            out[:, idx[:, None], idx[None, :]] = blk[:, i]
        return out


def period_maps(ed: ErrorDynamics, delay: float = 0.0, compensated: bool = False,
                loss: float = 0.0) -> PeriodMaps:
    """The period maps of the observer as stored (``ed.full``), in ``eps`` coordinates.

    Examples
    --------
    >>> import numpy as np
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> pm = period_maps(ed)
    >>> bool(np.allclose(pm.Qbar, ed.full.J_eps @ ed.full.flow_matrix(ed.design.period)))
    True
    """
    ful = ed.full
    if ful.size > EXACT_LIMIT:
        raise CertificateError(f"exact period maps are limited to n p <= {EXACT_LIMIT}"
                               f" error states (here {ful.size})")
    obs = ful.design
    T = obs.period
    J = ful.J_eps
    order = ful.agent_order
    Wh = [np.hstack(ag.W) for ag in obs.decomposition.agents]
    E_T, E_Tm, E_d = (ful.flow_matrix(t) for t in (T, T - delay, delay))
    comp = None
    if compensated and delay > 0:
        Ad = sla.expm(obs.scenario.plant.A * delay)
        comp = [W.T @ Ad @ W for W in Wh]
    N = ful.size
    Z, Bz, Dz, X = [], [], [], []
    for i, idx in enumerate(order):
        for j, jdx in enumerate(order):
            if i == j:
                continue
            G = np.array(J[np.ix_(idx, jdx)])
            if not np.any(G):
                continue
            d = np.zeros((N, N))
            d[np.ix_(idx, idx)] = -G @ (Wh[j].T @ Wh[i])
            g = np.zeros((N, N))
            g[np.ix_(idx, jdx)] = G if comp is None else G @ comp[j]
            x = np.zeros((N, Wh[j].shape[0]))
            x[idx] = G @ Wh[j].T
            b = d @ E_d + g
            Z.append(b @ E_Tm)
            Bz.append(b)
            Dz.append(d)
            X.append(x)
    return PeriodMaps(T, delay, loss, E_T, E_Tm, E_d, Z, Bz, Dz, X, ful.R,
                      np.asarray(ful.agent_flow), order, np.asarray(J))


def _lams(Y: Array) -> Array:
    """Batched :func:`_lam` over a stack ``(m, d, d)``."""
    if Y.shape[0] == 0:
        return np.zeros(0)
    Y = (Y + Y.transpose(0, 2, 1)) / 2
    return np.maximum(np.linalg.eigvalsh(Y)[:, -1], 0.0) * (1 + 1e-10) + 1e-300


def _weight(x: float) -> float:
    """``e^x``, refused (:class:`CertificateError`) where it would overflow."""
    if x > 700:
        raise CertificateError("the period-map certificate needs more periods than its"
                               " weights allow (rate too close to the decay)")
    return math.exp(x)


def _lam(Y: Array) -> float:
    """``lambda_max`` of a symmetric PSD matrix (rigorous up to rounding: inflated)."""
    if Y.size == 0:
        return 0.0
    Y = (Y + Y.T) / 2
    return max(float(np.linalg.eigvalsh(Y)[-1]), 0.0) * (1 + 1e-10) + 1e-300


def _star(Y: Array, Xbar: Array, Xe: list[Array], v: float) -> Array:
    """``E_L[X_L^T Y X_L] = Xbar^T Y Xbar + v sum_e X_e^T Y X_e``."""
    out = Xbar.T @ Y @ Xbar
    for x in Xe if v else ():
        out = out + v * (x.T @ Y @ x)
    return out


@dataclass(frozen=True)
class PeriodConstants:
    """Constants of the period-map certificate at one rate.

    Attributes
    ----------
    rate, kappa, gamma_c, gamma_d, gamma_motion : float
    periods : int
        Periods iterated before the tail bound took over.
    grid : int
        Cells per period of the sup over ``s``.
    limit : float
        Rate of the period map's (mean-square) spectral radius (estimate).
    """

    rate: float
    kappa: float
    gamma_c: float
    gamma_d: float
    gamma_motion: float
    periods: int
    grid: int
    limit: float


def _contraction(pm: PeriodMaps, lstar: Callable[[Array], Array], rate: float
                 ) -> tuple[int, float, float]:
    """``(K0, c, limit)``: ``Lstar^{K0}(I) <= c I`` with ``c e^{2 rate K0 T} < 1``."""
    N = pm.E_T.shape[0]
    Y = np.eye(N)
    T = pm.T
    lim = -math.inf
    for k in range(1, MAX_PERIODS + 1):
        Y = lstar(Y)
        scale = float(np.abs(Y).max())
        c = _lam(Y)
        lim = max(lim, -math.log(c) / (2 * k * T)) if c > 0 else math.inf
        if c <= 0 or math.log(c) + 2 * rate * k * T < math.log1p(-1e-9):
            return k, c, lim
        if not math.isfinite(scale) or scale > 1e200:
            break
    raise CertificateError(f"the period map does not contract at rate {rate:.6g} within"
                           f" {MAX_PERIODS} periods (its rate is about {lim:.6g})")


def period_limit(pm: PeriodMaps) -> float:
    """Rate of the (mean-square) spectral radius of the period map (estimate, ``<= 0``: none).

    Exact eigenvalues without loss, and with loss up to :data:`KRON_LIMIT` error
    states (the ``N^2 x N^2`` operator); above, the growth of
    ``lambda_max(Lstar^k(I))`` over a few hundred periods (a rate to aim at: the
    certificate checks it).
    """
    if pm.q == 0:
        rho = float(np.max(np.abs(np.linalg.eigvals(pm.Qbar))))
        return -math.log(rho) / pm.T if rho > 0 else math.inf
    N = pm.E_T.shape[0]
    if N <= KRON_LIMIT:  # the second-moment operator itself, (N^2 x N^2)
        Qb = pm.Qbar
        K = np.kron(Qb, Qb)
        for Z in pm.Z:
            K += pm.q * (1 - pm.q) * np.kron(Z, Z)
        rho = float(np.max(np.abs(np.linalg.eigvals(K))))
        return -math.log(rho) / (2 * pm.T) if rho > 0 else math.inf
    lstar = _lstar(pm)
    Y = np.eye(N)
    logs = 0.0
    vals = []
    for _ in range(400):
        Y = lstar(Y)
        s = _lam(Y)
        if not s > 1e-300:
            return math.inf
        logs += math.log(s)
        Y = Y / s
        vals.append(logs)
    k = len(vals)
    half = k // 2
    growth = (vals[-1] - vals[half - 1]) / (k - half)
    return -growth / (2 * pm.T)


def _lstar(pm: PeriodMaps) -> Callable[[Array], Array]:
    Qb, v = pm.Qbar, pm.q * (1 - pm.q)
    return lambda Y: _star(Y, Qb, pm.Z, v)


def _unit_iterates(pm: PeriodMaps, lstar: Callable[[Array], Array], rate: float,
                   terms: dict[str, Callable[[Array], float]]) -> tuple[float, dict[str, float]]:
    """``K_I = sup_m e^{rate m T} sqrt(lambda(Lstar^m(I)))`` and ``F_I = sum_m f(Lstar^m(I))``.

    Tails: ``Lstar^{m + j}(I) <= lambda(Lstar^m(I)) Lstar^j(I)`` (positive,
    monotone), so once ``l_m = sqrt(lambda(Lstar^m(I))) < 1`` the sums satisfy
    ``F <= S_m + l_m F`` and once ``e^{rate m T} l_m K_I <= K_I`` nothing later is larger.
    """
    N = pm.E_T.shape[0]
    Y = np.eye(N)
    K_I, sums = 0.0, dict.fromkeys(terms, 0.0)
    for m in range(MAX_PERIODS + 1):
        lm = math.sqrt(_lam(Y))
        wl = lm * _weight(rate * m * pm.T)
        K_I = max(K_I, wl)
        if m and lm < 1e-3 and wl < 1:
            return K_I, {n: v / (1 - lm) for n, v in sums.items()}
        for n, f in terms.items():
            sums[n] += f(Y)
        Y = lstar(Y)
    raise CertificateError(f"the period map does not contract within {MAX_PERIODS} periods")


def period_constants(pm: PeriodMaps, rate: float, grid: int = 32,
                     nominal_gamma_c: float | None = None) -> PeriodConstants:
    """``kappa`` (at ``rate``) and the gains of the period-map certificate.

    ``nominal_gamma_c``: the nominal certificate's ``gamma_C``; with it,
    ``gamma_C`` is also bounded as a perturbation of the nominal response (the
    smaller bound is kept). Let ``y`` be the nominal system in the same frame,
    driven by the same ``d`` from ``y_0 = 0`` (``|e_y(t)| <= gamma_C^nom |d|``
    at every ``t``); ``Delta = x - y`` obeys ``Delta_{k+1} = Q_L Delta_k + (Q_L -
    Q_0) y_k + (u^L_k - u^0_k)``, ``Delta_0 = v_delay``, with ``Q_0 = J E_T`` and
    the inputs' difference ``(B_L - J E_delay) v_{T - delay} + (D_L - J) w'``;
    so ``|e(t)| <= gamma_C^nom |d| + |E_s Delta_k|`` and each term of
    ``Delta`` is bounded like the other gains.

    Raises
    ------
    CertificateError
        The period map does not contract at ``rate`` (within :data:`MAX_PERIODS`).
    """
    T, dl = pm.T, pm.delay
    lstar = _lstar(pm)
    _, _, lim = _contraction(pm, lstar, rate)
    h = T / grid
    s = np.arange(grid) * h
    Es = pm.flows(s)
    phi = float(sup_flow_norm(pm.flow, h).max())
    phid = float(sup_flow_norm(pm.flow, dl).max()) if dl > 0 else 1.0
    nEd = float(np.linalg.norm(pm.E_d, 2))
    terms = _gain_terms(pm, 2 * grid, nominal_gamma_c is not None)
    K_I, F_I = _unit_iterates(pm, lstar, rate, terms)
    cint, c_delay = _current_interval(pm, grid)
    kappa = max(1.0, phid * math.exp(rate * dl))  # t < delay: E_t e(0)
    gains = dict.fromkeys(terms, 0.0)
    first = 0.0  # sup_{k, s} |E_s x_k| per unit of x_0 (for the input before `delay`)
    periods = 0
    per_s: list[tuple[float, float, float, float]] = []
    for a in range(grid):
        Y = Es[a].T @ Es[a]
        best_k = best0 = 0.0
        sums = dict.fromkeys(terms, 0.0)
        k = 0
        while True:
            ly = math.sqrt(_lam(Y))
            w = _weight(rate * (k * T + s[a]))
            best_k = max(best_k, math.sqrt(_lam(pm.E_d.T @ Y @ pm.E_d)) * w)
            best0 = max(best0, ly)
            # every later iterate: Lstar^j(Y_k) <= lambda(Y_k) Lstar^j(I)
            tails = {n: ly * F_I[n] for n in terms}
            if k and ly * w * nEd * K_I <= best_k and ly * K_I <= best0 and all(
                    tails[n] <= TAIL_RTOL * sums[n] or tails[n] == 0 for n in terms):
                break
            for n, f in terms.items():
                sums[n] += f(Y)
            k += 1
            if k > MAX_PERIODS:
                raise CertificateError("the period-map constants did not converge within"
                                       f" {MAX_PERIODS} periods")
            Y = lstar(Y)
        periods = max(periods, k)
        kappa = max(kappa, best_k * phi * math.exp(rate * (dl + h)))
        first = max(first, best0 * phi)
        for n in terms:
            gains[n] = max(gains[n], phi * (sums[n] + tails[n])
                           + (float(cint[a + 1]) if n == "c" else 0.0))
        if "cq" in terms:
            per_s.append((sums["cq"], tails["cq"], sums["cu"], tails["cu"]))
    gc = gains["c"] + c_delay * first
    if nominal_gamma_c is not None and "cq" in gains:
        pert = nominal_gamma_c + max(
            (phi * ((sq + tq) * nominal_gamma_c + su + tu)) for sq, tq, su, tu in per_s
        ) + c_delay * first
        gc = min(gc, pert)
    return PeriodConstants(rate, kappa * _INFL, gc * _INFL, gains["d"] * _INFL,
                           gains["m"] * _INFL, periods, grid, lim)


def _current_interval(pm: PeriodMaps, grid: int) -> tuple[Array, float]:
    """``c(t) >= int_0^t |E_u R| du`` at the cell ends ``t = j T / grid``, and ``c(delay)``."""
    hu = pm.T / grid
    if not pm.R.size:
        return np.zeros(grid + 1), 0.0
    Eu = pm.flows(np.arange(grid + 1) * hu)
    rem = _remainder(pm, hu)
    AR, A2R = _powers_times_R(pm)
    rem3 = hu**3 / 6 * float(sup_flow_norm(pm.flow, hu).max()) * float(np.linalg.norm(A2R, 2))
    f = [float(np.linalg.norm(E @ pm.R, 2)) for E in Eu]
    g = [float(np.linalg.norm(E @ (pm.R + hu * AR), 2)) for E in Eu]
    nE = [float(np.linalg.norm(E, 2)) for E in Eu]
    # per cell: trapezoid + Lipschitz remainder, or the first-order part + its remainder
    cell = np.array([min(hu * (f[a] + f[a + 1]) / 2 + rem * nE[a],
                         hu * (f[a] + g[a]) / 2 + rem3 * nE[a]) for a in range(grid)])
    cint = np.concatenate([[0.0], np.cumsum(cell)])
    if pm.delay <= 0:
        return cint, 0.0
    # c(delay) <= c(u_f) + (delay - u_f) phi(hu) |E_{u_f} R|, u_f the last grid point below
    kf = min(math.floor(pm.delay / hu), grid)
    phi = float(sup_flow_norm(pm.flow, hu).max())
    part = (pm.delay - kf * hu) * phi * f[kf] if kf < grid else 0.0
    return cint, float(cint[kf]) + part


def _powers_times_R(pm: PeriodMaps) -> tuple[Array, Array]:
    """``A_eps R`` and ``A_eps^2 R`` (agent by agent: the flow never couples agents)."""
    AR = np.zeros_like(pm.R)
    A2R = np.zeros_like(pm.R)
    for i, idx in enumerate(pm.agent_order):
        AR[idx] = pm.flow[i] @ pm.R[idx]
        A2R[idx] = pm.flow[i] @ AR[idx]
    return AR, A2R


def _remainder(pm: PeriodMaps, hu: float) -> float:
    """Cell remainder ``hu^2 / 4 phi(hu) |A_eps R|``.

    ``f(u) = |Y^{1/2} E_u R|`` is Lipschitz on a cell ``[u_a, u_a + hu]`` with
    constant ``|Y^{1/2} E_{u_a}| phi(hu) |A_eps R|``, so its integral is at most
    the trapezoid ``hu (f_a + f_{a+1}) / 2`` plus ``hu^2 / 4`` times that constant.
    """
    N = pm.E_T.shape[0]
    AR = np.zeros((N, pm.R.shape[1]))
    for i, idx in enumerate(pm.agent_order):
        AR[idx] = pm.flow[i] @ pm.R[idx]
    phi = float(sup_flow_norm(pm.flow, hu).max())
    return hu * hu / 4 * phi * float(np.linalg.norm(AR, 2))


def _gain_terms(pm: PeriodMaps, grid: int, perturbation: bool = False
                ) -> dict[str, Callable[[Array], float]]:
    """Per gain, the contribution ``f(Y)`` of one input at an application, ``Y`` the
    adjoint iterate: monotone in ``Y`` and ``f(a Y) = sqrt(a) f(Y)`` (the tails use it)."""
    q, dl = pm.q, pm.delay
    v = q * (1 - q)
    N = pm.E_T.shape[0]
    terms: dict[str, Callable[[Array], float]] = {}
    if pm.X:
        Sbar = (1 - q) * np.hstack(pm.X)
        terms["d"] = lambda Y: math.sqrt(_lam(_per_edge(Y, Sbar, pm.X, v)))
        if dl > 0:
            Mbar = (1 - q) * sum(pm.X, np.zeros_like(pm.X[0]))
            terms["m"] = lambda Y: math.sqrt(_lam(_star(Y, Mbar, pm.X, v)))
    else:
        terms["d"] = lambda Y: 0.0
    terms.setdefault("m", lambda Y: 0.0)
    if not pm.R.size:
        terms["c"] = lambda Y: 0.0
        return terms
    hu = pm.T / grid
    Eu = pm.flows(np.arange(grid + 1) * hu)
    EuR = [E @ pm.R for E in Eu]
    nEu = [float(np.linalg.norm(E, 2)) for E in Eu]
    rem = _remainder(pm, hu)
    AR, A2R = _powers_times_R(pm)
    EuL = [E @ (pm.R + hu * AR) for E in Eu]
    phi_u = float(sup_flow_norm(pm.flow, hu).max())
    # |(E_s - I - s A) R| <= s^2 / 2 phi |A^2 R| on a cell: its integral hu^3 / 6 phi |A^2 R|
    rem3 = hu**3 / 6 * phi_u * float(np.linalg.norm(A2R, 2))
    ucut = max(math.ceil((pm.T - dl) / hu - 1e-12), 0)
    Bbar = pm.E_d + (1 - q) * sum(pm.Bz, np.zeros((N, N)))
    Dbar = np.eye(N) + (1 - q) * sum(pm.Dz, np.zeros((N, N)))
    _, c_delay = _current_interval(pm, grid)

    Gh = _gram_factor(pm, Eu[:ucut], hu)
    tau = ucut * hu

    EuR_s = np.stack(EuR[:ucut + 1])
    EuL_s = np.stack(EuL[:ucut]) if ucut else np.zeros((0, N, pm.R.shape[1]))
    nEu_a = np.array(nEu[:ucut])

    def fc(Y: Array) -> float:
        W = _star(Y, Bbar, pm.Bz, v)
        lw = math.sqrt(_lam(W))
        f = np.sqrt(_lams(np.matmul(np.matmul(EuR_s.transpose(0, 2, 1), W), EuR_s)))
        tot = float(np.sum(hu * (f[:-1] + f[1:]) / 2 + rem * lw * nEu_a))
        # first-order part E_{u_a} (R + s A R) (norm convex in s: trapezoid) + remainder
        g = np.sqrt(_lams(np.matmul(np.matmul(EuL_s.transpose(0, 2, 1), W), EuL_s)))
        tot = min(tot, float(np.sum(hu * (f[:-1] + g) / 2 + rem3 * lw * nEu_a)))
        # or Cauchy-Schwarz: |W^{1/2} int E_u R d| <= sqrt(tau lambda(Gh^T W Gh)) |d|
        tot = min(tot, math.sqrt(tau * _lam(Gh.T @ W @ Gh)))
        if dl > 0:
            tot += c_delay * math.sqrt(_lam(_star(Y, Dbar, pm.Dz, v)))
        return float(tot)

    terms["c"] = fc
    if perturbation:
        J = pm.J
        Q0 = J @ pm.E_T
        dQ = pm.E_T - Q0 + (1 - q) * sum(pm.Z, np.zeros((N, N)))
        dB = pm.E_d - J @ pm.E_d + (1 - q) * sum(pm.Bz, np.zeros((N, N)))
        dD = np.eye(N) - J + (1 - q) * sum(pm.Dz, np.zeros((N, N)))
        c_full = float(_current_interval(pm, grid)[0][-1])
        terms["cq"] = lambda Y: math.sqrt(_lam(_star(Y, dQ, pm.Z, v)))
        terms["cu"] = lambda Y: c_full * math.sqrt(_lam(_star(Y, dB, pm.Bz, v))) + (
            c_delay * math.sqrt(_lam(_star(Y, dD, pm.Dz, v))) if dl > 0 else 0.0)
    return terms


def _gram_factor(pm: PeriodMaps, Eu: Array, hu: float) -> Array:
    """``Gh`` with ``int_0^tau E_u R R^T E_u^T du <= Gh Gh^T`` (cells of ``hu`` from ``Eu``).

    On a cell ``E_u R = E_{u_a} (R + (E_s - I) R)``, ``|(E_s - I) R| <= e_h =
    (e^{|A| hu} - 1) |R|``, and ``(a + b)(a + b)^T <= (1 + t) a a^T + (1 + 1/t) b b^T``
    with ``t = e_h / |R|``.
    """
    N = pm.E_T.shape[0]
    nR = float(np.linalg.norm(pm.R, 2))
    normA = max(float(np.linalg.norm(a, 2)) for a in pm.flow)
    e_h = math.expm1(normA * hu) * nR
    t = max(e_h / max(nR, 1e-300), 1e-12)
    inner = (1 + t) * (pm.R @ pm.R.T) + (1 + 1 / t) * e_h**2 * np.eye(N)
    G = sum((hu * (E @ inner @ E.T) for E in Eu), np.zeros((N, N)))
    w, V = np.linalg.eigh((G + G.T) / 2)
    w = np.maximum(w, 0.0) * (1 + 1e-10)
    return np.asarray(V * np.sqrt(w), dtype=np.float64) * (1 + 1e-10)


def _per_edge(Y: Array, Sbar: Array, Xe: list[Array], v: float) -> Array:
    """``E_L[S_L^T Y S_L]`` for per-edge columns ``S_L = [b_1 S_1, ..., b_E S_E]``."""
    out = Sbar.T @ Y @ Sbar
    if not v:
        return out
    col = 0
    for x in Xe:
        w = x.shape[1]
        out[col:col + w, col:col + w] += v * (x.T @ Y @ x)
        col += w
    return out
