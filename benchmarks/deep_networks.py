"""Deep hop chains: directed rings and paths with single-row sensors.

Used by the consensus-target measurement (``python -m benchmarks.consensus_targets``)
and by the tests. ``k`` oscillators (frequencies 1..2 rad/s); agent ``i``
measures the first coordinate of oscillator ``floor(i k / p)``, so on a ring of
``p`` agents information about a mode travels up to ``p (k-1) / k`` hops.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from multihop.model import Agent, DesignSpec, Network, Plant, Scenario


def deep_chain(p: int = 30, k: int = 3, *, path: bool = False, period: float = 0.1,
               rate: float = 1.0, consensus: str = "graded") -> Scenario:
    """A ring (or a path whose first agent sees every oscillator) of ``p`` agents."""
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
