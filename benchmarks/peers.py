"""Plain peers of the engine for issue 24: exact sparse propagation, a batched Monte Carlo, Euler.

Each peer is what a careful user would write by hand from the same design, with
no framework: the stacked state ``z = (x, xhat_1, ..., xhat_p)`` of size
``N = n (p + 1)``, the exact step maps of every agent from ``scipy.linalg.expm``
on its own small generator (the same augmented generator as
:mod:`multihop.simulation.engine`, derived independently here), assembled into
sparse block matrices, and one loop over periods (and hold steps).

* :class:`SparsePeer`: ``z <- F z (+ Gam u_g)`` per hold step (per period
  noise-free), ``z <- J z (+ Jw w_k)`` at each exchange, CSR matrices; records
  the state just before and after every jump (like ``record="jumps"``).
* :func:`montecarlo_peer`: ``R`` runs as rows of a dense ``(R, N)`` array, one
  ``Z F^T + U_g Gam^T`` product per hold step with the box noise of every run
  drawn per hold step from one generator; final state only.
* :func:`euler_peer`: forward Euler ``z <- z + dt (M z + Nu u_g)`` with the
  sparse stacked generator, ``dt`` equal to the hold step, the same jumps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray

from .baselines import Noise, Stacked

__all__ = ["SparsePeer", "euler_peer", "montecarlo_peer"]

Array = NDArray[np.float64]


def _agent_generator(st: Stacked, i: int, held: bool) -> Array:
    """``[[A, 0, I, 0], [K_i, A - K_i, 0, B_i], 0, 0]`` (noise-free: the upper-left 2n block)."""
    n, m = st.n, st.B.shape[2]
    size = 3 * n + m if held else 2 * n
    F = np.zeros((size, size))
    F[:n, :n] = st.A
    F[n:2 * n, :n] = st.K[i]
    F[n:2 * n, n:2 * n] = st.A - st.K[i]
    if held:
        F[:n, 2 * n:3 * n] = np.eye(n)
        F[n:2 * n, 3 * n:] = st.B[i]
    return F


def _measurement_columns(st: Stacked) -> list[NDArray[np.int64]]:
    """Columns of agent i's ``d_i`` in the flat measurement vector (agents in order)."""
    out, off = [], 0
    for mi in st.m:
        out.append(np.arange(off, off + int(mi)))
        off += int(mi)
    return out


@dataclass
class SparsePeer:
    """Exact sparse propagation of the stacked hybrid system (see the module notes)."""

    st: Stacked
    hold: float | None

    def __post_init__(self) -> None:
        st, n, p = self.st, self.st.n, self.st.p
        held = self.hold is not None
        s = self.hold if held else st.period
        N = n * (p + 1)
        cols = _measurement_columns(st)
        M = int(st.m.sum())
        rows_F, rows_G = [], []
        for i in range(p):
            E = sla.expm(_agent_generator(st, i, held) * s)
            rows_F.append((i, E[n:2 * n, :n], E[n:2 * n, n:2 * n]))
            if held:
                rows_G.append((i, E[n:2 * n, 2 * n:3 * n], E[n:2 * n, 3 * n:]))
            if i == 0:
                plant = E[:n]
        F = sp.lil_matrix((N, N))
        F[:n, :n] = plant[:, :n]
        for i, Bx, Ad in rows_F:
            r = slice(n * (i + 1), n * (i + 2))
            F[r, :n] = Bx
            F[r, r] = Ad
        self.F = F.tocsr()
        if held:
            G = sp.lil_matrix((N, n + M))
            G[:n, :n] = plant[:, 2 * n:3 * n]
            for i, Bd0, Bdi in rows_G:
                r = slice(n * (i + 1), n * (i + 2))
                G[r, :n] = Bd0
                if cols[i].size:
                    G[r, n + cols[i]] = Bdi[:, :cols[i].size]
            self.G = G.tocsr()
        E = st.G.shape[0]
        J = sp.lil_matrix(sp.eye(N))
        Jw = sp.lil_matrix((N, E * n))
        for e, (i, j) in enumerate(zip(st.recv, st.send, strict=True)):
            ri, rj = slice(n * (i + 1), n * (i + 2)), slice(n * (j + 1), n * (j + 2))
            J[ri, ri] = J[ri, ri] - st.G[e]
            J[ri, rj] = J[ri, rj] + st.G[e]
            Jw[ri, e * n:(e + 1) * n] = st.G[e]
        self.J, self.Jw = J.tocsr(), Jw.tocsr()

    def run(self, z0: Array, periods: int, noise: Noise | None = None) -> Array:
        """States just before and after each jump, ``(2 periods, N)`` (first exchange at T)."""
        F, J = self.F, self.J
        z = np.array(z0, dtype=float)
        out = np.empty((2 * periods, z.size))
        if noise is None:
            for k in range(periods):
                z = F @ z
                out[2 * k] = z
                z = J @ z
                out[2 * k + 1] = z
            return out
        assert self.hold is not None
        q = round(self.st.period / self.hold)
        U = np.concatenate([noise.process, noise.measurement], axis=1)
        W = noise.communication.reshape(noise.communication.shape[0], -1)
        G, Jw = self.G, self.Jw
        for k in range(periods):
            for g in range(k * q, (k + 1) * q):
                z = F @ z + G @ U[g]
            out[2 * k] = z
            z = J @ z + Jw @ W[k]
            out[2 * k + 1] = z
        return out


def montecarlo_peer(st: Stacked, z0: Array, runs: int, duration: float, hold: float,
                    bounds: tuple[float, float, float], seed: int = 0) -> Array:
    """Final stacked states ``(runs, N)`` of ``runs`` noisy runs, box noise at ``bounds``.

    Dense ``(N, N)`` step maps (the paper's example: N = 20), every run a row:
    per hold step ``Z <- Z F^T + U Gam^T`` with ``U`` the box noise of all runs
    drawn at once; per exchange ``Z <- Z J^T + W Jw^T``.
    """
    peer = SparsePeer(st, hold)
    F, G, J, Jw = (a.toarray() for a in (peer.F, peer.G, peer.J, peer.Jw))
    FT, GT, JT, JwT = (np.ascontiguousarray(a.T) for a in (F, G, J, Jw))
    n, p, E = st.n, st.p, st.G.shape[0]
    M = int(st.m.sum())
    bd, bm, bw = bounds
    # box of half-width b / sqrt(dim) per block: inside the ball of radius b
    half_u = np.r_[np.full(n, bd / np.sqrt(n)),
                   np.concatenate([np.full(int(mi), bm / np.sqrt(max(int(mi), 1)))
                                   for mi in st.m])]
    half_w = bw / np.sqrt(n)
    rng = np.random.default_rng(seed)
    q = round(st.period / hold)
    periods = round(duration / st.period)
    Z = np.tile(np.asarray(z0, dtype=float), (runs, 1))
    U = np.empty((runs, n + M))
    for _k in range(periods):
        for _g in range(q):
            rng.random(out=U)
            U *= 2.0
            U -= 1.0
            U *= half_u
            Z = Z @ FT + U @ GT
        W = rng.uniform(-half_w, half_w, (runs, E * n))
        Z = Z @ JT + W @ JwT
    assert p >= 1
    return Z


def euler_peer(st: Stacked, z0: Array, periods: int, noise: Noise, dt: float) -> Array:
    """Forward Euler with the sparse stacked generator; states after each jump ``(periods, N)``."""
    n, p = st.n, st.p
    N = n * (p + 1)
    cols = _measurement_columns(st)
    M = int(st.m.sum())
    A = sp.lil_matrix((N, N))
    A[:n, :n] = st.A
    Nu = sp.lil_matrix((N, n + M))
    Nu[:n, :n] = np.eye(n)
    for i in range(p):
        r = slice(n * (i + 1), n * (i + 2))
        A[r, :n] = st.K[i]
        A[r, r] = st.A - st.K[i]
        if cols[i].size:
            Nu[r, n + cols[i]] = st.B[i][:, :cols[i].size]
    Ms, Ns = (A * dt).tocsr(), (Nu * dt).tocsr()
    peer = SparsePeer(st, None)
    J, Jw = peer.J, peer.Jw
    q = round(st.period / noise.hold)
    sub = round(noise.hold / dt)
    U = np.concatenate([noise.process, noise.measurement], axis=1)
    W = noise.communication.reshape(noise.communication.shape[0], -1)
    z = np.array(z0, dtype=float)
    out = np.empty((periods, N))
    for k in range(periods):
        for g in range(k * q, (k + 1) * q):
            du = Ns @ U[g]
            for _ in range(sub):
                z = z + Ms @ z + du
        z = J @ z + Jw @ W[k]
        out[k] = z
    return out
