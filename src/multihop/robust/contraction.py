"""Robust contraction of one diagonal block over the declared set.

A block ``a = (i, r)`` seen at the jumps of its agent evolves by
``x+ = F x`` with ``F = D_L expm(Abar tau)``: ``tau`` the agent's interval,
``L`` the senders lost. Each mode gives, for a weight ``rate`` and a block
norm ``|x|_P = |P^{1/2} x|``, constants ``C`` and ``S`` such that for every
window of ``L`` consecutive jumps of the declared set

    e^{rate (t_{k+L} - t_k)} |Phi(k + L, k)|_P <= C_L,   C_L <= C,   sum_L C_L <= S.

* **jitter** (``m = 1``): ``rho = sup_{tau in [T-eps, T+eps]} e^{rate tau}
  |P^{1/2} D expm(Abar tau) P^{-1/2}|`` on a grid of ``tau`` with the rigorous
  inflation ``|P^{1/2} expm(Abar delta) P^{-1/2}| <= phi_P(h)`` between points
  (:func:`multihop.blockflow.sup_flow_norm` of ``P^{1/2} Abar P^{-1/2}``):
  a common quadratic Lyapunov function for every interval; ``C = 1``,
  ``S = 1 / (1 - rho)``.
* **at most M consecutive losses**, one sender: every sequence splits into
  chunks ``F_ok F_lost^a`` (``a <= M``) and at most ``M`` trailing losses
  (lifting by the renewal at each delivered message); ``rho`` = worst
  weighted chunk, ``C`` = worst trailing run, ``S = C (M + 1) / (1 - rho)``.
  Several senders: every word of ``M + 1`` jumps has a delivery per sender;
  ``rho`` = worst weighted word of that length, ``C`` = worst shorter word,
  ``S = C (M + 1) / (1 - rho)``.
* **Bernoulli loss q** (mean-square, ``m = 1``): ``rho^2 = lambda_max(P^{-1/2}
  E[F_L^T P F_L] P^{-1/2})`` with ``E`` over the independent losses of this
  round, so ``E|x+|_P^2 <= rho^2 E|x|_P^2`` (losses are independent of the
  past); the norms are then those of ``L^2(Omega)``.

``P`` is chosen among the identity, the discrete Lyapunov solution of the
nominal map and an averaged Lyapunov solution over the declared set
(``P = I + sum_c w_c F_c^T P F_c / eta^2``, a small linear solve), by the
largest certifiable rate, then by the smallest ``sqrt(cond P) C S``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..blockflow import block_expm, spectral_norms, sup_flow_norm
from ..exceptions import CertificateError
from .blocks import Block
from .spec import Imperfections

__all__ = ["BlockModel", "block_model"]

Array = NDArray[np.float64]

#: at most this many loss words are enumerated per block
MAX_WORDS = 20_000
#: tau grid cells over [T - eps, T + eps]
TAU_GRID = 32


@dataclass(frozen=True)
class BlockModel:
    """Norm and robust transition constants of one block at one weight ``rate``.

    ``delta``: worst ``|P^{1/2} D_L|`` (mean-square: ``sqrt(lambda_max E[D^T P D])``),
    the factor from a Euclidean input before the jump to the block norm after it;
    ``limit``: the largest rate this norm certifies for the block.
    """

    Ph: Array
    Pmh: Array
    C: float
    S: float
    rho: float
    delta: float
    limit: float
    cond: float


class _Letters:
    """The maps ``F`` of a block over the declared set, and how to bound their products."""

    def __init__(self, blk: Block, imp: Imperfections, T: float) -> None:
        self.blk, self.imp, self.T = blk, imp, T
        d = blk.dim
        k = len(blk.senders)
        self.pats = blk.patterns() if (imp.lossy or imp.loss > 0) else [(False,) * k]
        self.D = {L: blk.jump(L) for L in self.pats}
        eps = imp.jitter
        if eps > 0:
            self.taus = np.linspace(T - eps, T + eps, TAU_GRID + 1)
            self.h = 2 * eps / TAU_GRID
        else:
            self.taus = np.array([T])
            self.h = 0.0
        self.E = block_expm(blk.Abar[None], self.taus)[:, 0] if d else np.zeros((1, 0, 0))
        self.iT = int(np.argmin(np.abs(self.taus - T)))
        self.nominal = self.D[self.pats[0]] @ self.E[self.iT]
        q = imp.loss
        self.prob = {L: q ** sum(L) * (1 - q) ** (len(L) - sum(L)) for L in self.pats}

    def F(self, L: tuple[bool, ...], j: int | None = None) -> Array:
        return self.D[L] @ self.E[self.iT if j is None else j]

    # -- candidate norms ---------------------------------------------------------------
    def candidates(self, zeta: float) -> list[Array]:
        d = self.blk.dim
        out: list[Array | None] = [np.eye(d)]
        out.append(_lyap([(1.0, self.nominal)], zeta))
        if self.imp.jitter > 0:
            fam = [(1.0 / 3, self.D[self.pats[0]] @ self.E[j])
                   for j in (0, self.iT, len(self.taus) - 1)]
        elif self.imp.loss > 0:
            fam = [(self.prob[L], self.F(L)) for L in self.pats]
        elif self.imp.lossy:
            M = self.imp.max_consecutive_losses or 0
            qq = M / (M + 1)
            fam = [(qq ** sum(L) * (1 - qq) ** (len(L) - sum(L)), self.F(L)) for L in self.pats]
        else:
            fam = []
        if fam:
            out.append(_lyap(fam, zeta))
        return [P for P in out if P is not None]

    # -- transition constants in one norm ----------------------------------------------
    def constants(self, Ph: Array, Pmh: Array, rate: float) -> tuple[float, float, float,
                                                                     float, float]:
        """``(C, S, rho, delta, limit)``; ``S = inf`` when it does not contract."""
        imp, T = self.imp, self.T
        if imp.loss > 0:
            G = np.asarray(sum(self.prob[L] * (Pmh @ self.F(L).T @ Ph) @ (Ph @ self.F(L) @ Pmh)
                               for L in self.pats), dtype=np.float64)
            r2 = _lam_max(G)
            rho0 = math.sqrt(r2)
            Dm = np.asarray(sum(self.prob[L] * (Ph @ self.D[L]).T @ (Ph @ self.D[L])
                                for L in self.pats), dtype=np.float64)
            delta = math.sqrt(_lam_max(Dm))
            lim = -math.log(rho0) / T if rho0 > 0 else math.inf
            rho = rho0 * math.exp(rate * T)
            return 1.0, _geo(1.0, rho, 1), rho, delta, lim
        delta = max(float(spectral_norms(Ph @ D)) for D in self.D.values())
        if imp.lossy:
            return (*self._lifted(Ph, Pmh, rate), delta, self._lim)
        # one step, every tau on the grid with the inflation between points
        N = spectral_norms(np.matmul(Ph @ self.D[self.pats[0]], self.E) @ Pmh)
        if self.h > 0:
            infl = float(sup_flow_norm((Ph @ self.blk.Abar @ Pmh)[None], self.h)[0])
            N = N * infl
        tops = self.taus + self.h
        with np.errstate(divide="ignore"):
            lim = float(np.min(-np.log(N) / tops)) if np.all(N > 0) else math.inf
        rho = float(np.max(N * np.exp(rate * tops)))
        return 1.0, _geo(1.0, rho, 1), rho, delta, lim

    def _lifted_jitter(self, Ph: Array, Pmh: Array, rate: float) -> tuple[float, float, float]:
        """One sender, jitter and at most ``M`` losses: a chunk of ``a`` losses and a
        delivery is ``D expm(Abar s)`` with ``s`` the sum of its ``a + 1`` intervals,
        ``s in [(a + 1)(T - eps), (a + 1)(T + eps)]`` (lost jumps are pure flows)."""
        T, eps = self.T, self.imp.jitter
        M = self.imp.max_consecutive_losses or 0
        D = self.D[self.pats[0]]
        I = np.eye(self.blk.dim)
        chunk, lims, trail = [], [], [1.0]
        for a in range(M + 1):
            c, lim = _sup_range(self, D, Ph, Pmh, (a + 1) * (T - eps), (a + 1) * (T + eps),
                                rate)
            chunk.append(c)
            lims.append(lim)
            if a < M:
                trail.append(_sup_range(self, I, Ph, Pmh, (a + 1) * (T - eps),
                                        (a + 1) * (T + eps), rate)[0])
        self._lim = min(lims)
        rho, C = max(chunk), max(trail)
        return C, _geo(C, rho, M + 1), rho

    def _lifted(self, Ph: Array, Pmh: Array, rate: float) -> tuple[float, float, float]:
        T = self.T
        M = self.imp.max_consecutive_losses or 0
        m = M + 1
        k = len(self.blk.senders)
        Fh = {L: Ph @ self.F(L) @ Pmh for L in self.pats}
        ok = self.pats[0]
        if k <= 1 and self.imp.jitter > 0:
            return self._lifted_jitter(Ph, Pmh, rate)
        if self.imp.jitter > 0:
            raise CertificateError(
                f"agent {self.blk.name!r}, hop {self.blk.hop} hears {k} senders: jitter with"
                " max_consecutive_losses is certified for one sender per hop only")
        if k <= 1:
            lost = self.pats[-1]
            X = np.eye(self.blk.dim)
            trail, chunk = [1.0], []
            for a in range(M + 1):
                chunk.append(float(spectral_norms(Fh[ok] @ X)) * math.exp(rate * (a + 1) * T))
                X = Fh[lost] @ X
                if a < M:
                    trail.append(float(spectral_norms(X)) * math.exp(rate * (a + 1) * T))
            raw = [c * math.exp(-rate * (a + 1) * T) for a, c in enumerate(chunk)]
            self._lim = min((-math.log(c) / ((a + 1) * T) if c > 0 else math.inf)
                            for a, c in enumerate(raw))
            rho, C = max(chunk), max(trail)
            return C, _geo(C, rho, m), rho
        count = (2 ** k) ** m
        if count > MAX_WORDS:
            raise CertificateError(
                f"agent {self.blk.name!r}, hop {self.blk.hop}: {count} loss words of length"
                f" {m} to check (more than {MAX_WORDS}); declare a smaller"
                " max_consecutive_losses")
        # depth-first over words; products of the latest letter on the left
        C, worst = 1.0, 0.0
        stack: list[tuple[Array, int, tuple[int, ...]]] = [(np.eye(self.blk.dim), 0,
                                                           (0,) * k)]
        while stack:
            X, depth, runs = stack.pop()
            if depth == m:
                worst = max(worst, float(spectral_norms(X)))
                continue
            if depth:
                C = max(C, float(spectral_norms(X)) * math.exp(rate * depth * T))
            for L in self.pats:
                nr = tuple(r + 1 if lost else 0 for r, lost in zip(runs, L, strict=True))
                if max(nr, default=0) > M:
                    continue
                stack.append((Fh[L] @ X, depth + 1, nr))
        self._lim = -math.log(worst) / (m * T) if worst > 0 else math.inf
        rho = worst * math.exp(rate * m * T)
        return C, _geo(C, rho, m), rho


def _sup_range(lt: _Letters, X: Array, Ph: Array, Pmh: Array, lo: float, hi: float,
               rate: float) -> tuple[float, float]:
    """``sup_{s in [lo, hi]} e^{rate s} |Ph X expm(Abar s) Pmh|`` and the rate limit of that
    range (``min -ln N / s``), on a grid with the inflation between points."""
    Abar = lt.blk.Abar
    g = TAU_GRID if hi > lo else 0
    s = np.linspace(lo, hi, g + 1)
    h = (hi - lo) / g if g else 0.0
    E = block_expm(Abar[None], s)[:, 0]
    N = spectral_norms(np.matmul(Ph @ X, E) @ Pmh)
    if h > 0:
        N = N * float(sup_flow_norm((Ph @ Abar @ Pmh)[None], h)[0])
    tops = s + h
    with np.errstate(divide="ignore"):
        lim = float(np.min(-np.log(N) / np.maximum(tops, 1e-300))) if np.all(N > 0) \
            else math.inf
    return float(np.max(N * np.exp(rate * tops))), lim


def _geo(C: float, rho: float, m: int) -> float:
    return C * m / (1 - rho) if rho < 1 else math.inf


def _lam_max(G: Array) -> float:
    G = (G + G.T) / 2
    lam = float(np.linalg.eigvalsh(G)[-1]) if G.size else 0.0
    return max(lam, 0.0) * (1 + 1e-10) + 1e-300


def _lyap(fam: list[tuple[float, Array]], zeta: float) -> Array | None:
    """``P = I + sum_c w_c F_c^T P F_c / eta^2`` (one linear solve), or ``None``."""
    d = fam[0][1].shape[0]
    if d == 0 or d > 30:
        return None
    K = sum(w * np.kron(F.T, F.T) for w, F in fam)
    rho = float(np.max(np.abs(np.linalg.eigvals(K))))
    rho = max(rho, 1e-6 * zeta**2)
    eta2 = math.sqrt(rho * max(zeta**2, rho * 1.05))
    try:
        vec = np.linalg.solve(np.eye(d * d) - K / eta2, np.eye(d).reshape(-1))
    except np.linalg.LinAlgError:
        return None
    P = vec.reshape(d, d)
    P = (P + P.T) / 2
    if not np.all(np.isfinite(P)):
        return None
    return P


def _halves(P: Array) -> tuple[Array, Array, float] | None:
    w, V = np.linalg.eigh(P)
    if w.size and not w[0] > 0:
        return None
    Ph = (V * np.sqrt(w)) @ V.T
    Pmh = (V / np.sqrt(w)) @ V.T
    return Ph, Pmh, math.sqrt(w[-1] / w[0]) if w.size else 1.0


def _flow_only(blk: Block, imp: Imperfections, T: float, rate: float,
               target: float) -> BlockModel:
    """Blocks that no message reaches (``D = I``): the exact flow over windows of jumps.

    A window of ``L`` jumps lasts ``t in [L tau_min, L tau_max]`` and maps by
    ``expm(Abar t)``: ``P = I``, ``rho = sup_{t >= m tau_min} e^{rate t} |expm(Abar t)|``
    over one window of ``m`` jumps (``m`` chosen by the smallest ``C m / (1 - rho)``),
    ``C`` the sup over shorter windows.
    """
    tmin, tmax = T - imp.jitter, T + imp.jitter
    d = blk.dim
    top = 64
    h = tmin / 8
    grid = np.arange(0, int(np.ceil(top * tmax / h)) + 1, dtype=np.float64) * float(h)
    E = block_expm(blk.Abar[None], grid)[:, 0]
    phi = float(sup_flow_norm(blk.Abar[None], h)[0])
    raw = spectral_norms(E) * phi                       # sup over [grid_j, grid_j + h]

    def weighted(sel: NDArray[np.bool_]) -> float:
        """``max e^{rate t} |expm(Abar t)|`` over ``sel``; a norm that underflowed to 0 stays
        0 (not ``0 * inf``), a weight that overflows makes the window useless (inf)."""
        with np.errstate(over="ignore", invalid="ignore"):
            w = np.where(raw[sel] > 0, raw[sel] * np.exp(rate * (grid[sel] + h)), 0.0)
        return float(w.max())

    best: BlockModel | None = None
    score, top_lim = math.inf, -math.inf
    for m in (1, 2, 4, 8, 16, 32, 64):
        sel = (grid + h >= m * tmin) & (grid <= m * tmax)
        r0 = float(raw[sel].max())
        lim = (-math.log(r0) / (m * tmax) if r0 > 0 else math.inf) if r0 < 1 else -math.inf
        top_lim = max(top_lim, lim)
        rho = weighted(sel)
        short = grid <= (m - 1) * tmax
        C = max(1.0, weighted(short))
        S = _geo(C, rho, m)
        sc = C * S if math.isfinite(S) else math.inf
        if best is None or sc < score:
            best, score = BlockModel(np.eye(d), np.eye(d), C, S, rho, 1.0, lim, 1.0), sc
    assert best is not None
    # the limit is the best over the windows (any window length gives a valid norm)
    return BlockModel(best.Ph, best.Pmh, best.C, best.S, best.rho, 1.0, top_lim, 1.0)


def block_model(blk: Block, imp: Imperfections, T: float, rate: float,
                target: float | None = None) -> BlockModel:
    """The best norm of ``blk`` at weight ``rate`` (``target``: the rate the norm aims at).

    Raises
    ------
    CertificateError
        No candidate norm contracts at ``rate``.
    """
    if not blk.senders:
        fo = _flow_only(blk, imp, T, rate, rate if target is None else target)
        if not math.isfinite(fo.S):
            raise CertificateError(
                f"agent {blk.name!r}, hop {blk.hop}: its block does not decay at rate {rate:.6g}")
        return fo
    lt = _Letters(blk, imp, T)
    zeta = math.exp(-(rate if target is None else target) * T)
    best: tuple[float, float, BlockModel] | None = None
    for P in lt.candidates(zeta):
        halves = _halves(P)
        if halves is None:
            continue
        Ph, Pmh, cond = halves
        C, S, rho, delta, lim = lt.constants(Ph, Pmh, rate)
        model = BlockModel(Ph, Pmh, C, S, rho, delta, lim, cond)
        score = cond * C * S * max(delta, 1e-300)
        key = (0.0 if math.isfinite(S) else 1.0, score if math.isfinite(S) else -lim)
        if best is None or key < best[:2]:
            best = (*key, model)
    if best is None or not math.isfinite(best[2].S):
        lim = best[2].limit if best is not None else -math.inf
        raise CertificateError(
            f"agent {blk.name!r}, hop {blk.hop}: its block does not contract at rate {rate:.6g}"
            f" over the declared set (its norm certifies rates below {lim:.6g})")
    return best[2]


def block_limit(blk: Block, imp: Imperfections, T: float, target: float) -> float:
    """Largest rate any candidate norm certifies for ``blk`` (``-inf``: none)."""
    if not blk.senders:
        return _flow_only(blk, imp, T, 0.0, target).limit
    lt = _Letters(blk, imp, T)
    zeta = math.exp(-target * T)
    best = -math.inf
    for P in lt.candidates(zeta):
        halves = _halves(P)
        if halves is None:
            continue
        best = max(best, lt.constants(halves[0], halves[1], 0.0)[4])
    return best



