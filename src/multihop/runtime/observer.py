"""One agent's observer, on the engine's code path (no second implementation).

:class:`LocalObserver` restricts :class:`~multihop.simulation.engine.ObserverMatrices`
to agent ``i`` (its ``K_i``, ``B_i``, ``B_i^u`` and the ``G_ij`` of the edges it
receives), as :class:`multihop.agent_observer.AgentObserver` does, and advances
it with :class:`~multihop.simulation.engine.Discretisation` and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump`.

Held measurement and inputs
---------------------------
Between two samples the agent holds its measurement ``y`` and its known
inputs ``u`` (zero-order hold) and integrates
``dxhat/dt = (A - K_i) xhat + B_i y + B_i^u u`` exactly, with
``B_i^u = B diag(known_i)`` (:attr:`ObserverMatrices.Bknown`: the inputs it
does not know enter its error as a disturbance). This is the engine's held
flow with ``x = 0``, ``d_0 = 0`` and the agent's own input ``(d_i, u) = (y, u)``
(:meth:`~multihop.simulation.engine.ObserverMatrices.with_inputs`): then the
plant part stays zero and ``y_i = C_i 0 + d_i = y`` during the step, so
``xhat <- Ad_i xhat + Bdi_i y + Bui_i u`` is exact. The replay (:mod:`.replay`)
runs the same objects on the recorded samples and inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..simulation.engine import Discretisation, ObserverMatrices

__all__ = ["FLOW_BLOCK", "LocalObserver", "ObserverGroup", "composed_flow", "held_flow"]

Array = NDArray[np.float64]
#: steps composed into one product by :meth:`LocalObserver.flow_steps`
FLOW_BLOCK = 32


def held_flow(disc: Discretisation, xhat: Array, y: Array, s: float) -> Array:
    """Advance ``xhat`` (runs, p, n) by ``s`` with ``y`` (runs, p, w) held.

    ``w`` is the agents' own input width (:attr:`ObserverMatrices.own_width`):
    the measurements zero padded to ``m = max_i m_i``, then the ``q`` known inputs.
    """
    R, n = xhat.shape[0], disc.mats.n
    zero = np.zeros((R, n))
    return disc.flow(zero, xhat, s, zero, y)[1]


def composed_flow(PT: Array, xhat: Array, Z: Array) -> Array:
    """Flow ``K`` agents' estimates over ``S`` held steps with their composed maps.

    Parameters
    ----------
    PT : ndarray, shape (K, L n, n + L w)
        Each agent's :meth:`LocalObserver.composed` (``L`` = :data:`FLOW_BLOCK`).
    xhat : ndarray, shape (K, n)
        The estimates at the start.
    Z : ndarray, shape (K, S, w)
        The held ``z = (y, u)`` of each agent and step.

    Returns
    -------
    ndarray, shape (K, S, n)
        ``xhat`` after each step: blocks of ``L`` steps are one product
        ``[P | T] (xhat_0, z_0 .. z_{L-1})`` per agent, one batched ``matmul``
        for all ``K``. Each agent's slice is the same BLAS call whatever ``K`` is,
        so an agent flowed in a batch and alone (the replay) agree bit for bit.

    Examples
    --------
    >>> PT = np.array([[[0.5, 1.0]]])        # n = 1, L = 1: x <- x / 2 + z
    >>> composed_flow(PT[:, :, :], np.array([[2.0]]), np.ones((1, 1, 1))).tolist()
    [[[2.0]]]
    """
    K, S, w = Z.shape
    n = xhat.shape[1]
    L = PT.shape[1] // n if n else 1
    out = np.empty((K, S, n))
    x = xhat
    v = np.empty((K, n + L * w, 1))
    for a in range(0, S, L):
        r = min(L, S - a)
        c = n + r * w
        v[:, :n, 0] = x
        v[:, n:c, 0] = Z[:, a:a + r].reshape(K, r * w)
        X = (PT[:, : r * n, :c] @ v[:, :c]).reshape(K, r, n)
        out[:, a:a + r] = X
        x = X[:, -1]
    return out


class LocalObserver:
    """The observer of agent ``index``.

    Parameters
    ----------
    mats : ObserverMatrices
        Of the full design.
    index : int

    Attributes
    ----------
    q : int
        Number of the plant's known inputs (0 without ``B``).
    senders : tuple of int
        Its in-neighbours, in edge order.
    receivers : tuple of int
        Its out-neighbours.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.gains import design
    >>> mats = ObserverMatrices.from_design(design(example_scenario("paper")))
    >>> obs = LocalObserver(mats, 1)
    >>> obs.senders, obs.receivers
    ((0,), (2,))
    >>> xh = obs.flow(np.zeros(4), np.array([1.0]), 0.001)
    >>> bool(xh[1] > 0)             # y = x_2 = 1 pulls the estimate of x_2 up
    True
    >>> obs.jump(xh, {0: xh}).tolist() == xh.tolist()   # agreement: no correction
    True

    With known inputs (``dx/dt = A x + B u``) the flow copies ``B_i^u u``, as the
    agent's :class:`~multihop.agent_observer.AgentObserver` does:

    >>> from multihop.io.scenario import example_scenario
    >>> d = design(example_scenario("robots"))
    >>> robots = LocalObserver(ObserverMatrices.from_design(d), 0)
    >>> robots.q
    2
    >>> xh = robots.flow(np.zeros(4), np.zeros(1), 0.1, np.array([1.0, 0.0]))
    >>> bool(np.array_equal(xh, d.agent("r1").flow([0.0], [1.0, 0.0], 0.1)))
    True
    """

    def __init__(self, mats: ObserverMatrices, index: int) -> None:
        into = mats.edges_into[index]
        k = into.size
        self.index = index
        self.n = mats.n
        self.m = int(mats.m[index])
        self.width = int(mats.B.shape[2])
        self.q = mats.q
        self.senders = tuple(int(s) for s in mats.senders[into])
        self.receivers = tuple(int(r) for r in mats.receivers[mats.senders == index])
        self._edge = {j: e for e, j in enumerate(self.senders)}
        self.mats = ObserverMatrices(
            mats.A, mats.K[index:index + 1], mats.B[index:index + 1], mats.m[index:index + 1],
            mats.G[into], np.zeros(k, dtype=np.int64), mats.senders[into],
            (np.arange(k, dtype=np.int64),), mats.Bplant,
            None if mats.Bknown is None else mats.Bknown[index:index + 1])
        self.disc = Discretisation(self.mats, held=True)
        self._powers: dict[float, Array] = {}

    def flow(self, xhat: Array, y: Array, s: float, u: Array | None = None) -> Array:
        """``xhat`` (n,) after ``s`` seconds with the sample ``y`` (m_i,) and ``u`` (q,) held.

        ``u`` is the whole input vector (None: zero); the entries of inputs
        this agent does not know are not used.
        """
        ym = np.zeros((1, 1, self.width + self.q))
        ym[0, 0, : self.m] = y
        if self.q and u is not None:
            ym[0, 0, self.width:] = u
        return held_flow(self.disc, xhat[None, None], ym, s)[0, 0]

    def flow_steps(self, xhat: Array, Y: Array, s: float, U: Array | None = None) -> Array:
        """The estimates after each of ``len(Y)`` steps of ``s``, ``(Y[k], U[k])`` held on step k.

        The step map of :meth:`flow` (the blocks ``Ad_i``, ``Bdi_i``, ``Bui_i``
        of :meth:`~multihop.simulation.engine.Discretisation.maps`),
        ``xhat <- Ad_i xhat + [Bdi_i | Bui_i] z`` with ``z = (y, u)``, composed over
        :data:`FLOW_BLOCK` steps at a time (:func:`composed_flow`), so a period
        costs a few small products instead of one per step. The result equals
        the step-by-step map to rounding, and is a fixed sequence of float
        operations given ``xhat``, ``Y`` and ``U``: the replay repeats it bit for
        bit, and :class:`ObserverGroup` performs the same operations for each
        agent of a batch.

        Parameters
        ----------
        xhat : ndarray, shape (n,)
        Y : ndarray, shape (S, m_i)
        s : float
        U : ndarray, shape (S, q), optional
            The whole input vector on each step (None: zero).

        Returns
        -------
        ndarray, shape (S, n)
        """
        Z = self.held_inputs(Y, U)
        return composed_flow(self.composed(s)[None],
                             np.asarray(xhat, dtype=float)[None], Z[None])[0]

    def held_inputs(self, Y: Array, U: Array | None = None) -> Array:
        """``z = (y, u)`` of each step, shape (S, m_i + q): what :meth:`flow_steps` holds."""
        Y = np.asarray(Y, dtype=float)
        S = Y.shape[0]
        Y = Y.reshape(S, self.m)                    # (S, 0) for a relay: never reshape(-1, 0)
        if not self.q:
            return Y
        Uz = np.zeros((S, self.q)) if U is None else np.asarray(U, dtype=float).reshape(S, self.q)
        return np.concatenate([Y, Uz], axis=1)

    def composed(self, s: float) -> Array:
        """``[P | T]`` of :func:`composed_flow` for steps of ``s``, shape (L n, n + L w).

        Row block ``k`` (``k = 0 .. L - 1``, ``L`` = :data:`FLOW_BLOCK`) maps
        ``(xhat_0, z_0, ..., z_{L-1})`` to ``xhat_{k+1}``:
        ``[Ad^{k+1} | Ad^k Bd, Ad^{k-1} Bd, ..., Bd, 0, ..., 0]`` with
        ``Bd = [Bdi_i | Bui_i]`` (``w = m_i + q`` columns per step).
        """
        hit = self._powers.get(s)
        if hit is not None:
            return hit
        maps = self.disc.maps(s)
        own = maps.Bdm[0]                            # [Bdi_i (m, padded) | Bui_i (q)]
        Ad = maps.Ad[0]
        Bd = np.concatenate([own[:, : self.m], own[:, self.width:self.width + self.q]], axis=1)
        n, w, L = self.n, self.m + self.q, FLOW_BLOCK
        P = np.empty((L, n, n))
        AB = np.empty((L, n, w))          # Ad^k Bd
        P[0], AB[0] = Ad, Bd
        for k in range(1, L):
            P[k] = Ad @ P[k - 1]
            AB[k] = Ad @ AB[k - 1]
        PT = np.zeros((L * n, n + L * w))
        for k in range(L):
            PT[k * n:(k + 1) * n, :n] = P[k]
            for j in range(k + 1):
                PT[k * n:(k + 1) * n, n + j * w:n + (j + 1) * w] = AB[k - j]
        if len(self._powers) >= 8:
            self._powers.pop(next(iter(self._powers)))
        self._powers[s] = PT
        return PT

    def jump(self, xhat: Array, messages: dict[int, Array]) -> Array:
        """Eq. (8) for agent ``i`` with the estimates received, ``{sender: xhat_j}``."""
        if not messages:
            return xhat
        senders = sorted(messages, key=self._edge.__getitem__)
        edges = np.array([self._edge[j] for j in senders], dtype=np.int64)
        msgs = np.stack([messages[j] for j in senders])[None]
        return self.mats.jump(xhat[None, None], edges, msgs)[0, 0]

    def accepts(self, sender: int) -> bool:
        """True if ``sender`` is an in-neighbour."""
        return sender in self._edge


class ObserverGroup:
    """The observers of the agents of one process, flowed and jumped as one batch.

    The agents are split by the width ``w = m_i + q`` of their held input (all
    of one width in a typical network); each part flows in one
    :func:`composed_flow` call, and every agent's jump is one call of
    :meth:`~multihop.simulation.engine.ObserverMatrices.jump` on the edges into
    the group. Per agent these are the float operations of
    :meth:`LocalObserver.flow_steps` and :meth:`LocalObserver.jump`: the
    simulator's maps, one code path, the batch only removes per-call overhead.

    Parameters
    ----------
    observers : sequence of LocalObserver
        Of one design, in the group's order.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.gains import design
    >>> mats = ObserverMatrices.from_design(design(example_scenario("paper")))
    >>> obs = [LocalObserver(mats, i) for i in range(4)]
    >>> group = ObserverGroup(obs)
    >>> X0 = np.arange(16.0).reshape(4, 4)
    >>> Z = [np.ones((40, o.m)) for o in obs]
    >>> out = group.flow_steps(X0, Z, 0.001)
    >>> all(np.array_equal(out[i], obs[i].flow_steps(X0[i], Z[i], 0.001)) for i in range(4))
    True
    >>> got = group.jump(X0, [{3: X0[3]}, {}, {1: X0[1]}, {2: X0[2]}])
    >>> bool(np.array_equal(got[0], obs[0].jump(X0[0], {3: X0[3]})))
    True
    """

    def __init__(self, observers: Sequence[LocalObserver]) -> None:
        self.observers = tuple(observers)
        if not self.observers:
            raise ValueError("an ObserverGroup needs at least one observer")
        widths: dict[int, list[int]] = {}
        for k, o in enumerate(self.observers):
            widths.setdefault(o.m + o.q, []).append(k)
        #: width -> positions in the group
        self.parts = {w: np.array(ks, dtype=np.int64) for w, ks in widths.items()}
        self.n = self.observers[0].n
        self._stack: dict[tuple[float, int], Array] = {}
        # the edges into the group, each agent's in its own edge order; receivers local
        G: list[Array] = []
        recv: list[int] = []
        into: list[NDArray[np.int64]] = []
        for k, o in enumerate(self.observers):
            into.append(np.arange(len(recv), len(recv) + len(o.senders), dtype=np.int64))
            G.extend(o.mats.G)
            recv.extend([k] * len(o.senders))
        first = self.observers[0].mats
        n = self.n
        self.mats = ObserverMatrices(
            first.A, np.stack([o.mats.K[0] for o in self.observers]),
            np.zeros((len(self.observers), n, 0)),
            np.array([o.m for o in self.observers], dtype=np.int64),
            np.array(G, dtype=np.float64).reshape(-1, n, n), np.array(recv, dtype=np.int64),
            np.array([j for o in self.observers for j in o.senders], dtype=np.int64),
            tuple(into), first.Bplant, None)
        self._into = into

    def composed(self, s: float, w: int) -> Array:
        """The stacked :meth:`LocalObserver.composed` of the part of width ``w``."""
        hit = self._stack.get((s, w))
        if hit is None:
            hit = np.stack([self.observers[k].composed(s) for k in self.parts[w]])
            self._stack[s, w] = hit
        return hit

    def flow_steps(self, xhat: Array, Z: Sequence[Array], s: float) -> list[Array]:
        """Every agent's :meth:`LocalObserver.flow_steps`, in one product per width.

        Parameters
        ----------
        xhat : ndarray, shape (K, n)
        Z : sequence of ndarray, shape (S, m_k + q) each
            Each agent's held ``(y, u)`` (:meth:`LocalObserver.held_inputs`), all of
            the same number of steps ``S``.
        s : float

        Returns
        -------
        list of ndarray, shape (S, n) each
        """
        out: list[Array] = [np.empty(0)] * len(self.observers)
        for w, ks in self.parts.items():
            Zw = np.stack([np.asarray(Z[k], dtype=float) for k in ks])
            X = self.flow_part(w, np.asarray(xhat, dtype=float)[ks], Zw, s)
            for a, k in enumerate(ks):
                out[k] = X[a]
        return out

    def flow_part(self, w: int, xhat: Array, Z: Array, s: float) -> Array:
        """:func:`composed_flow` of the agents of width ``w`` (in :attr:`parts` order).

        ``xhat`` (K_w, n), ``Z`` (K_w, S, w); returns (K_w, S, n).
        """
        return composed_flow(self.composed(s, w), xhat, Z)

    def jump(self, xhat: Array, messages: Sequence[dict[int, Array]]) -> Array:
        """Eq. (8) for every agent (``messages[k]``: ``{sender: xhat_j}`` received by agent k)."""
        edges, msgs = [], []
        for k, got in enumerate(messages):
            o = self.observers[k]
            for j in sorted(got, key=o._edge.__getitem__):
                edges.append(int(self._into[k][o._edge[j]]))
                msgs.append(got[j])
        if not edges:
            return np.asarray(xhat, dtype=float)
        return self.mats.jump(np.asarray(xhat, dtype=float)[None],
                              np.array(edges, dtype=np.int64), np.stack(msgs)[None])[0]
