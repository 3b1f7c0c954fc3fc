"""Exact simulation of the hybrid observer (paper eqs. 7-8), vectorised over agents and runs.

Flow (between events)
---------------------
``dx/dt = A x + d_0`` and ``dxhat_i/dt = A xhat_i + W_{i,0} L_i (y_i - C_i xhat_i)``
with ``y_i = C_i x + d_i`` (known inputs: see below). With ``K_i = W_{i,0} L_i C_i`` and
``B_i = W_{i,0} L_i`` the observer reads
``dxhat_i/dt = (A - K_i) xhat_i + K_i x + B_i d_i``. On a step of length
``s`` where ``d_0, d_i`` are constant (zero-order hold), the augmented state
``z_i = (x, xhat_i, d_0, d_i)`` obeys ``dz_i/dt = F_i z_i`` with::

    F_i = [[A,   0,       I, 0  ],
           [K_i, A - K_i, 0, B_i],
           [0,   0,       0, 0  ],
           [0,   0,       0, 0  ]]

so ``z_i(s) = expm(F_i s) z_i(0)`` exactly. The first block row of
``expm(F_i s)`` is ``[Phi, 0, Gamma, 0]`` with ``Phi = e^{As}`` and
``Gamma = int_0^s e^{A r} dr``, the same for every agent: the plant is
propagated once, from ``expm([[A, I], [0, 0]] s)``. The second block row is
``[Bx_i, Ad_i, Bd0_i, Bdi_i]`` and gives
``xhat_i <- Ad_i xhat_i + Bx_i x + Bd0_i d_0 + Bdi_i d_i`` (``x`` at the start
of the step). Only that row is kept, its blocks stacked over agents in
``(p, n, .)`` arrays (``B_i`` zero padded to ``m = max_i m_i``);
``scipy.linalg.expm`` is called once on the ``(p, 3n+m, 3n+m)`` stack, i.e.
``p`` small exponentials, never one of the ``n(p+1)`` stacked state.
Without held disturbances the generator is the upper-left ``2n x 2n`` block.
Discretisations are cached by exact step length (:class:`Discretisation`);
the schedule makes periodic step lengths bitwise equal (:mod:`.events`), so a
nominal run computes one exponential per distinct step, e.g. one per period
without disturbances.

Known inputs
------------
A plant ``dx/dt = A x + B u + d_0`` with a known input ``u`` (q), held on the
hold step like the disturbances, adds no new block: the plant sees
``B u + d_0`` through its ``d_0`` column, and agent ``i``'s observer copies
``B_i^u u`` with ``B_i^u = B diag(known_i)`` (the columns of the inputs it
knows, :attr:`ObserverMatrices.Bknown`), an input of its own appended to its
``d_i``: the last block column of ``F_i`` is ``[0; B_i; 0; 0]`` for ``d_i``
and ``[0; B_i^u; 0; 0]`` for ``u``. With every input known the error
``e_i = x - xhat_i`` obeys ``de_i/dt = (A - K_i) e_i + d_0 - B_i d_i``:
``u`` cancels, and the error does not depend on it.

Jump
----
``xhat_i+ = xhat_i + sum_{j in N_i} G_ij (xhat_j + w_ij - xhat_i)`` with
``G_ij = sum_{r=1}^{l_i} W_{i,r} N_{i,j,r} W_{j,r-1}^T`` precomputed per edge:
gather senders and receivers, one batched product, ``np.add.at`` scatter
(:meth:`ObserverMatrices.jump`). Every operation costs ``O(runs (p + E) n²)``.

Accuracy
--------
The state at events is only ever advanced by exact step maps, and output
samples are computed from the last event without being fed back, so the
values at events do not depend on the sample grid. The plant is advanced by
the same ``expm(A T)`` every period; for the paper's marginally stable plant
the oscillator energies drift by about ``1.1e-16`` per step (``1.1e-11`` after
``1e5`` periods; a direct ``expm(A t)`` at ``t = 1e4`` is no better,
``3.6e-11``), far below the ``1e-9`` the tests ask.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..caching import kept, table
from ..decomposition import Decomposition
from ..model import Scenario

__all__ = ["DesignLike", "Discretisation", "ObserverMatrices", "StepMaps"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: cached discretisations kept at most (step lengths); jittered runs see new lengths each event
CACHE_SIZE = 4096


class DesignLike(Protocol):
    """What the engine reads of a :class:`~multihop.gains.ObserverDesign`.

    A protocol rather than an import of :mod:`multihop.gains`: the design's
    own views (``design.agent(name)``, :mod:`multihop.agent_observer`) are built
    on this engine, so the engine must not import the gains module back.
    """

    @property
    def scenario(self) -> Scenario: ...

    @property
    def decomposition(self) -> Decomposition: ...

    @property
    def L(self) -> tuple[Array, ...]: ...

    @property
    def N(self) -> tuple[tuple[Any, ...], ...]: ...


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ObserverMatrices:
    """The matrices of eqs. (7)-(8) per agent and per edge.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    K : ndarray, shape (p, n, n)
        ``K_i = W_{i,0} L_i C_i``.
    B : ndarray, shape (p, n, m)
        ``B_i = W_{i,0} L_i``, zero padded to ``m = max_i m_i``.
    m : ndarray of int, shape (p,)
        ``m_i``.
    G : ndarray, shape (E, n, n)
        ``G_ij`` per edge, edges ordered by receiver (agent order), then by
        in-neighbour (edge order): the order of ``w`` in :mod:`multihop.errordyn`.
    receivers, senders : ndarray of int, shape (E,)
    edges_into : tuple of ndarray
        Per agent, the indices of the edges it receives.
    Bplant : ndarray, shape (n, q), optional
        The plant's input matrix ``B`` (``None``: no known input).
    Bknown : ndarray, shape (p, n, q), optional
        ``B_i^u = B diag(known_i)``: the part of ``B u`` agent ``i``'s observer
        copies (``None``: no known input).

    Step maps and kernels derived from these matrices are kept on them
    (:mod:`multihop.caching`), shared by every simulation of them.
    """

    A: Array
    K: Array
    B: Array
    m: IntArray
    G: Array
    receivers: IntArray
    senders: IntArray
    edges_into: tuple[IntArray, ...]
    Bplant: Array | None = None
    Bknown: Array | None = None

    @property
    def n(self) -> int:
        """Number of plant states."""
        return int(self.A.shape[0])

    @property
    def p(self) -> int:
        """Number of agents."""
        return int(self.K.shape[0])

    @property
    def edges(self) -> int:
        """Number of edges ``E``."""
        return int(self.G.shape[0])

    @property
    def q(self) -> int:
        """Number of known inputs (0 without)."""
        return 0 if self.Bknown is None else int(self.Bknown.shape[2])

    @property
    def own_width(self) -> int:
        """Width of each agent's own held input ``(d_i, u)``: ``m = max_i m_i`` plus ``q``."""
        return int(self.B.shape[2]) + self.q

    @classmethod
    def cached(cls, design: DesignLike) -> ObserverMatrices:
        """:meth:`from_design`, computed once per design object and kept on it.

        Repeated simulations of one design (Monte Carlo loops, sweeps) then
        share the matrices and every step map kept on them (:mod:`multihop.caching`).
        """
        return kept(design, _matrices_of)

    @classmethod
    def from_design(cls, design: DesignLike) -> ObserverMatrices:
        """Precompute ``K_i``, ``B_i`` and ``G_ij`` from a design.

        Examples
        --------
        >>> from multihop import design, examples
        >>> mats = ObserverMatrices.from_design(design(examples.paper()))
        >>> mats.K.shape, mats.G.shape, mats.receivers.tolist()
        ((4, 4, 4), (4, 4, 4), [0, 1, 2, 3])
        """
        sc, dec = design.scenario, design.decomposition
        n, p = sc.n, sc.p
        m = np.array([a.m for a in sc.agents], dtype=np.int64)
        mmax = int(m.max(initial=0))
        K = np.zeros((p, n, n))
        B = np.zeros((p, n, mmax))
        for i, ag in enumerate(dec.agents):
            Bi = ag.W[0] @ design.L[i]
            B[i, :, : m[i]] = Bi
            K[i] = Bi @ sc.agents[i].C
        recv: list[int] = []
        send: list[int] = []
        into: list[IntArray] = []
        pos: dict[tuple[int, int], int] = {}
        for i in range(p):
            mine = []
            for j in sc.in_neighbours[i]:
                pos[i, j] = len(recv)
                mine.append(len(recv))
                recv.append(i)
                send.append(j)
            into.append(_ro(np.array(mine, dtype=np.int64)))
        G = np.zeros((len(recv), n, n))
        for i, gains in enumerate(design.N):
            Wi = dec.agents[i].W
            for g in gains:
                if not g.gain.size:
                    continue  # empty hop (n_{i,r} = 0): adds nothing; most hops of deep rings
                Wj = dec.agents[g.sender].W[g.hop - 1]
                G[pos[i, g.sender]] += Wi[g.hop] @ g.gain @ Wj.T
        q = sc.plant.ninputs
        Bp = Bk = None
        if q:
            Bp = np.array(sc.plant.B, dtype=float)
            Bk = np.stack([Bp * ag.knows(q)[None, :] for ag in sc.agents])
        return cls(_ro(np.array(sc.plant.A, dtype=float)), _ro(K), _ro(B), _ro(m), _ro(G),
                   _ro(np.array(recv, dtype=np.int64)), _ro(np.array(send, dtype=np.int64)),
                   tuple(into), None if Bp is None else _ro(Bp),
                   None if Bk is None else _ro(Bk))

    def with_inputs(self, d0: Array, dm: Array, u: Array) -> tuple[Array, Array]:
        """The held inputs of a step with the known input ``u`` (q,) or (runs, q).

        Returns ``(d_0 + B u, [d_i, u])``: the plant's held input (runs, n) and
        each agent's own held input (runs, p, m + q), as the generator expects.
        """
        if self.Bplant is None:
            return d0, dm
        u = np.asarray(u, dtype=float)
        R, p = dm.shape[0], self.p
        uu = np.broadcast_to(u, (R, self.q))
        return d0 + uu @ self.Bplant.T, np.concatenate(
            [dm, np.broadcast_to(uu[:, None, :], (R, p, self.q))], axis=-1)

    def jump(self, xhat: Array, edges: IntArray, messages: Array,
             delivered: NDArray[np.bool_] | None = None) -> Array:
        """Apply the consensus jump for the messages of ``edges``.

        Parameters
        ----------
        xhat : ndarray, shape (runs, p, n)
            Estimates just before the jump.
        edges : ndarray of int, shape (k,)
            Edge indices (each edge at most once).
        messages : ndarray, shape (runs, k, n)
            Received values ``xhat_j(s) + w_ij``.
        delivered : ndarray of bool, shape (runs, k), optional
            False for lost messages (they contribute nothing).

        Returns
        -------
        ndarray, shape (runs, p, n)
            ``xhat_i + sum_e G_e (message_e - xhat_i)`` for the receivers.
        """
        if edges.size == 0:
            return xhat
        recv = self.receivers[edges]
        diff = messages - xhat[:, recv]
        if delivered is not None:
            diff = diff * delivered[..., None]
        corr = np.einsum("eab,reb->rea", self.G[edges], diff)
        delta = np.zeros_like(xhat)
        np.add.at(delta, (slice(None), recv), corr)  # type: ignore[arg-type]  # numpy stubs reject a (slice, array) index in ufunc.at
        return xhat + delta


def _matrices_of(design: DesignLike) -> ObserverMatrices:
    return ObserverMatrices.from_design(design)


class StepMaps(NamedTuple):
    """Blocks of the exact step map over one step length.

    ``plant``: ``[Phi | Gamma]`` (n, 2n) with held disturbances, else ``Phi``
    (n, n); ``Ad``: ``Ad_i`` (p, n, n); ``Bu``: ``[Bx_i | Bd0_i]`` (p, n, 2n),
    else ``Bx_i`` (p, n, n); ``Bdm``: ``Bdi_i`` (p, n, m), with known
    inputs ``[Bdi_i | Bui_i]`` (p, n, m + q).
    """

    plant: Array
    Ad: Array
    Bu: Array
    Bdm: Array


class Discretisation:
    """Exact step maps of plant and observers, cached by step length.

    Parameters
    ----------
    mats : ObserverMatrices
        The observer's matrices (:meth:`ObserverMatrices.from_design`).
    held : bool
        Include the held disturbances ``d_0, d_i`` (generator of size
        ``3n + m``); otherwise the noise-free ``2n`` generator.

    Attributes
    ----------
    computed : int
        Number of distinct step lengths this instance was asked for. The
        exponentials themselves are cached in ``mats.cache`` and shared by
        every :class:`Discretisation` of the same matrices (:func:`multihop.caching.table`).
    """

    def __init__(self, mats: ObserverMatrices, held: bool) -> None:
        self.mats, self.held = mats, held
        self._cache: dict[float, StepMaps] = table(mats, "maps", held)
        self._seen: set[float] = set()
        self._gen: tuple[Array, Array] | None = None
        self.computed = 0

    @property
    def _F(self) -> Array:
        return self._generators()[0]

    def _generators(self) -> tuple[Array, Array]:
        """``F_i`` stacked ``(p, size, size)`` and the plant's ``[[A, I], [0, 0]]``.

        Built on the first cache miss only (the step maps are shared per design,
        so a repeated simulation needs none).
        """
        if self._gen is not None:
            return self._gen
        mats, held = self.mats, self.held
        n, p = mats.n, mats.p
        A, K = mats.A, mats.K
        m = mats.B.shape[2]
        mw = mats.own_width if held else 0
        size = 3 * n + mw if held else 2 * n
        F = np.zeros((p, size, size))
        F[:, :n, :n] = A
        F[:, n:2 * n, :n] = K
        F[:, n:2 * n, n:2 * n] = A[None] - K
        if held:
            F[:, :n, 2 * n:3 * n] = np.eye(n)
            F[:, n:2 * n, 3 * n:3 * n + m] = mats.B
            if mats.Bknown is not None:
                F[:, n:2 * n, 3 * n + m:] = mats.Bknown   # the known inputs, after d_i
        P = np.zeros((2 * n, 2 * n))
        P[:n, :n] = A
        P[:n, n:] = np.eye(n)
        self._gen = F, P
        return F, P

    def maps(self, s: float) -> StepMaps:
        """The blocks of ``expm(F_i s)`` for a step ``s`` (cached by exact ``s``)."""
        if s not in self._seen and len(self._seen) < CACHE_SIZE:
            self._seen.add(s)
            self.computed += 1
        hit = self._cache.get(s)
        if hit is not None:
            return hit
        n = self.mats.n
        F, P = self._generators()
        EP = sla.expm(P * s)
        row = sla.expm(F * s)[:, n:2 * n]     # [Bx_i, Ad_i, Bd0_i, Bdi_i] per agent
        c = np.ascontiguousarray
        shared = np.concatenate([row[:, :, :n], row[:, :, 2 * n:3 * n]], axis=-1) \
            if self.held else row[:, :, :n]
        out = StepMaps(c(EP[:n, :] if self.held else EP[:n, :n]), c(row[:, :, n:2 * n]),
                       c(shared), c(row[:, :, 3 * n:]))
        if len(self._cache) >= CACHE_SIZE:
            self._cache.pop(next(iter(self._cache)))
        self._cache[s] = out
        return out

    def flow(self, x: Array, xhat: Array, s: float, d0: Array | None = None,
             dm: Array | None = None) -> tuple[Array, Array]:
        """Advance ``x`` (runs, n) and ``xhat`` (runs, p, n) exactly by ``s``.

        ``d0`` (runs, n) and ``dm`` (runs, p, m) are the held disturbances
        (required when ``held``); with known inputs, ``dm`` is (runs, p, m + q)
        and both come from :meth:`ObserverMatrices.with_inputs`.

        Examples
        --------
        >>> from multihop import design, examples
        >>> disc = Discretisation(ObserverMatrices.from_design(design(examples.paper())),
        ...                       held=False)
        >>> x, xh = disc.flow(np.ones((1, 4)), np.ones((1, 4, 4)), 0.1)
        >>> bool(np.allclose(xh, x[:, None, :]))   # zero error stays zero
        True
        """
        m = self.maps(s)
        if self.held:
            assert d0 is not None
            assert dm is not None
            u = np.concatenate([x, d0], axis=-1)          # shared by all agents: (x, d_0)
            xh = np.einsum("pab,rpb->rpa", m.Ad, xhat) + np.einsum("pab,rb->rpa", m.Bu, u)
            if dm.shape[-1]:
                xh += np.einsum("pab,rpb->rpa", m.Bdm, dm)
            return np.einsum("ab,rb->ra", m.plant, u), xh
        xh = np.einsum("pab,rpb->rpa", m.Ad, xhat) + np.einsum("pab,rb->rpa", m.Bu, x)
        return np.einsum("ab,rb->ra", m.plant, x), xh
