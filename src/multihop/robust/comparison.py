"""The blocks coupled through a comparison system in exponentially weighted sup norms.

Argument
--------
Let ``beta_a = sup_t e^{rate t} |x_a(t)|`` (both one-sided limits at every
jump, so whatever value a receiver samples, before or after its neighbour's
jump, is covered: this is how agents that jump at different instants are
coupled rigorously). For block ``a`` with jumps ``t_1 < t_2 < ...`` of its
own agent and ``z_k = e^{rate t_k} |x_a(t_k^+)|_P``:

* at a jump, the inputs are the own lower hops through the flow of the last
  interval, ``delta_a phi^F_ab beta_b``, and the couplings of the jump,
  ``c^J_ab beta_b`` (a message sampled ``delay`` before the jump:
  ``e^{rate delay} |P^{1/2} N|``), so with the block's robust constants
  (:mod:`.contraction`) ``sup_k z_k <= C K0 |x_a(0)| + S u`` (``S`` counts the current jump);
* between jumps ``e^{rate t} |x_a(t)| <= psi_a z_k + sum_b phi^F_ab beta_b``
  with ``psi_a = sup_s e^{rate s} |expm(Abar s) P^{-1/2}|`` (a grid with the
  inflation :func:`multihop.blockflow.sup_flow_norm` between points).

Hence ``beta <= K xi + G beta`` entrywise, ``xi_a = |x_a(0)|``, with ``G``
non-negative and *strictly* lower triangular by hop (every coupling comes
from a lower hop): ``beta <= (I - G)^{-1} K xi`` (a finite sum) and
``|e(t)| <= e^{-rate t} |beta|_2``. The norm of the non-negative matrix
``(I - G)^{-1} diag(K)`` is bounded by Schur's test with Perron-like weights
(sparse products only). The gains are the same system at ``rate = 0`` with
the disturbances as inputs. For Bernoulli loss every norm is that of
``L^2(Omega)`` (Minkowski's inequality), which gives a mean-square bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..blockflow import block_expm, spectral_norms, sup_flow_norm
from .blocks import Block
from .contraction import BlockModel
from .spec import Imperfections

__all__ = ["Comparison", "comparison"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Comparison:
    """Constants from one comparison system (one weight ``rate``)."""

    kappa: float
    gamma_c: float
    gamma_d: float
    gamma_motion: float
    couplings: int
    pieces: _Pieces


@dataclass(frozen=True)
class _Pieces:
    """Per block ``K_a``, ``psi_a``; per coupling ``(a, b)`` jump input ``g`` and flow ``phiF``."""

    K: Array
    psi: Array
    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    g: Array
    phiF: Array


def _sup_cells(E: Array, Y: Array, weights: Array, phi: float) -> Array:
    """``e^{rate (s_j + h)} phi |E_j Y|`` per cell (upper bound of the sup over the cell)."""
    if Y.size == 0:
        return np.zeros(E.shape[0])
    return spectral_norms(E @ Y) * weights * phi


def comparison(blocks: list[Block], models: list[BlockModel], imp: Imperfections,
               T: float, rate: float | Array, grid: int = 64) -> Comparison:
    """``kappa`` and the gains of the block comparison system at weight ``rate``.

    ``rate`` may be one weight per block (then only :attr:`Comparison.pieces` is
    meaningful: they are what :func:`polynomial_kappa` needs).
    """
    nb = len(blocks)
    rates = np.broadcast_to(np.asarray(rate, dtype=float), (nb,))
    idx = {b.key: k for k, b in enumerate(blocks)}
    L0 = T + imp.jitter + imp.delay
    h = L0 / grid
    s = np.arange(grid) * h
    ms = imp.loss > 0
    q = imp.loss
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    K = np.zeros(nb)
    GR = np.zeros(nb)
    GS = np.zeros(nb)
    GM = np.zeros(nb)
    PSI = np.zeros(nb)
    pr: list[int] = []
    pc: list[int] = []
    pg: list[float] = []
    pf: list[float] = []
    for a, (blk, mod) in enumerate(zip(blocks, models, strict=True)):
        w = np.exp(rates[a] * (s + h))
        E = block_expm(blk.Abar[None], np.asarray(s, dtype=np.float64))[:, 0]
        phi = float(sup_flow_norm(blk.Abar[None], h)[0])
        psi = float(_sup_cells(E, mod.Pmh, w, phi).max())
        psi0 = float(_sup_cells(E, np.eye(blk.dim), w, phi).max())
        amp = psi * mod.S
        PSI[a] = psi
        K[a] = max(psi0, psi * mod.C * mod.delta * psi0)
        # flow couplings from own lower hops
        coup: dict[int, float] = {}
        gin: dict[int, float] = {}
        fin: dict[int, float] = {}
        for key, F in blk.flow_in.items():
            phiF = float(h * _sup_cells(E, F, w, phi).sum())
            b = idx[key]
            coup[b] = coup.get(b, 0.0) + amp * mod.delta * phiF + phiF
            gin[b] = gin.get(b, 0.0) + mod.delta * phiF
            fin[b] = fin.get(b, 0.0) + phiF
        # jump couplings: own lower hops (depend on the lost set), neighbours (if delivered)
        pats = blk.patterns() if (imp.lossy or ms) else [(False,) * len(blk.senders)]
        for sh in {s_ for z in blk.Z for s_ in z if s_ < blk.hop}:
            mats = [(L, blk.own_jump(sh, L)) for L in pats]
            mats = [(L, X) for L, X in mats if X.size]
            if not mats:
                continue
            if ms:
                Gm = np.asarray(sum(q ** sum(L) * (1 - q) ** (len(L) - sum(L)) * (mod.Ph @ X).T
                                    @ (mod.Ph @ X) for L, X in mats), dtype=np.float64)
                cj = math.sqrt(max(float(np.linalg.eigvalsh((Gm + Gm.T) / 2)[-1]), 0.0)) \
                    * (1 + 1e-10)
            else:
                cj = max(float(spectral_norms(mod.Ph @ X)) for _, X in mats)
            b = idx[blk.agent, sh]
            coup[b] = coup.get(b, 0.0) + amp * cj
            gin[b] = gin.get(b, 0.0) + cj
        wd = math.exp(rates[a] * imp.delay)
        for nin in blk.neighbour_in:
            for key, N in nin.items():
                cj = float(spectral_norms(mod.Ph @ N)) * wd * (math.sqrt(1 - q) if ms else 1.0)
                b = idx[key]
                coup[b] = coup.get(b, 0.0) + amp * cj
                gin[b] = gin.get(b, 0.0) + cj
        for b, v in coup.items():
            rows.append(a)
            cols.append(b)
            vals.append(v)
            pr.append(a)
            pc.append(b)
            pg.append(gin.get(b, 0.0))
            pf.append(fin.get(b, 0.0))
        if blk.R.size:
            phiR = float(h * _sup_cells(E, blk.R, w, phi).sum())
            GR[a] = amp * mod.delta * phiR + phiR
        if blk.S:
            cs = float(spectral_norms(mod.Ph @ np.hstack(blk.S)))
            GS[a] = amp * cs
            GM[a] = GS[a] * math.sqrt(len(blk.S))
    G = sp.csr_array((np.array(vals), (np.array(rows, dtype=np.int64),
                                       np.array(cols, dtype=np.int64))), shape=(nb, nb))
    I_G = (sp.eye_array(nb, format="csr") - G).tocsr()
    I_Gt = I_G.T.tocsr()

    def solve(y: Array) -> Array:
        return np.maximum(np.asarray(spsolve_triangular(I_G, y, lower=True)), 0.0)

    def solve_t(y: Array) -> Array:
        return np.maximum(np.asarray(spsolve_triangular(I_Gt, y, lower=False)), 0.0)

    kappa = _schur(lambda v: solve(K * v), lambda v: K * solve_t(v), nb) \
        if np.ndim(rate) == 0 else math.inf
    infl = 1 + 1e-9
    pieces = _Pieces(K, PSI, np.array(pr, dtype=np.int64), np.array(pc, dtype=np.int64),
                     np.array(pg), np.array(pf))
    return Comparison(kappa * infl, float(np.linalg.norm(solve(GR))) * infl,
                      float(np.linalg.norm(solve(GS))) * infl,
                      float(np.linalg.norm(solve(GM))) * infl, len(vals), pieces)


def _schur(X, Xt, n: int, iters: int = 30) -> float:  # type: ignore[no-untyped-def]
    """``|X|_2`` of a non-negative operator by Schur's test with power-iterated weights."""
    if n == 0:
        return 0.0
    q = np.ones(n)
    for _ in range(iters):
        p = X(q)
        q = Xt(p)
        q = q / max(float(q.max()), 1e-300)
        q = np.maximum(q, 1e-12)
    p = np.maximum(X(q), 1e-300)
    a = float(np.max(X(q) / p))
    b = float(np.max(Xt(p) / q))
    return math.sqrt(a * b)
