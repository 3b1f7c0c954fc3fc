"""The user's specification: plant, agents, network, design and simulation requests.

These are frozen dataclasses validated once, in ``__post_init__``; every
algorithm downstream may assume they are consistent. They hold what the user
asked for, never derived values: the design targets that follow from a
:class:`DesignSpec` and the period (the default radius ...) are resolved by
:func:`multihop.gains.resolve_targets` when the observer is designed, and
recorded on the :class:`~multihop.gains.ObserverDesign`; likewise a
:class:`SimulationSpec` keeps ``hold_step`` and ``xhat0`` as given (``None``:
the default), resolved against the scenario at each run by
:func:`multihop.simulation.settings.resolve_settings`. The simulation specs
(:class:`SimulationSpec`, :class:`TimingSpec`, :class:`DisturbanceSpec`,
:class:`Dropout`) live in :mod:`multihop.model_simulation` and are re-exported
here.

Conventions
-----------
* An edge ``(j, i)`` is written ``[sender, receiver]``: agent ``j`` sends its
  estimate to agent ``i``, i.e. ``j`` is an *in-neighbour* of ``i``
  (``j in N_i``), exactly as in the paper.
* Self-loops are **rejected**: an agent always has its own estimate, and an
  edge ``(i, i)`` would add nothing to the multi-hop decomposition while
  suggesting a measurement that does not exist. Duplicate edges are rejected
  too.
* An agent may have no sensor (``C`` with zero rows).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validation import as_matrix, as_positive
from .exceptions import InvalidInputError
from .model_plant import Plant, arrays_equal
from .model_simulation import (
    DisturbanceSpec,
    Dropout,
    InputSignal,
    SimulationSpec,
    TimingSpec,
)

__all__ = [
    "CONSENSUS_TARGETS",
    "DESIGN_OBJECTIVES",
    "Agent",
    "DesignSpec",
    "DisturbanceSpec",
    "Dropout",
    "InputSignal",
    "Network",
    "Plant",
    "Scenario",
    "SimulationSpec",
    "TimingSpec",
]

#: named families of consensus targets (see :func:`multihop.gains.design`)
CONSENSUS_TARGETS = ("graded", "deadbeat", "radius", "paper", "min-gain")

#: what the gains are chosen for: the rate alone (the paper), or also the declared noise
DESIGN_OBJECTIVES = ("rate", "noise")


@dataclass(frozen=True, eq=False)
class Agent:
    """A sensing agent: a name and its output matrix ``C_i`` (m_i x n, m_i may be 0).

    Parameters
    ----------
    name : str
        Unique name of the agent in its scenario (edges refer to it).
    C : array_like, shape (m_i, n)
        Output matrix ``C_i``: the agent measures ``y_i = C_i x``; zero rows
        (shape ``(0, n)``) for an agent without a sensor.
    inputs : sequence of int, optional
        Indices (0-based) of the plant's known inputs this agent knows; its
        observer copies ``B`` restricted to them. ``None`` (default): every
        input. The inputs it does not know enter its error as a disturbance
        (:func:`multihop.unknown_inputs.input_gain` certifies their gain).

    Examples
    --------
    >>> Agent("1", [[1, 0, 0, 0]]).m
    1
    >>> Agent("1", [[1, 0]], inputs=[0]).inputs
    (0,)
    """

    name: str
    C: NDArray[np.float64]
    inputs: tuple[int, ...] | None = None

    __eq__ = arrays_equal
    __hash__ = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(
                f"agent names must be non-empty strings; got {self.name!r}", "agents.name"
            )
        object.__setattr__(self, "C", as_matrix(self.C, f"agent '{self.name}'.C"))
        if self.inputs is not None:
            idx = tuple(self.inputs)
            if not all(isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 0
                       for k in idx) or len(set(idx)) != len(idx):
                raise InvalidInputError(
                    f"`agent '{self.name}'.inputs` must list distinct input indices (integers"
                    f" >= 0, 0-based columns of plant.B); got {list(idx)!r}",
                    f"agents.{self.name}.inputs")
            object.__setattr__(self, "inputs", tuple(int(k) for k in idx))

    def knows(self, ninputs: int) -> NDArray[np.bool_]:
        """Mask over the plant's ``ninputs`` inputs: True for those this agent knows.

        Examples
        --------
        >>> Agent("a", [[1.0]], inputs=[1]).knows(3).tolist()
        [False, True, False]
        """
        mask = np.ones(ninputs, dtype=bool)
        if self.inputs is not None:
            mask[:] = False
            mask[list(self.inputs)] = True
        return mask

    @property
    def m(self) -> int:
        """Number of outputs of this agent's sensor."""
        return int(self.C.shape[0])


def agents_from_statespace(sys: Any, outputs: Mapping[str, Sequence[int]]) -> tuple[Agent, ...]:
    """Split the outputs of a :class:`control.StateSpace` among agents.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time plant whose ``C`` stacks all sensors.
    outputs : mapping
        Agent name -> indices of the rows of ``sys.C`` that agent measures
        (an empty list for an agent without a sensor). Order is kept.

    Examples
    --------
    >>> import control
    >>> sys = control.ss([[0, 1], [-1, 0]], [[0], [1]], [[1, 0], [0, 1]], 0)
    >>> [a.m for a in agents_from_statespace(sys, {"a": [0], "b": [1], "c": []})]
    [1, 1, 0]
    """
    C = np.asarray(sys.C, dtype=float)
    agents = []
    for name, rows in outputs.items():
        idx = list(rows)
        bad = [r for r in idx if not (isinstance(r, int | np.integer) and 0 <= r < C.shape[0])]
        if bad:
            raise InvalidInputError(
                f"agent '{name}': output indices {bad} do not exist; the system has"
                f" {C.shape[0]} outputs (0..{C.shape[0] - 1})",
                f"outputs.{name}",
            )
        agents.append(Agent(str(name), C[idx, :] if idx else np.zeros((0, C.shape[1]))))
    return tuple(agents)


@dataclass(frozen=True)
class Network:
    """Directed communication graph and exchange period ``T``.

    Parameters
    ----------
    edges : sequence of (sender, receiver)
        Agent names; ``(j, i)`` means ``j`` is an in-neighbour of ``i``.
    period : float
        Exchange period ``T > 0`` in seconds.

    Examples
    --------
    >>> Network([("1", "2"), ("2", "1")], 0.1).period
    0.1
    """

    edges: tuple[tuple[str, str], ...]
    period: float

    def __post_init__(self) -> None:
        period = as_positive(self.period, "network.period")
        edges: list[tuple[str, str]] = []
        for k, e in enumerate(self.edges):
            if not isinstance(e, Sequence) or isinstance(e, str) or len(e) != 2:
                raise InvalidInputError.at_field(
                    f"must be a pair [sender, receiver]; got {e!r}",
                    f"network.edges[{k}]",
                )
            s, r = str(e[0]), str(e[1])
            if s == r:
                raise InvalidInputError.at_field(
                    f"= [{s!r}, {r!r}] is a self-loop; self-loops are"
                    " rejected (an agent always has its own estimate): remove the edge",
                    f"network.edges[{k}]",
                )
            if (s, r) in edges:
                raise InvalidInputError.at_field(
                    f"= [{s!r}, {r!r}] appears twice; remove the duplicate",
                    f"network.edges[{k}]",
                )
            edges.append((s, r))
        object.__setattr__(self, "edges", tuple(edges))
        object.__setattr__(self, "period", period)

    @classmethod
    def from_digraph(cls, graph: Any, period: float) -> Network:
        """Build from a :class:`networkx.DiGraph` (node labels become names via ``str``).

        Examples
        --------
        >>> import networkx as nx
        >>> Network.from_digraph(nx.cycle_graph(3, create_using=nx.DiGraph), 0.1).edges
        (('0', '1'), ('1', '2'), ('2', '0'))
        """
        if not getattr(graph, "is_directed", lambda: False)():
            raise InvalidInputError(
                "the network graph must be a networkx.DiGraph (directed); convert it with"
                " graph.to_directed() if every link is two-way",
                "network",
            )
        return cls(tuple((str(u), str(v)) for u, v in graph.edges()), period)

    def to_digraph(self, nodes: Iterable[str] = ()) -> Any:
        """Return the network as a :class:`networkx.DiGraph` (``nodes`` added first)."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(nodes)
        g.add_edges_from(self.edges)
        return g


#: largest ``rate * period``: ``exp(-2 * 300)`` (the default radius) is still a normal double
MAX_RATE_PERIOD = 300.0


@dataclass(frozen=True)
class DesignSpec:
    """What the user asks of the observer.

    Parameters
    ----------
    rate : float
        Requested exponential rate alpha > 0.
    local_abscissa : float, optional
        Spectral abscissa of each local observer ``Abar_{i,0}``; default
        ``-5 * rate`` as in the paper. Must be ``<= -rate``.
    consensus_radius : float, optional
        Largest spectral radius of the consensus matrices ``Abar_{i,r}``; must
        lie in ``[0, exp(-rate * period)]``. Default ``exp(-2 * rate * period)``
        (``exp(-rate * period)`` with ``consensus = "paper"``):
        strictly inside the paper's bound so that the certified rate equals the
        requested one (the paper's choice ``exp(-rate * period)`` produces
        defective eigenvalues at the radius and a certified rate slightly below
        ``rate``).
    consensus : str
        Family of consensus targets (``Abar_{i,r}`` chosen exactly):
        ``"graded"`` (default) ``consensus_radius * 2^{-(r-1)} I``, the radius
        halving with the hop; ``"deadbeat"`` ``0``; ``"radius"``
        ``consensus_radius * I`` on every hop; ``"paper"``
        ``exp(-rate * period) I`` on every hop (the paper's Section V, whatever
        ``consensus_radius`` says); ``"min-gain"``
        ``consensus_radius * E / rho(E)``, the smallest gains. The default was
        chosen by measurement on deep rings (``docs/consensus.md``).
    objective : str
        ``"rate"`` (default): the gains above, chosen for the rate alone.
        ``"noise"``: gains minimising the stationary RMS error for the
        scenario's declared noise under Property 1 at ``rate``
        (:func:`multihop.design_noise.noise_design`); ``local_abscissa``,
        ``consensus_radius`` and ``consensus`` are then not used.

    Notes
    -----
    The spec is kept as given: ``None`` stays ``None``. The defaults depend on
    the period and are filled in when the observer is designed
    (:func:`multihop.gains.resolve_targets`, recorded as
    :attr:`multihop.gains.ObserverDesign.targets`).

    Examples
    --------
    >>> DesignSpec(1.0).consensus_radius is None
    True
    """

    rate: float
    local_abscissa: float | None = None
    consensus_radius: float | None = None
    consensus: str = "graded"
    objective: str = "rate"

    def __post_init__(self) -> None:
        if self.objective not in DESIGN_OBJECTIVES:
            raise InvalidInputError.at_field(
                f"= {self.objective!r} is unknown; choose one of"
                f" {', '.join(repr(c) for c in DESIGN_OBJECTIVES)}", "design.objective")
        rate = as_positive(self.rate, "design.rate")
        object.__setattr__(self, "rate", rate)
        if self.local_abscissa is not None:
            a = float(self.local_abscissa)
            if not math.isfinite(a) or a > -rate:
                raise InvalidInputError.at_field(
                    f"= {a} must be <= -rate = {-rate} (the local"
                    " observers must be at least as fast as the requested rate)",
                    "design.local_abscissa",
                )
            object.__setattr__(self, "local_abscissa", a)
        if self.consensus_radius is not None:
            b = float(self.consensus_radius)
            if not math.isfinite(b) or b < 0:
                raise InvalidInputError.at_field(
                    f"= {b} must be >= 0", "design.consensus_radius"
                )
            object.__setattr__(self, "consensus_radius", b)
        if self.consensus not in CONSENSUS_TARGETS:
            raise InvalidInputError.at_field(
                f"= {self.consensus!r} is not a known family; choose one of"
                f" {', '.join(repr(c) for c in CONSENSUS_TARGETS)}", "design.consensus")

    def check_period(self, period: float) -> None:
        """Check the request against the exchange period ``T`` (nothing is stored).

        Raises
        ------
        InvalidInputError
            ``rate * period`` above :data:`MAX_RATE_PERIOD` (the contraction per
            period ``exp(-rate * period)`` and its square, the default radius,
            would underflow double precision), or an explicit ``consensus_radius``
            above ``exp(-rate * period)``.
        """
        if self.rate * period > MAX_RATE_PERIOD:
            raise InvalidInputError.at_field(
                f"= {period:g} s is too long for `design.rate` = {self.rate:g}:"
                f" rate * period = {self.rate * period:.3g} is above {MAX_RATE_PERIOD:g}, where"
                " the contraction per period exp(-rate * period) underflows double precision;"
                f" use a period of at most {MAX_RATE_PERIOD / self.rate:.3g} s (or a lower rate)",
                "network.period")
        bmax = math.exp(-self.rate * period)
        if self.consensus_radius is not None and self.consensus_radius > bmax * (1 + 1e-12):
            raise InvalidInputError.at_field(
                f"= {self.consensus_radius} must lie in"
                f" [0, exp(-rate*period)] = [0, {bmax:.6g}]",
                "design.consensus_radius",
            )


@dataclass(frozen=True)
class Scenario:
    """Plant, agents, network and design request, checked for consistency.

    Parameters
    ----------
    plant : Plant
        The observed plant ``dx/dt = A x + B u``.
    agents : sequence of Agent
        In order; names must be unique; every ``C_i`` has ``n`` columns.
    network : Network
        Edges must name existing agents.
    design : DesignSpec
        Kept as given: its defaults are resolved when the observer is designed
        (:func:`multihop.gains.resolve_targets`), so they follow a changed period.
    name : str
        Free text.
    simulation : SimulationSpec, optional
        What :func:`multihop.simulate` runs by default; ``None`` if absent.
        Kept as given: its defaults (``hold_step = period / 100``, zero
        ``xhat0``) are resolved at each run, so they follow a changed period.

    Examples
    --------
    >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0))
    >>> s.in_neighbours
    ((),)
    """

    plant: Plant
    agents: tuple[Agent, ...]
    network: Network
    design: DesignSpec
    name: str = "scenario"
    simulation: SimulationSpec | None = None
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)
    in_neighbours: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        agents = tuple(self.agents)
        if not agents:
            raise InvalidInputError.at_field("is empty; give at least one agent", "agents")
        n = self.plant.n
        index: dict[str, int] = {}
        for k, ag in enumerate(agents):
            if not isinstance(ag, Agent):
                raise InvalidInputError.at_field("must be an Agent", f"agents[{k}]")
            if ag.name in index:
                raise InvalidInputError.at_field(
                    f"= {ag.name!r} is a duplicate (also"
                    f" agents[{index[ag.name]}]); agent names must be unique",
                    f"agents[{k}].name",
                )
            index[ag.name] = k
            bad = [u for u in ag.inputs or () if u >= self.plant.ninputs]
            if bad:
                raise InvalidInputError(
                    f'`agents[{k}] (agent "{ag.name}").inputs` names inputs {bad}; the plant'
                    f" has {self.plant.ninputs} input(s) (columns of plant.B, 0-based)",
                    f"agents[{k}].inputs")
            if ag.m == 0 and ag.C.shape[1] != n:
                ag = Agent(ag.name, np.zeros((0, n)), ag.inputs)  # `C = []`: no sensor
                agents = (*agents[:k], ag, *agents[k + 1 :])
            elif ag.C.shape[1] != n:
                detail = (f"has {ag.C.shape[1]} columns; expected {n}, one per plant state"
                          f" (n = {n})")
                raise InvalidInputError(f'`agents[{k}] (agent "{ag.name}").C` {detail}',
                                        f"agents[{k}].C", detail=detail)
        nbrs: list[list[int]] = [[] for _ in agents]
        for k, (s, r) in enumerate(self.network.edges):
            for who, role in ((s, "sender"), (r, "receiver")):
                if who not in index:
                    raise InvalidInputError.at_field(
                        f"names unknown {role} {who!r}; known agents:"
                        f" {', '.join(repr(a) for a in index)}",
                        f"network.edges[{k}]",
                    )
            nbrs[index[r]].append(index[s])
        object.__setattr__(self, "agents", agents)
        object.__setattr__(self, "index", dict(index))
        object.__setattr__(self, "in_neighbours", tuple(tuple(v) for v in nbrs))
        if not isinstance(self.design, DesignSpec):
            raise InvalidInputError.at_field("must be a DesignSpec", "design")
        self.design.check_period(self.network.period)
        if self.simulation is not None and not isinstance(self.simulation, SimulationSpec):
            raise InvalidInputError.at_field(
                f"must be a SimulationSpec or None; got"
                f" {type(self.simulation).__name__}", "simulation")

    @property
    def n(self) -> int:
        """Number of plant states."""
        return self.plant.n

    @property
    def p(self) -> int:
        """Number of agents."""
        return len(self.agents)

    @property
    def names(self) -> tuple[str, ...]:
        """Agent names in order."""
        return tuple(a.name for a in self.agents)

    def replace(self, **changes: Any) -> Scenario:
        """Return a copy with fields replaced, validated again (:func:`dataclasses.replace`).

        Examples
        --------
        >>> s = Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1),
        ...              DesignSpec(1.0))
        >>> s.replace(network=Network((), 0.2)).network.period
        0.2
        """
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_statespace(
        cls,
        sys: Any,
        outputs: Mapping[str, Sequence[int]],
        graph: Any,
        period: float,
        rate: float,
        *,
        local_abscissa: float | None = None,
        consensus_radius: float | None = None,
        consensus: str = "graded",
        name: str = "scenario",
        inputs: Mapping[str, Sequence[int]] | None = None,
    ) -> Scenario:
        """Build a scenario from a :class:`control.StateSpace` and a networkx graph.

        ``graph`` may also be a sequence of ``(sender, receiver)`` name pairs.
        The system's ``B`` gives the known inputs (its ``D`` must be zero);
        ``inputs`` maps an agent name to the inputs it knows (default: all).

        Examples
        --------
        >>> import control, networkx as nx
        >>> sys = control.ss([[0, 1], [-1, 0]], [[0], [1]], [[1, 0], [0, 1]], 0)
        >>> g = nx.DiGraph([("a", "b"), ("b", "a")])
        >>> Scenario.from_statespace(sys, {"a": [0], "b": []}, g, 0.1, 1.0).p
        2
        """
        network = (
            Network.from_digraph(graph, period) if hasattr(graph, "is_directed")
            else Network(tuple(graph), period)
        )
        agents = tuple(ag if inputs is None or ag.name not in inputs
                       else Agent(ag.name, ag.C, tuple(inputs[ag.name]))
                       for ag in agents_from_statespace(sys, outputs))
        return cls(
            Plant.from_statespace(sys),
            agents,
            network,
            DesignSpec(rate, local_abscissa, consensus_radius, consensus),
            name=name,
        )

    @classmethod
    def from_networkx(
        cls,
        graph: Any,
        plant: Any,
        period: float,
        rate: float,
        *,
        sensors: Mapping[str, Any] | None = None,
        inputs: Mapping[str, Sequence[int]] | None = None,
        local_abscissa: float | None = None,
        consensus_radius: float | None = None,
        consensus: str = "graded",
        name: str = "scenario",
    ) -> Scenario:
        """Build a scenario on a networkx graph: its nodes are the agents, in node order.

        Parameters
        ----------
        graph : networkx.Graph or networkx.DiGraph
            An edge ``(j, i)`` of a digraph: ``j`` sends to ``i``; an edge of an
            undirected graph is a two-way link (both directions). Node labels
            become agent names (``str``).
        plant : Plant or control.StateSpace
            The plant (a StateSpace also gives ``B``; its ``D`` must be zero).
        period, rate : float
            Exchange period ``T`` and requested rate.
        sensors : mapping, optional
            Agent name -> its ``C_i`` (a matrix), or, with a StateSpace plant,
            the indices of the rows of ``sys.C`` it measures. Default: the node
            attribute ``"C"`` (a matrix) or ``"outputs"`` (row indices); a node
            with neither has no sensor.
        inputs : mapping, optional
            Agent name -> indices of the known inputs it knows; default the node
            attribute ``"inputs"``, else every input.

        Examples
        --------
        >>> import networkx as nx
        >>> g = nx.cycle_graph(["a", "b"])            # undirected: a two-way link
        >>> g.nodes["a"]["C"] = [[1.0, 0.0]]
        >>> sc = Scenario.from_networkx(g, Plant([[0, 1], [-1, 0]]), 0.1, 1.0)
        >>> sc.network.edges, sc.agents[1].m
        ((('a', 'b'), ('b', 'a')), 0)
        """
        if not hasattr(graph, "is_directed") or not hasattr(graph, "nodes"):
            raise InvalidInputError.at_field(
                f"must be a networkx Graph or DiGraph; got {type(graph).__name__}",
                "graph")
        digraph = graph if graph.is_directed() else graph.to_directed()
        sys = None if isinstance(plant, Plant) else plant
        pl = plant if isinstance(plant, Plant) else Plant.from_statespace(plant)
        Cs = None if sys is None else np.asarray(sys.C, dtype=float)
        agents = []
        for node, attrs in digraph.nodes(data=True):
            nm = str(node)
            given = (sensors or {}).get(nm, attrs.get("C", attrs.get("outputs")))
            if given is None:
                C: Any = np.zeros((0, pl.n))
            elif Cs is not None and np.ndim(given) == 1:
                C = agents_from_statespace(sys, {nm: list(given)})[0].C
            else:
                C = given
            known = (inputs or {}).get(nm, attrs.get("inputs"))
            agents.append(Agent(nm, C, None if known is None else tuple(known)))
        return cls(pl, tuple(agents), Network.from_digraph(digraph, period),
                   DesignSpec(rate, local_abscissa, consensus_radius, consensus), name=name)
