"""One linear hybrid system driven by one jittered timer: products over its intervals.

The building block of the event frames (:mod:`.jitterframe`): ``x+ = J x`` at the
timer's instants, ``x' = A x`` between them, every interval (the first one
too) in ``[T - eps, T + eps]``. :class:`OneTimer` bounds, for every such
sequence, the weighted transient (:func:`kappas`), the products' contraction
(:func:`contract`) and the gains (:func:`gains`), by Loewner upper bounds of
quadratic forms over cells of the interval range.

One timer, every interval in ``[T - eps, T + eps]``
---------------------------------------------------
With ``E_s = expm(A s)`` and ``N(tau) = e^{r tau} J E_tau``, the error at
``t = tau_1 + ... + tau_m + s`` (``s`` in the current interval, ``s < T +
eps``; the first interval is a jitter interval too, as the simulator's timer
from phase 0) is ``e^{r t} e(t) = O(s) N(tau_m) ... N(tau_1) e(0)``, ``O(s) =
e^{r s} E_s``. The worst transient is the sup over every sequence.

*Cells.* ``[T - eps, T + eps]`` is cut into ``G`` cells ``[tau_g, tau_g + h]``;
in a cell ``N(tau) = N_g (I + Delta)`` with ``Delta = e^{r d} E_d - I = Psi A~``,
``A~ = A + r I``, ``Psi = int_0^d e^{r u} E_u du`` (a function of ``A``: it
commutes with ``A~``), ``|Psi|_P <= psi = h e^{(mu_P(A) + r) h}`` in a metric
``P`` in which the nominal map ``N_T`` contracts (``P = sum_m rho0^{-2m}
(N_T^m)^T N_T^m``, ``mu_P`` the log-norm of ``A`` in it). For every ``X >= 0``,
``X = N_g^T Y N_g``,

    N(tau)^T Y N(tau) <= (1 + theta) X + (1 + 1/theta) e_g P,
    e_g = psi^2 lambda_P((N_g A~)^T Y (N_g A~)),

(``(a + b)(a + b)^T <= (1 + theta) a a^T + (1 + 1/theta) b b^T``, ``Delta^T X
Delta = Psi^T (A~^T X A~) Psi``, ``lambda_P(M) = lambda_max(P^{-1/2} M
P^{-1/2})``, ``theta = sqrt(e_g / lambda_P(X))``). The metric keeps the
inflation in the directions the nominal map contracts: in the Euclidean one a
strongly non-normal period map (fast local observers) turns it into growth.
``L(Y)`` is a Loewner upper bound of the ``G`` cells' bounds, merged pairwise
by ``Y + (C - Y)_+`` (the positive part: ``>= Y`` and ``>= C``). By induction
``P_m^T O^T O P_m <= L^m(O^T O)`` for every product ``P_m`` of ``m``
intervals: only the monotonicity of congruence is used.

*Head and tail.* ``Z_m = L^m(I)`` bounds every product of ``m`` intervals:
``|P_m|^2 <= c_m = lambda_max(Z_m)``. With ``K`` the first ``m`` with ``c =
c_K < 1``, a product of ``l + jK`` intervals splits into ``j`` blocks of
``K`` (applied first) and ``l``, so its output is at most ``c^{j/2}`` times
an output of ``l`` intervals: ``kappa`` is the sup over ``m < H`` (``H >= K``),
and ``sqrt(c)`` times the outputs of ``l in [H - K, H)`` bound the rest.

*Between grid points.* The ``s`` grid is refined until ``phi(h_s) <=``
:data:`PHI_TARGET`; the forms of :data:`S_GROUPS` groups of consecutive points are
merged (upper bounds) before they are iterated. For ``s in [s_a, s_a + h_s]``,
``|E_s y| <= phi(h_s) |E_{s_a} y|`` (:func:`multihop.blockflow.sup_flow_norm`)
and ``e^{r s} <= e^{r s_a} e^{r h_s}``; for a row block ``Q`` (several receivers) ``Q E_s = Q
E_{s_a} + Q E_{s_a} (E_d - I)`` adds ``(e^{|A| h_s} - 1) |E_{s_a} y|``.

*Gains* (rate 0, the same forms): ``gamma_D = sup_s sum_m sup |O(s) P_m S|``
(the noise enters after the jump, ``S``); ``gamma_C`` adds, per completed
interval, ``int_0^{T + eps} |O(s) P_m J E_v R| dv`` (per cell the smaller of a
trapezoid plus the Lipschitz remainder ``h_v^2 / 4 |X E_{v_b}| phi(h_v) |A R|``
and the trapezoid of the first-order part ``E_{v_b} (R + d A R)``, convex in
``d``, plus ``h_v^3 / 6 |X E_{v_b}| phi(h_v) |A^2 R|``; the integrand
being non-negative the interval's own length can be replaced by ``T + eps``)
and the current interval ``int_0^s |E_v R| dv``. The tails beyond the
computed terms are the geometric ones of ``c`` at rate 0, added.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import sup_flow_norm
from ..exceptions import CertificateError
from .loewner import contraction_metric as _metric
from .loewner import lambda_max as _lmax
from .loewner import loewner_upper as _upper
from .periodmap import ROUNDING as _INFL
from .periodmap import TAIL_RTOL

__all__ = ["CELL_ETA", "MAX_CELLS", "MAX_STEPS", "PHI_TARGET", "STALL", "S_GRID", "S_GROUPS",
           "S_MAX", "V_GRID", "Between", "Cells", "OneTimer", "contract", "current_input",
           "gains", "group_forms", "kappas", "loewner_step", "outputs", "powers"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: target inflation ``eta`` of one interval cell (sets the number of cells)
CELL_ETA = 0.004
#: most interval cells
MAX_CELLS = 96
#: most intervals iterated (the route gives up beyond: the block certificate stays)
MAX_STEPS = 4000
#: intervals without progress of the contraction bound after which the route gives up
STALL = 150
#: cells of the current interval ``s``: at least this many, refined until ``phi(h_s) <=
#: PHI_TARGET`` (at most :data:`S_MAX`)
S_GRID = 32
S_MAX = 512
#: the fine ``s`` forms are merged (Loewner upper bounds) into this many groups
S_GROUPS = 32
PHI_TARGET = 1.02
#: cells of the flow input ``v`` over one interval (trapezoid + Lipschitz remainder)
V_GRID = 32


class OneTimer:
    """One linear hybrid system driven by one jittered timer (see the module docstring)."""

    def __init__(self, A: Array, J: Array, R: Array, S: Array, T: float, eps: float) -> None:
        self.A, self.J, self.R, self.S, self.T, self.eps = A, J, R, S, T, eps
        self.N = A.shape[0]
        self.normA = float(np.linalg.norm(A, 2)) * _INFL
        grid = S_GRID
        while True:
            self.hs = (T + eps) / grid
            self.phi = float(sup_flow_norm(A[None], self.hs)[0]) if self.N else 1.0
            if self.phi <= PHI_TARGET or grid >= S_MAX:
                break
            grid *= 2
        self.grid = grid
        self.per = grid // S_GROUPS if grid > S_GROUPS else 1   # fine cells per group
        self.groups = grid // self.per
        self.s = np.arange(grid) * self.hs
        self.Es = powers(sla.expm(A * self.hs), grid + 1)
        self._cells: dict[float, Cells] = {}

    def cells(self, rate: float) -> Cells:
        """The interval cells at ``rate`` (see :class:`Cells`), computed once per rate (the
        contraction, the iteration, the gains and the callers' cell counts share them)."""
        hit = self._cells.get(rate)
        if hit is None:
            hit = self._cells[rate] = self._new_cells(rate)
        return hit

    def _new_cells(self, rate: float) -> Cells:
        eps, T = self.eps, self.T
        At = self.A + rate * np.eye(self.N)
        NT = math.exp(rate * T) * self.J @ sla.expm(self.A * T)
        P, Pm = _metric(NT)
        ratio = math.sqrt(float(_lmax((Pm @ (NT @ At).T @ P @ (NT @ At) @ Pm)[None])[0])
                          / float(_lmax((Pm @ NT.T @ P @ NT @ Pm)[None])[0]))
        G = 1 if eps == 0 else int(min(MAX_CELLS, max(1, math.ceil(2 * eps * ratio / CELL_ETA))))
        h = 2 * eps / G
        taus = T - eps + np.arange(G) * h
        Ng = np.stack([math.exp(rate * t) * self.J @ sla.expm(self.A * t) for t in taus])
        # |E_u|_P <= e^{mu_P(A) u}: the log-norm of P^{1/2} A P^{-1/2}
        Ph = sla.sqrtm(P).real
        B = Ph @ self.A @ Pm
        muP = float(np.linalg.eigvalsh((B + B.T) / 2)[-1]) if self.N else 0.0
        psi = h * math.exp((max(muP, 0.0) + abs(rate)) * h) * _INFL
        NgA = Ng @ At[None]
        for a in (Ng, NgA, P, Pm):       # shared by every caller: read-only
            a.flags.writeable = False
        return Cells(Ng, NgA, psi, P, Pm)

    def iterate(self, Y: Array, rate: float, steps: int) -> tuple[list[Array], list[float]]:
        """``L^m(Y)`` for ``m < steps`` (``Y`` a stack), and ``c_m`` from ``Z_m = L^m(I)``."""
        cells = self.cells(rate)
        stack = np.concatenate([np.eye(self.N)[None], Y])
        forms, cs = [], []
        for _ in range(steps):
            forms.append(stack[1:])
            cs.append(_lmax(stack[:1])[0])
            stack = loewner_step(stack, cells)
        return forms, cs


@dataclass(frozen=True)
class Cells:
    """Interval cells ``[tau_g, tau_g + h]`` and the metric of their inflation.

    In a cell ``N(tau) = N_g (I + Delta)``, ``Delta = Psi (A + r I)``, ``Psi = int_0^d
    e^{r u} E_u du`` (commutes with ``A``), ``|Psi|_P <= psi``.
    """

    Ng: Array
    NgA: Array
    psi: float
    P: Array
    Pm: Array  # P^{-1/2}


def powers(E: Array, k: int) -> Array:
    """``E^0, ..., E^{k - 1}`` (``expm(A j h)``: exact up to rounding)."""
    out = np.empty((k, *E.shape))
    out[0] = np.eye(E.shape[0])
    for j in range(1, k):
        out[j] = out[j - 1] @ E
    return out


def loewner_step(Y: Array, cells: Cells) -> Array:
    """``L(Y)``: the cells' bounds merged into one Loewner upper bound (batched over ``Y``).

    Per cell ``X = N_g^T Y N_g`` and ``Delta^T X Delta = Psi^T (A~^T X A~) Psi <= e_g P``,
    ``e_g = psi^2 lambda_P((N_g A~)^T Y (N_g A~))`` (``lambda_P(M) = lambda_max(P^{-1/2} M
    P^{-1/2})``), so ``(I + Delta)^T X (I + Delta) <= (1 + theta) X + (1 + 1/theta) e_g P``
    with ``theta = sqrt(e_g / lambda_P(X))``.
    """
    Ng, NA = cells.Ng[:, None], cells.NgA[:, None]              # (G, 1, N, N)
    X = np.swapaxes(Ng, -1, -2) @ Y[None] @ Ng                     # (G, F, N, N)
    X = (X + np.swapaxes(X, -1, -2)) / 2
    if cells.psi > 0:
        Pm = cells.Pm
        lx = _lmax(Pm @ X @ Pm)
        e = cells.psi ** 2 * _lmax(Pm @ (np.swapaxes(NA, -1, -2) @ Y[None] @ NA) @ Pm)
        th = np.sqrt(e / lx)
        X = (1 + th)[..., None, None] * X + ((1 + 1 / np.maximum(th, 1e-300)) * e
                                              )[..., None, None] * cells.P
    while X.shape[0] > 1:  # merge the cells pairwise (any order gives an upper bound)
        odd = X[-1:] if X.shape[0] % 2 else X[:0]
        half = X.shape[0] // 2
        X = np.concatenate([_upper(X[:half], X[half:2 * half]), odd])
    out = X[0]
    return out + 1e-12 * _lmax(out)[:, None, None] * np.eye(Y.shape[-1])


def contract(tm: OneTimer, rate: float, target: float = 1.0) -> tuple[int, float, float]:
    """``(K, c, limit)``: ``c = lambda_max(L^K(I)) < target`` (every ``K``-product)."""
    cells = tm.cells(rate)
    Z = np.eye(tm.N)[None]
    lim = -math.inf
    best, since = math.inf, 0
    for m in range(1, MAX_STEPS + 1):
        Z = loewner_step(Z, cells)
        c = float(_lmax(Z)[0])
        lim = max(lim, -math.log(c) / (2 * m * tm.T) + rate) if c > 0 else math.inf
        if c < target:
            return m, c, lim
        # stalled: no progress over STALL intervals (the bound will not reach the target)
        best, since = (c, 0) if c < best * (1 - 1e-3) else (best, since + 1)
        if not math.isfinite(c) or c > 1e200 or since > STALL:
            break
    raise CertificateError(f"the products over the intervals in [T - eps, T + eps] do not"
                           f" contract at rate {rate:.6g} (bound stalled after {m}"
                           " intervals)")


def outputs(tm: OneTimer, rate: float, rows: Index | None) -> Array:
    """``O(s_a)^T O(s_a)`` merged per group of fine cells: the rows, then (with a row
    block) every row."""
    w = np.exp(2 * rate * tm.s)[:, None, None]
    Es = tm.Es[:-1]
    full = group_forms(tm, w * (np.swapaxes(Es, 1, 2) @ Es))
    if rows is None:
        return full
    Er = Es[:, rows]
    return np.concatenate([group_forms(tm, w * (np.swapaxes(Er, 1, 2) @ Er)), full])


def group_forms(tm: OneTimer, Y: Array) -> Array:
    """One Loewner upper bound per group of ``tm.per`` consecutive forms."""
    Y = Y.reshape(tm.groups, tm.per, *Y.shape[1:])
    out = Y[:, 0]
    for k in range(1, tm.per):
        out = _upper(out, Y[:, k])
    return out


class Between:
    """Bound for ``s`` in a grid cell from the forms at its left end (module docstring)."""

    def __init__(self, tm: OneTimer, rate: float, rows: Index | None) -> None:
        self.split = rows is not None
        self.w = math.exp(abs(rate) * tm.hs)
        self.phi = tm.phi
        self.eta = math.expm1(tm.normA * tm.hs)
        self.S = tm.groups

    def __call__(self, vals: Array) -> Array:
        """``vals``: per form (rows, then every row), the same functional."""
        if not self.split:
            return self.w * self.phi * vals
        return self.w * (vals[:self.S] + self.eta * vals[self.S:])


def kappas(tm: OneTimer, rate: float, rows: Index | None,
            colsets: list[Index | None]) -> tuple[list[float], int, float]:
    """Worst weighted transient of the rows, per column set; ``K`` and ``sqrt(c)``."""
    K, c, _ = contract(tm, rate)
    # H = K suffices for the full columns (the tail is sqrt(c) times the head); a column
    # block's head can be much smaller than its tail term: there H = 2 K
    H = K if all(cols is None for cols in colsets) else 2 * K
    forms, _ = tm.iterate(outputs(tm, rate, rows), rate, H)
    btw = Between(tm, rate, rows)
    full = np.array([btw(np.sqrt(_lmax(Y))).max() for Y in forms])
    tail = math.sqrt(c) * float(full[H - K:].max())
    out = []
    for cols in colsets:
        if cols is None:
            head = float(full.max())
        else:
            head = max(float(btw(np.sqrt(_lmax(Y[:, cols][:, :, cols]))).max())
                       for Y in forms)
        out.append(max(head, tail) * _INFL)
    return out, K, math.sqrt(c)


def gains(tm: OneTimer, rows: Index | None) -> tuple[float, float, float]:
    """``(gamma_C, gamma_D, limit)`` of the rows (rate 0; module docstring)."""
    K0, c0, lim = contract(tm, 0.0, 0.25)
    geo = math.sqrt(c0) / (1 - math.sqrt(c0))
    cells = tm.cells(0.0)
    btw = Between(tm, 0.0, rows)
    hv = (tm.T + tm.eps) / V_GRID
    Ev = powers(sla.expm(tm.A * hv), V_GRID + 1)
    JE = tm.J[None] @ Ev
    M = JE @ tm.R[None]                                                    # (V + 1, N, k)
    nJE = np.linalg.norm(JE, 2, axis=(1, 2)) * _INFL
    nAR = float(np.linalg.norm(tm.A @ tm.R, 2)) * _INFL if tm.R.size else 0.0
    phiv = float(sup_flow_norm(tm.A[None], hv)[0]) if tm.N else 1.0
    lipR = phiv * nAR
    # first-order part E_{v_b} (R + d A R) (its norm is convex in d: trapezoid) and the
    # remainder |(E_d - I - d A) R| <= d^2 / 2 phi |A^2 R| (integral hv^3 / 6 phi |A^2 R|)
    ML = JE[:-1] @ (tm.R + hv * tm.A @ tm.R)[None]
    rem3 = hv ** 3 / 6 * phiv * float(np.linalg.norm(tm.A @ tm.A @ tm.R, 2)) * _INFL \
        if tm.R.size else 0.0
    nS = float(np.linalg.norm(tm.S, 2)) if tm.S.size else 0.0
    # int_0^{T + eps} |J E_v R| dv (per unit output norm): the tail of gamma_C
    cmax = float(np.sum(hv * (np.linalg.norm(M[:-1], 2, axis=(1, 2))
                              + np.linalg.norm(M[1:], 2, axis=(1, 2))) / 2
                        + hv * hv / 4 * nJE[:-1] * lipR)) if tm.R.size else 0.0
    cur = current_input(tm, rows, tm.phi * nAR)
    stack = outputs(tm, 0.0, rows)
    sum_c = np.zeros(tm.groups)
    sum_d = np.zeros(tm.groups)
    hist: list[Array] = []
    for m in range(MAX_STEPS):
        lam = _lmax(stack)
        nrm = np.sqrt(lam)
        if tm.S.size:
            sum_d += btw(np.sqrt(_lmax(tm.S.T[None] @ stack @ tm.S[None])))
        if tm.R.size:
            f = np.sqrt(_lmax(np.swapaxes(M, 1, 2)[None] @ stack[:, None] @ M[None]))
            g = np.sqrt(_lmax(np.swapaxes(ML, 1, 2)[None] @ stack[:, None] @ ML[None]))
            cell = np.minimum(hv * (f[:, :-1] + f[:, 1:]) / 2 + hv * hv / 4 * nrm[:, None]
                              * nJE[None, :-1] * lipR,
                              hv * (f[:, :-1] + g) / 2 + rem3 * nrm[:, None] * nJE[None, :-1])
            sum_c += btw(cell.sum(axis=1))
        hist.append(btw(nrm))
        if m + 1 >= K0:
            back = np.sum(hist[-K0:], axis=0)
            tc, td = geo * cmax * back, geo * nS * back
            if np.all(tc <= TAIL_RTOL * np.maximum(sum_c, 1e-300) + (sum_c == 0) * tc) and \
                    np.all(td <= TAIL_RTOL * np.maximum(sum_d, 1e-300) + (sum_d == 0) * td):
                break
        stack = loewner_step(stack, cells)
    else:
        back = np.sum(hist[-K0:], axis=0)
        tc, td = geo * cmax * back, geo * nS * back
    gc = float(np.max(cur + sum_c + tc)) * _INFL
    gd = float(np.max(sum_d + td)) * _INFL
    return gc, gd, lim


def current_input(tm: OneTimer, rows: Index | None, lipR: float) -> Array:
    """``int_0^{s_a + h_s} |Q E_v R| dv`` per cell ``a`` (trapezoid + Lipschitz remainder)."""
    if not tm.R.size:
        return np.zeros(tm.groups)
    Q = tm.Es if rows is None else tm.Es[:, rows]
    f = np.linalg.norm(Q @ tm.R[None], 2, axis=(1, 2))
    nQ = np.linalg.norm(Q, 2, axis=(1, 2))
    cell = tm.hs * (f[:-1] + f[1:]) / 2 + tm.hs ** 2 / 4 * nQ[:-1] * lipR
    return np.cumsum(cell)[tm.per - 1::tm.per] * _INFL    # at the end of each group
