"""Banks of undamped harmonic oscillators seen by one agent, with an optional relay.

The smallest scenarios with a hop: agent ``"a"`` measures the sum of the first
coordinates of every oscillator (observable when the frequencies are
distinct), agent ``"b"`` has no sensor and learns everything from ``"a"``
over the edge ``a -> b``. :func:`unstable_ring` grows instead: a rotation
with a positive real part and a slow unstable mode on a directed ring of three
agents, the robust certificates' hardest jitter case (``benchmarks/robust.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla

from ..model import Agent, DesignSpec, Network, Plant, Scenario

__all__ = ["oscillators", "unstable_ring"]


def oscillators(freqs: Sequence[float] = (1.0,), *, relay: bool = True, period: float = 0.1,
                rate: float = 1.0, consensus: str = "graded") -> Scenario:
    """Undamped oscillators ``[[0, w], [-w, 0]]`` seen by one agent, relayed to another.

    Parameters
    ----------
    freqs : sequence of float
        Angular frequencies ``w`` in rad/s, one 2x2 block each (``n = 2 len(freqs)``);
        distinct frequencies keep the plant observable from the one sensor.
    relay : bool
        Add the sensorless agent ``"b"`` and the edge ``a -> b``.
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.
    consensus : str
        Family of consensus targets (:class:`~multihop.model.DesignSpec`).

    Returns
    -------
    Scenario
        Named ``"oscillators"``, without simulation settings.

    Examples
    --------
    >>> sc = oscillators()
    >>> sc.plant.A.tolist(), sc.names, sc.network.edges
    ([[0.0, 1.0], [-1.0, 0.0]], ('a', 'b'), (('a', 'b'),))
    >>> oscillators([1.0, 2.0], relay=False).n
    4
    """
    A = sla.block_diag(*[np.array([[0.0, w], [-w, 0.0]]) for w in freqs])
    n = A.shape[0]
    C = np.zeros((1, n))
    C[0, ::2] = 1.0
    agents = (Agent("a", C),) + ((Agent("b", np.zeros((0, n))),) if relay else ())
    edges = (("a", "b"),) if relay else ()
    return Scenario(Plant(A), agents, Network(edges, period),
                    DesignSpec(rate, consensus=consensus), name="oscillators")


def unstable_ring(sigma: float = 0.4, omega: float = 1.5, third: float = 0.2, *,
                  period: float = 0.25, rate: float = 0.5,
                  names: Sequence[str] = ("1", "2", "3")) -> Scenario:
    """A growing rotation and a slow unstable mode on a directed ring of three agents.

    ``A = [[sigma, omega, 0], [-omega, sigma, 0], [0, 0, third]]``; the first agent
    measures ``x1``, the second ``x3``, the third nothing; edges first -> second
    -> third -> first. The third agent learns ``x3`` at hop 1 and ``(x1, x2)`` at
    hop 2 (two parts of its error that no flow or jump couples).

    Parameters
    ----------
    sigma, omega : float
        Real and imaginary parts of the rotation's eigenvalues ``sigma +- j omega``.
    third : float
        The third mode's eigenvalue.
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.
    names : sequence of three str
        The agents' names.

    Returns
    -------
    Scenario
        Named ``"unstable"``.

    Examples
    --------
    >>> from multihop import decompose
    >>> decompose(unstable_ring()).hops
    (2, 1, 2)
    """
    A = np.array([[sigma, omega, 0.0], [-omega, sigma, 0.0], [0.0, 0.0, third]])
    a, b, c = names
    agents = (Agent(a, np.array([[1.0, 0.0, 0.0]])), Agent(b, np.array([[0.0, 0.0, 1.0]])),
              Agent(c, np.zeros((0, 3))))
    edges = ((a, b), (b, c), (c, a))
    return Scenario(Plant(A), agents, Network(edges, period), DesignSpec(rate),
                    name="unstable")
