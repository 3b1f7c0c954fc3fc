"""Generators of test and benchmark networks.

:func:`deep_chain`: directed rings and paths with single-row sensors, where
information must travel many hops (used by the consensus-target measurements in
``benchmarks/consensus_targets.py``, by the tests and by the benchmarks).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .model import Agent, DesignSpec, Network, Plant, Scenario

__all__ = ["deep_chain"]


def deep_chain(p: int = 30, k: int = 3, *, path: bool = False, period: float = 0.1,
               rate: float = 1.0, consensus: str = "graded") -> Scenario:
    """A directed ring (or path) of ``p`` agents with single-row sensors.

    The plant is ``k`` undamped oscillators (frequencies 1 to 2 rad/s, ``n = 2k``);
    agent ``i`` measures the first coordinate of oscillator ``floor(i k / p)``, so
    on a ring information about a mode travels up to about ``p (k-1) / k`` hops.
    On a path (edges ``i -> i+1``) agent 0 measures every oscillator.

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
