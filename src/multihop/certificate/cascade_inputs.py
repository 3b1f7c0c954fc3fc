"""Inputs of the cascade rung: block norms of the disturbance maps, and gamma_C.

``d_0`` enters every block at once (one input: block norms of the period's
integral, propagated exactly for ``s < q`` periods by the lifted comparison);
the sensor noises ``d_i`` enter per agent, cell by cell of the period. The
argument is in :mod:`.cascade` and docs/theory.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..blockflow import spectral_norms
from ..errordyn import ErrorDynamics
from ._common import flow_grid
from .cascade_d0 import Chain, d0_stacked
from .lifted import Lift
from .schur import Sequence, nonneg_norm, weighted_norms

__all__ = ["BlockScale", "edge_groups", "gamma_c_bound"]

Array = NDArray[np.float64]


def edge_groups(sc: object, n: int) -> NDArray[np.int64]:
    """Column -> edge index for ``S`` (blocks of ``n`` columns per edge)."""
    E = int(sum(len(x) for x in sc.in_neighbours))  # type: ignore[attr-defined,misc]
    return np.repeat(np.arange(E), n)


def gamma_c_bound(ed: ErrorDynamics, grid: int, perm: NDArray[np.int64],
             rows: list[NDArray[np.int64]], agent: NDArray[np.int64], Ph: list[Array],
             H: sp.csr_array, Ht: sp.csr_array, Psi: Array, th: float, z: Array, zt: Array,
             J_am: sp.csr_array, M_am: sp.csr_array, tail_rtol: float, max_periods: int,
             lifts: list[tuple[Lift, Array]] | None = None,
             progress: Callable[[float], None] | None = None) -> float:
    """``gamma_C``: ``d_0`` as one input on every block, ``d_i`` per agent by cells of ``u``.

    ``progress`` is called with the fraction of the stacked ``d_0`` bound done.
    """
    sc = ed.design.scenario
    T, n, p = ed.design.period, sc.n, ed.p
    nu = 2 * grid
    hu = T / nu
    fu = flow_grid(ed, nu, np.linspace(0.0, T, nu + 1)[:-1])
    phi_u = fu.phi
    R = ed.R_sparse[perm].tocsr()
    R0 = R[:, :n].toarray()                          # (ne, n), agent-major
    Rl = R[:, n:].tocsr()
    m = np.array([a.m for a in sc.agents], dtype=np.int64)
    agent_of_col = np.repeat(np.arange(p), m)
    A_blocks = ed.agent_flow
    # |A_eps R0| and theta2 for the Taylor remainder of each cell
    AR0 = np.matmul(A_blocks, R0.reshape(p, n, n)).reshape(p * n, n)
    nAR0 = float(spectral_norms(AR0))
    theta2 = float(spectral_norms(fu.E).max()) * phi_u
    Jrow = np.sqrt(np.asarray(J_am.multiply(J_am).sum(axis=1)).ravel())
    nb = len(rows)
    Jrow_b = np.array([math.sqrt(float((Jrow[r] ** 2).sum())) for r in rows])
    Ph_n = np.array([float(spectral_norms(x)) for x in Ph])
    # d_0: one input; beta_a >= int_0^T |P_a^{1/2} (J E_u R0)_a| du
    beta = np.zeros(nb)
    lifts = lifts or []
    # lifted: the input propagated exactly for s < q periods, per residue s
    beta_l = [[np.zeros(nb) for _ in range(lift.q)] for lift, _ in lifts]
    xbar_l: list[list[sp.csr_array | None]] = [[None] * lift.q for lift, _ in lifts]
    I0 = 0.0
    loc_cells: list[sp.csr_array] = []
    loc_cells_l: list[list[sp.csr_array]] = [[] for _ in lifts]
    I0_loc = 0.0
    scale = BlockScale(rows, Ph)
    scale_l = [BlockScale(rows, lift.Ph) for lift, _ in lifts]
    for j in range(nu):
        ER0 = fu.apply_one(j, R0)
        I0 += hu * phi_u * float(spectral_norms(ER0))
        Y = np.asarray(J_am @ ER0)
        beta += hu * scale.spectral(Y)
        for (lift, _), bl, sc_l in zip(lifts, beta_l, scale_l, strict=True):
            Zs = Y
            for s in range(lift.q):
                bl[s] += hu * sc_l.spectral(Zs)
                if s + 1 < lift.q:
                    Zs = np.asarray(lift.M @ Zs)
        if Rl.shape[1]:
            Ebd = sp.block_diag([sp.csr_array(x) for x in fu.E[j]], format="csr")
            ERl = (Ebd @ Rl).tocsr()
            I0_loc = max(I0_loc, max(
                float(spectral_norms(ERl[i * n:(i + 1) * n][
                    :, np.flatnonzero(agent_of_col == i)].toarray())) if m[i] else 0.0
                for i in range(p)))
            JE = (J_am @ ERl).tocsr()
            loc_cells.append(scale.norms(JE, agent_of_col, p))
            for (lift, _), cl, xb, sc_l in zip(lifts, loc_cells_l, xbar_l, scale_l,
                                               strict=True):
                cl.append(sc_l.norms(JE, agent_of_col, p))
                Zl = JE
                for s in range(lift.q):
                    X = sc_l.norms(Zl, agent_of_col, p)
                    prev = xb[s]
                    xb[s] = X if prev is None else prev.maximum(X).tocsr()
                    if s + 1 < lift.q:
                        Zl = (lift.M @ Zl).tocsr()
    beta += nu * hu**2 / 2 * Ph_n * Jrow_b * theta2 * phi_u * nAR0
    b_star = np.maximum(spsolve_triangular((sp.eye_array(nb, format="csr") - H).tocsr(), beta,
                                           lower=True), 0.0)
    resp = float(np.linalg.norm(Psi * b_star))
    chains = [Chain(Psi, b_star, [sp.eye_array(nb, format="csr"), H], Ph_n * Jrow_b)]
    # |P_a^{1/2}| of each lift's block norms (both remainders below scale with it)
    ph_l = [np.array([float(spectral_norms(x)) for x in lift.Ph]) for lift, _ in lifts]
    for (lift, lpsi), bl, Ph_l in zip(lifts, beta_l, ph_l, strict=True):
        r_l = nu * hu**2 / 2 * Ph_l * Jrow_b * theta2 * phi_u * nAR0   # remainder: by G_s
        bl = [b + lift.G[s] @ r_l for s, b in enumerate(bl)]
        bstar_l = lift.resolvent_exact(bl)
        resp = min(resp, float(np.linalg.norm(lpsi * bstar_l)))
        chains.append(Chain(lpsi, bstar_l, lift.G, Ph_l * Jrow_b))
    # d_0 exact in the stacked norm over the last periods, the comparison beyond (.cascade_d0)
    g0 = I0 + min(resp * (1 + 1e-9), d0_stacked(ed, M_am, J_am, R0, chains,
                                                   progress=progress)[0])
    gl = 0.0
    if loc_cells:
        # Taylor remainder of each local cell, entrywise: hu/2 |P_a^{1/2}| |J_a| theta2 phi |A R_i|
        ARl = np.array([float(spectral_norms(A_blocks[i] @ Rl[i * n:(i + 1) * n][
            :, np.flatnonzero(agent_of_col == i)].toarray())) if m[i] else 0.0
            for i in range(p)])
        # the remainder lives where J couples block a to agent i: a's own agent and its
        # in-neighbours
        pr, pc = [], []
        for a, i_ in enumerate(agent):
            for j_ in (i_, *sc.in_neighbours[i_]):
                pr.append(a)
                pc.append(j_)
        pattern = sp.csr_array((np.ones(len(pr)), (pr, pc)), shape=(nb, p))
        pattern.data[:] = 1.0
        rem = pattern.multiply(np.outer(hu / 2 * Ph_n * Jrow_b * theta2 * phi_u, ARl))
        cells = [(c + rem).tocsr() for c in loc_cells]
        gl, _ = weighted_norms([Sequence(H, Ht, hu * phi_u * Psi, c, z, zt, th) for c in cells],
                               "sum", tail_rtol=tail_rtol, max_periods=max_periods, refine=8)
        # lifted: sum_c sum_k |Psi G^k X_c| <= (sum_k |Psi G^k|) (sum_c |X_c|)
        for (lift, lpsi), cl, xb, Ph_l in zip(lifts, loc_cells_l, xbar_l, ph_l, strict=True):
            rem_l = pattern.multiply(np.outer(hu / 2 * Ph_l * Jrow_b * theta2 * phi_u, ARl))
            cnorm = sum(nonneg_norm((c + rem_l).tocsr()) for c in cl)
            resp_l, _ = weighted_norms(lift.sequences(lpsi, sp.eye_array(nb, format="csr")),
                                       "sum", tail_rtol=tail_rtol, max_periods=max_periods)
            gl = min(gl, hu * phi_u * cnorm * resp_l)
            # exact for s < q periods; every cell below the entrywise max over the cells
            Bs = [(x + lift.G[s] @ rem_l).tocsr() for s, x in enumerate(xb)]
            ex, _ = weighted_norms(lift.exact_sequences(lpsi, Bs), "sum", tail_rtol=tail_rtol,
                                   max_periods=max_periods)
            gl = min(gl, T * phi_u * ex)
        I0_loc *= T * phi_u
    return g0 + gl + I0_loc


class BlockScale:
    """Per-block norms ``|P_a^{1/2} Y_{a, g}|_F`` of matrices in agent-major rows.

    ``P^{1/2}`` (block diagonal) and the row permutation are built once.
    """

    def __init__(self, rows: list[NDArray[np.int64]], Ph: list[Array]) -> None:
        self.nb = len(rows)
        self.blk = sp.block_diag([sp.csr_array(x) for x in Ph], format="csr") if rows \
            else sp.csr_array((0, 0))
        self.ridx = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        self.row_block = np.repeat(np.arange(self.nb), [len(r) for r in rows])
        self.sizes = np.array([len(r) for r in rows], dtype=np.int64)
        # position of each scaled row within its block, for the padded stack of spectral()
        self.loc = np.arange(self.ridx.size) - np.repeat(np.cumsum(self.sizes) - self.sizes,
                                                         self.sizes)

    def spectral(self, Y: Array) -> Array:
        """``(nb,)`` spectral norms ``|P_a^{1/2} Y_a|`` of the block rows of a dense ``Y``."""
        if self.nb == 0:
            return np.zeros(0)
        W = np.asarray(self.blk @ Y[self.ridx])
        stack = np.zeros((self.nb, int(self.sizes.max()), W.shape[1]))
        stack[self.row_block, self.loc] = W
        return spectral_norms(stack) * (1 + 1e-12)

    def norms(self, Y: sp.csr_array, col_group: NDArray[np.int64], groups: int | None = None
              ) -> sp.csr_array:
        """``(nb, groups)`` Frobenius norms (``>=`` spectral) of the scaled sub-blocks."""
        W = (self.blk @ Y[self.ridx]).tocoo()
        ng = int(col_group.max(initial=-1)) + 1 if groups is None else groups
        sq = sp.coo_array((W.data**2, (self.row_block[W.row], col_group[W.col])),
                          shape=(self.nb, ng)).tocsr()
        sq.sum_duplicates()
        sq.data = np.sqrt(sq.data) * (1 + 1e-12)
        return sq
