"""Deep hop chains: rings and paths where information travels many hops.

:func:`deep_chain` (rings or paths of single-row sensors over a bank of
oscillators) drives the consensus-target measurements of
``benchmarks/consensus_targets.py`` and the deep-network tests;
:func:`relay_path` (one sensing agent and a path of sensorless relays) has
hop depth ``p``, the worst case for the certificate's hop-by-hop constants;
:func:`triple_integrator` (a Jordan chain of three integrators, fused by one
blind agent from two sensing ones) is the robust certificates' hardest small
case (``benchmarks/robust.py``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..model import Agent, DesignSpec, Network, Plant, Scenario

__all__ = ["deep_chain", "relay_path", "triple_integrator"]


def deep_chain(p: int = 30, k: int = 3, *, path: bool = False, period: float = 0.1,
               rate: float = 1.0, consensus: str = "graded") -> Scenario:
    """A directed ring (or path) of ``p`` agents with single-row sensors.

    The plant is ``k`` undamped oscillators (frequencies 1 to 2 rad/s, ``n = 2k``);
    agent ``i`` measures the first coordinate of oscillator ``floor(i k / p)``, so
    on a ring information about a mode travels up to about ``p (k-1) / k`` hops.
    On a path (edges ``i -> i+1``) agent 0 measures every oscillator.

    Parameters
    ----------
    p : int
        Number of agents, named ``"0"`` to ``"p-1"``.
    k : int
        Number of oscillators.
    path : bool
        A path ``0 -> 1 -> ... -> p-1`` instead of the ring.
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.
    consensus : str
        Family of consensus targets (:class:`~multihop.model.DesignSpec`).

    Returns
    -------
    Scenario
        Named ``"ring-<p>"`` or ``"path-<p>"``.

    Examples
    --------
    >>> from multihop import decompose
    >>> max(decompose(deep_chain(30)).hops)
    20
    """
    blocks = [np.array([[0.0, w], [-w, 0.0]]) for w in np.linspace(1.0, 2.0, k)]
    A = sla.block_diag(*blocks)
    n = 2 * k
    agents = []
    for i in range(p):
        c = np.zeros((1, n))
        c[0, 2 * (i * k // p)] = 1.0
        if path and i == 0:
            c = np.zeros((k, n))
            c[np.arange(k), 2 * np.arange(k)] = 1.0
        agents.append(Agent(str(i), c))
    m = p - 1 if path else p
    edges = tuple((str(i), str((i + 1) % p)) for i in range(m))
    return Scenario(Plant(A), tuple(agents), Network(edges, period),
                    DesignSpec(rate, consensus=consensus),
                    name=f"{'path' if path else 'ring'}-{p}")


def relay_path(p: int = 8, *, period: float = 1.0, rate: float = 1.0,
               consensus: str = "graded") -> Scenario:
    """One oscillator seen by agent ``"1"``, relayed along a path of ``p - 1`` blind agents.

    Parameters
    ----------
    p : int
        Number of agents, named ``"1"`` to ``"p"``; the last one is ``p - 1`` hops
        from the sensor.
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.
    consensus : str
        Family of consensus targets (:class:`~multihop.model.DesignSpec`).

    Returns
    -------
    Scenario
        Named ``"relay-<p>"``.

    Examples
    --------
    >>> from multihop import decompose
    >>> decompose(relay_path(5)).hops
    (0, 1, 2, 3, 4)
    """
    A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    relays = tuple(Agent(str(k), np.zeros((0, 2))) for k in range(2, p + 1))
    agents = (Agent("1", np.array([[1.0, 0.0]])), *relays)
    edges = tuple((str(k), str(k + 1)) for k in range(1, p))
    return Scenario(Plant(A), agents, Network(edges, period),
                    DesignSpec(rate, consensus=consensus), name=f"relay-{p}")


def triple_integrator(*, period: float = 0.1, rate: float = 1.0) -> Scenario:
    """A triple integrator (one Jordan block) seen by two agents and fused by a third.

    Agents ``"1"`` and ``"2"`` measure the first state; ``"3"`` measures nothing,
    hears both and is heard by both (two senders per block of the fusion agent).

    Parameters
    ----------
    period : float
        Exchange period ``T`` in seconds.
    rate : float
        Requested rate ``alpha``.

    Returns
    -------
    Scenario
        Named ``"triple-integrator"``.

    Examples
    --------
    >>> from multihop import decompose
    >>> sc = triple_integrator()
    >>> sc.n, sc.p, decompose(sc).hops
    (3, 3, (0, 0, 1))
    """
    A = np.diag([1.0, 1.0], 1)
    agents = (Agent("1", np.array([[1.0, 0.0, 0.0]])), Agent("2", np.array([[1.0, 0.0, 0.0]])),
              Agent("3", np.zeros((0, 3))))
    edges = (("1", "3"), ("2", "3"), ("3", "1"), ("3", "2"))
    return Scenario(Plant(A), agents, Network(edges, period), DesignSpec(rate),
                    name="triple-integrator")
