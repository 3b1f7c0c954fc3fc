"""Several receivers, small jitter: a synchronised head and the event-frame tail.

Why the event frame alone does not tend to the nominal ``kappa``
----------------------------------------------------------------
:mod:`multihop.robust.jitterframe` bounds each receiver's worst instant apart
and combines them along the read graph; as ``eps -> 0`` that combination stays
above the nominal ``kappa`` (on the paper example about 1.5x). Nor is the
nominal system the limit: with ``eps > 0`` a sender can fire just before its
reader in one round and with it in the next, so the limit of the jittered
system is the *switched* system over the firing orders of a round (its worst
transient is slightly above the nominal one; the exact simulator reaches it).
This module bounds that switched system over a head of ``H`` rounds, and the
event-frame argument takes over after it.

Rounds (head)
-------------
Every interval lies in ``[T - eps, T + eps]`` (the first one too), so agent
``i``'s ``k``-th jump lies in the window ``W_k = [k (T - eps), k (T + eps)]``;
while ``(2 H + 1) eps < T`` the windows ``W_1 .. W_H`` are disjoint and each
holds exactly one jump of every agent. With ``b_k = k (T + eps)`` (the end of
``W_k``, ``b_0 = 0``) and ``y_k = e(b_k^+)``, round ``k + 1`` is a flow of
``T - (2 k + 1) eps``, then in ``W_{k+1}`` flows ``d_0, ..., d_m >= 0`` (their
sum ``2 (k + 1) eps``) between the jumps of groups ``S_1, ..., S_m`` (agents
firing at one instant read the values before any of them jumps: the jump of
a group is ``J_S``, the identity with the rows of ``S``'s agents replaced by
those of ``J``). As the flows commute,

    y_{k+1} = E_{d_m} J_{S_m} E_{d_{m-1}} ... J_{S_1} E_T E_c y_k,
    |c| <= (2 k + 1) eps,

against the ideal ``M_sigma = J_{S_m} ... J_{S_1} E_T`` of the order
``sigma``. Only agents whose coordinates jump matter (``J_S = I`` for the
others): the ideal maps are those of the ordered partitions of the receivers
(deduplicated), and the states inside a window are, ideally, ``W_pi E_T y_k``
for the prefixes ``W_pi = J_{S_l} ... J_{S_1}`` (``l = 0 .. m``).

*Perturbation.* Telescoping the exact product against the ideal one factor by
factor (``E_d = I + (E_d - I)``, ``|(E_d - I) X| <= d e^{|A| d} |A X|``), with
``tau_k = (4 k + 3) eps`` the total length of the flows that differ,

    |exact - ideal| <= delta_k = G_x e^{|A| tau_k} tau_k max_pi |A W_pi E_T|,
    G_x = G exp(G |A| e^{|A| tau_k} tau_k),

``G >= 1`` bounding every contiguous product ``J_{S_b} ... J_{S_a}`` of every
order (the exact left factors expand into such products and flow increments).
The same ``delta_k`` bounds every state inside the window against its ideal
prefix state.

*Loewner iteration.* For ``Y >= 0`` and ``|Delta| <= delta``, ``(M +
Delta)^T Y (M + Delta) <= (1 + theta) M^T Y M + (1 + 1/theta) delta^2
lambda_max(Y) I`` for every ``theta > 0``; the forms of the ``sigma`` are merged
into one upper bound (``Y + (C - Y)_+`` in the coordinates of the nominal map's
contraction metric ``P``, :mod:`.loewner`: in Euclidean ones the merges of a
strongly non-normal map lose much more). By induction, with ``L`` that step,
``P_k^T Y P_k <= L^k(Y)`` for every product ``P_k`` of ``k`` admissible rounds
(only the monotonicity of congruence is used). The same step on Gram matrices,
``Z_{k+1} >= (M + Delta) Z_k (M + Delta)^T`` from ``Z_0 = I``, gives a second
bound of each output, ``lambda_max(O Z_k O^T)``, with the perturbation of round
``k`` itself instead of the largest one; each output is the smaller of the two.
With ``w = e^{2 r (T + eps)}`` (``b_{k+1} - b_k = T + eps``), ``delta =
delta_{H-1}`` in the backward one (``delta_k`` grows with ``k``) and the output
forms

* ``e^{2 r s} E_s^T E_s`` on a grid of the stretch ``s in [0, T)`` (between
  grid points ``|E_{s_a + u} y| <= phi(h) |E_{s_a} y|``, ``e^{r u} <= e^{r h}``),
* ``w ((1 + theta) (W_pi E_T)^T W_pi E_T + (1 + 1/theta) delta^2 I)`` for the
  states inside the next window (``t <= b_{k+1}``, so ``e^{r t} <= e^{r b_k}
  sqrt(w)`` for ``r >= 0``: a negative rate is refused),

``L^k`` of an output form bounds that output after ``k`` rounds for every
schedule (monotonicity of congruence): ``kappa_head = sup_{k < H}`` of them.

Tail
----
From ``W_H`` on, receiver ``i`` restarts its event-frame bound at its own
``H``-th jump ``sigma_i`` (its next interval is again in ``[T - eps, T +
eps]``, the flowing coordinates are autonomous): with ``U = sup_{t in W_H}
e^{r t} |e(t)|`` (the window output above at ``k = H - 1``) and the
receiver's constants ``a_i, b_i, S_ij`` (:mod:`.jitterframe`),
``e^{r t} |x_{J_i}(t)| <= hypot(a_i, b_i) U + sum_j S_ij sup_{t' >= sigma_i}
e^{r t'} |x_{J_j}(t')|`` for ``t >= sigma_i`` (``a_i |x_{J_i}| + b_i
|x_F| <= hypot(a_i, b_i) |e|``: disjoint coordinates), and the last sup is at
most ``max(U, omega_j U)`` (``t'`` in ``W_H`` or after ``sigma_j``). So
``omega_i = hypot(a_i, b_i) + sum_j S_ij max(1, omega_j)`` in the read
order, the flowing part is at most ``kappa_F U``, and for ``t >= b_H``
``e^{r t} |e(t)| <= C U``, ``C = sqrt(kappa_F^2 + sum_i omega_i^2)``.
``kappa = min_H max(kappa_head(H), C U_H)`` over the horizons tried.

As ``eps -> 0``, ``delta -> 0`` for every fixed ``H``: ``kappa_head`` tends
to the Loewner bound of the switched system, and ``U_H`` decays with ``H``
as fast as the switched products do, so the bound tends to the switched
system's (near the nominal one where the firing order barely matters). The
gains are not bounded here: they are sups over all time, when the drift has
moved the timers' phases anywhere in ``[0, T)``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..blockflow import sup_flow_norm
from .loewner import Metric, contraction_metric, merge, merge_metric
from .loewner import lambda_max as _lam
from .periodmap import ROUNDING

__all__ = ["HEAD_RECEIVERS", "HeadBound", "head_kappa", "round_maps"]

Array = NDArray[np.float64]

#: most receivers whose firing orders are enumerated (their ordered partitions)
HEAD_RECEIVERS = 5
#: most distinct firing orders of a round (each one a map merged at every round)
MAX_ORDERS = 16
#: fewest rounds for a head to be worth it (``(2 H + 1) eps < T`` bounds ``H``)
MIN_ROUNDS = 8
#: most rounds of a head
MAX_ROUNDS = 2048
#: cells of the stretch ``[0, T)`` for the output forms
STRETCH_GRID = 128


@dataclass(frozen=True)
class RoundMaps:
    """The ideal maps of one round: per firing order, and the states inside a window.

    Attributes
    ----------
    full : ndarray (m, N, N)
        ``J_{S_m} ... J_{S_1}``, one per distinct firing order of the receivers.
    prefixes : ndarray (q, N, N)
        ``J_{S_l} ... J_{S_1}`` for every prefix of every order (the identity included).
    segment : float
        ``G``: at least 1 and every contiguous product's norm.
    """

    full: Array
    prefixes: Array
    segment: float


@dataclass(frozen=True)
class HeadBound:
    """``kappa`` of the synchronised head and its tail (module docstring).

    Attributes
    ----------
    kappa : float
        ``max(kappa_head, C U_H)`` at the best horizon.
    rounds : int
        ``H``.
    head, tail : float
        ``kappa_head(H)`` and ``C U_H``.
    orders : int
        Distinct firing orders of a round.
    """

    kappa: float
    rounds: int
    head: float
    tail: float
    orders: int


def _ordered_partitions(items: list[int]) -> Iterator[list[list[int]]]:
    if not items:
        yield []
        return
    for k in range(1, len(items) + 1):
        for first in itertools.combinations(items, k):
            rest = [x for x in items if x not in first]
            for tail in _ordered_partitions(rest):
                yield [list(first), *tail]


def _distinct(mats: list[Array]) -> Array:
    out: list[Array] = []
    for M in mats:
        if not any(np.array_equal(M, X) for X in out):
            out.append(M)
    return np.stack(out)


def round_maps(J: Array, agent_order: NDArray[np.int64], receivers: tuple[int, ...]
               ) -> RoundMaps:
    """The ideal jump maps of a round over every firing order of ``receivers``.

    Examples
    --------
    >>> import numpy as np
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> from multihop.robust.jitterframe import frame_partition
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> rm = round_maps(ed.full.J_eps, ed.full.agent_order, frame_partition(ed).receivers)
    >>> rm.full.shape[0]   # each of the two readers fires with its sender or after it
    4
    >>> bool(any(np.allclose(M, ed.full.J_eps) for M in rm.full))   # the nominal one
    True
    """
    N = J.shape[0]

    def jump(group: list[int]) -> Array:
        M = np.eye(N)
        for i in group:
            M[agent_order[i]] = J[agent_order[i]]
        return M

    full, prefixes = [], []
    seg = 1.0
    for order in _ordered_partitions(list(receivers)):
        Bs = [jump(g) for g in order]
        P = np.eye(N)
        prefixes.append(P)
        for B in Bs:
            P = B @ P
            prefixes.append(P)
        full.append(P)
        for a in range(len(Bs)):
            Q = np.eye(N)
            for b in range(a, len(Bs)):
                Q = Bs[b] @ Q
                seg = max(seg, float(np.linalg.norm(Q, 2)))
    return RoundMaps(_distinct(full), _distinct(prefixes), seg * ROUNDING)


def _perturbed(M: Array, Y: Array, delta: float) -> Array:
    """Upper bound of ``(M + Delta)^T Y (M + Delta)`` over ``|Delta| <= delta`` (batched
    over ``Y``), ``theta`` minimising the bound on the top eigenvalue."""
    X = np.swapaxes(M, -1, -2) @ Y @ M
    if delta == 0:
        return X
    ly, lx = _lam(Y), _lam(X)
    th = np.maximum(delta * np.sqrt(ly / lx), 1e-300)
    eye = np.eye(Y.shape[-1])
    return (1 + th)[..., None, None] * X + ((1 + 1 / th) * delta ** 2 * ly)[..., None, None] * eye


def _delta(k: int, eps: float, nA: float, G: float, aW: float) -> float:
    """``delta_k`` of the module docstring; ``inf`` where it overflows (fast modes against
    long windows: the head then stands down)."""
    tau = (4 * k + 3) * eps
    try:
        grow = math.exp(nA * tau)
        return G * math.exp(G * nA * grow * tau) * grow * tau * aW * ROUNDING
    except OverflowError:
        return math.inf


def head_kappa(A: Array, J: Array, agent_order: NDArray[np.int64],
               receivers: tuple[int, ...], T: float, eps: float, rate: float,
               tail: float) -> HeadBound | None:
    """``kappa`` at ``rate`` from a synchronised head and the event-frame tail ``tail`` (``C``).

    ``None`` where it does not apply: too many receivers (more than
    :data:`HEAD_RECEIVERS`) or firing orders (more than :data:`MAX_ORDERS`), a
    negative rate, no finite tail, fewer than :data:`MIN_ROUNDS` disjoint
    windows (``(2 H + 1) eps < T``), or a first round whose perturbation bound
    overflows (fast modes against a long window).
    """
    H_max = min(MAX_ROUNDS, math.ceil((T / eps - 1) / 2) - 1) if eps > 0 else MAX_ROUNDS
    if len(receivers) > HEAD_RECEIVERS or rate < 0 or H_max < MIN_ROUNDS \
            or not math.isfinite(tail):
        return None
    N = A.shape[0]
    rm = round_maps(J, agent_order, receivers)
    if rm.full.shape[0] > MAX_ORDERS:
        return None
    nA = float(np.linalg.norm(A, 2)) * ROUNDING
    if not math.isfinite(_delta(0, eps, nA, rm.segment, 1.0)):
        return None                 # the first round's perturbation already overflows
    E_T = sla.expm(A * T)
    Ms = rm.full @ E_T[None]
    Ws = rm.prefixes @ E_T[None]
    aW = float(np.max(np.linalg.norm(A[None] @ Ws, 2, axis=(1, 2)))) * ROUNDING
    h = T / STRETCH_GRID
    Eh = sla.expm(A * h)
    Es = [np.eye(N)]
    for _ in range(STRETCH_GRID - 1):
        Es.append(Es[-1] @ Eh)
    s = np.arange(STRETCH_GRID) * h
    stretch = np.exp(2 * rate * s)[:, None, None] * (np.swapaxes(np.stack(Es), 1, 2)
                                                     @ np.stack(Es))
    between = float(sup_flow_norm(A[None], h)[0]) * math.exp(abs(rate) * h) * ROUNDING
    w2 = math.exp(2 * rate * (T + eps))
    P, _ = contraction_metric(math.exp(rate * T) * J @ E_T)
    back, fwdm = merge_metric(P, True), merge_metric(P, False)
    fwd = _forward(Ms, Ws, stretch, w2, H_max, lambda k: _delta(k, eps, nA, rm.segment, aW),
                   between, tail, fwdm)
    best: HeadBound | None = None
    last = min(H_max, fwd.shape[0])
    tries = [MIN_ROUNDS * 2 ** j for j in range(12) if MIN_ROUNDS * 2 ** j < last]
    for H in [*tries, last] if last >= MIN_ROUNDS else []:
        delta = _delta(H - 1, eps, nA, rm.segment, aW)
        if not math.isfinite(delta):
            break                   # a longer head only adds perturbation
        Y = np.concatenate([stretch, w2 * _perturbed(Ws, np.eye(N)[None], delta)])
        head = U = 0.0
        for k in range(H):   # backward: L^k of the output forms, delta_{H-1} in every round
            vals = np.sqrt(_lam(Y))
            # each output after k rounds: the smaller of the two bounds
            st = min(float(vals[:STRETCH_GRID].max()), fwd[k, 0])
            U = min(float(vals[STRETCH_GRID:].max()), fwd[k, 1])
            head = max(head, between * st, U)
            if k < H - 1:
                Y = _lstep(Y, Ms, w2, delta, back)
        bound = HeadBound(float(max(head, tail * U)) * ROUNDING, H, head, tail * U,
                          rm.full.shape[0])
        if best is not None and not bound.kappa < best.kappa:
            break                   # a longer head only adds perturbation
        best = bound
        if tail * U <= head:
            break
    return best


def _forward(Ms: Array, Ws: Array, stretch: Array, w2: float, rounds: int,
             delta: Callable[[int], float], between: float, tail: float,
             metric: Metric | None = None) -> Array:
    """Per round ``k``: the stretch and window outputs from ``Z_k >= P_k P_k^T`` (every
    product ``P_k`` of ``k`` weighted rounds, ``delta_k`` in round ``k``), ``(k, 2)``;
    stops once the tail ``tail * window`` is below the outputs so far (a longer head
    cannot help), or the bound has grown above ``1e6``."""
    N = Ms.shape[1]
    Z = np.eye(N)
    Mt = np.swapaxes(Ms, 1, 2)
    Wt = np.swapaxes(Ws, 1, 2)
    out: list[tuple[float, float]] = []
    top = 0.0
    for k in range(rounds):
        d = delta(k)
        if not math.isfinite(d):
            break
        st = float(np.sqrt(_lam(_congruence(stretch, Z))).max())
        win = float(np.sqrt(w2 * _lam(_perturbed(Wt, Z[None], d))).max())
        out.append((st, win))
        top = max(top, between * st, win)
        if tail * win <= top or not max(st, win) < 1e6:
            break
        Z = _lstep(Z[None], Mt, w2, d, metric)[0]
    return np.array(out)


def _congruence(Y: Array, Z: Array) -> Array:
    """``Z^{1/2} Y Z^{1/2}`` (same top eigenvalue as ``O Z O^T`` for ``Y = O^T O``)."""
    w, V = np.linalg.eigh((Z + Z.T) / 2)
    Zh = (V * np.sqrt(np.maximum(w, 0.0))) @ V.T
    return Zh[None] @ Y @ Zh[None]


def _lstep(Y: Array, maps: Array, weight: float, delta: float,
           metric: Metric | None = None) -> Array:
    """One Loewner step over ``maps`` with perturbations ``<= delta``, merged in
    ``metric``'s coordinates (:func:`.loewner.merge`)."""
    nxt = weight * _perturbed(maps[0][None], Y, delta)
    for M in maps[1:]:
        nxt = merge(nxt, weight * _perturbed(M[None], Y, delta), metric)
    # the merge in floating point: a margin far above its rounding
    margin = 1e-12 if metric is None else metric[2]
    return nxt + margin * _lam(nxt)[:, None, None] * np.eye(Y.shape[-1])
