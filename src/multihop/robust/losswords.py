"""At most ``M`` consecutive losses per edge: products of the exact period maps over loss words.

Without jitter or delay the exchanges are synchronous and the error has the
exact period map of :mod:`.periodmap`: with ``b_e`` the delivery bit of edge
``e`` in a round, ``x_{k+1} = Q_L x_k``, ``Q_L = E_T + sum_e b_e Z_e``
(``x_k = e(kT^+)``, ``e(kT + s) = E_s x_k``). At most ``M`` losses in a row on
every edge make this a *constrained switched system*: a word ``w = L_1 ...
L_k`` is admissible when no edge has ``M + 1`` zeros in a row within it (the
losses before ``t = 0`` do not matter: every start state of the per-edge loss
counters is covered by the counter 0). The certificate bounds, for every
admissible word,

    e^{rate (kT + s)} |E_s Q_w|,   Q_w = Q_{L_k} ... Q_{L_1}.

Block bounds
------------
Let ``a, b`` run over the non-empty ``(agent, hop)`` blocks of Lemma 1 and
``G(k)_ab >= sup_{|w| = k} |[Q_w]_ab|``. Then ``|Q_w x| <= |G(k)|_2 |x|``
(``|Q_w x|^2 = sum_a (sum_b |[Q_w]_ab| |x_b|)^2`` at most), and since an
admissible word split anywhere gives two admissible words,
``G(j + l) <= G(j) G(l)`` entrywise (submultiplicativity).

* *Exact rows.* The rows of agent ``i`` in ``Q_L`` depend only on the bits of
  ``i``'s in-edges, so the row block ``a`` of ``Q_w`` depends only on the
  edges upstream of ``a`` within ``k`` rounds. :func:`row_sups` enumerates
  them: the row block is propagated backwards in time, ``R <- R Q_{L_t}``,
  branching only over the edges whose receiver rows ``R`` reads (a bit ``R``
  does not read is taken as a delivery, which leaves ``R`` unchanged and
  allows every later pattern: the dominant choice), and gives
  ``G(k)_{a,:}`` exactly for every ``k`` up to the depth where the branches
  exceed :data:`NODE_CAP`.
* *Beyond*: ``G(k)_{a,:} = min_j G(j)_{a,:} G(k - j)`` (a rigorous upper bound).

Tail and rate
-------------
If ``e^{rate K T} |G(K)|_2 = c <= 1``, every word of length ``m K + j`` has
``|Q_w| <= |G(j)|_2 c^m`` at most (and the same for ``E_s Q_w``), so
``kappa`` is the largest weighted value over the lengths ``j < K``. For
those lengths ``kappa_j`` is the *exact* sup over every admissible word
(:func:`word_sups`, full products, where the words are few: always at
``M = 0``, so there the certificate is the nominal exact one) and else the
block bound ``phi e^{rate (jT + s_a + h)} |F_a G(j)|_2`` with ``F_a =
[|[E_{s_a}]_cd|]`` on a grid of ``s`` and ``phi = sup_{u <= h} |E_u|``
between grid points (:func:`multihop.blockflow.sup_flow_norm`;
``|E_s y| <= phi |E_{s_a} y| <= phi |F_a b(y)|``, ``b(y)`` the block norms).
The rate is certified where some ``K`` gives ``c < 1``:
``rate_limit = max_K -ln |G(K)|_2 / (K T)``. Next to it
:func:`periodic_rate` reports the decay of the slowest *periodic* admissible
word it tries (bursts of ``M`` losses in phase and staggered by edge):
``-ln rho(Q_w) / (|w| T)``, an exact upper bound on any certifiable rate
(a lower bound on the joint spectral radius).

Gains
-----
``gamma_D``: the noise of edge ``e`` enters at a delivered exchange through
``X_e`` (:attr:`.PeriodMaps.X`), so ``gamma_D <= sup_s sum_j sup_{|w| = j}
|E_s Q_w [X_1 ... X_E]|`` (dropping the lost columns does not increase a
norm). ``gamma_C``: the flow input of a period enters through ``J_L int_0^T
E_u R d du``, ``J_L = I + sum_e b_e Bz_e``, and ``|Y int_0^T E_u R d du| <=
sqrt(T) |Y Gh| |d|_inf`` with ``int_0^T E_u R R^T E_u^T du <= Gh Gh^T``
(Cauchy-Schwarz in ``L2[0, T]``); the current interval adds ``int_0^s
|E_u R| du``. Each term is exact for the lengths :func:`word_sups`
enumerates and a block bound beyond; after ``L`` terms the rest is at most
``K max_{j < K} |F_a G(j)|_2 |v| c0^{floor(L / K)} / (1 - c0)``, ``c0 =
|G(K)|_2`` (rate 0), which is added.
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
from .periodmap import PeriodMaps, period_maps
from .spec import Imperfections

__all__ = ["AUTO_LIMIT", "LossWordConstants", "loss_word_constants", "periodic_rate",
           "row_sups", "word_sups"]

Array = NDArray[np.float64]

#: largest ``n p`` for which ``certify`` tries the loss-word certificate unasked (measured:
#: 8 s at 16 states, the row enumeration alone 18 s at 60 states)
AUTO_LIMIT = 32
#: branches (row products) kept per depth of the exact row enumeration
NODE_CAP = 40_000
#: full admissible words enumerated per length (times grid points, see ``FLOP_CAP``)
WORD_CAP = 5_000
#: multiply-adds allowed to the full-word enumeration
FLOP_CAP = 4e9
#: longest word length considered (beyond: the certificate gives up)
MAX_LENGTH = 400
#: relative size at which a sum's rigorous tail stops the sum
TAIL_RTOL = 1e-4
#: cells of the Gram integral of the flow input (cheap: one matrix)
GRAM_GRID = 4096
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


def _blocks(ed: ErrorDynamics) -> list[Array]:
    """Positions of the non-empty ``(agent, hop)`` blocks in the period maps' order."""
    return [np.arange(a, b) for (_, _, a, b) in ed.blocks if b > a]


def _edge_rows(pm: PeriodMaps) -> list[Array]:
    return [np.flatnonzero(np.any(Z != 0, axis=1)) for Z in pm.Z]


def _block_norms(R: Array, cols: list[Array], scales: list[list[Array]] | None) -> Array:
    """``max over the stack of |R[:, :, cols_b] S_b|_2`` per scaling and column block.

    The column blocks are padded to one size (zero columns do not change a
    norm) and the norms of the blocks that are not zero are taken at once.
    """
    nb = len(cols)
    dmax = max(len(c) for c in cols)
    N = R.shape[2]
    pad = np.full((nb, dmax), N)
    for b, c in enumerate(cols):
        pad[b, :len(c)] = c
    Rx = np.concatenate([R, np.zeros((*R.shape[:2], 1))], axis=2)[:, :, pad]
    Rx = Rx.transpose(0, 2, 1, 3)  # (nodes, nb, d_a, dmax)
    live = np.flatnonzero(np.any(Rx != 0, axis=(0, 2, 3)))
    out = np.zeros((1 if scales is None else len(scales), nb))
    if not live.size:
        return out
    for v, S in enumerate([None] if scales is None else scales):
        Y = Rx[:, live]
        if S is not None:
            Sp = np.zeros((live.size, dmax, dmax))
            for k, b in enumerate(live):
                d = len(cols[b])
                Sp[k, :d, :d] = S[b]
            Y = Y @ Sp
        out[v, live] = spectral_norms(Y).max(axis=0)
    return out


def row_sups(pm: PeriodMaps, cols: list[Array], a: int, M: int, depth: int,
             node_cap: int = NODE_CAP, start: Array | None = None,
             scales: list[list[Array]] | None = None) -> list[Array]:
    """``[sup_{|w| = k} |[Q_w]_ab|_2]_b`` for ``k = 0, 1, ...`` while the branches fit.

    Parameters
    ----------
    pm : PeriodMaps
        Delay-free period maps (:func:`multihop.robust.periodmap.period_maps`).
    cols : list of ndarray
        Positions of each block.
    a : int
        The row block.
    M : int
        At most ``M`` consecutive losses per edge.
    depth : int
        Longest word.
    node_cap : int
        Stop before a depth whose branches exceed this.
    start : ndarray (d_a, d_a), optional
        Left factor of the row block (``P_a^{1/2}``; default the identity).
    scales : list of list of ndarray, optional
        Right factors per column block (``P_b^{-1/2}``), one list per variant.

    Returns
    -------
    list of ndarray (variants, blocks)
        Entry ``k``: the exact sup over the admissible words of length ``k``
        of ``|S [Q_w]_ab T_b|_2`` (rounded up).

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> pm = period_maps(ed)
    >>> rows = row_sups(pm, _blocks(ed), 4, M=0, depth=3)
    >>> Q = pm.E_T + sum(pm.Z)
    >>> blk = _blocks(ed)
    >>> bool(abs(rows[3][0, 0] - np.linalg.norm(np.linalg.matrix_power(Q, 3)[blk[4]][:, blk[0]], 2))
    ...      < 1e-9)
    True
    """
    N = pm.E_T.shape[0]
    E = len(pm.Z)
    rows_e = _edge_rows(pm)
    Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))
    R = np.eye(N)[cols[a]][None]
    if start is not None:
        R = start @ R
    cnt = np.zeros((1, E), dtype=np.int64)
    out = [_block_norms(R, cols, scales)]
    for _ in range(depth):
        rel = np.stack([np.any(R[:, :, r] != 0, axis=(1, 2)) for r in rows_e], axis=1) \
            if E else np.zeros((R.shape[0], 0), dtype=bool)
        ids = np.flatnonzero(rel.any(axis=0)) if M > 0 else np.zeros(0, dtype=np.int64)
        allow = rel[:, ids] & (cnt[:, ids] < M)
        base = R @ Qall
        RZ = [R @ pm.Z[e] for e in ids]
        kids, kcnt, total = [], [], 0
        for lost in itertools.product((False, True), repeat=len(ids)):
            lv = np.array(lost, dtype=bool)
            ok = np.all(allow[:, lv], axis=1) if lv.any() else np.ones(R.shape[0], bool)
            if not ok.any():
                continue
            child = base[ok].copy()
            for k in np.flatnonzero(lv):
                child -= RZ[k][ok]
            c = np.zeros((int(ok.sum()), E), dtype=np.int64)
            c[:, ids] = np.where(lv, cnt[ok][:, ids] + 1, 0)
            kids.append(child)
            kcnt.append(c)
            total += child.shape[0]
            if total > node_cap:
                return out
        R = np.concatenate(kids)
        cnt = np.concatenate(kcnt)
        out.append(_block_norms(R, cols, scales))
    return out


def _admissible_letters(cnt: Array, M: int, E: int) -> list[tuple[Array, Array]]:
    """Per loss set (bit vector), the nodes that may lose it and their new counters."""
    out = []
    for lost in itertools.product((False, True), repeat=E):
        lv = np.array(lost, dtype=bool)
        ok = np.all(cnt[:, lv] < M, axis=1) if lv.any() else np.ones(cnt.shape[0], bool)
        if ok.any():
            out.append((lv, ok))
    return out


@dataclass(frozen=True)
class WordSups:
    """Per length ``j`` and grid point ``s_a``, sups over every admissible word of length ``j``.

    ``kappa[j, a] = sup_w |E_{s_a} Q_w|``, ``noise[j, a] = sup_w |E_{s_a} Q_w X|``,
    ``flow[j, a] = sup_{w, L} |E_{s_a} Q_w J_L Gh|`` (``wL`` admissible).
    """

    kappa: Array
    noise: Array
    flow: Array

    @property
    def lengths(self) -> int:
        """Lengths covered (``0 .. lengths - 1``)."""
        return int(self.kappa.shape[0])


def word_sups(pm: PeriodMaps, M: int, Es: Array, X: Array, Gh: Array,
              max_length: int, word_cap: int = WORD_CAP, flop_cap: float = FLOP_CAP
              ) -> WordSups:
    """Exact sups over the full admissible words, for the lengths whose words fit the caps.

    The words grow forward in time (``P <- Q_L P``) from the loss counters 0,
    with a leading letter ``J_L`` for the flow input (so ``flow`` at ``j`` uses
    words of ``j + 1`` letters).
    """
    N = pm.E_T.shape[0]
    E = len(pm.Z)
    g = Es.shape[0]
    Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))
    P = np.eye(N)[None]
    cnt = np.zeros((1, E), dtype=np.int64)
    # flow words: the jump J_L of the input's own round first (its counters), then Q's
    lost = np.array(list(itertools.product((0, 1), repeat=E)), dtype=np.int64) if M \
        else np.zeros((1, E), dtype=np.int64)
    J = np.stack([np.eye(N) + sum((pm.Bz[e] for e in range(E) if not lv[e]),
                                  np.zeros((N, N))) for lv in lost])
    PF, cntF = J @ Gh, lost
    kap, noi, flo = [], [], []
    for _ in range(max_length):
        cost = (P.shape[0] + PF.shape[0]) * g * N**3
        if P.shape[0] > word_cap or PF.shape[0] > word_cap or cost > flop_cap:
            break
        EP = np.einsum("aij,wjk->awik", Es, P)
        kap.append(spectral_norms(EP).max(axis=1))
        noi.append(spectral_norms(EP @ X).max(axis=1) if X.size else np.zeros(g))
        flo.append(spectral_norms(np.einsum("aij,wjk->awik", Es, PF)).max(axis=1)
                   if Gh.size else np.zeros(g))
        flop_cap -= cost
        P, cnt = _grow(P, cnt, pm, Qall, M)
        PF, cntF = _grow(PF, cntF, pm, Qall, M)
    z = np.zeros((0, g))
    return WordSups(np.array(kap) if kap else z, np.array(noi) if noi else z,
                    np.array(flo) if flo else z)


def _grow(P: Array, cnt: Array, pm: PeriodMaps, Qall: Array, M: int) -> tuple[Array, Array]:
    """Every admissible one-letter extension ``Q_L P`` of every word."""
    if M == 0:
        return Qall @ P, cnt
    E = len(pm.Z)
    base = Qall @ P
    ZP = [Z @ P for Z in pm.Z]
    kids, kc = [], []
    for lv, ok in _admissible_letters(cnt, M, E):
        child = base[ok].copy()
        for e in np.flatnonzero(lv):
            child -= ZP[e][ok]
        kids.append(child)
        kc.append(np.where(lv, cnt[ok] + 1, 0))
    return np.concatenate(kids), np.concatenate(kc)


def periodic_rate(pm: PeriodMaps, M: int) -> float:
    """Slowest decay rate of the periodic admissible words tried (an exact upper bound).

    Words of period ``M + 1``: on every edge ``M`` losses then a delivery, in
    phase, staggered by edge, and every single-edge shift pattern
    (``-ln rho(Q_w) / ((M + 1) T)``), and the all-delivered round.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> pm = period_maps(error_dynamics(design(example_scenario("paper"))))
    >>> round(periodic_rate(pm, 0), 6) == round(periodic_rate(pm, 0), 6) > 0
    True
    """
    N, E, T = pm.E_T.shape[0], len(pm.Z), pm.T
    Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))

    def rate_of(phases: list[int]) -> float:
        P = np.eye(N)
        for k in range(M + 1):
            Q = Qall.copy()
            for e in range(E):
                if (k + phases[e]) % (M + 1) != M:
                    Q -= pm.Z[e]
            P = Q @ P
        rho = float(np.max(np.abs(np.linalg.eigvals(P))))
        return -math.log(rho) / ((M + 1) * T) if rho > 0 else math.inf

    cands = [[0] * E, list(range(E))]
    if M > 0:
        cands += [[1 if f == e else 0 for f in range(E)] for e in range(E)]
    best = min(rate_of(c) for c in cands)
    rho0 = float(np.max(np.abs(np.linalg.eigvals(Qall))))
    return min(best, -math.log(rho0) / T if rho0 > 0 else math.inf)


def _gram_factor(pm: PeriodMaps, grid: int, fine: int = GRAM_GRID) -> tuple[Array, Array]:
    """``Gh`` with ``int_0^T E_u R R^T E_u^T du <= Gh Gh^T``, and ``c(s_a) >= int_0^{s_a+h}
    |E_u R| du`` (rigorous between grid points: ``|(E_delta - I) R| <= (e^{|A| h} - 1)|R|``)."""
    N = pm.E_T.shape[0]
    if not pm.R.size:
        return np.zeros((N, 0)), np.zeros(grid)
    h = pm.T / fine
    Eu = pm.flows(np.arange(fine) * h)
    nR = float(np.linalg.norm(pm.R, 2))
    normA = max(float(np.linalg.norm(f, 2)) for f in pm.flow)
    e_h = math.expm1(normA * h) * nR
    t = max(e_h / max(nR, 1e-300), 1e-12)
    inner = (1 + t) * (pm.R @ pm.R.T) + (1 + 1 / t) * e_h**2 * np.eye(N)
    G = sum((h * (E @ inner @ E.T) for E in Eu), np.zeros((N, N)))
    w, V = np.linalg.eigh((G + G.T) / 2)
    Gh = V * np.sqrt(np.maximum(w, 0.0) * (1 + 1e-10)) * (1 + 1e-10)
    nE = spectral_norms(Eu)
    cell = h * (spectral_norms(Eu @ pm.R) + nE * e_h)
    cum = np.cumsum(cell)
    # c(s_a) for s in the a-th coarse cell: the integral up to its end
    return np.asarray(Gh, dtype=np.float64), cum[(np.arange(1, grid + 1) * fine) // grid - 1]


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


def _exact_rows(pm: PeriodMaps, cols: list[Array], M: int, depth: int,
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
    split ``min_j G_late(j) G_early(k - j)`` (``j`` up to the deepest exact row)."""

    def __init__(self, rows: _Rows) -> None:
        self.rows = rows
        self.q = [len(r) - 1 for r in rows.ee]
        self.jmax = max(1, max(self.q, default=1))
        nb = len(self.q)
        self.G: dict[str, list[Array]] = {k: [np.eye(nb)] for k in ("ee", "ep", "pe", "pp")}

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
                if not np.all(np.isfinite(cand)):
                    raise CertificateError("the loss-word bounds need a row that could not"
                                           " be enumerated at depth 1 (too many in-edges)")
                new[name] = cand
            for name, v in new.items():
                G[name].append(v)

    def norm(self, name: str, k: int) -> float:
        self.upto(k)
        return float(spectral_norms(self.G[name][k]))


def loss_word_constants(ed: ErrorDynamics, M: int, rate: float, grid: int = 16,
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
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> c = loss_word_constants(error_dynamics(design(example_scenario("paper"))), 2, 0.5)
    >>> c.rate, 1.0 <= c.kappa < 20, c.rate_limit <= c.periodic_rate * (1 + 1e-9)
    (0.5, True, True)
    """
    pm = period_maps(ed)
    T = pm.T
    cols = _blocks(ed)
    lift = _Lift(_exact_rows(pm, cols, M, depth, block_norms_P(ed, M, rate)))
    lim_p = periodic_rate(pm, M)
    K, limit = 0, -math.inf
    for k in range(1, MAX_LENGTH + 1):
        nk = lift.norm("pp", k)
        limit = max(limit, -math.log(nk) / (k * T) if nk > 0 else math.inf)
        if nk * math.exp(rate * k * T) < 1:
            K = k
            break
    if not K:
        raise CertificateError(f"the loss-word bounds do not contract at rate {rate:.6g}"
                               f" within {MAX_LENGTH} periods (they allow rates below"
                               f" {limit:.6g})")
    h = T / grid
    s = np.arange(grid) * h
    Es = pm.flows(s)
    phi = float(sup_flow_norm(pm.flow, h).max())
    F = np.stack([_abs_blocks(Es[a], cols) for a in range(grid)])
    X = np.hstack(pm.X) if pm.X else np.zeros((pm.E_T.shape[0], 0))
    Gh, cint = _gram_factor(pm, grid)
    words = word_sups(pm, M, Es, X, Gh, max_length=MAX_LENGTH)
    wt = np.exp(rate * (s + h)) * phi
    G = lift.G
    # latest part (< K rounds, Euclidean rows, P columns): A_i
    A = [max(float(spectral_norms(F[a] @ G["ep"][i])) for a in range(grid))
         for i in range(K)]
    headw = max(A[i] * float(wt.max()) * math.exp(rate * i * T) for i in range(K))
    kappa, j0 = 1.0, 0
    best = math.inf
    while j0 <= MAX_LENGTH:
        tail = headw * lift.norm("pe", j0) * math.exp(rate * j0 * T)
        best = min(best, max(kappa, tail))
        if tail <= kappa:
            break
        lift.upto(j0)
        bound = np.array([float(spectral_norms(F[a] @ G["ee"][j0])) for a in range(grid)])
        if j0 < words.lengths:
            bound = np.minimum(bound, words.kappa[j0])
        kappa = max(kappa, float(np.max(bound * wt)) * math.exp(rate * j0 * T))
        j0 += 1
    c0 = lift.norm("pp", K)
    sumA = sum(A)
    gd = _gain(F, lift, sumA, c0, X, cols, words.noise, words.lengths, None, phi) if X.size \
        else 0.0
    JG = _jump_input(pm, cols, Gh, M) * math.sqrt(T)
    gc = _gain(F, lift, sumA, c0, JG, None, words.flow * math.sqrt(T), words.lengths,
               cint, phi) if Gh.size else 0.0
    return LossWordConstants(rate, best * _INFL, gc * _INFL, gd * _INFL, limit,
                             lim_p, K, words.lengths, len(cols), len(pm.Z))


def _abs_blocks(Y: Array, cols: list[Array]) -> Array:
    """``[|Y_cd|_2]_cd`` (rounded up)."""
    return np.array([[float(spectral_norms(Y[np.ix_(c, d)])) for d in cols] for c in cols])


def _jump_input(pm: PeriodMaps, cols: list[Array], Gh: Array, M: int) -> Array:
    """``sup_L |[J_L Gh]_c|_2`` per block (the rows of block ``c`` read its agent's bits)."""
    N = pm.E_T.shape[0]
    if not Gh.size:
        return np.zeros(len(cols))
    rows_e = _edge_rows(pm)
    out = np.zeros(len(cols))
    for c, idx in enumerate(cols):
        into = [e for e, r in enumerate(rows_e) if np.intersect1d(r, idx).size]
        best = 0.0
        pats = itertools.product((False, True), repeat=len(into)) if M \
            else [(False,) * len(into)]
        for lost in pats:
            Jc = np.eye(N)[idx] + sum((pm.Bz[e][idx] for e, lo in zip(into, lost, strict=True)
                                       if not lo), np.zeros((len(idx), N)))
            best = max(best, float(spectral_norms(Jc @ Gh)))
        out[c] = best
    return out


def _gain(F: Array, lift: _Lift, sumA: float, c0: float, v: Array, cols: list[Array] | None,
          exact: Array, nex: int, current: Array | None, phi: float) -> float:
    """``sup_a [current(a) + phi sum_j min(exact_j(a), |F_a G_ee(j) v|)]``, ``v`` the input's
    block norms (``cols`` given: of the matrix ``v``'s row blocks); the terms from ``J``
    on are at most ``sumA |G_pe(J) v| / (1 - c0)`` (module docstring), which is added."""
    if cols is not None:
        v = np.array([float(spectral_norms(v[c])) for c in cols])
    grid = F.shape[0]
    cur = np.zeros(grid) if current is None else current
    tot = np.zeros(grid)
    G = lift.G
    for j in range(MAX_LENGTH + 1):
        lift.upto(j)
        tail = sumA * float(np.linalg.norm(G["pe"][j] @ v)) / (1 - c0)
        if tail <= TAIL_RTOL * float(tot.max()) or (j >= MAX_LENGTH and math.isfinite(tail)):
            return float(np.max(cur + phi * tot)) + phi * tail
        term = np.linalg.norm(F @ (G["ee"][j] @ v), axis=1)
        if j < nex:
            term = np.minimum(term, exact[j])
        tot += term
    raise CertificateError("the loss-word gains did not converge")
