"""Jitter in the receiving agent's own event frame: exact products over its intervals.

When the firing order cannot matter
-----------------------------------
An agent's jump changes only its own coordinates, and only those of its
hops that hear a sender (the *jumping* coordinates; hop 0 and every hop with
no sender only flow). Agent ``i`` firing at ``t`` reads ``e_j(t)`` of its
in-neighbours ``j`` (:mod:`multihop.simulation.events`: the values before any
jump at that instant). Jitter makes the order of near-simultaneous firings
arbitrary, which matters exactly where a message reads coordinates that the
sender's own jumps change. The route needs:

* no flowing coordinate driven by a jumping one (``A_eps[F, J] = 0``): the
  flowing part is then autonomous, ``x_F(t) = expm(A_F t) x_F(0)``, a
  continuous-time signal whatever the timers do;
* the *reads* of jumping coordinates (receiver ``i`` reads receiver ``j`` where
  ``J_eps[J_i, J_j] != 0``) form an acyclic graph. Whatever the order, the value
  ``i`` reads is one that ``j``'s coordinates take at that instant (before or
  after ``j``'s jump), so it is bounded by ``j``'s own certificate, which does
  not depend on ``i``.

A cycle of such reads (a ring where every hop 2 reads the sender's hop 1) is
refused with the agents named, and the block certificate stays.

* **one timer**: the coordinates of only one agent ever jump (only one agent
  hears messages, e.g. a fusion agent fed by sensing agents): the whole error
  is a linear hybrid system driven by that agent's timer alone;
* **several receivers**: each receiver's jumping coordinates ``x_{J_i}`` form,
  with ``x_F``, a one-timer system ``z_i = (x_F, x_{J_i})`` on its own timer,
  driven at its jumps by the receivers it reads.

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

Cascade on the flowing signal
-----------------------------
Where the cells are too many for the whole error (fast local observers make
``N(tau)`` vary fast with ``tau``), a receiver's jumping coordinates alone
(small, slow) carry the products: ``x_J+ = D E_J(tau) x_J + U(tau) x_F(t_-)``
over each interval (``U`` exact: ``x_F`` is autonomous). With ``kappa_l`` the
worst weighted output of ``l`` of its own intervals, ``mu = sup e^{r tau}
|U(tau)|``, ``xi = sup_s e^{r s} |E(s)[J, F]|`` and ``f_j = sup e^{r t}
|E_F(t)|`` over ``t in [j (T - eps), j (T + eps)]`` (continuous time, a fine
grid; ``f`` is submultiplicative, which bounds its tail),

    e^{r t} |x_J(t)| <= a |x_J(0)| + b |x_F(0)|,  a = sup_l kappa_l,
    b = sup_m [mu sum_{k=1}^m kappa_{m-k} f_{k-1} + xi f_m].

Where ``A[J, F] = 0`` the input at the ``k``-th jump is ``H E_F(t_k) x_F(0)``
exactly, and ``b`` is also bounded through that image on the ``k``-th jump's
window (:mod:`.jittersplit`); the smaller is kept. With ``components`` the
receivers are the decoupled components of each agent's jumping coordinates
(:func:`multihop.robust.jittersplit.components`; the proof is there).
The gains add the flowing response ``|x_F| <= c_F |d|`` as an input of the
receiver (at its jumps through ``J[J, F]``, over its intervals through
``A[J, F]``). For one receiver the whole-error products and this cascade bound
the same constants: each is the smaller.

Several receivers
-----------------
With ``u = |x_F(0)|``, ``v_i = |x_{J_i}(0)|`` and the per-receiver sups ``a_i``
(its rows, its own columns) and ``b_i`` (its rows, the flowing columns; each
the smaller of its cascade and of the products of its one-timer system ``z_i``),
``e^{r t} |x_{J_i}(t)| <= w_i . (u, v)`` with ``w_i = b_i e_u + a_i e_i + sum_j
S_ij w_j`` over the receivers ``j`` it reads (in the graph's order). The read
value ``B x_{J_j}``, ``B = J[J_i, J_j]``, enters at each of ``i``'s jumps and
then follows its products, so ``S_ij = sum_l sup_s |O(s) P_l B|`` over its own
products ``P_l`` (the first ``2 K`` from the same forms, ``B^T L^l(O^T O) B``;
beyond, ``|O P_{l + K} B| <= kappa_l |P_K B| <= kappa_l sqrt(c) |B|``), at most
``|B| sum_l kappa_l``. So ``e^{2 r t} |e(t)|^2 <= k_F^2 u^2 + sum_i (w_i . (u,
v))^2`` and ``kappa^2`` is the largest eigenvalue of that ``(1 + p_J)``-square
form; ``gamma_C^2 <= c_F^2 + sum_i gamma_{C,i}^2`` and ``gamma_D^2 <= sum_i
gamma_{D,i}^2``, each ``gamma_i`` adding ``S^0_ij gamma_j`` for what it reads
(``S^0_ij = sup_s sum_m sup |O(s) P_m B|`` at rate 0: the noise gain of its
one-timer system with ``B`` as the noise matrix).
As ``eps -> 0`` the one-timer constants tend to the nominal exact ones
(:mod:`multihop.certificate.direct`); the several-receiver ones to that
combination, which can exceed the nominal constants (each receiver's worst
instant is taken apart). For small jitter :mod:`.jitterhead` bounds ``kappa``
again (a synchronised head of rounds over the firing orders, this combination
restarted at each receiver's own jump as its tail, ``omega_i = hypot(a_i, b_i)
+ sum_j S_ij max(1, omega_j)``), and the smaller is kept.

References
----------
The paper (Lemma 1: the hop-triangular blocks; Theorem 1: the ISS bound).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .framepartition import FramePartition, agents_of, frame_partition
from .jitterhead import head_kappa
from .jittersplit import image_norms, input_coefficient
from .loewner import contraction_metric as _metric
from .loewner import lambda_max as _lmax
from .loewner import loewner_upper as _upper
from .periodmap import ROUNDING as _INFL
from .periodmap import TAIL_RTOL

__all__ = ["FrameConstants", "FramePartition", "frame_constants", "frame_partition"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: target inflation ``eta`` of one interval cell (sets the number of cells)
CELL_ETA = 0.004
#: most interval cells
MAX_CELLS = 96
#: most cells for the whole error as one system (beyond: the cascade alone)
WHOLE_CELLS = 96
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

ARGUMENT = ("per receiving agent's own event frame: exact products over its intervals"
            " in [T - eps, T + eps] (cells with a rigorous inflation, Loewner upper"
            " bounds), the coordinates that never jump as a continuous-time signal"
            " (robust.jitterframe)")


@dataclass(frozen=True)
class FrameConstants:
    """Constants of the event-frame certificate at one rate.

    Attributes
    ----------
    rate, kappa, gamma_c, gamma_d : float
    receivers : int
        One-timer systems certified (``1``: the whole error has one timer).
    cells : int
        Interval cells of ``[T - eps, T + eps]``.
    steps : int
        Intervals after which every product contracts (``K``) at ``rate``.
    contraction : float
        ``sqrt(c)``: the bound on every product of ``K`` weighted intervals.
    limit : float
        ``rate - ln(contraction) / (steps T)``: every product of the declared
        intervals decays at least this fast (the route's rate limit is above it).
    head_rounds : int
        ``H`` where ``kappa`` came from the synchronised head of :mod:`.jitterhead`
        (several receivers, small jitter), ``0`` where not.
    """

    rate: float
    kappa: float
    gamma_c: float
    gamma_d: float
    receivers: int
    cells: int
    steps: int
    contraction: float
    limit: float
    head_rounds: int = 0


class _Timer:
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
        self.Es = _powers(sla.expm(A * self.hs), grid + 1)

    def cells(self, rate: float) -> _Cells:
        """The interval cells at ``rate`` (see :class:`_Cells`)."""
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
        return _Cells(Ng, Ng @ At[None], psi, P, Pm)

    def iterate(self, Y: Array, rate: float, steps: int) -> tuple[list[Array], list[float]]:
        """``L^m(Y)`` for ``m < steps`` (``Y`` a stack), and ``c_m`` from ``Z_m = L^m(I)``."""
        cells = self.cells(rate)
        stack = np.concatenate([np.eye(self.N)[None], Y])
        forms, cs = [], []
        for _ in range(steps):
            forms.append(stack[1:])
            cs.append(_lmax(stack[:1])[0])
            stack = _step(stack, cells)
        return forms, cs


@dataclass(frozen=True)
class _Cells:
    """Interval cells ``[tau_g, tau_g + h]`` and the metric of their inflation.

    In a cell ``N(tau) = N_g (I + Delta)``, ``Delta = Psi (A + r I)``, ``Psi = int_0^d
    e^{r u} E_u du`` (commutes with ``A``), ``|Psi|_P <= psi``.
    """

    Ng: Array
    NgA: Array
    psi: float
    P: Array
    Pm: Array  # P^{-1/2}


def _powers(E: Array, k: int) -> Array:
    """``E^0, ..., E^{k - 1}`` (``expm(A j h)``: exact up to rounding)."""
    out = np.empty((k, *E.shape))
    out[0] = np.eye(E.shape[0])
    for j in range(1, k):
        out[j] = out[j - 1] @ E
    return out


def _step(Y: Array, cells: _Cells) -> Array:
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


def _contract(tm: _Timer, rate: float, target: float = 1.0) -> tuple[int, float, float]:
    """``(K, c, limit)``: ``c = lambda_max(L^K(I)) < target`` (every ``K``-product)."""
    cells = tm.cells(rate)
    Z = np.eye(tm.N)[None]
    lim = -math.inf
    best, since = math.inf, 0
    for m in range(1, MAX_STEPS + 1):
        Z = _step(Z, cells)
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


def _outputs(tm: _Timer, rate: float, rows: Index | None) -> Array:
    """``O(s_a)^T O(s_a)`` merged per group of fine cells: the rows, then (with a row
    block) every row."""
    w = np.exp(2 * rate * tm.s)[:, None, None]
    Es = tm.Es[:-1]
    full = _group(tm, w * (np.swapaxes(Es, 1, 2) @ Es))
    if rows is None:
        return full
    Er = Es[:, rows]
    return np.concatenate([_group(tm, w * (np.swapaxes(Er, 1, 2) @ Er)), full])


def _group(tm: _Timer, Y: Array) -> Array:
    """One Loewner upper bound per group of ``tm.per`` consecutive forms."""
    Y = Y.reshape(tm.groups, tm.per, *Y.shape[1:])
    out = Y[:, 0]
    for k in range(1, tm.per):
        out = _upper(out, Y[:, k])
    return out


class _Between:
    """Bound for ``s`` in a grid cell from the forms at its left end (module docstring)."""

    def __init__(self, tm: _Timer, rate: float, rows: Index | None) -> None:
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


def _kappas(tm: _Timer, rate: float, rows: Index | None,
            colsets: list[Index | None]) -> tuple[list[float], int, float]:
    """Worst weighted transient of the rows, per column set; ``K`` and ``sqrt(c)``."""
    K, c, _ = _contract(tm, rate)
    # H = K suffices for the full columns (the tail is sqrt(c) times the head); a column
    # block's head can be much smaller than its tail term: there H = 2 K
    H = K if all(cols is None for cols in colsets) else 2 * K
    forms, _ = tm.iterate(_outputs(tm, rate, rows), rate, H)
    btw = _Between(tm, rate, rows)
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


def _gains(tm: _Timer, rows: Index | None) -> tuple[float, float, float]:
    """``(gamma_C, gamma_D, limit)`` of the rows (rate 0; module docstring)."""
    K0, c0, lim = _contract(tm, 0.0, 0.25)
    geo = math.sqrt(c0) / (1 - math.sqrt(c0))
    cells = tm.cells(0.0)
    btw = _Between(tm, 0.0, rows)
    hv = (tm.T + tm.eps) / V_GRID
    Ev = _powers(sla.expm(tm.A * hv), V_GRID + 1)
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
    cur = _current(tm, rows, tm.phi * nAR)
    stack = _outputs(tm, 0.0, rows)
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
        stack = _step(stack, cells)
    else:
        back = np.sum(hist[-K0:], axis=0)
        tc, td = geo * cmax * back, geo * nS * back
    gc = float(np.max(cur + sum_c + tc)) * _INFL
    gd = float(np.max(sum_d + td)) * _INFL
    return gc, gd, lim


def _current(tm: _Timer, rows: Index | None, lipR: float) -> Array:
    """``int_0^{s_a + h_s} |Q E_v R| dv`` per cell ``a`` (trapezoid + Lipschitz remainder)."""
    if not tm.R.size:
        return np.zeros(tm.groups)
    Q = tm.Es if rows is None else tm.Es[:, rows]
    f = np.linalg.norm(Q @ tm.R[None], 2, axis=(1, 2))
    nQ = np.linalg.norm(Q, 2, axis=(1, 2))
    cell = tm.hs * (f[:-1] + f[1:]) / 2 + tm.hs ** 2 / 4 * nQ[:-1] * lipR
    return np.cumsum(cell)[tm.per - 1::tm.per] * _INFL    # at the end of each group


class _Flowing:
    """The coordinates that never jump: ``x_F(t) = expm(A_F t) x_F(0)`` on a fine grid."""

    def __init__(self, A: Array, R: Array, T: float, eps: float, rate: float) -> None:
        self.n = A.shape[0]
        slow = float(np.max(np.linalg.eigvals(A).real)) if self.n else -math.inf
        if slow + rate > -0.02 * abs(rate) - 1e-9:
            raise CertificateError(f"the coordinates that never jump decay at rate {-slow:.6g},"
                                   f" not faster than {rate:.6g}: the event-frame route"
                                   " needs them faster")
        tm = _Timer(A, np.eye(self.n), R, np.zeros((self.n, 0)), T, eps)
        h, per = tm.hs, tm.grid
        E1 = sla.expm(A * h)
        self.T, self.eps, self.rate, self.h = T, eps, rate, h
        self.phi = tm.phi
        norms, fr, vals = [], [], []
        E = np.eye(self.n)
        t = 0.0
        AR = float(np.linalg.norm(A @ R, 2)) * tm.phi if R.size else 0.0
        integral, k = 0.0, 0
        while True:
            nE = float(np.linalg.norm(E, 2)) * _INFL
            norms.append(nE * math.exp(rate * t))
            En = E @ E1
            if R.size:
                fa = float(np.linalg.norm(E @ R, 2))
                fb = float(np.linalg.norm(En @ R, 2))
                integral += h * (fa + fb) / 2 + h * h / 4 * nE * AR
            fr.append(integral)
            vals.append(nE)
            k += 1
            t = k * h
            E = En
            if k % per == 0 and norms[-1] < 1e-3 and nE < 0.5 and k > 4 * per:
                break
            if k > 400 * per:
                raise CertificateError("the coordinates that never jump do not decay fast"
                                       " enough for the event-frame route")
        self.w = np.array(norms) * tm.phi * math.exp(abs(rate) * h)   # sup over each cell
        self.t_end = t - h             # the last point evaluated: |E_F(t_end)| = nE < 1
        self.tail = nE                 # every later stretch of t_end repeats, times nE
        self.w_end = nE * math.exp(rate * self.t_end)
        self.gain = (integral / (1 - nE)) * _INFL if R.size else 0.0

    def f(self, j: int) -> float:
        """``sup e^{r t} |E_F(t)|`` over ``t in [j (T - eps), j (T + eps)]`` (cells covering it).

        Beyond the grid ``t = q t_end + t'``: ``e^{r t} |E_F(t)| <= w_end^q sup_{t'} e^{r t'}
        |E_F(t')|`` with ``w_end = e^{r t_end} |E_F(t_end)|``.
        """
        lo = math.floor(j * (self.T - self.eps) / self.h)
        hi = math.ceil(j * (self.T + self.eps) / self.h)
        if hi < self.w.size:
            return float(self.w[lo:hi + 1].max())
        q = int((j * (self.T - self.eps)) // self.t_end)
        return float(self.w.max()) * self.w_end ** q

    @property
    def kappa(self) -> float:
        """``sup_t e^{r t} |E_F(t)|`` (the weighted norm is below ``1e-3`` at the end)."""
        return float(self.w.max())


def _sup_rows(A: Array, J: Array, rows: Index, cols: Index, lo: float, hi: float,
              rate: float, jump: bool) -> float:
    """``sup_{t in [lo, hi]} e^{r t} |(J E_t)[rows, cols]|`` (``J = I`` unless ``jump``).

    On cells of ``h``: ``X E_{t + d} = X E_t + X E_t (E_d - I)``, ``|E_d - I| <= e^{|A| h} - 1``.
    """
    nA = float(np.linalg.norm(A, 2)) * _INFL
    G = max(1, math.ceil((hi - lo) * (nA + abs(rate)) / 0.01))
    G = min(G, 20000)
    h = (hi - lo) / G
    E = sla.expm(A * lo)
    E1 = sla.expm(A * h)
    eta = math.expm1(nA * h)
    best = 0.0
    for g in range(G + 1):
        X = (J @ E if jump else E)[rows]
        val = float(np.linalg.norm(X[:, cols], 2)) + float(np.linalg.norm(X, 2)) * eta
        best = max(best, val * math.exp(rate * (lo + g * h) + abs(rate) * h))
        E = E @ E1
    return best * _INFL


def _receiver(A: Array, J: Array, R: Array, S: Array, F: Index, rows: Index, T: float,
              eps: float, rate: float, flowing: _Flowing, reads: list[Array]
              ) -> tuple[float, float, float, float, int, float, list[float], list[float]]:
    """Cascade of one receiver: ``(a, b, gamma_C, gamma_D, K, sqrt c, [sum_l kappa_l^B],
    [sup_s sum_m sup |O(s) P_m B|])``, per read coupling ``B`` of ``reads`` (the last at
    rate 0; module docstring)."""
    z = np.concatenate([F, rows])
    own = np.arange(F.size, z.size)
    Fz = np.arange(F.size)
    Az, Jz = A[np.ix_(z, z)], J[np.ix_(z, z)]
    tj = _Timer(A[np.ix_(rows, rows)], J[np.ix_(rows, rows)], R[rows], S[rows], T, eps)
    K, c, _ = _contract(tj, rate)
    L = max(4 * K, 64)
    forms, _ = tj.iterate(_outputs(tj, rate, None), rate, 2 * K)
    btw = _Between(tj, rate, None)
    kap = [float(btw(np.sqrt(_lmax(Y))).max()) for Y in forms]
    while len(kap) < L:
        kap.append(kap[-K] * math.sqrt(c))
    a = max(kap) * _INFL
    mu = _sup_rows(Az, Jz, own, Fz, T - eps, T + eps, rate, True)
    xi = _sup_rows(Az, Jz, own, Fz, 0.0, T + eps, rate, False)
    f = [1.0]
    Lf = 0
    while len(f) < 2 * L or not Lf or len(f) < 4 * Lf:
        f.append(flowing.f(len(f)))
        if not Lf and f[-1] <= 0.5:
            Lf = len(f) - 1
        if len(f) > 100 * L:
            raise CertificateError("the coordinates that never jump decay too slowly at this"
                                   " rate for the event-frame route")
    M = len(f)
    f_tail = sum(f[M - Lf:]) * f[Lf] / (1 - f[Lf])   # sum_{j >= M} f_j (f_{j + Lf} <= f_j f_Lf)
    b = 0.0
    for m in range(L + 1):
        conv = sum(kap[m - k] * f[k - 1] for k in range(1, m + 1))
        b = max(b, mu * conv + xi * f[m])
    # m > L: terms with k - 1 < L / 2 meet kappa_{>= L/2}, the others at most sup kappa
    half = L // 2
    b = max(b, mu * (max(kap[half:]) * sum(f[:half]) + a * (sum(f[half:]) + f_tail))
            + xi * max(f[L:]))
    if not np.any(A[np.ix_(rows, F)]):   # no flowing drive: the input's exact image
        h = image_norms(A[np.ix_(F, F)], J[np.ix_(rows, F)], T, eps, rate)
        hb = [mu * fk for fk in f[:M]]             # h_k <= mu f_{k-1}, k = 1 .. M
        b = min(b, input_coefficient(kap, K, math.sqrt(c), h, hb, mu * f_tail))
    # gains: the receiver's own inputs, and the flowing response (|x_F| <= c_F |d|) as input
    gc, gd, _ = _gains(tj, None)
    te = _Timer(tj.A, tj.J, np.zeros((rows.size, 0)), np.eye(rows.size), T, eps)
    _, sum_states, _ = _gains(te, None)          # sup_s sum_m sup |O(s) P_m|
    H, D, B = J[np.ix_(rows, F)], J[np.ix_(rows, rows)], A[np.ix_(rows, F)]
    # int_0^{T + eps} |E_J(v) B| dv <= (T + eps) sup_v |E_J(v)| |B|
    iota = (T + eps) * _sup_rows(tj.A, tj.J, np.arange(rows.size), np.arange(rows.size),
                                 0.0, T + eps, 0.0, False) * float(np.linalg.norm(B, 2))
    beta = float(np.linalg.norm(H, 2)) + float(np.linalg.norm(D, 2)) * iota
    gc += flowing.gain * (beta * sum_states + iota)
    q = math.sqrt(c)
    sum_kap = (sum(kap) + sum(kap[-K:]) * q / (1 - q)) * _INFL  # kappa_{l + K} <= q kappa_l
    # per read coupling B: the products applied to B itself, the first 2 K exactly
    # (|O P_l B| from the same forms), beyond |O P_{l + K} B| <= kappa_l |P_K B| <= kappa_l q |B|
    tail_kap = (sum(kap[K:]) + sum(kap[-K:]) * q / (1 - q)) * q
    sks, s0s = [], []
    for Bj in reads:
        nB = float(np.linalg.norm(Bj, 2)) * _INFL
        head = sum(float(btw(np.sqrt(_lmax(Bj.T[None] @ Y @ Bj[None]))).max()) for Y in forms)
        sks.append(min(sum_kap * nB, (head + tail_kap * nB) * _INFL))
        tb = _Timer(tj.A, tj.J, np.zeros((rows.size, 0)), Bj, T, eps)
        s0s.append(min(sum_states * nB, _gains(tb, None)[1]))
    return a, b * _INFL, gc * _INFL, gd, K, q, sks, s0s


def frame_constants(ed: ErrorDynamics, jitter: float, rate: float,
                    components: bool = False) -> FrameConstants:
    """``kappa`` at ``rate`` and the gains of the event-frame certificate under ``jitter``.

    Parameters
    ----------
    ed : ErrorDynamics
        The Lemma-1 matrices (the observer as stored, ``ed.full``, is used).
    jitter : float
        Every interval of every agent's timer lies in ``[T - jitter, T + jitter]``.
    rate : float
        The rate of ``kappa``.
    components : bool
        Chain the decoupled components of each receiver rather than the receivers
        (:func:`frame_partition`, :mod:`multihop.robust.jittersplit`).

    Returns
    -------
    FrameConstants

    Raises
    ------
    CertificateError
        The route does not apply (:func:`frame_partition`: the reason), or the
        products do not contract at ``rate`` within :data:`MAX_STEPS` intervals.

    Examples
    --------
    >>> import numpy as np
    >>> from multihop import certify, design
    >>> from multihop.errordyn import error_dynamics
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    >>> sc = Scenario(Plant(A), (Agent("s", [[1.0, 0.0]]), Agent("f", np.zeros((0, 2)))),
    ...               Network((("s", "f"),), 0.1), DesignSpec(1.0))
    >>> obs = design(sc)
    >>> fc = frame_constants(error_dynamics(obs), 1e-6, 1.0)
    >>> nom = certify(obs)
    >>> fc.receivers, bool(abs(fc.kappa / nom.kappa - 1) < 0.1)
    (1, True)
    """
    fp = frame_partition(ed, components)
    if not fp.applies:
        raise CertificateError(f"the event-frame route does not apply: {fp.reason}")
    agents = len(agents_of(fp))
    ful = ed.full
    T = ed.design.period
    A, J = np.asarray(ful.A_eps), np.asarray(ful.J_eps)
    R, S = np.asarray(ful.R), np.asarray(ful.S)
    whole: FrameConstants | None = None
    if agents <= 1:
        try:
            whole = _whole(A, J, R, S, T, jitter, rate, agents)
        except CertificateError:
            if not fp.receivers:
                raise
    if not fp.receivers:
        assert whole is not None
        return whole
    split, tail = _split(A, J, R, S, fp, T, jitter, rate, whole)
    if agents > 1:
        split = _with_head(split, A, J, ful.agent_order, fp, T, jitter, rate, tail)
    if whole is None:
        return split
    # both bound the same quantities: each constant the smaller
    return FrameConstants(rate, min(whole.kappa, split.kappa),
                          min(whole.gamma_c, split.gamma_c), min(whole.gamma_d, split.gamma_d),
                          1, max(whole.cells, split.cells), whole.steps, whole.contraction,
                          max(whole.limit, split.limit))  # both are proven


def _whole(A: Array, J: Array, R: Array, S: Array, T: float, eps: float, rate: float,
           receivers: int) -> FrameConstants:
    """The whole error as one timer's system (at most one receiver)."""
    tm = _Timer(A, J, R, S, T, eps)
    Ng = tm.cells(rate).Ng
    if Ng.shape[0] > WHOLE_CELLS:
        raise CertificateError(f"{Ng.shape[0]} interval cells: the whole-error products are"
                               " left to the cascade")
    (kappa,), K, con = _kappas(tm, rate, None, [None])
    gc, gd, _ = _gains(tm, None)
    return FrameConstants(rate, kappa, gc, gd, receivers, Ng.shape[0], K, con,
                          rate - math.log(con) / (K * T))


def _inputs(A: Array, J: Array, F: Index, rows: Index) -> Index:
    """The flowing coordinates that reach ``rows`` (read at its jumps, in its flow, and
    what drives those in the flow)."""
    need = np.any(J[np.ix_(rows, F)] != 0, axis=0) | np.any(A[np.ix_(rows, F)] != 0, axis=0)
    AF = A[np.ix_(F, F)] != 0
    while True:
        more = need | np.any(AF[need], axis=0)
        if np.array_equal(more, need):
            return F[need]
        need = more


def _augmented(A: Array, J: Array, R: Array, S: Array, F: Index, rows: Index, T: float,
               eps: float, rate: float, best: tuple[float, float, float, float]
               ) -> tuple[float, float, float, float]:
    """``(a, b, gamma_C, gamma_D)`` of one receiver: ``a, b`` from the products of its
    one-timer system ``z = (x_F, x_J)`` (its rows; its own and the flowing columns), each
    the smaller of these and ``best`` (both bound the same quantities); ``best`` where they
    fail.
    Only the flowing coordinates the receiver depends on are kept (they flow on their
    own: the rest cannot reach it)."""
    Fi = _inputs(A, J, F, rows)
    z = np.concatenate([Fi, rows])
    tm = _Timer(A[np.ix_(z, z)], J[np.ix_(z, z)], R[z], S[z], T, eps)
    own = np.arange(Fi.size, z.size)
    try:
        if tm.cells(rate).Ng.shape[0] > WHOLE_CELLS:
            return best
        (a, b), _, _ = _kappas(tm, rate, own, [own, np.arange(Fi.size)])
    except CertificateError:
        return best
    # the gains stay the cascade's: theirs from these products cost several times more
    return min(a, best[0]), min(b, best[1]), best[2], best[3]


def _with_head(split: FrameConstants, A: Array, J: Array, order: NDArray[np.int64],
               fp: FramePartition, T: float, eps: float, rate: float,
               tail: float) -> FrameConstants:
    """The smaller ``kappa`` of the chain of reads and of the synchronised head
    (:mod:`.jitterhead`), where the head applies; both bound the same quantity."""
    hb = head_kappa(A, J, order, agents_of(fp), T, eps, rate, tail)
    if hb is None or not hb.kappa < split.kappa:
        return split
    return dataclasses.replace(split, kappa=hb.kappa, head_rounds=hb.rounds)


def _split(A: Array, J: Array, R: Array, S: Array, fp: FramePartition, T: float, eps: float,
           rate: float, whole: FrameConstants | None) -> tuple[FrameConstants, float]:
    """Each receiver's cascade on the flowing signal and on the receivers it reads, combined
    (module docstring); and the tail factor ``C`` of a restart at every receiver's own jump
    (:mod:`.jitterhead`)."""
    F = fp.flowing
    flowing = _Flowing(A[np.ix_(F, F)], R[F], T, eps, rate)
    p = len(fp.jumping)
    # per receiver: its coefficients on (|x_F(0)|, |x_J1(0)|, ...) and its gains, in order
    vec: dict[int, Array] = {}
    omega: dict[int, float] = {}      # the restart's coefficients (jitterhead, tail)
    gcs: dict[int, float] = {}
    gds: dict[int, float] = {}
    K, con = 0, 0.0
    for k in fp.order:
        rows = fp.jumping[k]
        Bs = [J[np.ix_(rows, fp.jumping[j])] for j in fp.reads[k]]
        ai, bi, gc, gd, Ki, ci, sks, s0s = _receiver(A, J, R, S, F, rows, T, eps, rate,
                                                     flowing, Bs)
        if p > 1 and not (whole is not None and len(agents_of(fp)) == 1):
            # (one receiver: its one-timer system is the whole error)
            ai, bi, gc, gd = _augmented(A, J, R, S, F, rows, T, eps, rate, (ai, bi, gc, gd))
        v = np.zeros(p + 1)
        v[0], v[k + 1] = bi, ai
        omega[k] = math.hypot(ai, bi)   # a |x_J| + b |x_F| <= hypot(a, b) |e|
        # read at its jumps: e^{r t}|x_Jj(t)| <= vec_j . (u, v), through B = J[J_k, J_j]
        for j, sk, s0 in zip(fp.reads[k], sks, s0s, strict=True):
            v = v + sk * vec[j]
            omega[k] += sk * max(1.0, omega[j])
            gc += s0 * gcs[j]
            gd += s0 * gds[j]
        vec[k], gcs[k], gds[k] = v, gc, gd
        K, con = max(K, Ki), max(con, ci)
    Mq = np.zeros((p + 1, p + 1))
    Mq[0, 0] = flowing.kappa ** 2
    for v in vec.values():
        Mq += np.outer(v, v)
    kappa = math.sqrt(float(np.linalg.eigvalsh(Mq)[-1])) * _INFL
    gamma_c = math.sqrt(flowing.gain ** 2 + sum(g * g for g in gcs.values())) * _INFL
    gamma_d = math.sqrt(sum(g * g for g in gds.values())) * _INFL
    # (the receivers' own products decay faster; the certificate claims ``rate``)
    tail = math.sqrt(flowing.kappa ** 2 + sum(w * w for w in omega.values())) * _INFL
    return FrameConstants(rate, kappa, gamma_c, gamma_d, p, 0, K, con, rate), tail
