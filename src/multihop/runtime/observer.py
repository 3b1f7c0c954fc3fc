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

import numpy as np
from numpy.typing import NDArray

from ..simulation.engine import Discretisation, ObserverMatrices

__all__ = ["FLOW_BLOCK", "LocalObserver", "held_flow"]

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
        self._powers: dict[float, tuple[Array, Array]] = {}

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
        :data:`FLOW_BLOCK` steps at a time:
        ``xhat_k = Ad_i^{k+1} xhat_0 + sum_{j <= k} Ad_i^{k-j} [Bdi_i | Bui_i] z_j``
        (the powers and the block-Toeplitz sum computed once), so a period
        costs a few small products instead of one per step. The result equals
        the step-by-step map to rounding, and is a fixed sequence of float
        operations given ``xhat``, ``Y`` and ``U`` (the replay repeats it bit for bit).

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
        Y = np.asarray(Y, dtype=float)
        S = Y.shape[0]
        Y = Y.reshape(S, self.m)                    # (S, 0) for a relay: never reshape(-1, 0)
        if self.q:
            Uz = np.zeros((S, self.q)) if U is None else np.asarray(U, dtype=float
                                                                     ).reshape(S, self.q)
            Z = np.concatenate([Y, Uz], axis=1)
        else:
            Z = Y
        P, Tm = self._composed(s)
        n, w, L = self.n, Z.shape[1], FLOW_BLOCK
        out = np.empty((S, n))
        x = np.asarray(xhat, dtype=float)
        for a in range(0, S, L):
            r = min(L, S - a)
            X = P[:r] @ x
            if w:
                X += (Tm[: r * n, : r * w] @ Z[a:a + r].reshape(-1)).reshape(r, n)
            out[a:a + r] = X
            x = X[-1]
        return out

    def _composed(self, s: float) -> tuple[Array, Array]:
        hit = self._powers.get(s)
        if hit is not None:
            return hit
        maps = self.disc.maps(s)
        own = maps.Bdm[0]                            # [Bdi_i (m, padded) | Bui_i (q)]
        Ad = maps.Ad[0]
        Bd = np.concatenate([own[:, : self.m], own[:, self.width:self.width + self.q]], axis=1)
        n, m, L = self.n, self.m + self.q, FLOW_BLOCK
        P = np.empty((L, n, n))
        AB = np.empty((L, n, m))          # Ad^k Bd
        P[0], AB[0] = Ad, Bd
        for k in range(1, L):
            P[k] = Ad @ P[k - 1]
            AB[k] = Ad @ AB[k - 1]
        Tm = np.zeros((L * n, L * m))
        for k in range(L):
            for j in range(k + 1):
                Tm[k * n:(k + 1) * n, j * m:(j + 1) * m] = AB[k - j]
        if len(self._powers) >= 8:
            self._powers.pop(next(iter(self._powers)))
        self._powers[s] = (P, Tm)
        return P, Tm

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
