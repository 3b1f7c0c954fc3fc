"""Example scenarios built in Python, shared by the tests, the doctests and the benchmarks.

Three families, one module each:

* :mod:`multihop.examples.section5`: the paper's Section V example
  (:func:`paper`): two harmonic oscillators observed by four agents on a
  directed ring, and its variations (other edges, sensors, design requests).
* :mod:`multihop.examples.harmonic`: a bank of undamped oscillators seen by
  one sensing agent, with an optional sensorless relay (:func:`oscillators`),
  the smallest scenario with a hop, and a growing rotation on a ring of three
  (:func:`unstable_ring`).
* :mod:`multihop.examples.chains`: deep hop chains (:func:`deep_chain`,
  :func:`relay_path`), where information travels many hops, and a Jordan chain
  fused by one agent (:func:`triple_integrator`).

The folder also holds the packaged TOML files (``paper.toml``, ``ring20.toml``,
...) read by :func:`multihop.io.scenario.example_scenario`; ``paper()`` builds the
same scenario as ``example_scenario("paper")``.

Examples
--------
>>> from multihop import examples
>>> sc = examples.paper()
>>> sc.n, sc.p, sc.network.edges[0]
(4, 4, ('1', '2'))
"""

from __future__ import annotations

from .chains import deep_chain, relay_path, triple_integrator
from .harmonic import oscillators, unstable_ring
from .section5 import PAPER_A, PAPER_EDGES, PAPER_X0, paper

__all__ = [
    "PAPER_A",
    "PAPER_EDGES",
    "PAPER_X0",
    "deep_chain",
    "oscillators",
    "paper",
    "relay_path",
    "triple_integrator",
    "unstable_ring",
]
