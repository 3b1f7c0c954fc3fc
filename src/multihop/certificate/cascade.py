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

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray

from ..blockflow import spectral_norms
from ..errordyn import ErrorDynamics
from ..exceptions import CertificateError
from ._common import FlowGrid, flow_grid
from .cascade_inputs import BlockScale, edge_groups, gamma_c_bound
from .cascade_variants import kappa_convolution, kappa_local_exact, powers_by_size
from .lifted import Lift, choose_lift, lifted_powers
from .result import CascadeDetails
from .schur import Sequence, tails, weighted_norms

__all__ = ["cascade_constants"]

Array = NDArray[np.float64]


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
        # |.|_P is the same norm for every multiple of P, but the couplings between
        # blocks are not: scale P so that |x|_P >= |x| with equality somewhere, as P = I
        # (a near-identity P of scale 1/(1 - c^2) once inflated kappa 2.7x)
        w = w / w[0]
        Ph = (V * np.sqrt(w)) @ V.T
        Pmh = (V / np.sqrt(w)) @ V.T
        c = float(spectral_norms(Ph @ D @ Pmh))
        cond = math.sqrt(w[-1] / w[0])
        score = cond / (1 - c / zeta) if c < zeta else math.inf
        if score < score_id * (1 - 1e-9):   # P = I unless a P is really better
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
    Hwt, z, zt, th_w = tails(Hw)
    # (a) the P-norm comparison system, by the weighted Schur test (.schur)
    kappa, periods = weighted_norms(
        [Sequence(Hw, Hwt, Psi_w, sp.diags_array(Mu).tocsr(), z, zt, th_w)], "sup",
        max_periods=max_periods)
    # (d) the lifted comparison: exact powers M^s for s <= q keep the cancellations
    M_am = _sparse_blocks(Mblk, p, n)
    lifts = _lift(M_am, Mblk, rows, Ph, Pmh, Dlist, agent, nmax, lift_budget, zeta, diag, cond)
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
        kappa_conv, _ = kappa_convolution(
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
            kappa = min(kappa, kappa_local_exact(
                Dlist, raw, np.array(ent_r, dtype=np.int64), np.array(ent_c, dtype=np.int64),
                Ph, Pmh, lvl0, psi0, Psi_w, Mu, Hw, z, zt, math.exp(rate * T),
                2 * (dec.max_hop + 2) + 16, 4096))
    kappa *= 1 + 1e-9
    progress(0.45)
    # --- gamma_D ---
    Ht, zu, zut, th = tails(H)
    gamma_d = 0.0
    if ed.S_sparse.nnz:
        SigS = BlockScale(rows, Ph).norms(ed.S_sparse[perm].tocsr(), edge_groups(sc, n))
        gamma_d, _ = weighted_norms([Sequence(H, Ht, Psi_u, SigS, zu, zut, th)], "sum",
                                    tail_rtol=tail_rtol, max_periods=max_periods)
        for lift, lPsi_u in zip(lifts, lift_psi, strict=True):
            SigL = BlockScale(rows, lift.Ph).norms(ed.S_sparse[perm].tocsr(), edge_groups(sc, n))
            gamma_d = min(gamma_d, weighted_norms(lift.sequences(lPsi_u, SigL), "sum",
                                                  tail_rtol=tail_rtol,
                                                  max_periods=max_periods)[0])
    progress(0.6)
    # --- gamma_C ---
    gamma_c = 0.0
    R = ed.R_sparse
    if R.nnz:
        gamma_c = gamma_c_bound(ed, grid, perm, rows, agent, Ph, H, Ht, Psi_u, th, zu, zut,
                                J_am, M_am, tail_rtol, max_periods,
                                list(zip(lifts, lift_psi, strict=True)),
                                progress=lambda f: progress(0.6 + 0.4 * f))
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


def _lift(M: sp.csr_array, Mblk: dict[tuple[int, int], Array], rows: list[NDArray[np.int64]],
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
    dq = powers_by_size(D, None, q)[q]
    c_e = dq / zeta**q
    c_p = (diag / zeta) ** q
    with np.errstate(divide="ignore"):
        eucl = (c_e < 1) & (1 / (1 - c_e) <= cond / (1 - c_p))
    Ph_l = [np.eye(x.shape[0]) if e else x for x, e in zip(Ph, eucl, strict=True)]
    Pmh_l = [np.eye(x.shape[0]) if e else x for x, e in zip(Pmh, eucl, strict=True)]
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
