"""One agent's observer, to embed in your own loop, node or firmware (``design.agent(name)``).

An :class:`AgentObserver` is agent ``i`` of a design in **state coordinates**:

* flow ``dxhat/dt = A xhat + B_i^u u + L_i (y_i - C_i xhat)`` with
  ``L_i = W_{i,0} L_i^W`` (``n x m_i``; the design's own ``L_i`` is in the
  coordinates of ``W_{i,0}``) and ``B_i^u = B diag(known_i)`` (the inputs the
  agent knows);
* jump (eq. 8) ``xhat+ = xhat + sum_{j in N_i} G_ij (xhat_j - xhat_i)`` with
  ``G_ij = sum_r W_{i,r} N_{i,j,r} W_{j,r-1}^T``, as a function of the received
  messages;
* what it sends: to each out-neighbour ``k`` the projection ``P_kj xhat``
  with ``P_kj`` the stacked ``W_{j,r-1}^T`` of the hops ``r`` that ``k``
  corrects from it (the full estimate works too).

One code path
-------------
The matrices are :class:`~multihop.simulation.engine.ObserverMatrices`
restricted to agent ``i``, advanced by the engine's
:class:`~multihop.simulation.engine.Discretisation` (exact zero-order hold) and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump`, the maps
:func:`multihop.simulate` uses. ``flow(y, u, dt)`` holds ``y`` and ``u`` over
``dt``: the engine's held flow with ``x = 0``, ``d_0 = 0``, ``d_i = y``
(the plant part then stays zero and ``C_i x + d_i = y``), exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .exceptions import InvalidInputError
from .simulation.engine import DesignLike, Discretisation, ObserverMatrices


class _Design(DesignLike, Protocol):
    """What this view reads of a :class:`multihop.gains.ObserverDesign` (a protocol: the
    gains module builds this view, so it is not imported back)."""

    @property
    def period(self) -> float: ...


__all__ = ["AgentObserver", "Link", "agent_observer"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Link:
    """One received or sent message of an agent: who, and which projection of the estimate.

    Attributes
    ----------
    peer : str
        The sender (received links) or the receiver (sent links).
    projection : ndarray, shape (k, n)
        ``P``: the message is ``P xhat_sender`` (rows: ``W_{j,r-1}^T`` of the
        hops used, by increasing hop).
    weights : ndarray, shape (n, k)
        ``M = [W_{i,r} N_{i,j,r}]_r``: the receiver adds ``M (message - P xhat_i)``.
    gain : ndarray, shape (n, n)
        ``G_ij = M P`` (the form for full-estimate messages).
    hops : tuple of int
        The hops ``r`` in the order of the rows of ``projection``.
    """

    peer: str
    projection: Array
    weights: Array
    gain: Array
    hops: tuple[int, ...]


def _ro(a: ArrayLike) -> Array:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def _links(design: _Design, i: int) -> tuple[Link, ...]:
    """Received links of agent ``i``, in-neighbours in edge order."""
    sc, dec = design.scenario, design.decomposition
    n = sc.n
    out = []
    for j in sc.in_neighbours[i]:
        P, M, hops = [], [], []
        for g in design.N[i]:
            if g.sender != j or not g.gain.size:
                continue
            P.append(dec.agents[j].W[g.hop - 1].T)
            M.append(dec.agents[i].W[g.hop] @ g.gain)
            hops.append(g.hop)
        Pm = np.vstack(P) if P else np.zeros((0, n))
        Mm = np.hstack(M) if M else np.zeros((n, 0))
        out.append(Link(sc.names[j], _ro(Pm), _ro(Mm), _ro(Mm @ Pm), tuple(hops)))
    return tuple(out)


class AgentObserver:
    """Agent ``name`` of a design: matrices in state coordinates and a stepping API.

    Build it with ``design.agent(name)`` (:meth:`multihop.gains.ObserverDesign.agent`).
    The matrices are read-only; the estimate :attr:`xhat` is the one mutable
    thing, set by :meth:`reset`, :meth:`flow` and :meth:`jump`, as the
    ``x`` of a filterpy filter.

    Parameters
    ----------
    design : ObserverDesign
        The design the agent belongs to.
    name : str
        The agent's name in its scenario.

    Attributes
    ----------
    name : str
    index : int
        Position in the scenario.
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, q)
        ``B_i^u``: the plant's ``B`` with the columns of the inputs this agent
        does not know set to zero.
    C : ndarray, shape (m_i, n)
    L : ndarray, shape (n, m_i)
        The injection gain in state coordinates, ``W_{i,0} L_i``.
    period : float
        Exchange period ``T``.
    receives : tuple of Link
        One per in-neighbour (edge order).
    sends : tuple of Link
        One per out-neighbour: the projection it expects.
    xhat : ndarray, shape (n,)
        The current estimate (zeros after construction).

    Examples
    --------
    >>> from multihop.gains import design
    >>> from multihop import example_scenario
    >>> d = design(example_scenario("paper"))
    >>> obs = d.agent("2")
    >>> obs.L.shape, [k.peer for k in obs.receives], [k.peer for k in obs.sends]
    ((4, 1), ['1'], ['3'])
    >>> _ = obs.flow([1.0], [], 0.01)                 # y held for 10 ms
    >>> bool(obs.xhat[1] > 0)
    True
    >>> obs.jump({"1": obs.xhat}).tolist() == obs.xhat.tolist()   # agreement: no change
    True
    """

    def __init__(self, design: _Design, name: str) -> None:
        sc = design.scenario
        if name not in sc.index:
            raise InvalidInputError(f"unknown agent {name!r}; known agents:"
                                    f" {', '.join(map(repr, sc.names))}", "agent")
        i = sc.index[name]
        mats = ObserverMatrices.cached(design)
        into = mats.edges_into[i]
        k = into.size
        self.name, self.index, self.period = name, i, float(design.period)
        self.n, self.m, self.q = sc.n, sc.agents[i].m, mats.q
        self.states = sc.plant.state_names
        self._mats = ObserverMatrices(
            mats.A, mats.K[i:i + 1], mats.B[i:i + 1], mats.m[i:i + 1], mats.G[into],
            np.zeros(k, dtype=np.int64), mats.senders[into], (np.arange(k, dtype=np.int64),),
            mats.Bplant, None if mats.Bknown is None else mats.Bknown[i:i + 1])
        self._disc = Discretisation(self._mats, held=True)
        self.A = mats.A
        self.B = _ro(np.zeros((self.n, 0)) if mats.Bknown is None else mats.Bknown[i])
        self.C = _ro(sc.agents[i].C)
        self.L = _ro(mats.B[i][:, :self.m])
        self.receives = _links(design, i)
        self.sends = tuple(
            Link(sc.names[r], lk.projection, lk.weights, lk.gain, lk.hops)
            for r in range(sc.p) if i in sc.in_neighbours[r]
            for lk in _links(design, r) if lk.peer == name)
        self._edge = {lk.peer: e for e, lk in enumerate(self.receives)}
        self.xhat: Array = np.zeros(self.n)

    def __repr__(self) -> str:
        return (f"AgentObserver({self.name!r}, n={self.n}, m={self.m}, q={self.q},"
                f" receives={[lk.peer for lk in self.receives]},"
                f" sends={[lk.peer for lk in self.sends]})")

    # -- state ----------------------------------------------------------------------
    def reset(self, xhat: ArrayLike | None = None) -> Array:
        """Set the estimate (``None``: zeros) and return it."""
        x = np.zeros(self.n) if xhat is None else np.asarray(xhat, dtype=float).reshape(-1)
        if x.shape != (self.n,):
            raise InvalidInputError.at_field(f"of agent {self.name!r} has {x.size} entries;"
                                    f" expected n = {self.n}", "xhat")
        self.xhat = x.copy()
        return self.xhat

    # -- flow -----------------------------------------------------------------------
    def flow(self, y: ArrayLike, u: ArrayLike | None, dt: float) -> Array:
        """Advance :attr:`xhat` by ``dt`` with ``y`` (m_i,) and ``u`` (q,) held (exact ZOH).

        ``u`` is the whole input vector of the plant (``None`` or ``[]`` without
        inputs); the entries this agent does not know are not used.
        """
        yv = np.asarray(y, dtype=float).reshape(-1)
        if yv.shape != (self.m,):
            raise InvalidInputError.at_field(f"of agent {self.name!r} has {yv.size} entries;"
                                    f" expected m_i = {self.m}", "y")
        uv = np.zeros(self.q) if u is None else np.asarray(u, dtype=float).reshape(-1)
        if uv.shape != (self.q,):
            raise InvalidInputError.at_field(f"has {uv.size} entries; the plant has q = {self.q}"
                                    " input(s)", "u")
        if dt < 0:
            raise InvalidInputError.at_field(f"= {dt} must be >= 0", "dt")
        if dt == 0:
            return self.xhat
        width = self._mats.B.shape[2]
        own = np.zeros((1, 1, width + self.q))
        own[0, 0, :self.m] = yv
        own[0, 0, width:] = uv
        zero = np.zeros((1, self.n))
        self.xhat = self._disc.flow(zero, self.xhat[None, None], float(dt), zero, own)[1][0, 0]
        return self.xhat

    def step_maps(self, dt: float) -> tuple[Array, Array, Array]:
        """``(Ad, By, Bu)``: ``xhat(dt) = Ad xhat + By y + Bu u`` with ``y``, ``u`` held."""
        m = self._disc.maps(float(dt))
        own = m.Bdm[0]
        width = self._mats.B.shape[2]
        return m.Ad[0], own[:, :self.m], own[:, width:]

    # -- jump -----------------------------------------------------------------------
    def jump(self, messages: Mapping[str, ArrayLike]) -> Array:
        """Eq. (8) with the messages received, ``{sender: xhat_j}`` or ``{sender: P xhat_j}``.

        A message of ``n`` entries is the sender's estimate; one of
        ``len(projection)`` entries its projection (:attr:`receives`). Missing
        senders (lost messages) contribute nothing.
        """
        if not messages:
            return self.xhat
        unknown = [s for s in messages if s not in self._edge]
        if unknown:
            raise InvalidInputError(
                f"agent {self.name!r} receives from {[lk.peer for lk in self.receives]};"
                f" got messages from {unknown}", "messages")
        full = {}
        for s, msg in messages.items():
            v = np.asarray(msg, dtype=float).reshape(-1)
            lk = self.receives[self._edge[s]]
            if v.size == self.n:
                full[s] = v
            elif v.size == lk.projection.shape[0]:
                # the rows of P are orthonormal (W_{j,r-1} of distinct hops), so with
                # m = x + P^T (v - P x): G (m - x) = M P P^T (v - P x) = M (v - P x)
                full[s] = self.xhat + lk.projection.T @ (v - lk.projection @ self.xhat)
            else:
                raise InvalidInputError(
                    f"message from {s!r} to {self.name!r} has {v.size} entries; expected"
                    f" n = {self.n} or its projection ({lk.projection.shape[0]})", "messages")
        senders = sorted(full, key=self._edge.__getitem__)
        edges = np.array([self._edge[s] for s in senders], dtype=np.int64)
        msgs = np.stack([full[s] for s in senders])[None]
        self.xhat = self._mats.jump(self.xhat[None, None], edges, msgs)[0, 0]
        return self.xhat

    def message(self, receiver: str) -> Array:
        """What to send ``receiver`` now: ``P xhat`` (:attr:`sends`)."""
        for lk in self.sends:
            if lk.peer == receiver:
                return lk.projection @ self.xhat
        raise InvalidInputError(f"agent {self.name!r} sends to"
                                f" {[lk.peer for lk in self.sends]}; not to {receiver!r}",
                                "receiver")

    # -- views ----------------------------------------------------------------------
    def to_statespace(self) -> Any:
        """The flow as a :class:`control.StateSpace`: inputs ``[y_i; u]``, output ``xhat``.

        ``A - L C``, ``[L, B]``, ``I``, ``0``; the jump is not part of it.

        Examples
        --------
        >>> from multihop.gains import design
        >>> from multihop import example_scenario
        >>> sys = design(example_scenario("paper")).agent("1").to_statespace()
        >>> sys.nstates, sys.ninputs, sys.noutputs
        (4, 1, 4)
        """
        import control

        return control.ss(self.A - self.L @ self.C, np.hstack([self.L, self.B]),
                          np.eye(self.n), np.zeros((self.n, self.m + self.q)),
                          inputs=[f"y{k}" for k in range(self.m)]
                          + [f"u{k}" for k in range(self.q)],
                          outputs=list(self.states), name=f"agent_{self.name}")


def agent_observer(design: _Design, name: str) -> AgentObserver:
    """:class:`AgentObserver` of agent ``name`` (what ``design.agent(name)`` returns)."""
    return AgentObserver(design, name)
