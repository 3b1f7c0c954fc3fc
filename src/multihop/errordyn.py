"""Error dynamics in multi-hop coordinates (paper Sec. IV, Lemma 1).

Coordinates
-----------
``eps_{i,r} = W_{i,r}^T e_i`` with ``e_i = x - xhat_i``, stacked by
*increasing* hop ``r = 0..lbar`` and, within a hop, by agent order over
``V_r = {i : l_i + 1 >= r}``. Because ``|eps| = |col_i e_i|`` (each ``W_i`` is
orthogonal) the ISS bound in ``eps`` is the bound in ``e``.

The hybrid error system is ``d eps/dt = A_eps eps + R d`` between jumps and
``eps+ = J_eps eps + S w`` at the jumps, with ``d = (d_0, d_1, ..., d_p)``
(process disturbance first, then every sensor's noise in agent order) and
``w = col_i col_{j in N_i} w_{i,j}`` (receivers in agent order, senders in
edge order). (The paper's ``R_0`` lists the ``d_i`` before ``d_0``; the order
is immaterial for the bound, this one is used throughout the code.)

Structure
---------
Ordered by increasing hop, ``A_eps`` and ``J_eps`` are block **lower**
triangular by hop with block-diagonal (per agent) diagonal blocks; the paper
draws them upper triangular, which is the decreasing order. The flow only
couples hops of the same agent (``A_eps`` is block diagonal by agent after a
permutation), so ``expm(A_eps t)`` is computed agent by agent.

Spectral radius
---------------
``Phi = expm(A_eps T) J_eps`` is block lower triangular with diagonal blocks
``expm(Abar_{i,0} T)``, ``Abar_{i,r}`` (``1 <= r <= l_i``) and
``expm(W_{i,l_i+1}^T A W_{i,l_i+1} T)``. With equal consensus eigenvalues on
consecutive hops ``Phi`` has Jordan chains, and the eigenvalues of the whole
matrix are then computed with errors of order ``eps^(1/k)``; the radius is
therefore taken from the small diagonal blocks, which is exact up to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .design import ObserverDesign

__all__ = ["ErrorDynamics", "error_dynamics"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ErrorDynamics:
    """Matrices of Lemma 1 and their structure.

    Attributes
    ----------
    design : ObserverDesign
    blocks : tuple of (agent, hop, start, stop)
        Position of each ``eps_{i,r}`` in ``eps`` (empty blocks included).
    A_eps, J_eps, R, S : ndarray
        Flow, jump, process/measurement and communication matrices.
    diagonal_blocks : tuple of ndarray
        Diagonal blocks of ``Phi = expm(A_eps T) J_eps``, one per ``(i, r)``.
    eta : float
        Spectral radius of ``Phi`` from its diagonal blocks.
    structure_residual : float
        Largest entry of ``A_eps``, ``J_eps`` above the block-lower-triangular
        (or off the per-agent diagonal) pattern, relative to their norms:
        rounding level when Lemma 1's structure holds.
    """

    design: ObserverDesign
    blocks: tuple[tuple[int, int, int, int], ...]
    A_eps: Array
    J_eps: Array
    R: Array
    S: Array
    diagonal_blocks: tuple[Array, ...]
    eta: float
    structure_residual: float

    @property
    def size(self) -> int:
        """``n_eps = n p``."""
        return int(self.A_eps.shape[0])

    def agent_slices(self, i: int) -> list[tuple[int, int, int]]:
        """``(hop, start, stop)`` of the coordinates of agent ``i``."""
        return [(r, a, b) for (k, r, a, b) in self.blocks if k == i]

    def agent_indices(self, i: int) -> NDArray[np.int64]:
        """Positions in ``eps`` of all ``n`` coordinates of agent ``i``, by increasing hop."""
        return np.concatenate([np.arange(a, b) for _, a, b in self.agent_slices(i)])

    def to_eps(self, e: Array) -> Array:
        """Map stacked errors ``e`` of shape ``(..., p, n)`` to ``eps`` ``(..., n_eps)``."""
        e = np.asarray(e, dtype=float)
        out = np.zeros((*e.shape[:-2], self.size))
        dec = self.design.decomposition
        for i, r, a, b in self.blocks:
            out[..., a:b] = e[..., i, :] @ dec.agents[i].W[r]
        return out

    def from_eps(self, eps: Array) -> Array:
        """Inverse of :meth:`to_eps`."""
        eps = np.asarray(eps, dtype=float)
        dec = self.design.decomposition
        p, n = len(dec.agents), dec.scenario.n
        out = np.zeros((*eps.shape[:-1], p, n))
        for i, r, a, b in self.blocks:
            out[..., i, :] += eps[..., a:b] @ dec.agents[i].W[r].T
        return out

    def flow_matrix(self, t: float) -> Array:
        """``expm(A_eps t)``, computed agent by agent (the flow does not couple agents)."""
        out = np.zeros_like(self.A_eps)
        for i in range(len(self.design.decomposition.agents)):
            idx = self.agent_indices(i)
            out[np.ix_(idx, idx)] = sla.expm(self.A_eps[np.ix_(idx, idx)] * t)
        return out

    def monodromy(self) -> Array:
        """``Phi = expm(A_eps T) J_eps``: the error map from just before a jump to the next."""
        return self.flow_matrix(self.design.period) @ self.J_eps


def error_dynamics(design: ObserverDesign) -> ErrorDynamics:
    """Build ``A_eps``, ``J_eps``, ``R``, ``S`` of Lemma 1 and check their structure.

    Examples
    --------
    >>> import warnings
    >>> from multihop.scenario import example_scenario
    >>> from multihop.design import design as make_design
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     ed = error_dynamics(make_design(example_scenario("paper")))
    >>> round(ed.eta, 6), ed.structure_residual < 1e-12
    (0.904837, True)
    """
    dec = design.decomposition
    sc = design.scenario
    A, T, n, p = sc.plant.A, sc.network.period, sc.n, sc.p
    lbar = dec.max_hop
    blocks: list[tuple[int, int, int, int]] = []
    pos: dict[tuple[int, int], tuple[int, int]] = {}
    off = 0
    for r in range(lbar + 1):
        for i, ag in enumerate(dec.agents):
            if ag.hops + 1 >= r:
                d = ag.dims[r]
                blocks.append((i, r, off, off + d))
                pos[i, r] = (off, off + d)
                off += d
    ne = off
    assert ne == n * p
    # index of each agent's w_{i,j} in w, receivers in agent order
    wpos: dict[tuple[int, int], int] = {}
    k = 0
    for i in range(p):
        for j in sc.in_neighbours[i]:
            wpos[i, j] = k
            k += n
    nw = k
    dpos = np.cumsum([n, *[a.m for a in sc.agents]])  # d_0 first, then d_1..d_p
    nd = int(dpos[-1])

    A_eps = np.zeros((ne, ne))
    J_eps = np.eye(ne)
    R = np.zeros((ne, nd))
    S = np.zeros((ne, nw))
    upper = 0.0
    for i, ag in enumerate(dec.agents):
        C_i = sc.agents[i].C
        W = ag.W
        hops = range(ag.hops + 2)
        Acl = A - W[0] @ design.L[i] @ C_i
        for r in hops:
            ra, rb = pos[i, r]
            for s in hops:
                sa, sb = pos[i, s]
                blk = W[r].T @ Acl @ W[s]
                if s <= r:
                    A_eps[ra:rb, sa:sb] = blk
                elif blk.size:
                    upper = max(upper, float(np.max(np.abs(blk))))
            R[ra:rb, :n] = W[r].T
        a0, b0 = pos[i, 0]
        R[a0:b0, dpos[i]:dpos[i + 1]] = -design.L[i]
        for g in design.N[i]:
            r, j = g.hop, g.sender
            ra, rb = pos[i, r]
            Wj = dec.agents[j].W[r - 1]
            G = g.gain @ Wj.T  # n_{i,r} x n
            for s in hops:
                sa, sb = pos[i, s]
                blk = G @ W[s]
                if s <= r:
                    J_eps[ra:rb, sa:sb] -= blk
                elif blk.size:
                    upper = max(upper, float(np.max(np.abs(blk))))
            ja, jb = pos[j, r - 1]
            J_eps[ra:rb, ja:jb] += g.gain
            S[ra:rb, wpos[i, j]:wpos[i, j] + n] = -G
    scale = max(1.0, float(np.linalg.norm(A_eps, 1)), float(np.linalg.norm(J_eps, 1)))
    diag: list[Array] = []
    eta = 0.0
    for i, ag in enumerate(dec.agents):
        for r in range(ag.hops + 2):
            a, b = pos[i, r]
            if b == a:
                diag.append(np.zeros((0, 0)))
                continue
            blk = sla.expm(A_eps[a:b, a:b] * T) @ J_eps[a:b, a:b]
            diag.append(blk)
            eta = max(eta, float(np.max(np.abs(np.linalg.eigvals(blk)))))
    return ErrorDynamics(design, tuple(blocks), _ro(A_eps), _ro(J_eps), _ro(R), _ro(S),
                         tuple(diag), eta, upper / scale)


def _ro(a: Array) -> Array:
    a.setflags(write=False)
    return a
