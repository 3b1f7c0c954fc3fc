"""Multi-hop decomposition and collective alpha-detectability (paper Sec. III-A).

For agent ``i`` and hop ``r`` the observable subspace of ``(C_{i,r}, A)`` is

    O_{i,0} = obs(C_i, A),    O_{i,r} = O_{i,r-1} + sum_{j in N_i} O_{j,r-1},

because the observable subspace of a stacked output matrix is the sum of the
members' observable subspaces. The stacked ``C_{i,r}`` (which grows like
``2^r`` rows on a ring) is never formed. ``W_{i,r}`` is an orthonormal basis of
``O_{i,r}`` minus ``O_{i,r-1}`` (``Obar_{i,r-1} ∩ O_{i,r}``, which equals the
orthogonal complement of ``O_{i,r-1}`` in ``O_{i,r}`` since the subspaces are
nested), and ``W_{i,l_i+1}`` spans ``Obar_{i,l_i} = O_{i,l_i}^⊥``.

``l_i`` is the *smallest* hop at which ``(C_{i,l_i}, A)`` is alpha-detectable:
every eigenvalue of ``A`` restricted to the (A-invariant) unobservable subspace
has real part ``< -alpha`` *strictly*. A real part within
``EIG_RTOL * max(1, ||A||)`` of ``-alpha`` counts as *at* ``-alpha`` and fails.

Since ``O_{i,r} ⊇ O_{j,r-1}`` for ``j in N_i``, an agent is detectable at most
one hop after each of its in-neighbours: ``l_i <= l_j + 1``. Hence the jump of
agent ``i`` at hop ``r <= l_i`` only ever uses ``W_{j,r-1}`` with
``r - 1 <= l_j`` — a fact the paper uses without stating; it is asserted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .diagnosis import not_detectable
from .exceptions import InvalidInputError
from .model import Scenario
from .subspaces import DEFAULT_RTOL, RankDecision, complement, extend_basis, observable_subspace

__all__ = ["EIG_RTOL", "AgentDecomposition", "Decomposition", "HopIteration", "best_rate",
           "decompose", "iterate_hops"]

EIG_RTOL = 1e-9

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AgentDecomposition:
    """Multi-hop decomposition of one agent.

    Attributes
    ----------
    name : str
    index : int
        Position in the scenario's agent list.
    hops : int
        ``l_i``, the smallest alpha-detectable hop.
    W : tuple of ndarray
        ``W_{i,0}, ..., W_{i,l_i}, W_{i,l_i+1}``; ``W[r]`` has shape
        ``(n, n_{i,r})`` (possibly 0 columns); together orthogonal.
    observable_dims : tuple of int
        ``dim O_{i,r}`` for ``r = 0..l_i``.
    unobservable_eigenvalues : ndarray
        Eigenvalues of ``A`` on ``Obar_{i,l_i}`` (all with real part < -rate).
    margin : float
        ``-max Re(unobservable eigenvalues) - rate`` (``inf`` when nothing is
        left unobservable): how much faster than required the leftover decays.
    decisions : tuple of RankDecision
        Every rank decision taken for this agent, with its singular-value gap.
    """

    name: str
    index: int
    hops: int
    W: tuple[Array, ...]
    observable_dims: tuple[int, ...]
    unobservable_eigenvalues: NDArray[np.complex128]
    margin: float
    decisions: tuple[RankDecision, ...]

    @property
    def dims(self) -> tuple[int, ...]:
        """Number of columns of each ``W_{i,r}``, ``r = 0..l_i+1``."""
        return tuple(int(w.shape[1]) for w in self.W)

    @property
    def basis(self) -> Array:
        """``W_i = [W_{i,0}, ..., W_{i,l_i+1}]``, an orthogonal n x n matrix."""
        return np.hstack(self.W)


@dataclass(frozen=True)
class Decomposition:
    """Result of :func:`decompose`.

    Attributes
    ----------
    scenario : Scenario
    rate : float
        The alpha used to choose ``l_i``.
    agents : tuple of AgentDecomposition
        In scenario order.
    best_rate : float
        Supremum of the rates this network can be certified for (see
        :func:`best_rate`).
    rtol : float
        Relative rank tolerance used (see :mod:`multihop.subspaces`).
    """

    scenario: Scenario
    rate: float
    agents: tuple[AgentDecomposition, ...]
    best_rate: float
    rtol: float

    @property
    def hops(self) -> tuple[int, ...]:
        """``(l_1, ..., l_p)``."""
        return tuple(a.hops for a in self.agents)

    @property
    def max_hop(self) -> int:
        """``lbar = max_i (l_i + 1)``, the deepest hop index of the error coordinates."""
        return max(a.hops + 1 for a in self.agents)

    @property
    def min_gap(self) -> float:
        """Smallest singular-value gap over all rank decisions."""
        return min((d.gap for a in self.agents for d in a.decisions), default=math.inf)

    def __getitem__(self, name: str) -> AgentDecomposition:
        """The decomposition of the agent called ``name``."""
        try:
            return self.agents[self.scenario.index[name]]
        except KeyError:
            raise KeyError(
                f"unknown agent {name!r}; known agents: {', '.join(self.scenario.names)}"
            ) from None


@dataclass(frozen=True)
class HopIteration:
    """The hop iteration ``O_{i,r} = O_{i,r-1} + sum_j O_{j,r-1}`` run to its fixed point.

    Per agent ``i`` and round ``r = 0, 1, ...`` (the last round adds nothing):
    what :func:`decompose` and :func:`best_rate` read, and the sampled-data
    baseline (:mod:`multihop.baselines.dt_multihop`, the same iteration on
    ``(C_i, e^{AT})``).

    Attributes
    ----------
    O : tuple of ndarray
        Orthonormal basis of the subspace agent ``i`` observes at the fixed point.
    W : tuple of tuple of ndarray
        ``W_{i,r}``: the directions agent ``i`` gains in round ``r``.
    dims : tuple of tuple of int
        ``dim O_{i,r}``.
    decisions : tuple of tuple of RankDecision
        The rank decisions of each round, with their gaps.
    unobs : tuple of tuple of ndarray
        Eigenvalues of ``A`` left unobservable by agent ``i`` after round ``r``.
    """

    O: tuple[Array, ...]
    W: tuple[tuple[Array, ...], ...]
    dims: tuple[tuple[int, ...], ...]
    decisions: tuple[tuple[RankDecision, ...], ...]
    unobs: tuple[tuple[NDArray[np.complex128], ...], ...]


def _unobservable_eigs(A: Array, Q: Array) -> NDArray[np.complex128]:
    Wc = complement(Q)
    if Wc.shape[1] == 0:
        return np.zeros(0, dtype=complex)
    return np.linalg.eigvals(Wc.T @ A @ Wc).astype(complex)


def _slowest(eigs: NDArray[np.complex128]) -> float:
    return float(np.max(eigs.real)) if eigs.size else -math.inf


def iterate_hops(scenario: Scenario, rtol: float = DEFAULT_RTOL) -> HopIteration:
    """Run ``O_{i,r} = O_{i,r-1} + sum_j O_{j,r-1}`` up to its fixed point.

    The fixed point is reached after at most ``n * p`` rounds: a round in which
    no agent gains a direction repeats forever.

    Parameters
    ----------
    scenario : Scenario
        The plant, the agents' sensors and the network.
    rtol : float
        Relative tolerance of the rank decisions (:mod:`multihop.subspaces`).

    Returns
    -------
    HopIteration
        Per agent and hop: the observable subspace, the new directions ``W_{i,r}``,
        their dimensions and the rank decisions.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> it = iterate_hops(example_scenario("paper"))
    >>> [d[-1] for d in it.dims]          # every agent ends up seeing the whole state
    [4, 4, 4, 4]
    """
    A = scenario.plant.A
    O: list[Array] = []
    W: list[list[Array]] = []
    dims: list[list[int]] = []
    decisions: list[list[RankDecision]] = []
    unobs: list[list[NDArray[np.complex128]]] = []
    for ag in scenario.agents:
        Q, decs = observable_subspace(ag.C, A, rtol=rtol, what=f"agent '{ag.name}' hop 0")
        O.append(Q)
        W.append([Q])
        dims.append([Q.shape[1]])
        decisions.append(list(decs))
        unobs.append([_unobservable_eigs(A, Q)])
    r = 0
    while True:
        r += 1
        newO: list[Array] = []
        changed = False
        for i, ag in enumerate(scenario.agents):
            nb = scenario.in_neighbours[i]
            V = np.hstack([O[j] for j in nb]) if nb else np.zeros((scenario.n, 0))
            Wr, dec = extend_basis(O[i], V, rtol=rtol,
                                   what=f"agent '{ag.name}' hop {r}: new directions")
            decisions[i].append(dec)
            Q = np.hstack([O[i], Wr])
            changed |= Wr.shape[1] > 0
            newO.append(Q)
            W[i].append(Wr)
            dims[i].append(Q.shape[1])
            unobs[i].append(_unobservable_eigs(A, Q) if Wr.shape[1] else unobs[i][-1])
        O = newO
        if not changed:
            break
    return HopIteration(tuple(O), tuple(map(tuple, W)), tuple(map(tuple, dims)),
                        tuple(map(tuple, decisions)), tuple(map(tuple, unobs)))


def _eig_tol(scenario: Scenario) -> float:
    return EIG_RTOL * max(1.0, float(np.linalg.norm(scenario.plant.A, 2)))


def best_rate(scenario: Scenario, *, rtol: float = DEFAULT_RTOL) -> float:
    """The fastest rate this network can certify: ``min_i -max Re(leftover eigenvalues)``.

    Runs the hop iteration to its fixed point (the subspaces every agent can
    ever observe) and returns ``min_i min_lambda -Re(lambda)`` over the
    eigenvalues left unobservable at the fixed point. The network is
    collectively alpha-detectable for every ``alpha < best_rate`` and for no
    ``alpha >= best_rate`` (the supremum is not attained); ``inf`` when every
    agent eventually observes the whole state (then any rate is achievable by
    the gains), ``<= 0`` when no positive rate is achievable.

    Parameters
    ----------
    scenario : Scenario
        Plant, sensors and network (the design request is not used).
    rtol : float
        Relative rank tolerance (see :mod:`multihop.subspaces`).

    Returns
    -------
    float
        The supremum of the achievable rates (``inf`` when unbounded).

    Examples
    --------
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> A = [[-3.0, 0.0], [0.0, 1.0]]
    >>> s = Scenario(Plant(A), (Agent("a", [[0.0, 1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> best_rate(s)
    3.0
    """
    return _best_rate(iterate_hops(scenario, rtol))


def _best_rate(st: HopIteration) -> float:
    return min(-_slowest(u[-1]) for u in st.unobs) + 0.0  # + 0.0: no '-0'


def decompose(
    scenario: Scenario, rate: float | None = None, *, rtol: float = DEFAULT_RTOL
) -> Decomposition:
    """Multi-hop decomposition of every agent for the rate ``alpha``.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request.
    rate : float, optional
        alpha; defaults to ``scenario.design.rate``.
    rtol : float
        Relative rank tolerance (see :mod:`multihop.subspaces`).

    Returns
    -------
    Decomposition

    Raises
    ------
    NotDetectableError
        If the plant is not collectively alpha-detectable: the message names
        every failing agent, its unobservable eigenvalues that are not faster
        than ``-alpha``, and the best achievable rate.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> dec = decompose(example_scenario("paper"))
    >>> dec.hops
    (1, 2, 1, 2)
    >>> dec["2"].dims
    (2, 0, 2, 0)
    """
    alpha = scenario.design.rate if rate is None else float(rate)
    if not (math.isfinite(alpha) and alpha > 0):
        raise InvalidInputError(f"`rate` must be a finite number > 0; got {alpha}", "design.rate")
    etol = _eig_tol(scenario)

    def detectable_at(eigs: NDArray[np.complex128]) -> bool:
        return _slowest(eigs) < -alpha - etol

    st = iterate_hops(scenario, rtol)
    sup = _best_rate(st)
    hops = [next((r for r, u in enumerate(us) if detectable_at(u)), None) for us in st.unobs]
    if any(h is None for h in hops):
        raise not_detectable(scenario.names,
                             np.linalg.eigvals(scenario.plant.A).astype(np.complex128),
                             [u[0] for u in st.unobs], [u[-1] for u in st.unobs], st.dims,
                             hops, alpha, etol, sup)
    agents = []
    for i, ag in enumerate(scenario.agents):
        l_i = next(r for r, u in enumerate(st.unobs[i]) if detectable_at(u))
        Ws = [*st.W[i][: l_i + 1]]
        Ws.append(complement(np.hstack(Ws)))
        eigs = st.unobs[i][l_i]
        agents.append(AgentDecomposition(
            name=ag.name, index=i, hops=l_i, W=tuple(_readonly(w) for w in Ws),
            observable_dims=tuple(st.dims[i][: l_i + 1]),
            unobservable_eigenvalues=eigs,
            margin=-_slowest(eigs) - alpha,
            decisions=tuple(st.decisions[i][: l_i + 1]),
        ))
    for i, a in enumerate(agents):
        for j in scenario.in_neighbours[i]:
            assert a.hops <= agents[j].hops + 1, "l_i <= l_j + 1 violated"  # see module doc
    return Decomposition(scenario, alpha, tuple(agents), sup, rtol)


def _readonly(a: Array) -> Array:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a
