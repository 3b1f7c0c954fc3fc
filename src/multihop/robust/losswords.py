"""At most ``M`` consecutive losses per edge: products of the exact period maps over loss words.

Without jitter or delay the exchanges are synchronous and the error has the
exact period map of :mod:`.periodmap`: with ``b_e`` the delivery bit of edge
``e`` in a round, ``x_{k+1} = Q_L x_k``, ``Q_L = E_T + sum_e b_e Z_e``
(``x_k = e(kT^+)``, ``e(kT + s) = E_s x_k``). At most ``M`` losses in a row on
every edge make this a *constrained switched system*: a word ``w = L_1 ...
L_k`` is admissible when no edge has ``M + 1`` zeros in a row within it (the
losses before ``t = 0`` do not matter, so every start state of the per-edge
loss counters is covered by the counter 0; every piece of an admissible word
is admissible). The certificate bounds, for every admissible word,
``e^{rate (kT + s)} |E_s Q_w|``, ``Q_w = Q_{L_k} ... Q_{L_1}``.

Route 1: every word multiplied out
----------------------------------
Where the words are few (:data:`WORD_CAP`; always at ``M = 0``),
:func:`.wordsups.word_sups` forms every admissible ``Q_w`` (forward in time, prefixes
shared). If ``e^{rate K T} sup_{|w| = K} |Q_w| = c < 1``, a word of length
``m K + j`` splits into ``m`` admissible ``K``-words and one of length ``j``,
so ``kappa`` is the largest weighted value over the lengths ``j < K``: exact
up to the grid of ``s`` (``|E_{s_a + u} y| <= phi |E_{s_a} y|``, ``phi =
sup_{u <= h} |E_u|``, :func:`multihop.blockflow.sup_flow_norm`). At ``M = 0``
this is the nominal exact certificate.

Route 2: block bounds
---------------------
Let ``a, b`` run over the non-empty ``(agent, hop)`` blocks of Lemma 1, with
block norms ``|x_a|_P = |P_a^{1/2} x_a|`` (those of
:func:`multihop.robust.contraction.block_model`, in which each diagonal block
contracts over the loss words; Euclidean ``E``). For a pair of norms ``(X,
Y)`` let ``G_XY(k)_ab >= sup_{|w| = k} |[Q_w]_ab|`` from ``Y`` to ``X``. Then
``b_X(Q_w x) <= G_XY(k) b_Y(x)`` entrywise (``b`` the vector of block norms,
``|x| <= |b_E(x)|_2``), and splitting a word gives ``G_XZ(j + l) <= G_XY(j)
G_YZ(l)``.

* *Exact rows.* The rows of agent ``i`` in ``Q_L`` depend only on the bits of
  ``i``'s in-edges, so the row block ``a`` of ``Q_w`` depends only on the
  edges upstream of ``a``. :func:`.wordsups.row_sups` propagates it backwards in time,
  ``R <- R Q_{L_t}``, branching only over the edges whose receiver rows ``R``
  reads (a bit ``R`` does not read is taken as a delivery: it leaves ``R``
  unchanged and allows every other pattern, the dominant choice), and gives
  ``G(k)_{a,:}`` exactly up to the depth where the branches exceed
  :data:`NODE_CAP`.
* *Beyond*: the smallest of the split ``min_j G(j) G(k - j)`` (a rigorous
  bound, but each half takes its own worst word and the halves may meet in a
  run of up to ``2 M`` losses) and the counter bound of :mod:`.lossdp`: the
  block entries advanced one period at a time while the runs of losses that
  end the word on each agent's in-edges are kept, so only admissible letters
  follow (every entry of ``G`` is the smaller of the bounds at each length,
  and the counter bound is tightened by ``G`` before each period). On the
  10-agent ring of ``benchmarks/robust.py`` this is what reaches the deep
  hops: there the exact rows go only a few periods deep.
* ``G(0)`` is diagonal, ``|S_a T_a|`` for the norms ``S`` of the rows and
  ``T`` of the columns (``|P_a^{-1/2}|`` for ``G_EP(0)``).
* *Tail.* If ``e^{rate K T} |G_PP(K)|_2 = c < 1``, a word of length ``i + m K
  + j`` (latest part ``i < K``) has ``e^{rate t} |E_s Q_w| <= phi e^{rate (s +
  h + i T)} |F_a G_EP(i)|_2 c^m e^{rate j T} |G_PE(j)|_2`` with ``F_a =
  [|[E_{s_a}]_cd|]``; so ``kappa`` is the largest of the Euclidean values over
  the lengths below some ``j`` and that product at ``j``. The rate limit of
  the bounds is ``max_K -ln |G_PP(K)|_2 / (K T)``.

:func:`.wordsups.periodic_rate` reports the decay of the slowest *periodic* admissible
word it tries (``-ln rho(Q_w) / (|w| T)``: bursts of ``M`` losses in phase,
staggered by edge, one edge shifted), an exact upper bound on any certifiable
rate (a lower bound on the joint spectral radius).

Gains
-----
``gamma_D``: the noise of edge ``e`` enters at a delivered exchange through
``X_e`` (:attr:`.PeriodMaps.X`), so ``gamma_D <= sup_s sum_j sup_{|w| = j}
|E_s Q_w [X_1 ... X_E]|`` (dropping the lost columns does not increase a
norm). ``gamma_C``: the flow input of a period enters through ``J_L int_0^T
E_u R d du``, ``J_L = I + sum_e b_e Bz_e``, with ``|Y int_0^T E_u R d du| <=
|Y Gh| |d|_inf`` where ``T int_0^T E_u R R^T E_u^T du <= Gh Gh^T``
(Cauchy-Schwarz in ``L2[0, T]``; at ``M = 0`` the whole sum at once, as the
nominal exact rung); the current interval adds ``int_0^s |E_u R| du``. Each
term is exact where the words are enumerated and a block bound beyond; the
terms after ``L`` periods are bounded through the same splits (``c0``: the
contraction at rate 0) and added.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from .blocks import block_data
from .contraction import block_model
from .lossdp import CounterDP
from .periodmap import TAIL_RTOL, PeriodMaps, period_maps
from .spec import Imperfections
from .wordsups import WordSups, blocks_of, edge_rows, periodic_rate, row_sups, word_sups

__all__ = [
    "ARGUMENT",
    "AUTO_LIMIT",
    "LossWordConstants",
    "loss_word_certificate",
    "loss_word_constants",
    "periodic_rate",
    "row_sups",
    "word_constants",
    "word_sups",
]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: largest ``n p`` for which ``certify`` tries the loss-word certificate unasked (measured,
#: block certificate included, one BLAS thread: about 7 s at 16 states, 20-30 s at 60 on the
#: 10-agent ring of ``benchmarks/robust.py``)
AUTO_LIMIT = 64
#: in-edges of one agent up to which its jumps are enumerated (beyond: a triangle bound)
MAX_IN_EDGES = 10
#: longest word length of the block bounds (beyond: the certificate gives up)
MAX_LENGTH = 400
#: longest word length of the bounds' ends (the earliest part of the tail, the gain sums)
END_LENGTH = 1500
#: longest word length multiplied out (where the words are few, as at ``M = 0``)
FULL_LENGTH = 4000
#: cells of the Gram integral of the flow input (cheap: one matrix)
GRAM_GRID = 4096
#: pieces of the period with one Gram factor each (Cauchy-Schwarz per piece)
GRAM_PIECES = 1
#: per-hop scalings ``theta^hop`` of the block norms tried for the tail of route 2
THETAS = (1.0, 0.7, 0.5, 0.3, 0.1, 0.03, 0.01, 0.003)
_INFL = 1 + 1e-9


@dataclass(frozen=True)
class LossWordConstants:
    """Constants of the loss-word certificate at one rate.

    Attributes
    ----------
    rate, kappa, gamma_c, gamma_d : float
    rate_limit : float
        Largest rate the block bounds certify (``max_K -ln|G(K)|_2 / (K T)``).
    periodic_rate : float
        Decay of the slowest periodic admissible word tried: no certificate
        can claim a higher rate.
    horizon : int
        ``K``: words of length ``K`` contract at ``rate`` (the tail).
    exact_lengths : int
        Word lengths over which every admissible word was multiplied out.
    blocks, edges : int
    """

    rate: float
    kappa: float
    gamma_c: float
    gamma_d: float
    rate_limit: float
    periodic_rate: float
    horizon: int
    exact_lengths: int
    blocks: int
    edges: int


def _gram_factor(pm: PeriodMaps, grid: int, fine: int = GRAM_GRID,
                 pieces: int = GRAM_PIECES) -> tuple[Array, Array]:
    """``sqrt(T / P) Gh_p`` per piece (``int_{I_p} E_u R R^T E_u^T du <= Gh_p Gh_p^T``),
    and ``c(s_a) >= int_0^{s_a+h} |E_u R| du`` (rigorous between grid points: ``|(E_delta
    - I) R| <= (e^{|A| h} - 1) |R|``, ``(a + b)(a + b)^T <= (1 + t) a a^T + (1 + 1/t) b b^T``)."""
    N = pm.E_T.shape[0]
    if not pm.R.size:
        return np.zeros((pieces, N, 0)), np.zeros(grid)
    h = pm.T / fine
    Eu = pm.flows(np.arange(fine) * h)
    nR = float(np.linalg.norm(pm.R, 2))
    normA = max(float(np.linalg.norm(f, 2)) for f in pm.flow)
    e_h = math.expm1(normA * h) * nR
    t = max(e_h / max(nR, 1e-300), 1e-12)
    inner = (1 + t) * (pm.R @ pm.R.T) + (1 + 1 / t) * e_h**2 * np.eye(N)
    per = fine // pieces
    Gh = []
    for p in range(pieces):
        G = sum((h * (E @ inner @ E.T) for E in Eu[p * per:(p + 1) * per]), np.zeros((N, N)))
        w, V = np.linalg.eigh((G + G.T) / 2)
        Gh.append(V * np.sqrt(np.maximum(w, 0.0) * (1 + 1e-10)) * (1 + 1e-10)
                  * math.sqrt(pm.T / pieces))
    nE = spectral_norms(Eu)
    cell = h * (spectral_norms(Eu @ pm.R) + nE * e_h)
    cum = np.cumsum(cell)
    # c(s_a) for s in the a-th coarse cell: the integral up to its end
    ends = (np.arange(1, grid + 1) * fine) // grid - 1
    return np.asarray(np.stack(Gh), dtype=np.float64), cum[ends]


def block_norms_P(ed: ErrorDynamics, M: int, rate: float) -> list[tuple[Array, Array]]:
    """Per block ``(P_a^{1/2}, P_a^{-1/2})``: the block norm of
    :func:`multihop.robust.contraction.block_model` at ``rate`` (identity where none)."""
    imp = Imperfections(max_consecutive_losses=M)
    T = ed.design.period
    by_key = {b.key: b for b in block_data(ed)}
    out = []
    for (i, r, a, b) in ed.blocks:
        if b <= a:
            continue
        d = b - a
        try:
            bm = block_model(by_key[i, r], imp, T, rate) if M else None
        except CertificateError:
            bm = None
        out.append((np.eye(d), np.eye(d)) if bm is None else (bm.Ph, bm.Pmh))
    return out


@dataclass(frozen=True)
class _Rows:
    """Exact rows of the four norm pairs: ``ee`` (Euclidean to Euclidean), ``ep``
    (Euclidean rows, ``P`` columns), ``pe``, ``pp``; ``depth[a]`` per row block."""

    ee: list[list[Array]]
    ep: list[list[Array]]
    pe: list[list[Array]]
    pp: list[list[Array]]


def _exact_rows(pm: PeriodMaps, cols: list[Index], M: int, depth: int,
                norms: list[tuple[Array, Array]]) -> _Rows:
    eye = [np.eye(len(c)) for c in cols]
    pmh = [n[1] for n in norms]
    ee, ep, pe, pp = [], [], [], []
    for a in range(len(cols)):
        e = row_sups(pm, cols, a, M, depth, scales=[eye, pmh])
        p = row_sups(pm, cols, a, M, depth, start=norms[a][0], scales=[eye, pmh])
        ee.append([x[0] for x in e])
        ep.append([x[1] for x in e])
        pe.append([x[0] for x in p])
        pp.append([x[1] for x in p])
    return _Rows(ee, ep, pe, pp)


class _Lift:
    """``G(k)`` for the four norm pairs: exact rows where enumerated, else the smallest
    split ``min_j G_late(j) G_early(k - j)`` (``j`` up to the deepest exact row), and in
    every case at most the counter bound of ``dp`` (:class:`.lossdp.CounterDP`, advanced
    in step with ``G`` and tightened by ``G(k - 1)`` before each period)."""

    def __init__(self, rows: _Rows, dp: CounterDP | None = None) -> None:
        self.rows = rows
        self.dp = dp
        #: ``[|F_a G_EE(j)|_2]_a`` per length ``j`` (the sup over ``s`` of route 2)
        self.flow_cache: dict[int, Array] = {}
        self.q = [len(r) - 1 for r in rows.ee]
        self.jmax = max(1, max(self.q, default=1))
        nb = len(self.q)
        # length 0: Q_w = I, so G(0) is diagonal with |S_a T_a| (the rows at depth 0)
        self.G: dict[str, list[Array]] = {
            k: [np.array([getattr(rows, k)[a][0] for a in range(nb)])]
            for k in ("ee", "ep", "pe", "pp")}

    def upto(self, k: int) -> None:
        G, nb = self.G, len(self.q)
        pairs = {"pp": ("pp", "pp"), "ep": ("ep", "pp"), "pe": ("pp", "pe"),
                 "ee": ("ep", "pe")}
        while len(G["pp"]) <= k:
            n = len(G["pp"])
            new = {}
            for name, (lft, rgt) in pairs.items():
                cand = np.full((nb, nb), np.inf)
                for j in range(1, min(self.jmax, n - 1) + 1):
                    cand = np.minimum(cand, G[lft][j] @ G[rgt][n - j])
                    if name == "ee":
                        cand = np.minimum(cand, G["ee"][j] @ G["ee"][n - j])
                rows = getattr(self.rows, name)
                for a in range(nb):
                    if n <= self.q[a]:
                        cand[a] = rows[a][n]
                new[name] = cand
            if self.dp is not None:  # the counter DP, tightened by G(n - 1) (lossdp)
                dpv = self.dp.step({name: G[name][n - 1] for name in pairs})
                for name in pairs:
                    new[name] = np.minimum(new[name], dpv[name])
            for cand in new.values():
                if not np.all(np.isfinite(cand)):
                    raise CertificateError("the loss-word bounds need a row that could not"
                                           " be enumerated at depth 1 (too many in-edges)")
            for name, v in new.items():
                G[name].append(v)

    def norm(self, name: str, k: int) -> float:
        self.upto(k)
        return float(spectral_norms(self.G[name][k]))


def loss_word_constants(ed: ErrorDynamics, M: int, rate: float, grid: int = 32,
                        depth: int = 60) -> LossWordConstants:
    """Rate, ``kappa`` and gains of the loss-word certificate (see the module docstring).

    Parameters
    ----------
    ed : ErrorDynamics
        Lemma-1 matrices of the design.
    M : int
        At most ``M`` consecutive losses on every edge (``0``: the nominal network).
    rate : float
        Rate to certify.
    grid : int
        Grid cells per period for the sups over ``s``.
    depth : int
        Deepest exact row enumeration.

    Raises
    ------
    CertificateError
        No word length contracts at ``rate`` within :data:`MAX_LENGTH`.

    Examples
    --------
    >>> from multihop import certify, design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> obs = design(example_scenario("paper"))
    >>> c = loss_word_constants(error_dynamics(obs), 0, 1.0)   # the nominal network
    >>> nominal = certify(obs)
    >>> bool(nominal.kappa * (1 - 1e-6) <= c.kappa <= 1.1 * nominal.kappa)
    True
    """
    pm = period_maps(ed)
    hops = np.array([r for (_, r, a, b) in ed.blocks if b > a])
    return word_constants(pm, blocks_of(ed), block_norms_P(ed, M, rate), M, rate, grid, depth,
                          hops)


def word_constants(pm: PeriodMaps, cols: list[Index], norms: list[tuple[Array, Array]],
                   M: int, rate: float, grid: int = 32, depth: int = 60,
                   levels: Array | None = None) -> LossWordConstants:
    """:func:`loss_word_constants` of delay-free period maps ``pm`` with blocks ``cols``
    and block norms ``norms`` (``(P_a^{1/2}, P_a^{-1/2})`` per block); ``levels``: the hop
    of each block (every coupling goes to a higher one), for the scalings
    ``theta^hop`` of the tail (:data:`THETAS`; the smallest ``kappa`` is kept)."""
    T = pm.T
    lim_p = periodic_rate(pm, M)
    h = T / grid
    s = np.arange(grid) * h
    Es = pm.flows(s)
    phi = float(sup_flow_norm(pm.flow, h).max())
    X = np.hstack(pm.X) if pm.X else np.zeros((pm.E_T.shape[0], 0))
    Gh, cint = _gram_factor(pm, grid)
    words = word_sups(pm, M, Es, X, Gh, rate, max_length=FULL_LENGTH)
    wt = np.exp(rate * (s + h)) * phi
    full = _full_words(words, rate, T, wt, phi, cint, float(np.linalg.norm(X, 2)) if X.size
                       else 0.0)
    if full is not None:
        kap, gc, gd, K, limit = full
        return LossWordConstants(rate, kap * _INFL, gc * _INFL, gd * _INFL, limit, lim_p,
                                 K, words.lengths, len(cols), len(pm.Z))
    lift = _Lift(_exact_rows(pm, cols, M, depth, norms), CounterDP(pm, cols, norms, M))
    F = _abs_blocks(Es, cols)
    lev = np.zeros(len(cols)) if levels is None else np.asarray(levels, dtype=float)
    best: tuple[float, float, float, int] | None = None
    limit = -math.inf
    JG = _jump_input(pm, cols, Gh, M)
    for theta in THETAS if np.ptp(lev) > 0 else (1.0,):
        lam = theta ** (lev - lev.min())
        K, lim = _horizon(lift, lam, rate, T)
        limit = max(limit, lim)
        if not K:
            continue
        kap, sumA, c0 = _route2_kappa(lift, F, wt, words, lam, rate, T, K,
                                      math.inf if best is None else best[0])
        if best is not None and kap >= best[0]:
            continue
        gd = _gain(F, lift, sumA, c0, X, cols, words.noise, words.lengths, None, phi,
                   lam) if X.size else 0.0
        gc = _gain(F, lift, sumA, c0, JG, None, words.flow, words.lengths, cint, phi,
                   lam) if Gh.size else 0.0
        best = (kap, gc, gd, K)
    if best is None:
        raise CertificateError(f"the loss-word bounds do not contract at rate {rate:.6g}"
                               f" within {MAX_LENGTH} periods (they allow rates below"
                               f" {limit:.6g})")
    kap, gc, gd, K = best
    # the horizon stops at the first contracting length: the limit also over the lengths
    # computed since (up to MAX_LENGTH), at no further cost
    for theta in THETAS if np.ptp(lev) > 0 else (1.0,):
        limit = max(limit, _rate_limit(lift, theta ** (lev - lev.min()), T))
    return LossWordConstants(rate, kap * _INFL, gc * _INFL, gd * _INFL, limit,
                             lim_p, K, words.lengths, len(cols), len(pm.Z))


def _rate_limit(lift: _Lift, lam: Array, T: float) -> float:
    """``max_k -ln |Lambda G_PP(k) Lambda^{-1}|_2 / (k T)`` over the computed lengths
    ``1 .. MAX_LENGTH``."""
    n = min(MAX_LENGTH, len(lift.G["pp"]) - 1)
    if n < 1:
        return -math.inf
    G = np.stack([_scaled(lift.G["pp"][k], lam) for k in range(1, n + 1)])
    nk = spectral_norms(G)
    with np.errstate(divide="ignore"):
        return float(np.max(-np.log(nk) / (np.arange(1, n + 1) * T)))


def _scaled(G: Array, lam: Array) -> Array:
    """``Lambda G Lambda^{-1}``: the block norms of ``sqrt(lam_a) P_a`` (a scalar per block)."""
    return np.asarray(lam[:, None] * G / lam[None, :], dtype=np.float64)


def _horizon(lift: _Lift, lam: Array, rate: float, T: float) -> tuple[int, float]:
    """First ``K`` with ``e^{rate K T} |Lambda G_PP(K) Lambda^{-1}|_2 < 1`` (0: none within
    :data:`MAX_LENGTH`), and the rate limit of those bounds."""
    limit = -math.inf
    for k in range(1, MAX_LENGTH + 1):
        lift.upto(k)
        nk = float(spectral_norms(_scaled(lift.G["pp"][k], lam)))
        limit = max(limit, -math.log(nk) / (k * T) if nk > 0 else math.inf)
        if nk * math.exp(rate * k * T) < 1:
            return k, limit
    return 0, limit


def _route2_kappa(lift: _Lift, F: Array, wt: Array, words: WordSups, lam: Array,
                  rate: float, T: float, K: int, stop_at: float = math.inf
                  ) -> tuple[float, float, float]:
    """``(kappa, sum_i A_i, c0)`` of route 2 with the block scaling ``lam`` (module
    docstring: latest part ``A_i = max_a |F_a G_EP(i) Lambda^{-1}|``, tail ``c``,
    earliest part ``|Lambda G_PE(j)|``). The values over the lengths below ``j`` do not
    depend on ``lam`` and only grow with ``j``: once they reach ``stop_at`` (a ``kappa``
    already found) no ``j`` can beat it, and the search stops (the result is then at least
    ``stop_at``)."""
    G = lift.G
    A = [float(spectral_norms(F @ (G["ep"][i] / lam[None, :])).max()) for i in range(K)]
    headw = max(A[i] * float(wt.max()) * math.exp(rate * i * T) for i in range(K))
    kappa, j0, best = 1.0, 0, math.inf
    while j0 <= END_LENGTH:
        lift.upto(j0)
        tail = headw * float(spectral_norms(lam[:, None] * G["pe"][j0])) \
            * math.exp(rate * j0 * T)
        best = min(best, max(kappa, tail))
        if tail <= kappa:
            break
        if j0 not in lift.flow_cache:  # the same for every scaling lam: computed once
            lift.flow_cache[j0] = spectral_norms(F @ G["ee"][j0])
        bound = lift.flow_cache[j0]
        if j0 < words.lengths:
            bound = np.minimum(bound, words.kappa[j0])
        kappa = max(kappa, float(np.max(bound * wt)) * math.exp(rate * j0 * T))
        if kappa >= stop_at:
            break
        j0 += 1
    c0 = float(spectral_norms(_scaled(G["pp"][K], lam)))
    return best, sum(A), c0


def _full_words(words: WordSups, rate: float, T: float, wt: Array, phi: float, cint: Array,
                nX: float) -> tuple[float, float, float, int, float] | None:
    """Route 1, every admissible word multiplied out: ``(kappa, gamma_C, gamma_D, K,
    rate_limit)`` where some enumerated length ``K`` has ``e^{rate K T} sup_w |Q_w| < 1``
    (the grid point ``s = 0`` is ``|Q_w|`` itself), else ``None``.

    Tails of the sums after ``L = m K`` terms: a word of length ``i + m K`` has
    ``|E_s Q_w Y| <= sup |E_s Q_{w_i}| c0^m |Y|``, so they are at most
    ``sum_{i < K} max_s sup |E_s Q_{w_i}| |Y| c0^m / (1 - c0)``.
    """
    n = words.lengths
    if n < 2:
        return None
    full = words.kappa[:, 0]
    ks = np.arange(n)
    hit = np.flatnonzero((full * np.exp(rate * ks * T) < 1) & (ks > 0))
    if not hit.size:
        return None
    K = int(hit[0])
    with np.errstate(divide="ignore"):
        limit = float(np.max(-np.log(full[1:]) / (ks[1:] * T)))
    kappa = max(1.0, float(np.max(words.kappa[:K] * wt[None]
                                  * np.exp(rate * ks[:K] * T)[:, None])))
    c0 = float(full[K])
    head = float(np.sum(words.kappa[:K].max(axis=1)))
    nJ = float(words.flow[0, 0]) if words.flow.size else 0.0  # sup_L sum_p |J_L Gh_p|
    gains = []
    for terms, cur, nv in ((words.noise, np.zeros_like(cint), nX),
                           (words.flow, cint, nJ)):
        tot = np.cumsum(terms, axis=0)
        for L in range(K, n + 1, K):
            tail = head * nv * c0 ** (L // K) / (1 - c0)
            if tail <= TAIL_RTOL * float(tot[L - 1].max()) or n < L + K:
                gains.append(float(np.max(cur + phi * tot[L - 1])) + phi * tail)
                break
        else:
            return None
    if words.flow_gram is not None:  # every computed length at once (Cauchy-Schwarz)
        L = (n // K) * K
        tail = head * nJ * c0 ** (L // K) / (1 - c0) + float(words.flow[L:].sum(axis=0).max())
        gains[1] = min(gains[1], float(np.max(cint + phi * words.flow_gram)) + phi * tail)
    return kappa, gains[1], gains[0], K, limit


def _abs_blocks(Y: Array, cols: list[Index]) -> Array:
    """``[|Y_cd|_2]_cd`` (rounded up) for a stack ``Y`` ``(m, N, N)``: ``(m, nb, nb)``
    (blocks padded with zero rows and columns to one size)."""
    nb, N = len(cols), Y.shape[-1]
    dmax = max(len(c) for c in cols)
    pad = np.full((nb, dmax), N)
    for b, c in enumerate(cols):
        pad[b, :len(c)] = c
    Yx = np.zeros((Y.shape[0], N + 1, N + 1))
    Yx[:, :N, :N] = Y
    blk = Yx[:, pad[:, None, :, None], pad[None, :, None, :]]  # (m, nb, nb, dmax, dmax)
    return np.asarray(spectral_norms(blk), dtype=np.float64)


def _jump_input(pm: PeriodMaps, cols: list[Index], Gh: Array, M: int) -> Array:
    """``sup_L sum_p |[J_L Gh_p]_c|_2`` per block (block ``c``'s rows read its agent's bits)."""
    N = pm.E_T.shape[0]
    if not Gh.size:
        return np.zeros(len(cols))
    rows_e = edge_rows(pm)
    out = np.zeros(len(cols))
    for c, idx in enumerate(cols):
        into = [e for e, r in enumerate(rows_e) if np.intersect1d(r, idx).size]
        if M and len(into) > MAX_IN_EDGES:  # the triangle inequality over the edges
            out[c] = float(spectral_norms(np.eye(N)[idx][None] @ Gh).sum()) + sum(
                float(spectral_norms(pm.Bz[e][idx][None] @ Gh).sum()) for e in into)
            continue
        best = 0.0
        pats = itertools.product((False, True), repeat=len(into)) if M \
            else [(False,) * len(into)]
        for lost in pats:
            Jc = np.eye(N)[idx] + sum((pm.Bz[e][idx] for e, lo in zip(into, lost, strict=True)
                                       if not lo), np.zeros((len(idx), N)))
            best = max(best, float(spectral_norms(Jc[None] @ Gh).sum()))
        out[c] = best
    return out


def _gain(F: Array, lift: _Lift, sumA: float, c0: float, v: Array, cols: list[Index] | None,
          exact: Array, nex: int, current: Array | None, phi: float, lam: Array) -> float:
    """``sup_a [current(a) + phi sum_j min(exact_j(a), |F_a G_ee(j) v|)]``, ``v`` the input's
    block norms (``cols`` given: of the matrix ``v``'s row blocks); the terms from ``J``
    on are at most ``sumA |G_pe(J) v| / (1 - c0)`` (module docstring), which is added."""
    if cols is not None:
        v = np.array([float(spectral_norms(v[c])) for c in cols])
    grid = F.shape[0]
    cur = np.zeros(grid) if current is None else current
    tot = np.zeros(grid)
    G = lift.G
    for j in range(END_LENGTH + 1):
        lift.upto(j)
        tail = sumA * float(np.linalg.norm(lam * (G["pe"][j] @ v))) / (1 - c0)
        if tail <= TAIL_RTOL * float(tot.max()) or (j >= END_LENGTH and math.isfinite(tail)):
            return float(np.max(cur + phi * tot)) + phi * tail
        term = np.linalg.norm(F @ (G["ee"][j] @ v), axis=1)
        if j < nex:
            term = np.minimum(term, exact[j])
        tot += term
    raise CertificateError("the loss-word gains did not converge")


ARGUMENT = ("exact period map of the synchronous exchanges under every loss word with at"
            " most M consecutive losses per edge: rows of the products enumerated exactly"
            " over the loss patterns of the edges upstream, beyond by products of those"
            " bounds in block norms and by block bounds advanced one period at a time over"
            " the per-agent loss counters (robust.lossdp), kappa the sup over the words"
            " shorter than a length"
            " whose words all contract (rigorous tail), gains summed the same way"
            " (robust.losswords)")


def loss_word_certificate(ed: ErrorDynamics, M: int, target: float, lower: bool,
                          other: float | None) -> tuple[LossWordConstants, list[str]] | None:
    """The loss-word constants at the rate the certificate rule compares, with its notes.

    ``target``: the rate asked for (``lower``: it may be lowered, to 0.9 of
    :func:`.wordsups.periodic_rate` where that is below it); ``other``: the rate of the
    other certificate, tried next (at one rate the smaller ``kappa`` wins).
    ``None`` where no tried rate contracts.
    """
    pm = period_maps(ed)
    lim = periodic_rate(pm, M)
    first = target if not lower or lim > target else 0.9 * lim
    tries = [first] + ([other] if lower and other is not None and other < first
                       * (1 - 1e-6) else [])
    for r in tries:
        if not r > 0:
            continue
        try:
            c = loss_word_constants(ed, M, r)
        except CertificateError:
            continue
        notes = [ARGUMENT, f"periodic admissible loss words decay at rate {lim:.6g}: no"
                 " certificate of this set can claim more (exact lower bound on the joint"
                 " spectral radius)"]
        if r < target:
            notes.append(f"rate lowered from {target:.6g} to {r:.6g}: below the periodic"
                         " loss words' rate, with the margin of the block certificate")
        return c, notes
    return None
