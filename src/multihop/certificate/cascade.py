"""Structured rung: a comparison system on the ``(agent, hop)`` blocks (scales to 1000s).

Idea
----
Ordered by hop, the post-jump monodromy ``M = J_eps E_T`` is block lower
triangular, and its diagonal blocks ``D_a`` (``a = (i, r)``) do not couple
agents. Give each block its own norm ``|x_a|_a = |P_a^{1/2} x_a|`` in which
``D_a`` contracts (``P_a = I``, or the solution of a small discrete Lyapunov
equation, whichever amplifies less), and let ``b_a(k) = |x_a(kT^+)|_a``. Then

    b(k+1) <= H b(k) + (inputs),   H_ab = |P_a^{1/2} M_ab P_b^{-1/2}|,

entrywise: ``H`` is a sparse non-negative matrix, lower triangular, with
diagonal ``|D_a|_a < e^{-rate T}``. Within a period the flow maps the block
norms back to the Euclidean norm through
``psi_i = sup_s e^{rate s} |E_{i,s} blkdiag_r(P_{i,r}^{-1/2})|`` per agent, and
``|x_a(0)|_a <= |P_a^{1/2}| |x_a(0)|``. Everything above is a rigorous upper
bound, and the norms of non-negative matrices are bounded by Schur's test
``|X|_2 <= sqrt(|X|_1 |X|_inf)``, computed with sparse matrix-vector products:

* ``kappa <= sup_k sqrt(max(Psi H_w^k Mu 1) max(Mu (H_w^T)^k Psi 1))``,
  ``H_w = e^{rate T} H``;
* ``gamma_D <= sum_k |Psi' H^k Sigma_S|_2`` (``Sigma_S``: block norms of ``S``
  per edge; ``|w|_2`` is the Euclidean norm of the per-edge norms);
* ``gamma_C``: the process disturbance ``d_0`` enters every block at once
  (one input: ``b <= (I - H)^{-1} beta`` entrywise), the sensor noises ``d_i``
  per agent (Schur's test per cell of ``u``, since ``|d(u)|_2 <= 1`` holds
  pointwise in time), plus the current period's ``int_0^T |E_u R| du``.

Tails
-----
``theta = (1 + max_a H_aa) / 2`` and ``z = (I - H/theta)^{-1} 1 > 0`` (a
triangular solve) give ``H z <= theta z``, so for ``k >= K``
``H^k y <= theta^{k-K} max(H^K y / z) z``: the iterations stop once this tail
bound is below the best value (``kappa``) or a fraction of the sum (gains),
and the tail is added. No dense ``(n p) x (n p)`` matrix is ever formed:
memory is ``O((p + |E|) n^2)``.

The price is conservatism: norms of blocks replace the blocks, so alignment
between errors arriving along different paths is lost. The ladder reports the
ratio to the worst case found (:mod:`.tightness`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..blockflow import spectral_norms
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from ._common import FlowGrid, flow_grid
from .lifted import Lift, choose_lift, lifted_powers
from .result import CascadeDetails
from .schur import Sequence, nonneg_norm, tail_vector, weighted_norms

__all__ = ["cascade_constants"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class _Blocks:
    """Non-empty ``(agent, hop)`` blocks in level order and their norms."""

    agent: NDArray[np.int64]      # (nb,)
    rows: list[NDArray[np.int64]]  # agent-major positions of each block
    Ph: list[Array]                # P_a^{1/2}
    Pmh: list[Array]               # P_a^{-1/2}
    diag: Array                    # |D_a|_a
    cond: Array                    # sqrt(cond(P_a))


def _block_norm(D: Array, zeta: float) -> tuple[Array, Array, float, float]:
    """``P^{1/2}, P^{-1/2}, |D|_P, sqrt(cond P)`` for the better of ``P = I`` and Lyapunov."""
    d = D.shape[0]
    I = np.eye(d)
    c_id = float(spectral_norms(D))
    rho = float(np.max(np.abs(np.linalg.eigvals(D)))) if d else 0.0
    best = (I, I, c_id, 1.0)
    score_id = 1.0 / (1 - c_id / zeta) if c_id < zeta else math.inf
    if rho >= zeta:
        raise CertificateError(f"a diagonal block has spectral radius {rho:.6g} >= exp(-rate T)"
                               f" = {zeta:.6g}: this rate cannot be certified")
    for eta in sorted({math.sqrt(max(rho, 1e-3 * zeta) * zeta), (rho + zeta) / 2,
                       zeta * (1 - 1e-3) + rho * 1e-3}):
        try:
            P = sla.solve_discrete_lyapunov((D / eta).T, I)
        except (np.linalg.LinAlgError, ValueError):
            continue
        P = (P + P.T) / 2
        w, V = np.linalg.eigh(P)
        if not (w[0] > 0 and np.all(np.isfinite(w))):
            continue
        Ph = (V * np.sqrt(w)) @ V.T
        Pmh = (V / np.sqrt(w)) @ V.T
        c = float(spectral_norms(Ph @ D @ Pmh))
        cond = math.sqrt(w[-1] / w[0])
        score = cond / (1 - c / zeta) if c < zeta else math.inf
        if score < score_id:
            best, score_id = (Ph, Pmh, c, cond), score
    if not best[2] < zeta:
        raise CertificateError("no block norm contracts at this rate (numerically)")
    return best


def _noop(_: float) -> None:
    return None


def cascade_constants(
    ed: ErrorDynamics, rate: float, *, grid: int | None = None, tail_rtol: float = 1e-4,
    max_periods: int = 1_000_000, progress: Callable[[float], None] = _noop,
    lift_budget: float = 1e9,
) -> tuple[float, float, float, CascadeDetails]:
    """``kappa``, ``gamma_C``, ``gamma_D`` from the block comparison system.

    Parameters
    ----------
    ed : ErrorDynamics
    rate : float
        Certified rate; every diagonal block must have radius below ``exp(-rate T)``.
    grid : int, optional
        Grid cells per period for the sup over ``s`` (default 16).
    tail_rtol : float
        Stop a sum once its tail bound is below this fraction of it.
    max_periods : int
        Safety cap on the iterations (the tail bound is then used as is).
    progress : callable
        Called with the fraction done.
    lift_budget : float
        Padded entries of the small block norms the lifted comparison may use
        (:func:`.lifted.choose_lift`); 0 turns lifting off.
    """
    grid = 16 if grid is None else grid
    sc = ed.design.scenario
    dec = ed.design.decomposition
    T, n, p = ed.design.period, sc.n, ed.p
    zeta = math.exp(-rate * T)
    fg = flow_grid(ed, grid)
    phi, h = fg.phi, fg.h
    perm = fg.perm
    E_T = fg.E[-1]
    J_am = ed.J_sparse[perm][:, perm].tocsr()
    offs = [np.cumsum([0, *ag.dims]) for ag in dec.agents]
    # --- blocks, level order ---
    order = sorted(((r, i) for i, ag in enumerate(dec.agents)
                    for r in range(ag.hops + 2) if ag.dims[r] > 0))
    bid = {(i, r): k for k, (r, i) in enumerate(order)}
    nb = len(order)
    agent = np.array([i for (_, i) in order], dtype=np.int64)
    rows = [i * n + np.arange(offs[i][r], offs[i][r + 1]) for (r, i) in order]
    # --- agent blocks of M = J E_T ---
    pairs = [(i, i) for i in range(p)] + [(i, j) for i in range(p) for j in sc.in_neighbours[i]]
    Mblk: dict[tuple[int, int], Array] = {}
    for i, j in pairs:
        Jij = J_am[i * n:(i + 1) * n, j * n:(j + 1) * n].toarray()
        if np.any(Jij):
            Mblk[i, j] = Jij @ E_T[j]
    progress(0.05)
    Ph, Pmh, diag, cond = [], [], np.zeros(nb), np.zeros(nb)
    Dlist: list[Array] = []
    for k, (r, i) in enumerate(order):
        o = offs[i]
        D = Mblk[i, i][o[r]:o[r + 1], o[r]:o[r + 1]]
        Dlist.append(D)
        ph_k, pmh_k, c_k, q_k = _block_norm(D, zeta)
        Ph.append(ph_k)
        Pmh.append(pmh_k)
        diag[k], cond[k] = c_k, q_k
    progress(0.15)
    # --- off-diagonal couplings H_ab ---
    nmax = max((x.shape[0] for x in Ph), default=1)
    ent_r: list[int] = []
    ent_c: list[int] = []
    mats: list[Array] = []
    raw: list[Array] = []
    for (i, j), Mij in Mblk.items():
        oi, oj = offs[i], offs[j]
        for r in range(dec.agents[i].hops + 2):
            if (i, r) not in bid:
                continue
            a = bid[i, r]
            for s in range(dec.agents[j].hops + 2):
                if (j, s) not in bid or (i == j and s == r):
                    continue
                sub = Mij[oi[r]:oi[r + 1], oj[s]:oj[s + 1]]
                if not np.any(sub):
                    continue
                b = bid[j, s]
                raw.append(sub)
                Y = np.zeros((nmax, nmax))
                Y[:sub.shape[0], :sub.shape[1]] = Ph[a] @ sub @ Pmh[b]
                ent_r.append(a)
                ent_c.append(b)
                mats.append(Y)
    vals = spectral_norms(np.stack(mats)) if mats else np.zeros(0)
    H = sp.csr_array((np.concatenate([vals, diag]),
                      (np.array(ent_r + list(range(nb)), dtype=np.int64),
                       np.array(ent_c + list(range(nb)), dtype=np.int64))), shape=(nb, nb))
    progress(0.3)
    # --- flow factors per agent ---
    Q, Psi_w, Psi_u, Mu = _flow_factors(fg, order, offs, Pmh, Ph, agent, rate)
    # --- kappa ---
    Hw = (H * math.exp(rate * T)).tocsr()
    Hwt = Hw.T.tocsr()
    _, z = tail_vector(Hw, lower=True)     # only z matters for kappa: sup, not a sum
    _, zt = tail_vector(Hwt, lower=False)
    # (a) the P-norm comparison system, by the weighted Schur test (.schur)
    th_w = max(tail_vector(Hw, lower=True)[0], tail_vector(Hwt, lower=False)[0])
    kappa, periods = weighted_norms(
        [Sequence(Hw, Hwt, Psi_w, sp.diags_array(Mu).tocsr(), z, zt, th_w)], "sup",
        max_periods=max_periods)
    # (d) the lifted comparison: exact powers M^s for s <= q keep the cancellations
    lifts = _lift(Mblk, n, rows, Ph, Pmh, Dlist, agent, nmax, lift_budget, zeta, diag, cond)
    lift_psi = []
    for lift in lifts:
        _, lPsi_w, lPsi_u, lMu = _flow_factors(fg, order, offs, lift.Pmh, lift.Ph, agent, rate)
        lift_psi.append(lPsi_u)
        kappa_l, _ = weighted_norms(
            lift.sequences(lPsi_w, sp.diags_array(lMu).tocsr(), growth=math.exp(rate * T)),
            "sup", max_periods=max_periods)
        kappa = min(kappa, kappa_l)
    if not lifts:
        # no lift fits: (b) exact diagonal powers with Euclidean couplings, (c) the local
        # (hop-0) blocks exactly; measured never to beat the lifted comparison when it runs
        EN = spectral_norms(fg.E)                                # (grid+1, p): P = I flows
        psi_e = (EN * np.exp(rate * fg.s)[:, None]).max(axis=0) * phi * math.exp(rate * h)
        kappa_conv, _ = _kappa_convolution(
            Dlist, raw, np.array(ent_r, dtype=np.int64), np.array(ent_c, dtype=np.int64),
            psi_e[agent], Psi_w, Mu, Hw, z, zt, math.exp(rate * T),
            max(periods, 2 * (dec.max_hop + 2)) + 8, 4 * max(periods, 64))
        kappa = min(kappa, kappa_conv)
        # (c) the local (hop-0) blocks exactly: they are autonomous, and their non-normal
        # local-observer transient is what costs the P-norms most
        Q0 = Q.copy()
        lvl0 = np.array([r == 0 for (r, _) in order])
        for r, i in order:
            if r == 0:
                o = offs[i]
                Q0[i, o[0]:o[1], o[0]:o[1]] = np.eye(o[1] - o[0])
        EQ0 = spectral_norms(np.matmul(fg.E, Q0[None]))
        psi0 = ((EQ0 * np.exp(rate * fg.s)[:, None]).max(axis=0) * phi * math.exp(rate * h))[agent]
        if lvl0.any():
            kappa = min(kappa, _kappa_local_exact(
                Dlist, raw, np.array(ent_r, dtype=np.int64), np.array(ent_c, dtype=np.int64),
                Ph, Pmh, lvl0, psi0, Psi_w, Mu, Hw, z, zt, math.exp(rate * T),
                2 * (dec.max_hop + 2) + 16, 4096))
    kappa *= 1 + 1e-9
    progress(0.45)
    # --- gamma_D ---
    Ht = H.T.tocsr()
    th, zu = tail_vector(H, lower=True)
    th2_, zut = tail_vector(Ht, lower=False)
    th = max(th, th2_)
    gamma_d = 0.0
    if ed.S_sparse.nnz:
        SigS = _Scale(rows, Ph).norms(ed.S_sparse[perm].tocsr(), _edge_groups(sc, n))
        gamma_d, _ = weighted_norms([Sequence(H, Ht, Psi_u, SigS, zu, zut, th)], "sum",
                                    tail_rtol=tail_rtol, max_periods=max_periods)
        for lift, lPsi_u in zip(lifts, lift_psi, strict=True):
            SigL = _Scale(rows, lift.Ph).norms(ed.S_sparse[perm].tocsr(), _edge_groups(sc, n))
            gamma_d = min(gamma_d, weighted_norms(lift.sequences(lPsi_u, SigL), "sum",
                                                  tail_rtol=tail_rtol,
                                                  max_periods=max_periods)[0])
    progress(0.6)
    # --- gamma_C ---
    gamma_c = 0.0
    R = ed.R_sparse
    if R.nnz:
        gamma_c = _gamma_c(ed, grid, perm, rows, agent, Ph, H, Ht, Psi_u, th, zu, zut,
                           J_am, tail_rtol, max_periods,
                           list(zip(lifts, lift_psi, strict=True)))
    progress(1.0)
    det = CascadeDetails(nb, len(vals), float((diag * math.exp(rate * T)).max(initial=0.0)),
                         periods, grid, float(cond.max(initial=1.0)),
                         max((x.q for x in lifts), default=1))
    return kappa, gamma_c, gamma_d, det


def _flow_factors(fg: FlowGrid, order: list[tuple[int, int]], offs: list[Array],
                  Pmh: list[Array], Ph: list[Array], agent: NDArray[np.int64],
                  rate: float) -> tuple[Array, Array, Array, Array]:
    """``Q_i = blkdiag_r P_{i,r}^{-1/2}``, per-block ``psi`` (with, without rate), ``|P^{1/2}|``."""
    _, p, n, _ = fg.E.shape
    Q = np.zeros((p, n, n))
    for k, (r, i) in enumerate(order):
        o = offs[i]
        Q[i, o[r]:o[r + 1], o[r]:o[r + 1]] = Pmh[k]
    EQ = spectral_norms(np.matmul(fg.E, Q[None]))          # (grid+1, p)
    psi_w = (EQ * np.exp(rate * fg.s)[:, None]).max(axis=0) * fg.phi * math.exp(rate * fg.h)
    psi_u = EQ.max(axis=0) * fg.phi
    Mu = np.array([float(spectral_norms(x)) for x in Ph])
    return Q, psi_w[agent], psi_u[agent], Mu


def _lift(Mblk: dict[tuple[int, int], Array], n: int, rows: list[NDArray[np.int64]],
          Ph: list[Array], Pmh: list[Array], D: list[Array], agent: NDArray[np.int64],
          nmax: int, budget: float, zeta: float, diag: Array, cond: Array) -> list[Lift]:
    """Lifted comparisons with the largest ``q >= 2`` within ``budget`` (none if ``q < 2``).

    Two choices of block norms, both rigorous: the P-norms of the cascade, and
    a mix where a block takes the Euclidean norm (no conversion loss) if
    ``|D_a^q|`` contracts at the rate over ``q`` periods by enough (the smaller
    ``conversion / (1 - contraction)``). Neither dominates: the second wins on
    strongly non-normal local flows, the first on long chains.
    """
    p = int(agent.max(initial=-1)) + 1
    if budget <= 0 or p == 0:
        return []
    ij = np.array(list(Mblk), dtype=np.int64).reshape(-1, 2)
    adj = sp.csr_array((np.ones(len(ij)), (ij[:, 0], ij[:, 1])), shape=(p, p))
    q = choose_lift(adj, np.bincount(agent, minlength=p), nmax, budget=budget)
    if q < 2:
        return []
    dq = _powers_by_size(D, None, q)[q]
    c_e = dq / zeta**q
    c_p = (diag / zeta) ** q
    with np.errstate(divide="ignore"):
        eucl = (c_e < 1) & (1 / (1 - c_e) <= cond / (1 - c_p))
    Ph_l = [np.eye(x.shape[0]) if e else x for x, e in zip(Ph, eucl, strict=True)]
    Pmh_l = [np.eye(x.shape[0]) if e else x for x, e in zip(Pmh, eucl, strict=True)]
    M = _sparse_blocks(Mblk, p, n)
    out = [Lift(lifted_powers(M, rows, Ph, Pmh, q), Ph, Pmh, M)]
    if eucl.any():
        out.append(Lift(lifted_powers(M, rows, Ph_l, Pmh_l, q), Ph_l, Pmh_l, M))
    return out


def _sparse_blocks(Mblk: dict[tuple[int, int], Array], p: int, n: int) -> sp.csr_array:
    """Agent blocks ``(i, j) -> (n, n)`` as one sparse ``(p n, p n)`` matrix."""
    r, c, v = [], [], []
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for (i, j), X in Mblk.items():
        nz = X != 0
        r.append(i * n + ii[nz])
        c.append(j * n + jj[nz])
        v.append(X[nz])
    if not r:
        return sp.csr_array((p * n, p * n))
    return sp.csr_array((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                        shape=(p * n, p * n))


def _edge_groups(sc: object, n: int) -> NDArray[np.int64]:
    """Column -> edge index for ``S`` (blocks of ``n`` columns per edge)."""
    E = int(sum(len(x) for x in sc.in_neighbours))  # type: ignore[attr-defined,misc]
    return np.repeat(np.arange(E), n)


def _gamma_c(ed: ErrorDynamics, grid: int, perm: NDArray[np.int64],
             rows: list[NDArray[np.int64]], agent: NDArray[np.int64], Ph: list[Array],
             H: sp.csr_array, Ht: sp.csr_array, Psi: Array, th: float, z: Array, zt: Array,
             J_am: sp.csr_array, tail_rtol: float, max_periods: int,
             lifts: list[tuple[Lift, Array]] | None = None) -> float:
    """``gamma_C``: ``d_0`` as one input on every block, ``d_i`` per agent by cells of ``u``."""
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
    scale = _Scale(rows, Ph)
    scale_l = [_Scale(rows, lift.Ph) for lift, _ in lifts]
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
    b_star = spsolve_triangular((sp.eye_array(nb, format="csr") - H).tocsr(), beta, lower=True)
    resp = float(np.linalg.norm(Psi * np.maximum(b_star, 0.0)))
    for (lift, lpsi), bl in zip(lifts, beta_l, strict=True):
        Ph_l = np.array([float(spectral_norms(x)) for x in lift.Ph])
        r_l = nu * hu**2 / 2 * Ph_l * Jrow_b * theta2 * phi_u * nAR0   # remainder: by G_s
        bl = [b + lift.G[s] @ r_l for s, b in enumerate(bl)]
        resp = min(resp, float(np.linalg.norm(lpsi * lift.resolvent_exact(bl))))
    g0 = I0 + resp * (1 + 1e-9)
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
        for (lift, lpsi), cl, xb in zip(lifts, loc_cells_l, xbar_l, strict=True):
            Ph_l = np.array([float(spectral_norms(x)) for x in lift.Ph])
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


class _Scale:
    """Per-block norms ``|P_a^{1/2} Y_{a, g}|_F`` of matrices in agent-major rows.

    ``P^{1/2}`` (block diagonal) and the row permutation are built once.
    """

    def __init__(self, rows: list[NDArray[np.int64]], Ph: list[Array]) -> None:
        self.nb = len(rows)
        self.blk = sp.block_diag([sp.csr_array(x) for x in Ph], format="csr") if rows \
            else sp.csr_array((0, 0))
        self.ridx = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        self.row_block = np.repeat(np.arange(self.nb), [len(r) for r in rows])

    def spectral(self, Y: Array) -> Array:
        """``(nb,)`` spectral norms ``|P_a^{1/2} Y_a|`` of the block rows of a dense ``Y``."""
        if self.nb == 0:
            return np.zeros(0)
        W = np.asarray(self.blk @ Y[self.ridx])
        sizes = np.bincount(self.row_block, minlength=self.nb)
        stack = np.zeros((self.nb, int(sizes.max()), W.shape[1]))
        loc = np.arange(W.shape[0]) - np.repeat(np.cumsum(sizes) - sizes, sizes)
        stack[self.row_block, loc] = W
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


def _powers_by_size(mats: list[Array], left: list[Array] | None, L: int) -> Array:
    """``|D_a^i X_a|`` for ``i = 0..L`` (``X_a = I`` if ``left`` is None), grouped by shape."""
    out = np.zeros((L + 1, len(mats)))
    groups: dict[tuple[int, ...], list[int]] = {}
    for k, D in enumerate(mats):
        key: tuple[int, ...] = (D.shape[0],) if left is None else (D.shape[0], left[k].shape[1])
        groups.setdefault(key, []).append(k)
    for key, idx in groups.items():
        Ds = np.stack([mats[k] for k in idx])
        Y = np.broadcast_to(np.eye(key[0]), Ds.shape).copy() if left is None else \
            np.stack([left[k] for k in idx])
        for i in range(L + 1):
            out[i, idx] = spectral_norms(Y)
            Y = np.matmul(Ds, Y)
    return out


def _kappa_convolution(D: list[Array], coup: list[Array], cr: NDArray[np.int64],
                       cc: NDArray[np.int64], psi: Array, psi_P: Array, Mu: Array,
                       Hw: sp.csr_array, z: Array, zt: Array, growth: float, horizon: int,
                       max_periods: int) -> tuple[float, int]:
    """``kappa`` from the exact-diagonal convolution comparison, with a P-norm tail.

    With Euclidean block norms ``b_a(k) = |x_a(kT^+)|``,
    ``b_a(k) <= g_a(k) u_a + sum_{j<k} sum_b K_ab(k-1-j) b_b(j)`` where
    ``g_a(i) = |D_a^i|`` and ``K_ab(i) = |D_a^i M_ab|`` (exact powers of the
    small diagonal blocks: no Lyapunov conversion loss), all weighted by
    ``e^{rate T}`` per period. ``b(k) <= B(k) u`` with ``B(k) >= 0``; Schur's
    test needs the row sums ``B(k) 1`` (this recursion with ``u = 1``) and the
    column sums ``B(k)^T psi`` (the transposed recursion ``y``, then
    ``B(k)^T psi = sum_i g(k - i) y(i)``: convolutions transpose with their
    order reversed). Beyond ``horizon`` the P-norm comparison ``H_w`` takes
    over from the bound at ``horizon`` (tail vectors ``z``, ``zt``); the
    horizon doubles until that tail is below the sup found.
    """
    nb = len(D)
    # weights growth^L must stay finite, and the recursion costs O(L^2): cap the horizon
    cap = int(min(512, max_periods, 600 / max(math.log(growth), 1e-12)))
    if horizon > cap:
        return math.inf, 0
    while True:
        L = horizon
        g = _powers_by_size(D, None, L) * (growth ** np.arange(L + 1))[:, None]
        Kc = _powers_by_size([D[a] for a in cr], coup, L) if len(cr) else np.zeros((L + 1, 0))
        Kc = Kc * (growth ** np.arange(1, L + 2))[:, None]
        mats = [sp.csr_array((Kc[i], (cr, cc)), shape=(nb, nb)) for i in range(L)]
        matsT = [m.T.tocsr() for m in mats]
        v = np.zeros((L + 1, nb))
        y = np.zeros((L + 1, nb))
        yt = np.zeros((L + 1, nb))
        best = 0.0
        w_tail = Mu * zt
        for k in range(L + 1):
            acc_v = g[k].copy()
            acc_y = psi.copy() if k == 0 else np.zeros(nb)
            acc_t = w_tail.copy() if k == 0 else np.zeros(nb)
            for i in range(k):
                acc_v += mats[i] @ v[k - 1 - i]
                acc_y += matsT[i] @ y[k - 1 - i]
                acc_t += matsT[i] @ yt[k - 1 - i]
            v[k], y[k], yt[k] = acc_v, acc_y, acc_t
            col = (g[k::-1] * y[:k + 1]).sum(axis=0)        # B(k)^T psi
            best = max(best, math.sqrt(float(np.max(psi * v[k])) * float(np.max(col))))
        # tail from k = L on, in the P-norms of the cascade
        colL = (g[L::-1] * yt[:L + 1]).sum(axis=0)         # B(L)^T (Mu zt)
        R = float(np.max(psi_P * z)) * float(np.max(Mu * v[L] / z))
        C = float(np.max(colL)) * float(np.max(psi_P / zt))
        tail = math.sqrt(R * C)
        if tail <= best or 2 * horizon > cap:
            return max(best, tail), L
        horizon *= 2


def _kappa_local_exact(D: list[Array], coup: list[Array], cr: NDArray[np.int64],
                       cc: NDArray[np.int64], Ph: list[Array], Pmh: list[Array],
                       lvl0: NDArray[np.bool_], psi0: Array, psi_P: Array, Mu: Array,
                       Hw: sp.csr_array, z: Array, zt: Array, growth: float, horizon: int,
                       cap: int) -> float:
    """``kappa`` with the hop-0 blocks propagated exactly (Euclidean), the rest in P-norms.

    Level 0 is autonomous: ``x_b(k) = D_b^k x_b(0)``. It feeds the other blocks
    through ``F(m)_ab = e^{rate T (m+1)} |P_a^{1/2} M_ab D_b^m|``, so for the
    other blocks ``y(k+1) <= H'_w y(k) + F(k) u_0`` (``H'_w``: the comparison
    matrix without level 0). Schur's test on the map ``u -> b(k)`` needs its row
    sums (this recursion with ``u = 1``) and column sums (the transposed
    recursion, with ``sum_m F(m)^T (H'^T_w)^{k-1-m} psi`` for the level-0
    columns). From ``horizon`` on, the full P-norm comparison takes over from
    ``|P_b^{1/2} D_b^K|`` (level 0) and the bound reached (the rest), with the
    tail vectors ``z``, ``zt``; the horizon doubles until that tail is below
    the sup found.
    """
    nb = len(D)
    rest = ~lvl0
    keep = rest[cr] & rest[cc]
    from0 = rest[cr] & lvl0[cc]
    kept = np.asarray(Hw[cr[keep], cc[keep]], dtype=float).ravel() if keep.any() \
        else np.zeros(0)
    Hr = sp.csr_array((kept, (cr[keep], cc[keep])), shape=(nb, nb)) \
        + sp.diags_array(np.where(rest, Hw.diagonal(), 0.0))
    Hr = Hr.tocsr()
    Hrt = Hr.T.tocsr()
    a_idx, b_idx = cr[from0], cc[from0]
    sub = [coup[k] for k in np.flatnonzero(from0)]
    L0 = np.flatnonzero(lvl0)
    while True:
        K = min(horizon, cap)
        # F(m) entries, m = 0..K-1, and g_b(m) = |D_b^m|, |P_b^{1/2} D_b^K|
        Fv = np.zeros((K, len(sub)))
        Y = [Ph[a] @ x for a, x in zip(a_idx, sub, strict=True)]
        for m in range(K):
            Fv[m] = [float(spectral_norms(y)) for y in Y] if Y else []
            Fv[m] *= growth ** (m + 1)
            Y = [y @ D[b] for y, b in zip(Y, b_idx, strict=True)]
        g = np.zeros((K + 1, nb))
        gP = np.zeros(nb)
        for b in L0:
            X = np.eye(D[b].shape[0])
            for m in range(K + 1):
                g[m, b] = float(spectral_norms(X)) * growth**m
                if m < K:
                    X = D[b] @ X
            gP[b] = float(spectral_norms(Ph[b] @ X)) * growth**K
        F = [sp.csr_array((Fv[m], (a_idx, b_idx)), shape=(nb, nb)) for m in range(K)]
        Ft = [f.T.tocsr() for f in F]
        one0 = lvl0.astype(float)
        v = np.where(rest, Mu, 0.0)          # rows, non-level-0 part
        vs = []                               # (H'^T_w)^j psi, restricted to the rest
        w = np.where(rest, psi0, 0.0)
        best = 0.0
        for k in range(K + 1):
            vs.append(w)
            rows = np.where(lvl0, g[k], v)
            col_rest = np.where(rest, Mu * w, 0.0)
            col0 = psi0 * g[k] * one0
            for m in range(k):
                col0 = col0 + Ft[m] @ vs[k - 1 - m]
            col = np.where(lvl0, col0, col_rest)
            best = max(best, math.sqrt(float(np.max(psi0 * rows)) * float(np.max(col))))
            if k < K:
                v = Hr @ v + F[k] @ one0
                w = Hrt @ w
        # tail in the P-norms of the full cascade, from k = K
        rowsP = np.where(lvl0, gP, v)
        R = float(np.max(psi_P * z)) * float(np.max(rowsP / z))
        # B^P(K)^T zt: level-0 columns |P^{1/2} D^K| zt + sum_m F(m)^T (H'^T_w)^{K-1-m} zt
        wz = np.where(rest, zt, 0.0)
        hist = [wz]
        for _ in range(K):
            hist.append(Hrt @ hist[-1])
        colP0 = gP * zt * one0
        for m in range(K):
            colP0 = colP0 + Ft[m] @ hist[K - 1 - m]
        colP = np.where(lvl0, colP0, Mu * hist[K])
        C = float(np.max(colP)) * float(np.max(psi_P / zt))
        tail = math.sqrt(R * C)
        if tail <= best or cap <= K:
            return max(best, tail)
        horizon *= 2
