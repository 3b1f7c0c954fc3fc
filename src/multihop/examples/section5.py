"""The paper's Section V example, built in Python (the twin of ``paper.toml``).

Two harmonic oscillators (1 and 2 rad/s, ``n = 4``), four agents with
``C_i = e_i^T`` (agent ``i`` measures state ``i``), a directed ring
``1 -> 2 -> 3 -> 4 -> 1`` exchanging every ``T = 0.1`` s, requested rate
``alpha = 1`` and local abscissa ``-5 alpha``. No agent can reconstruct the
state alone: agents 1 and 2 see the first oscillator, 3 and 4 the second.

References
----------
Bertollo, Millán, Orihuela, Seuret and Zaccarian, "Distributed hybrid observer
with prescribed convergence rate for a linear plant using multi-hop
decomposition", arXiv:2203.10817, Section V.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..model import Agent, DesignSpec, Network, Plant, Scenario, SimulationSpec

__all__ = ["PAPER_A", "PAPER_EDGES", "PAPER_X0", "paper"]

#: the plant of Section V: oscillators at 1 rad/s (x1, x2) and 2 rad/s (x3, x4)
PAPER_A: tuple[tuple[float, ...], ...] = (
    (0.0, 1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 2.0),
    (0.0, 0.0, -2.0, 0.0),
)
#: the directed ring 1 -> 2 -> 3 -> 4 -> 1
PAPER_EDGES: tuple[tuple[str, str], ...] = (("1", "2"), ("2", "3"), ("3", "4"), ("4", "1"))
#: the initial plant state of the paper's simulations
PAPER_X0: tuple[float, ...] = (1.0, 0.5, -1.0, 0.5)


def paper(*, edges: Sequence[tuple[str, str]] = PAPER_EDGES, A: ArrayLike = PAPER_A,
          C: ArrayLike | None = None, period: float = 0.1, rate: float = 1.0,
          local_abscissa: float | None = None, consensus_radius: float | None = None,
          consensus: str = "graded", duration: float = 10.0,
          hold_step: float | None = None) -> Scenario:
    """The paper's Section V example, or a variation of it.

    With the defaults this is ``example_scenario("paper")`` (the packaged
    ``paper.toml``), the recommended ``"graded"`` consensus targets included;
    ``consensus="paper"`` gives the paper's own choice (every hop at
    ``exp(-rate * period)``), as ``multihop reproduce paper`` uses.

    Parameters
    ----------
    edges : sequence of (str, str)
        Directed edges ``(sender, receiver)`` between the agents ``"1"`` to
        ``"4"``; default the ring :data:`PAPER_EDGES`.
    A : array_like, shape (4, 4)
        Plant matrix; default :data:`PAPER_A`.
    C : array_like, shape (4, 4), optional
        Row ``i`` is the sensor of agent ``i + 1``; default the identity
        (``C_i = e_i^T``).
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.
    local_abscissa : float, optional
        Spectral abscissa of the local observers; default ``-5 * rate``.
    consensus_radius : float, optional
        Largest spectral radius of the consensus matrices
        (:class:`~multihop.model.DesignSpec`).
    consensus : str
        Family of consensus targets (:class:`~multihop.model.DesignSpec`).
    duration : float
        Simulated time of the ``simulation`` settings, in seconds.
    hold_step : float, optional
        Zero-order-hold step of the disturbances; default ``period / 100``.

    Returns
    -------
    Scenario
        Named ``"paper-example"``, with simulation settings (``x0 =``
        :data:`PAPER_X0`, zero initial estimates, seed 0, no disturbances).

    Examples
    --------
    >>> from multihop import decompose
    >>> sc = paper()
    >>> sc.names, sc.network.period, sc.design.rate
    (('1', '2', '3', '4'), 0.1, 1.0)
    >>> decompose(sc).hops
    (1, 2, 1, 2)
    >>> paper(edges=[("1", "2"), ("2", "3"), ("3", "4")]).network.edges[-1]
    ('3', '4')
    """
    sensors = np.eye(4) if C is None else np.asarray(C, dtype=float)
    agents = tuple(Agent(str(i + 1), sensors[i : i + 1]) for i in range(sensors.shape[0]))
    simulation = SimulationSpec(duration, np.asarray(PAPER_X0), hold_step=hold_step)
    simulation.resolved(period=period, n=4, names=[a.name for a in agents])  # checked, kept
    return Scenario(
        Plant(np.asarray(A, dtype=float)), agents, Network(tuple(edges), period),
        DesignSpec(rate, local_abscissa=-5.0 * rate if local_abscissa is None else local_abscissa,
                   consensus_radius=consensus_radius, consensus=consensus),
        name="paper-example", simulation=simulation,
    )
