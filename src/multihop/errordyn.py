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
permutation), so ``expm(A_eps t)`` is computed agent by agent
(:mod:`multihop.blockflow`).

Storage
-------
The matrices are assembled sparse (``scipy.sparse`` CSR): ``A_eps`` has
``p n^2`` non-zeros at most, ``J_eps`` and ``S`` about ``(p + |E|) n^2``. The
dense ``(n p) x (n p)`` arrays ``A_eps``, ``J_eps``, ``R``, ``S`` are only built
on request, and refused above :data:`DENSE_LIMIT` error states (use the
``*_sparse`` attributes and :attr:`ErrorDynamics.agent_flow` instead).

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

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .blockflow import block_expm
from .caching import kept
from .exceptions import MultihopError
from .gains import ObserverDesign

__all__ = ["DENSE_LIMIT", "ErrorDynamics", "error_dynamics"]

Array = NDArray[np.float64]

#: largest ``n p`` for which the dense Lemma-1 matrices are built on request
DENSE_LIMIT = 4000


@dataclass(frozen=True)
class ErrorDynamics:
    """Matrices of Lemma 1 and their structure.

    Attributes
    ----------
    design : ObserverDesign
    blocks : tuple of (agent, hop, start, stop)
        Position of each ``eps_{i,r}`` in ``eps`` (empty blocks included).
    A_sparse, J_sparse, R_sparse, S_sparse : scipy.sparse.csr_array
        Flow, jump, process/measurement and communication matrices.
    agent_flow : ndarray, shape (p, n, n)
        ``A_eps`` restricted to each agent's coordinates (by increasing hop):
        the flow never couples agents, so these blocks are all of it.
    diagonal_blocks : tuple of ndarray
        Diagonal blocks of ``Phi = expm(A_eps T) J_eps``, one per ``(i, r)``.
    eta : float
        Spectral radius of ``Phi`` from its diagonal blocks.
    structure_residual : float
        Largest entry of the closed loop *as stored* above the
        block-lower-triangular hop pattern, relative to the matrices' scale
        (:attr:`multihop.ObserverDesign.structure_residual`): rounding level
        when Lemma 1's structure holds.
    upper_flow : ndarray, shape (p, n, n)
        The blocks ``W_{i,r}^T A_cl W_{i,s}``, ``s > r``, of each agent's flow
        that the hop pattern drops (zeros elsewhere; same layout as
        :attr:`agent_flow`). ``agent_flow + upper_flow`` is the flow of the
        observer as stored.
    upper_jump_sparse : scipy.sparse.csr_array
        The jump blocks ``-N_{i,j,r} W_{j,r-1}^T W_{i,s}``, ``s > r``, that the
        hop pattern drops: ``J_sparse + upper_jump_sparse`` is the jump as stored.
    worst_block : tuple of (agent, hop, from_hop, part, value)
        Where the dropped part is largest (``part`` is ``"flow"`` or
        ``"jump"``, ``value`` the largest absolute entry), or ``None`` when
        nothing was dropped.
    is_full : bool
        True for :attr:`full`: the matrices are those of the observer as
        stored, and the diagonal-block radius :attr:`eta` is only that of its
        hop-triangular part.

    Notes
    -----
    Certificates are of the observer *as stored* (paper Lemma 1 assumes the
    exact decomposition). The rungs that use the transition matrices run on
    :attr:`full`; the rungs that rely on the hop-triangular structure run on
    this object and carry the dropped part (and rounding) as a perturbation
    (:mod:`multihop.certificate.perturbation`).
    """

    design: ObserverDesign
    blocks: tuple[tuple[int, int, int, int], ...]
    A_sparse: sp.csr_array
    J_sparse: sp.csr_array
    R_sparse: sp.csr_array
    S_sparse: sp.csr_array
    agent_flow: Array
    diagonal_blocks: tuple[Array, ...]
    eta: float
    structure_residual: float
    upper_flow: Array | None = field(default=None, repr=False, compare=False)
    upper_jump_sparse: sp.csr_array | None = field(default=None, repr=False, compare=False)
    worst_block: tuple[int, int, int, str, float] | None = None
    is_full: bool = False

    @property
    def size(self) -> int:
        """``n_eps = n p``."""
        return int(self.A_sparse.shape[0])

    @property
    def p(self) -> int:
        """Number of agents."""
        return len(self.design.decomposition.agents)

    def _densify(self, name: str) -> Array:
        if self.size > DENSE_LIMIT:
            raise MultihopError(
                f"the dense Lemma-1 matrix {name} would have {self.size}^2 entries (more"
                f" than DENSE_LIMIT = {DENSE_LIMIT}^2); use ErrorDynamics.{name}_sparse")
        a = getattr(self, f"{name}_sparse").toarray()
        a.setflags(write=False)
        return a  # type: ignore[no-any-return]

    # the dense views are kept on the object (multihop.caching: one policy)
    @cached_property
    def A_eps(self) -> Array:
        """Dense flow matrix (refused above :data:`DENSE_LIMIT` states)."""
        return self._densify("A")

    @cached_property
    def J_eps(self) -> Array:
        """Dense jump matrix (refused above :data:`DENSE_LIMIT` states)."""
        return self._densify("J")

    @cached_property
    def R(self) -> Array:
        """Dense disturbance matrix of the flow, ``d = (d_0, d_1, ..., d_p)``."""
        return self._densify("R")

    @cached_property
    def S(self) -> Array:
        """Dense communication-noise matrix of the jump."""
        return self._densify("S")

    def agent_slices(self, i: int) -> list[tuple[int, int, int]]:
        """``(hop, start, stop)`` of the coordinates of agent ``i``."""
        return [(r, a, b) for (k, r, a, b) in self.blocks if k == i]

    def agent_indices(self, i: int) -> NDArray[np.int64]:
        """Positions in ``eps`` of all ``n`` coordinates of agent ``i``, by increasing hop."""
        return self.agent_order[i]

    @cached_property
    def agent_order(self) -> NDArray[np.int64]:
        """``(p, n)``: row ``i`` lists the positions of agent ``i``'s coordinates."""
        out = np.zeros((self.p, self.design.scenario.n), dtype=np.int64)
        fill = [0] * self.p
        for i, _, a, b in self.blocks:
            out[i, fill[i]:fill[i] + b - a] = np.arange(a, b)
            fill[i] += b - a
        out.setflags(write=False)
        return out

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

    def agent_flows(self, times: Array) -> Array:
        """``expm(A_eps t)`` as per-agent blocks ``(len(times), p, n, n)`` (one batched call)."""
        return block_expm(self.agent_flow, np.atleast_1d(np.asarray(times, dtype=float)))

    def dense_blocks(self, blocks: Array) -> Array:
        """Per-agent blocks ``(p, n, n)`` as the dense block-diagonal matrix in ``eps`` order."""
        self._densify("A")  # refuses above DENSE_LIMIT
        out = np.zeros((self.size, self.size))
        for i in range(self.p):
            idx = self.agent_order[i]
            out[np.ix_(idx, idx)] = blocks[i]
        return out

    def flow_matrix(self, t: float) -> Array:
        """``expm(A_eps t)`` as a dense matrix (small networks; see :data:`DENSE_LIMIT`)."""
        return self.dense_blocks(self.agent_flows(np.array([t]))[0])

    @cached_property
    def full(self) -> ErrorDynamics:
        """The error dynamics of the observer as stored: the hop pattern not imposed.

        Equal to ``self`` when nothing was dropped. The flow still never couples
        agents, so :attr:`agent_flow` keeps its per-agent layout.
        """
        if self.is_full or self.worst_block is None:
            return self
        assert self.upper_flow is not None
        assert self.upper_jump_sparse is not None
        flow = _ro(np.asarray(self.agent_flow) + self.upper_flow)
        A_up = _Coo()
        for i in range(self.p):
            idx = self.agent_order[i]
            blk = self.upper_flow[i]
            rr, cc = np.nonzero(blk)
            if rr.size:
                A_up.r.append(idx[rr])
                A_up.c.append(idx[cc])
                A_up.v.append(blk[rr, cc])
        A_full = (self.A_sparse + A_up.build(self.A_sparse.shape)).tocsr()
        J_full = (self.J_sparse + self.upper_jump_sparse).tocsr()
        return ErrorDynamics(self.design, self.blocks, A_full, J_full, self.R_sparse,
                             self.S_sparse, flow, self.diagonal_blocks, self.eta, 0.0,
                             np.zeros_like(self.upper_flow),
                             sp.csr_array(self.upper_jump_sparse.shape), None, True)

    def monodromy(self) -> Array:
        """``Phi = expm(A_eps T) J_eps``: the error map from just before a jump to the next."""
        return self.flow_matrix(self.design.period) @ self.J_eps


class _Coo:
    """Accumulates ``(rows, cols, values)`` triplets of dense sub-blocks."""

    def __init__(self) -> None:
        self.r: list[Array] = []
        self.c: list[Array] = []
        self.v: list[Array] = []

    def add(self, ra: int, ca: int, blk: Array) -> None:
        if blk.size == 0:
            return
        rr, cc = np.meshgrid(np.arange(ra, ra + blk.shape[0]),
                             np.arange(ca, ca + blk.shape[1]), indexing="ij")
        self.r.append(rr.ravel())
        self.c.append(cc.ravel())
        self.v.append(np.asarray(blk, dtype=float).ravel())

    def build(self, shape: tuple[int, int]) -> sp.csr_array:
        if not self.v:
            return sp.csr_array(shape)
        out = sp.coo_array((np.concatenate(self.v), (np.concatenate(self.r),
                                                    np.concatenate(self.c))), shape=shape)
        csr = sp.csr_array(out)  # duplicates summed
        csr.sum_duplicates()
        return csr


def error_dynamics(design: ObserverDesign) -> ErrorDynamics:
    """Build ``A_eps``, ``J_eps``, ``R``, ``S`` of Lemma 1 and check their structure.

    Parameters
    ----------
    design : ObserverDesign
        The designed observer (gains ``L_i``, ``N_{i,j,r}`` and its decomposition).

    Returns
    -------
    ErrorDynamics
        Built once per design object and kept on it (:mod:`multihop.caching`):
        asking again returns the same object, so there is no need to pass it
        along (the ``dynamics=`` arguments of the certificates are optional).

    Examples
    --------
    >>> from multihop import design, examples
    >>> ed = error_dynamics(design(examples.paper(consensus="paper")))
    >>> round(ed.eta, 6), ed.structure_residual < 1e-12
    (0.904837, True)
    >>> error_dynamics(ed.design) is ed
    True
    """
    return kept(design, _build)


def _build(design: ObserverDesign) -> ErrorDynamics:
    """:func:`error_dynamics`, computed."""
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

    Ac, Jc, Rc, Sc, Ju = _Coo(), _Coo(), _Coo(), _Coo(), _Coo()
    flow = np.zeros((p, n, n))
    flow_up = np.zeros((p, n, n))
    worst: tuple[int, int, int, str, float] | None = None
    for i, ag in enumerate(dec.agents):
        C_i = sc.agents[i].C
        W = ag.W
        hops = range(ag.hops + 2)
        Wi = np.hstack(W)  # n x n orthogonal, by increasing hop
        Acl = A - W[0] @ design.L[i] @ C_i
        Fi = Wi.T @ Acl @ Wi
        starts = np.cumsum([0, *[w.shape[1] for w in W]])
        for r in hops:
            ra, _rb = pos[i, r]
            for s in hops:
                blk = Fi[starts[r]:starts[r + 1], starts[s]:starts[s + 1]]
                if s <= r:
                    Ac.add(ra, pos[i, s][0], blk)
                elif blk.size:
                    big = float(np.max(np.abs(blk)))
                    if worst is None or big > worst[4]:
                        worst = (i, r, s, "flow", big)
                    flow_up[i, starts[r]:starts[r + 1], starts[s]:starts[s + 1]] = blk
                    Fi[starts[r]:starts[r + 1], starts[s]:starts[s + 1]] = 0.0
            Rc.add(ra, 0, W[r].T)
        flow[i] = Fi
        a0, _ = pos[i, 0]
        Rc.add(a0, int(dpos[i]), -design.L[i])
        for g in design.N[i]:
            r, j = g.hop, g.sender
            if not g.gain.size:
                continue
            ra, _ = pos[i, r]
            Wj = dec.agents[j].W[r - 1]
            G = g.gain @ Wj.T  # n_{i,r} x n
            for s in hops:
                blk = G @ W[s]
                if s <= r:
                    Jc.add(ra, pos[i, s][0], -blk)
                elif blk.size:
                    big = float(np.max(np.abs(blk)))
                    if worst is None or big > worst[4]:
                        worst = (i, r, s, "jump", big)
                    Ju.add(ra, pos[i, s][0], -blk)
            Jc.add(ra, pos[j, r - 1][0], g.gain)
            Sc.add(ra, wpos[i, j], -G)
    A_sp = Ac.build((ne, ne))
    J_sp = (Jc.build((ne, ne)) + sp.eye_array(ne, format="csr")).tocsr()
    diag: list[Array] = []
    eta = 0.0
    order = [(i, r) for (i, r, _, _) in blocks]
    Jd = [J_sp[a:b, a:b].toarray() for (_, _, a, b) in blocks]
    for (i, r), Jb in zip(order, Jd, strict=True):
        a, b = pos[i, r]
        if b == a:
            diag.append(np.zeros((0, 0)))
            continue
        off_i = sum(dec.agents[i].dims[:r])
        Ab = flow[i][off_i:off_i + b - a, off_i:off_i + b - a]
        blk = block_expm(Ab[None], np.array([T]))[0, 0] @ Jb
        diag.append(blk)
        eta = max(eta, float(np.max(np.abs(np.linalg.eigvals(blk)))))
    return ErrorDynamics(design, tuple(blocks), A_sp, J_sp, Rc.build((ne, nd)),
                         Sc.build((ne, nw)), _ro(flow), tuple(diag), eta,
                         design.structure_residual,
                         _ro(flow_up), Ju.build((ne, ne)), worst)


def _ro(a: Array) -> Array:
    a.setflags(write=False)
    return a
