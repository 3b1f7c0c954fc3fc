"""Link models: which messages arrive, per edge and per exchange round.

Each model gives, for every run and every exchange round ``r`` of the
receivers, a delivered/lost flag per edge; the simulator applies it exactly
where it applies the Bernoulli loss (:mod:`.events`: a lost message contributes
nothing, the receiver still jumps with the others), on both the event queue
and the fused synchronous path. Random models draw from the run's ``"loss"``
stream, so runs stay reproducible by seed.

* :class:`EdgeLoss`: independent losses with a probability per edge;
* :class:`GilbertElliott`: bursty losses, a two-state (good/bad) Markov chain
  per edge advanced once per round, with a loss probability in each state;
* :class:`SwitchingGraph`: the communication graph changes over time, a
  cyclic sequence of edge sets (``dwell`` rounds each) or a Markov chain over
  them. The multi-hop decomposition and the gains stay those of the *union*
  graph (the scenario's edges); an edge missing from the active set is a lost
  message. (A switching graph therefore satisfies "at most ``M`` consecutive
  losses" when every edge is active at least once in every ``M + 1`` rounds,
  which :func:`multihop.robust.certify_robust` can certify.)

Edges are named ``(sender, receiver)`` by agent name; the order of the flags
is the simulator's edge order (receivers in agent order, senders in
in-neighbour order).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = ["EdgeLoss", "GilbertElliott", "LinkModel", "SwitchingGraph", "edge_names"]

Array = NDArray[np.float64]
Draw = Callable[[np.random.Generator, int], Array]


def edge_names(scenario: Any) -> list[tuple[str, str]]:
    """``(sender, receiver)`` of every edge, in the simulator's order."""
    names = scenario.names
    return [(names[j], names[i]) for i in range(scenario.p) for j in scenario.in_neighbours[i]]


def _prob(v: Any, name: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError) as err:
        raise InvalidInputError.at_field(f"must be a probability in [0, 1]; got {v!r}",
                                name) from err
    if not 0.0 <= x <= 1.0:
        raise InvalidInputError.at_field(f"= {x} must lie in [0, 1] (a probability)", name)
    return x


@dataclass(frozen=True)
class EdgeLoss:
    """Independent losses, probability ``probabilities[(sender, receiver)]`` per edge.

    Edges not named use ``default``.

    Parameters
    ----------
    probabilities : mapping of (str, str) to float
        ``(sender, receiver)`` -> probability in ``[0, 1)`` that a message is lost.
    default : float
        Probability for the edges not named.

    Examples
    --------
    >>> EdgeLoss({("a", "b"): 0.3}).probability(("a", "b")), EdgeLoss({}).default
    (0.3, 0.0)
    """

    probabilities: Mapping[tuple[str, str], float]
    default: float = 0.0

    def __post_init__(self) -> None:
        for k, v in self.probabilities.items():
            _prob(v, f"links.probabilities[{k!r}]")
        _prob(self.default, "links.default")

    def probability(self, edge: tuple[str, str]) -> float:
        """Loss probability of one edge."""
        return float(self.probabilities.get(tuple(edge), self.default))  # type: ignore[arg-type]

    def sampler(self, scenario: Any) -> Draw:
        """``draw(rng, count) -> (count, 1, E)``: 1.0 delivered, 0.0 lost."""
        names = edge_names(scenario)
        unknown = set(map(tuple, self.probabilities)) - set(names)
        if unknown:
            raise InvalidInputError(f"links: edge(s) {sorted(unknown)} are not edges of the"
                                    f" scenario; edges: {names}", "links")
        q = np.array([self.probability(e) for e in names])
        return lambda rng, c: (rng.random((c, 1, q.size)) >= q).astype(float)


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty losses: per edge a good/bad Markov chain, one step per exchange round.

    Parameters
    ----------
    p_good_bad, p_bad_good : float
        Transition probabilities per round.
    loss_good, loss_bad : float
        Loss probability in each state (classically 0 and 1).
    start_bad : bool
        Every edge starts in the bad state.

    Notes
    -----
    Stationary loss rate ``(p_gb loss_bad + p_bg loss_good) / (p_gb + p_bg)``;
    with ``loss_bad = 1`` the mean burst length is ``1 / p_bad_good``.

    Examples
    --------
    >>> round(GilbertElliott(0.1, 0.4).loss_rate, 6)
    0.2
    """

    p_good_bad: float
    p_bad_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0
    start_bad: bool = False

    def __post_init__(self) -> None:
        for name in ("p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            _prob(getattr(self, name), f"links.{name}")
        if self.p_good_bad + self.p_bad_good == 0:
            raise InvalidInputError("links: p_good_bad + p_bad_good must be > 0 (else the"
                                    " chain never moves)", "links.p_bad_good")

    @property
    def loss_rate(self) -> float:
        """Stationary loss probability."""
        a, b = self.p_good_bad, self.p_bad_good
        return (a * self.loss_bad + b * self.loss_good) / (a + b)

    def sampler(self, scenario: Any) -> Draw:
        """``draw(rng, count) -> (count, 1, E)`` continuing each run's chains."""
        E = len(edge_names(scenario))
        state: dict[int, NDArray[np.bool_]] = {}

        def draw(rng: np.random.Generator, c: int) -> Array:
            bad = state.get(id(rng))
            if bad is None:
                bad = np.full(E, bool(self.start_bad))
            out = np.empty((c, 1, E))
            u = rng.random((c, 2, E))
            for k in range(c):
                q = np.where(bad, self.loss_bad, self.loss_good)
                out[k, 0] = u[k, 0] >= q
                bad = np.where(bad, u[k, 1] >= self.p_bad_good, u[k, 1] < self.p_good_bad)
            state[id(rng)] = bad
            return out

        return draw


@dataclass(frozen=True)
class SwitchingGraph:
    """A time-varying graph on the union graph's edges (missing edges are losses).

    Parameters
    ----------
    edge_sets : sequence of sequences of (sender, receiver)
        The graphs; each a subset of the scenario's edges.
    dwell : int
        Rounds spent in each graph of the cyclic sequence.
    transition : array_like, optional
        Row-stochastic matrix: a Markov chain over the graphs (one step per
        round, starting in graph 0) instead of the cyclic sequence.

    Examples
    --------
    >>> g = SwitchingGraph([[("a", "b")], []], dwell=2)
    >>> len(g.edge_sets), g.dwell
    (2, 2)
    """

    edge_sets: Sequence[Sequence[tuple[str, str]]]
    dwell: int = 1
    transition: Any = None

    def __post_init__(self) -> None:
        if not self.edge_sets:
            raise InvalidInputError("links.edge_sets must name at least one graph",
                                    "links.edge_sets")
        if isinstance(self.dwell, bool) or not isinstance(self.dwell, int) or self.dwell < 1:
            raise InvalidInputError(f"links.dwell must be an integer >= 1; got {self.dwell!r}",
                                    "links.dwell")
        if self.transition is not None:
            P = np.asarray(self.transition, dtype=float)
            k = len(self.edge_sets)
            if P.shape != (k, k) or np.any(P < 0) or not np.allclose(P.sum(axis=1), 1.0):
                raise InvalidInputError(
                    f"links.transition must be a {k} x {k} row-stochastic matrix",
                    "links.transition")

    def sampler(self, scenario: Any) -> Draw:
        """``draw(rng, count) -> (count, 1, E)`` in round order."""
        names = edge_names(scenario)
        pos = {e: k for k, e in enumerate(names)}
        masks = np.zeros((len(self.edge_sets), len(names)))
        for g, es in enumerate(self.edge_sets):
            for edge in es:
                e = tuple(edge)
                if e not in pos:
                    raise InvalidInputError(f"links.edge_sets[{g}]: {e} is not an edge of the"
                                            f" scenario; edges: {names}", "links.edge_sets")
                masks[g, pos[e]] = 1.0
        P = None if self.transition is None else np.asarray(self.transition, dtype=float)
        done: dict[int, tuple[int, int]] = {}

        def draw(rng: np.random.Generator, c: int) -> Array:
            r0, g = done.get(id(rng), (0, 0))
            out = np.empty((c, 1, masks.shape[1]))
            for k in range(c):
                r = r0 + k
                if P is None:
                    g = (r // self.dwell) % len(self.edge_sets)
                elif r > 0:
                    g = int(rng.choice(len(self.edge_sets), p=P[g]))
                out[k, 0] = masks[g]
            done[id(rng)] = (r0 + c, g)
            return out

        return draw


LinkModel = EdgeLoss | GilbertElliott | SwitchingGraph
