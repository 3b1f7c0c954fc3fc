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
The products of one linear hybrid system driven by one jittered timer (cells
of the interval range with a rigorous inflation, Loewner upper bounds, the
head and the tail, the gains) are :mod:`.onetimer`'s; its docstring has the
proofs.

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
``A[J, F]``); where its one-timer system ``z_i = (x_F, x_{J_i})`` (below) has
few cells, the gains of its rows from that system's products (the flowing
response part of the state) are taken too, and the smaller kept. For one
receiver the whole-error products and this cascade bound the same constants:
each is the smaller.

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

from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .framepartition import FramePartition, agents_of, frame_partition
from .jitterhead import head_kappa
from .jittersplit import image_norms, input_coefficient
from .loewner import lambda_max as _lmax
from .onetimer import Between, OneTimer, contract, gains, kappas, outputs
from .periodmap import ROUNDING as _INFL

__all__ = ["FrameConstants", "FramePartition", "frame_constants", "frame_partition"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: most cells for the whole error as one system (beyond: the cascade alone)
WHOLE_CELLS = 96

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


class _Flowing:
    """The coordinates that never jump: ``x_F(t) = expm(A_F t) x_F(0)`` on a fine grid."""

    def __init__(self, A: Array, R: Array, T: float, eps: float, rate: float) -> None:
        self.n = A.shape[0]
        slow = float(np.max(np.linalg.eigvals(A).real)) if self.n else -math.inf
        if slow + rate > -0.02 * abs(rate) - 1e-9:
            raise CertificateError(f"the coordinates that never jump decay at rate {-slow:.6g},"
                                   f" not faster than {rate:.6g}: the event-frame route"
                                   " needs them faster")
        tm = OneTimer(A, np.eye(self.n), R, np.zeros((self.n, 0)), T, eps)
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
    tj = OneTimer(A[np.ix_(rows, rows)], J[np.ix_(rows, rows)], R[rows], S[rows], T, eps)
    K, c, _ = contract(tj, rate)
    L = max(4 * K, 64)
    forms, _ = tj.iterate(outputs(tj, rate, None), rate, 2 * K)
    btw = Between(tj, rate, None)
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
    gc, gd, _ = gains(tj, None)
    te = OneTimer(tj.A, tj.J, np.zeros((rows.size, 0)), np.eye(rows.size), T, eps)
    _, sum_states, _ = gains(te, None)          # sup_s sum_m sup |O(s) P_m|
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
        tb = OneTimer(tj.A, tj.J, np.zeros((rows.size, 0)), Bj, T, eps)
        s0s.append(min(sum_states * nB, gains(tb, None)[1]))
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
        products do not contract at ``rate`` within :data:`.onetimer.MAX_STEPS` intervals.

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
    tm = OneTimer(A, J, R, S, T, eps)
    Ng = tm.cells(rate).Ng
    if Ng.shape[0] > WHOLE_CELLS:
        raise CertificateError(f"{Ng.shape[0]} interval cells: the whole-error products are"
                               " left to the cascade")
    (kappa,), K, con = kappas(tm, rate, None, [None])
    gc, gd, _ = gains(tm, None)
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
    one-timer system ``z = (x_F, x_J)`` (its rows; its own and the flowing columns), and
    the gains of its rows from the same system (:func:`.onetimer.gains`, the flowing
    response inside the state rather than an input of size ``c_F``), each the smaller of
    these and ``best`` (both bound the same quantities); ``best`` where they fail.
    Only the flowing coordinates the receiver depends on are kept (they flow on their
    own: the rest cannot reach it)."""
    Fi = _inputs(A, J, F, rows)
    z = np.concatenate([Fi, rows])
    tm = OneTimer(A[np.ix_(z, z)], J[np.ix_(z, z)], R[z], S[z], T, eps)
    own = np.arange(Fi.size, z.size)
    try:
        if tm.cells(rate).Ng.shape[0] > WHOLE_CELLS:
            return best
        (a, b), _, _ = kappas(tm, rate, own, [own, np.arange(Fi.size)])
    except CertificateError:
        return best
    gc, gd = best[2], best[3]
    try:
        # the gains of its rows from the same system's products: the flowing response is
        # then the state's own, not a bounded signal of size c_F (the cascade's)
        if tm.cells(0.0).Ng.shape[0] <= WHOLE_CELLS:
            zc, zd, _ = gains(tm, own)
            gc, gd = min(gc, zc), min(gd, zd)
    except CertificateError:
        pass
    return min(a, best[0]), min(b, best[1]), gc, gd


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
