"""Benchmark scenarios: directed rings and random 3-regular graphs with single-row sensors.

The plant is block diagonal with ``k = n / 2`` real 2x2 blocks
``[[sigma, omega], [-omega, sigma]]``: the first half oscillates
(``sigma = 0``), the second half is unstable (``sigma`` between 0.02 and 0.1).
Frequencies are distinct (1 to 3 rad/s), so a single row that picks one
coordinate of a block observes that block and nothing else: every agent sees
one mode locally and must learn the other ``k - 1`` over the network, which is
what makes the multi-hop decomposition matter.

* :func:`ring`: the directed ring ``i -> i + 1``; agent ``i`` measures block
  ``floor(i k / p)`` (contiguous arcs, as :func:`multihop.examples.deep_chain`),
  so information travels up to about ``p (k - 1) / k`` hops.
* :func:`random_regular`: a random undirected 3-regular graph (networkx),
  every edge used in both directions (in- and out-degree 3); agent ``i``
  measures block ``perm[i] mod k`` for a random permutation. Its diameter grows
  like ``log p``, so hop depths stay small.

Both are strongly connected and every block is measured by some agent, so
every agent eventually observes the whole state: the network is collectively
detectable for every rate (checked by :func:`multihop.decompose`).
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from multihop import examples
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

__all__ = ["PERIOD", "Case", "paper", "plant", "random_regular", "ring"]

Array = NDArray[np.float64]

#: exchange period of every generated scenario (the paper's)
PERIOD = 0.1


@dataclass(frozen=True)
class Case:
    """A named benchmark scenario with its initial conditions.

    Attributes
    ----------
    name : str
        ``"paper"``, ``"ring-100"``, ``"regular3-1000"``, ...
    scenario : Scenario
    x0 : ndarray, shape (n,)
    xhat0 : ndarray, shape (p, n)
    """

    name: str
    scenario: Scenario
    x0: Array
    xhat0: Array

    @property
    def n(self) -> int:
        """Plant states."""
        return self.scenario.n

    @property
    def p(self) -> int:
        """Agents."""
        return self.scenario.p


def plant(n: int, rng: np.random.Generator) -> Array:
    """Block-diagonal ``A`` (``n`` even) with oscillating and unstable 2x2 blocks.

    Examples
    --------
    >>> A = plant(10, np.random.default_rng(0))
    >>> eig = np.linalg.eigvals(A)
    >>> bool(np.all(eig.real >= 0) and np.any(eig.real > 0)), A.shape
    (True, (10, 10))
    """
    if n % 2 or n < 2:
        raise ValueError(f"`n` must be even and >= 2; got {n}")
    k = n // 2
    omegas = np.linspace(1.0, 3.0, k)
    sigmas = np.zeros(k)
    sigmas[k // 2:] = rng.uniform(0.02, 0.1, k - k // 2)
    return sla.block_diag(*[np.array([[s, w], [-w, s]]) for s, w in zip(sigmas, omegas,
                                                                      strict=True)])


def _sensors(blocks: NDArray[np.int64], n: int) -> tuple[Agent, ...]:
    agents = []
    for i, b in enumerate(blocks):
        c = np.zeros((1, n))
        c[0, 2 * int(b)] = 1.0
        agents.append(Agent(str(i), c))
    return tuple(agents)


def _initial(sc: Scenario, rng: np.random.Generator) -> tuple[Array, Array]:
    x0 = rng.standard_normal(sc.n)
    return x0, np.zeros((sc.p, sc.n))


def _check(p: int, n: int) -> None:
    if p < n // 2:
        raise ValueError(f"need p >= n / 2 agents so that every mode is measured; got p = {p},"
                         f" n = {n}")


def ring(p: int, n: int = 16, *, seed: int = 0, rate: float = 1.0) -> Case:
    """Directed ring of ``p`` agents, contiguous sensor arcs (deep hop chains).

    Examples
    --------
    >>> c = ring(10, 10)
    >>> c.name, c.p, c.n, len(c.scenario.network.edges)
    ('ring-10', 10, 10, 10)
    """
    _check(p, n)
    rng = np.random.default_rng(seed)
    A = plant(n, rng)
    k = n // 2
    blocks = np.arange(p) * k // p
    edges = tuple((str(i), str((i + 1) % p)) for i in range(p))
    sc = Scenario(Plant(A), _sensors(blocks, n), Network(edges, PERIOD), DesignSpec(rate),
                  name=f"ring-{p}")
    return Case(f"ring-{p}", sc, *_initial(sc, rng))


def random_regular(p: int, n: int = 16, *, seed: int = 0, rate: float = 1.0) -> Case:
    """Random 3-regular graph (both directions of every edge), random sensor blocks.

    ``p`` must be even (a 3-regular graph has an even number of nodes). The
    graph is redrawn (next seed) until it is connected.

    Examples
    --------
    >>> c = random_regular(10, 10)
    >>> c.name, c.p, {len(v) for v in c.scenario.in_neighbours}
    ('regular3-10', 10, {3})
    """
    _check(p, n)
    if p % 2 or p < 4:
        raise ValueError(f"a 3-regular graph needs an even p >= 4; got {p}")
    rng = np.random.default_rng(seed)
    A = plant(n, rng)
    k = n // 2
    gseed = seed
    while True:
        g = nx.random_regular_graph(3, p, seed=gseed)
        if nx.is_connected(g):
            break
        gseed += 1000003
    blocks = rng.permutation(p) % k
    edges = tuple(sorted({(str(a), str(b)) for u, v in g.edges for a, b in ((u, v), (v, u))},
                         key=lambda e: (int(e[1]), int(e[0]))))
    sc = Scenario(Plant(A), _sensors(blocks, n), Network(edges, PERIOD), DesignSpec(rate),
                  name=f"regular3-{p}")
    return Case(f"regular3-{p}", sc, *_initial(sc, rng))


def paper() -> Case:
    """The paper's Section V example (4 agents, n = 4, consensus = 'paper')."""
    sc = examples.paper(consensus="paper")
    spec = sc.simulation
    return Case("paper", sc, np.asarray(spec.x0, dtype=float), np.zeros((sc.p, sc.n)))
