"""One agent's observer, on the engine's code path (no second implementation).

:class:`LocalObserver` restricts :class:`~multihop.simulation.engine.ObserverMatrices`
to agent ``i`` (its ``K_i``, ``B_i`` and the ``G_ij`` of the edges it receives)
and advances it with :class:`~multihop.simulation.engine.Discretisation` and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump`.

Held measurement
----------------
Between two samples the agent holds its measurement ``y`` (zero-order hold)
and integrates ``dxhat/dt = (A - K_i) xhat + B_i y`` exactly. This is the
engine's held flow with ``x = 0``, ``d_0 = 0`` and ``d_i = y``: then the
plant part stays zero and ``y_i = C_i 0 + d_i = y`` during the step, so
``xhat <- Ad_i xhat + Bdi_i y`` is exact. The replay (:mod:`.replay`) uses the
same maps for all agents at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..simulation.engine import Discretisation, ObserverMatrices

__all__ = ["LocalObserver", "held_flow"]

Array = NDArray[np.float64]


def held_flow(disc: Discretisation, xhat: Array, y: Array, s: float) -> Array:
    """Advance ``xhat`` (runs, p, n) by ``s`` with measurements ``y`` (runs, p, m) held."""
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
    senders : tuple of int
        Its in-neighbours, in edge order.
    receivers : tuple of int
        Its out-neighbours.

    Examples
    --------
    >>> from multihop.scenario import example_scenario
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
    """

    def __init__(self, mats: ObserverMatrices, index: int) -> None:
        into = mats.edges_into[index]
        k = into.size
        self.index = index
        self.n = mats.n
        self.m = int(mats.m[index])
        self.width = int(mats.B.shape[2])
        self.senders = tuple(int(s) for s in mats.senders[into])
        self.receivers = tuple(int(r) for r in mats.receivers[mats.senders == index])
        self._edge = {j: e for e, j in enumerate(self.senders)}
        self.mats = ObserverMatrices(
            mats.A, mats.K[index:index + 1], mats.B[index:index + 1], mats.m[index:index + 1],
            mats.G[into], np.zeros(k, dtype=np.int64), mats.senders[into],
            (np.arange(k, dtype=np.int64),))
        self.disc = Discretisation(self.mats, held=True)

    def flow(self, xhat: Array, y: Array, s: float) -> Array:
        """``xhat`` (n,) after ``s`` seconds with the sample ``y`` (m_i,) held."""
        ym = np.zeros((1, 1, self.width))
        ym[0, 0, : self.m] = y
        return held_flow(self.disc, xhat[None, None], ym, s)[0, 0]

    def flow_steps(self, xhat: Array, Y: Array, s: float) -> Array:
        """The estimates after each of ``len(Y)`` steps of ``s``, ``Y[k]`` held on step ``k``.

        The same step map as :meth:`flow` (the blocks ``Ad_i``, ``Bdi_i`` of
        :meth:`~multihop.simulation.engine.Discretisation.maps`), applied row by
        row: ``xhat <- Ad_i xhat + Bdi_i y``.

        Parameters
        ----------
        xhat : ndarray, shape (n,)
        Y : ndarray, shape (S, m_i)
        s : float

        Returns
        -------
        ndarray, shape (S, n)
        """
        maps = self.disc.maps(s)
        Ad, Bd = maps.Ad[0], maps.Bdm[0][:, : self.m]
        Y = np.asarray(Y, dtype=float)
        Y = Y.reshape(Y.shape[0], self.m)           # (S, 0) for a relay: never reshape(-1, 0)
        out = np.empty((Y.shape[0], self.n))
        x = np.asarray(xhat, dtype=float)
        if self.m:
            drive = Y @ Bd.T
            for k in range(Y.shape[0]):
                x = Ad @ x + drive[k]
                out[k] = x
        else:
            for k in range(Y.shape[0]):
                x = Ad @ x
                out[k] = x
        return out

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
