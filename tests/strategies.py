"""Hypothesis strategies: random plants, sensors and graphs with chosen mode types."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from hypothesis import strategies as st

from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

RATE = 1.0

# mode kinds: (name, block generator); "slow" modes must be observed, "fast" may be left
MODE_KINDS = ("unstable", "oscillating", "slow", "fast", "fast_osc")


def _mode_block(kind: str, rng: np.random.Generator) -> np.ndarray:
    if kind == "unstable":
        return np.array([[rng.uniform(0.2, 2.0)]])
    if kind == "oscillating":
        w = rng.uniform(0.5, 3.0)
        return np.array([[0.0, w], [-w, 0.0]])
    if kind == "slow":
        return np.array([[rng.uniform(-0.9, -0.1)]])
    if kind == "fast":
        return np.array([[rng.uniform(-6.0, -1.5)]])
    w = rng.uniform(0.5, 3.0)
    s = rng.uniform(-5.0, -1.5)
    return np.array([[s, w], [-w, s]])


@st.composite
def scenarios(draw, max_agents: int = 5, max_modes: int = 4, rate: float = RATE,
              consensus_radius: float | None = None) -> Scenario:
    """A random scenario; not necessarily collectively detectable."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kinds = draw(st.lists(st.sampled_from(MODE_KINDS), min_size=1, max_size=max_modes))
    blocks = [_mode_block(k, rng) for k in kinds]
    sizes = [b.shape[0] for b in blocks]
    n = sum(sizes)
    D = sla.block_diag(*blocks)
    # well-conditioned change of basis: orthogonal times mild scaling
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    V = Q @ np.diag(rng.uniform(0.5, 2.0, n))
    A = V @ D @ np.linalg.inv(V)
    Vinv = np.linalg.inv(V)
    starts = np.cumsum([0, *sizes])
    p = draw(st.integers(1, max_agents)) if draw(st.booleans()) else max_agents
    agents = []
    for i in range(p):
        m = draw(st.sampled_from([0, 1, 1, 1, 2]))
        rows = []
        for _ in range(m):
            seen = draw(st.lists(st.integers(0, len(kinds) - 1), min_size=1, max_size=2,
                                 unique=True))
            w = np.zeros(n)
            for b in seen:
                sl = slice(starts[b], starts[b + 1])
                w[sl] = rng.uniform(0.5, 1.5, sizes[b]) * rng.choice([-1, 1], sizes[b])
            rows.append(w @ Vinv)
        if m and draw(st.booleans()) and draw(st.booleans()):
            rows.append(2.0 * rows[0])  # redundant sensor row
        C = np.array(rows) if rows else np.zeros((0, n))
        agents.append(Agent(f"a{i}", C))
    covered = draw(st.booleans()) or draw(st.booleans())  # 3/4: every slow mode seen somewhere
    if covered:
        for b, kind in enumerate(kinds):
            if kind in ("fast", "fast_osc"):
                continue
            sl = slice(starts[b], starts[b + 1])
            if not any(np.any(np.abs((a.C @ V)[:, sl]) > 0.1) for a in agents):
                k = int(rng.integers(p))
                w = np.zeros(n)
                w[sl] = rng.uniform(0.5, 1.5, sizes[b])
                agents[k] = Agent(agents[k].name, np.vstack([agents[k].C, w @ Vinv]))
    shape = draw(st.sampled_from(["ring", "ring", "ring+", "path", "star", "random", "empty"]))
    names = [a.name for a in agents]
    edges: list[tuple[str, str]] = []
    if p > 1:
        if shape.startswith("ring"):
            edges = [(names[k], names[(k + 1) % p]) for k in range(p)]
            if shape == "ring+":
                edges += [(names[k], names[(k + 2) % p]) for k in range(p)
                          if p > 2 and (names[k], names[(k + 2) % p]) not in edges
                          and rng.random() < 0.5]
        elif shape == "path":
            edges = [(names[k], names[k + 1]) for k in range(p - 1)]
        elif shape == "star":
            edges = [(names[0], names[k]) for k in range(1, p)]
            if draw(st.booleans()):
                edges += [(names[k], names[0]) for k in range(1, p)]
        elif shape == "random":
            for s in range(p):
                for r in range(p):
                    if s != r and rng.random() < 0.35:
                        edges.append((names[s], names[r]))
    period = draw(st.sampled_from([0.05, 0.1, 0.3]))
    return Scenario(Plant(A), tuple(agents), Network(tuple(edges), period),
                    DesignSpec(rate, consensus_radius=consensus_radius), name=f"random-{seed}")


def literal_stack(scenario: Scenario, i: int, r: int) -> np.ndarray:
    """The stacked C_{i,r} built literally (exponential size: tests only)."""
    if r == 0:
        return scenario.agents[i].C
    parts = [literal_stack(scenario, i, r - 1)]
    parts += [literal_stack(scenario, j, r - 1) for j in scenario.in_neighbours[i]]
    return np.vstack(parts)


def obsv_rank(C: np.ndarray, A: np.ndarray) -> int:
    """Rank of the observability matrix, by SVD (independent of multihop.subspaces)."""
    n = A.shape[0]
    if C.shape[0] == 0:
        return 0
    Cn = C / np.linalg.norm(C, axis=1, keepdims=True).clip(1e-300)
    Oc = np.vstack([Cn @ np.linalg.matrix_power(A / np.linalg.norm(A, 2), k) for k in range(n)])
    s = np.linalg.svd(Oc, compute_uv=False)
    return int(np.sum(s > 1e-8 * s[0]))
