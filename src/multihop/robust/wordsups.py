"""The admissible loss words enumerated: exact row sups, every full word, periodic words.

The pieces of :mod:`.losswords` that walk the words of the constrained switched
system ``x_{k+1} = Q_L x_k`` (on every edge at most ``M`` losses in a row; the
proofs are in that module's docstring):

* :func:`row_sups`: one ``(agent, hop)`` row block of ``Q_w`` propagated
  backwards in time, branching only over the edges whose receiver rows it
  reads, exact up to :data:`NODE_CAP` branches per depth;
* :func:`word_sups`: every admissible full word multiplied out (prefixes
  shared) where they are few (:data:`WORD_CAP`, :data:`FLOP_CAP`), with the
  weighted sups the certificate needs per length;
* :func:`periodic_rate`: the decay of the slowest periodic admissible word
  tried, an exact upper bound on any certifiable rate.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..blockflow import spectral_norms
from ..errordyn import ErrorDynamics
from .periodmap import TAIL_RTOL, PeriodMaps

__all__ = ["FLOP_CAP", "NODE_CAP", "WORD_CAP", "WordSups", "blocks_of", "edge_rows",
           "periodic_rate", "row_sups", "word_sups"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: branches (row products) kept per depth of the exact row enumeration
NODE_CAP = 10_000
#: full admissible words enumerated per length (times grid points, see ``FLOP_CAP``)
WORD_CAP = 5_000
#: multiply-adds allowed to the full-word enumeration
FLOP_CAP = 4e9


def blocks_of(ed: ErrorDynamics) -> list[Index]:
    """Positions of the non-empty ``(agent, hop)`` blocks in the period maps' order."""
    return [np.arange(a, b) for (_, _, a, b) in ed.blocks if b > a]


def edge_rows(pm: PeriodMaps) -> list[Index]:
    return [np.flatnonzero(np.any(Z != 0, axis=1)) for Z in pm.Z]


def _block_norms(R: Array, cols: list[Index], scales: list[list[Array]] | None) -> Array:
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
            for k, b in enumerate(live.tolist()):
                d = len(cols[b])
                Sp[k, :d, :d] = S[b]
            Y = Y @ Sp
        # |Y|_2 >= |Y|_F / sqrt(rank): only the blocks whose Frobenius norm reaches the
        # largest one over that can be the largest spectral norm
        fro = np.sqrt(np.einsum("nbij,nbij->nb", Y, Y))
        cut = fro.max(axis=0) / math.sqrt(min(Y.shape[-2:])) * (1 - 1e-9)
        nodes, blk = np.nonzero(fro >= cut[None])
        best = np.zeros(live.size)
        np.maximum.at(best, blk, spectral_norms(Y[nodes, blk]))
        out[v, live] = best
    return out


def row_sups(pm: PeriodMaps, cols: list[Index], a: int, M: int, depth: int,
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
    >>> from multihop.robust.periodmap import period_maps
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> pm = period_maps(ed)
    >>> rows = row_sups(pm, blocks_of(ed), 4, M=0, depth=3)
    >>> Q = pm.E_T + sum(pm.Z)
    >>> blk = blocks_of(ed)
    >>> bool(abs(rows[3][0, 0] - np.linalg.norm(np.linalg.matrix_power(Q, 3)[blk[4]][:, blk[0]], 2))
    ...      < 1e-9)
    True
    """
    N = pm.E_T.shape[0]
    E = len(pm.Z)
    rows_e = edge_rows(pm)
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
        if 2.0 ** len(ids) > node_cap:  # too many edges read at once: stop here
            return out
        allow = rel[:, ids] & (cnt[:, ids] < M)
        base = R @ Qall
        RZ = [R[:, :, rows_e[e]] @ pm.Z[e][rows_e[e]] for e in ids]  # Z_e: receiver rows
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


def _admissible_letters(cnt: Index, M: int, E: int
                        ) -> list[tuple[NDArray[np.bool_], NDArray[np.bool_]]]:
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
    ``flow[j, a] = sup_{w, L} sum_p |E_{s_a} Q_w J_L Gh_p|`` (``wL`` admissible);
    ``flow_gram[a]``: with one word per length (``M = 0``), the Cauchy-Schwarz bound
    of the whole sum ``sum_j sum_p |E_{s_a} Q_w J Gh_p xi_jp|`` over the computed
    lengths (``|xi| <= 1``; :func:`multihop.certificate.direct` does the same), else
    ``None``; ``horizon``: the first length ``K`` with ``e^{rate K T} sup_w |Q_w| < 1``
    (0: none among the computed ones).
    """

    kappa: Array
    noise: Array
    flow: Array
    flow_gram: Array | None = None
    horizon: int = 0

    @property
    def lengths(self) -> int:
        """Lengths covered (``0 .. lengths - 1``)."""
        return int(self.kappa.shape[0])


def word_sups(pm: PeriodMaps, M: int, Es: Array, X: Array, Gh: Array, rate: float,
              max_length: int, word_cap: int = WORD_CAP, flop_cap: float = FLOP_CAP
              ) -> WordSups:
    """Exact sups over the full admissible words, for the lengths whose words fit the caps.

    The words grow forward in time (``P <- Q_L P``) from the loss counters 0,
    with a leading letter ``J_L`` for the flow input (so ``flow`` at ``j`` uses
    words of ``j + 1`` letters). Stops once the tail after a length ``K`` (the
    first with ``e^{rate K T} sup_w |Q_w| = c < 1``) is below ``c^m <= TAIL_RTOL``.
    """
    N = pm.E_T.shape[0]
    E = len(pm.Z)
    g = Es.shape[0]
    if M and word_cap < 2.0 ** E:  # one round alone has too many loss patterns
        z = np.zeros((0, g))
        return WordSups(z, z, z)
    Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))
    P = np.eye(N)[None]
    cnt = np.zeros((1, E), dtype=np.int64)
    # flow words: the jump J_L of the input's own round first (its counters), then Q's
    lost = np.array(list(itertools.product((0, 1), repeat=E)), dtype=np.int64) if M \
        else np.zeros((1, E), dtype=np.int64)
    J = np.stack([np.eye(N) + sum((pm.Bz[e] for e in range(E) if not lv[e]),
                                  np.zeros((N, N))) for lv in lost])
    PF, cntF = J[:, None] @ Gh[None], lost  # (words, pieces, N, r)
    kap, noi, flo = [], [], []
    Qc, W = np.zeros((N, N)), 0.0
    K, c0 = 0, 1.0
    for j in range(max_length):
        cost = (P.shape[0] + PF.shape[0] * PF.shape[1]) * g * N**3
        if P.shape[0] > word_cap or PF.shape[0] > word_cap or cost > flop_cap:
            break
        EP = np.einsum("aij,wjk->awik", Es, P)
        kap.append(spectral_norms(EP).max(axis=1))
        noi.append(spectral_norms(EP @ X).max(axis=1) if X.size else np.zeros(g))
        flo.append(spectral_norms(np.einsum("aij,wpjk->awpik", Es, PF)).sum(axis=2)
                   .max(axis=1) if Gh.size else np.zeros(g))
        if M == 0 and Gh.size:
            for Y in PF[0]:
                w = max(float(spectral_norms(Y)), 1e-300)
                Qc += Y @ Y.T / w
                W += w
        flop_cap -= cost
        full = float(spectral_norms(P).max())
        if not K and j and full * math.exp(rate * j * pm.T) < 1:
            K, c0 = j, full
        if K and j % K == 0 and c0 ** (j // K) <= TAIL_RTOL * 1e-3:
            break
        P, cnt = _grow(P, cnt, pm, Qall, M)
        PF, cntF = _grow(PF, cntF, pm, Qall, M)
    z = np.zeros((0, g))
    gram = None
    if M == 0 and Gh.size:
        Y = Es @ Qc @ Es.transpose(0, 2, 1)
        lam = np.linalg.eigvalsh((Y + Y.transpose(0, 2, 1)) / 2)[:, -1]
        gram = np.sqrt(W * np.maximum(lam, 0.0) * (1 + 1e-9)) * (1 + 1e-9)
    return WordSups(np.array(kap) if kap else z, np.array(noi) if noi else z,
                    np.array(flo) if flo else z, gram, K)


def _grow(P: Array, cnt: Index, pm: PeriodMaps, Qall: Array, M: int) -> tuple[Array, Index]:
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
    >>> from multihop.robust.periodmap import period_maps
    >>> pm = period_maps(error_dynamics(design(example_scenario("paper"))))
    >>> bool(periodic_rate(pm, 2) < periodic_rate(pm, 0))   # losses slow the decay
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
