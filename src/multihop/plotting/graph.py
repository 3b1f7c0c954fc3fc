"""The communication graph with each agent's hop depth and subspace dimensions."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..decomposition import Decomposition, decompose
from ..exceptions import InvalidInputError, NotDetectableError
from ..model import Scenario
from .style import (
    LEVEL_COLOURS,
    SIZE_GRAPH,
    figure_axes,
    styled,
)

__all__ = ["plot_network", "ring_order"]

Array = NDArray[np.float64]


def _decomposition(obj: Scenario | Decomposition) -> tuple[Scenario, Decomposition | None,
                                                           dict[str, Any]]:
    if isinstance(obj, Decomposition):
        return obj.scenario, obj, {}
    if isinstance(obj, Scenario):
        try:
            return obj, decompose(obj), {}
        except NotDetectableError as err:
            warnings.warn(f"drawing the network without l_i: {err}", stacklevel=3)
            return obj, None, dict(err.failing) if isinstance(err.failing, dict) else {}
    raise InvalidInputError(
        f"plot_network needs a Scenario or a Decomposition; got {type(obj).__name__}",
        "scenario")


def _path_order(sc: Scenario) -> list[str] | None:
    """The agents in order along the graph if it is a path (a chain, edges either way)."""
    import networkx as nx

    U = nx.Graph(sc.network.to_digraph(sc.names))
    if sc.p < 2 or not nx.is_connected(U) or U.number_of_edges() != sc.p - 1 \
            or max(d for _, d in U.degree()) > 2:
        return None
    start = next(v for v, d in U.degree() if d == 1)
    return list(nx.dfs_preorder_nodes(U, start))


def ring_order(sc: Scenario) -> list[str] | None:
    """The agents in order around a cycle through all of them, if the graph has an obvious one.

    The scenario's own order when consecutive agents (and the last and the
    first) are neighbours, edges either way (a ring, possibly with chords);
    otherwise, if every agent has exactly two neighbours and the graph is
    connected, the order along that cycle; otherwise ``None``.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> ring_order(example_scenario("ring20"))[:3]
    ['1', '2', '3']
    """
    import networkx as nx

    U = nx.Graph(sc.network.to_digraph(sc.names))
    names = list(sc.names)
    if sc.p < 3 or not nx.is_connected(U):
        return None
    if all(U.has_edge(names[k], names[(k + 1) % sc.p]) for k in range(sc.p)):
        return names
    if all(d == 2 for _, d in U.degree()):
        return list(nx.dfs_preorder_nodes(U, names[0]))
    return None


def _layout(sc: Scenario) -> dict[str, Any]:
    import networkx as nx

    G = sc.network.to_digraph(sc.names)
    chain = _path_order(sc)
    if chain is not None:  # a path is drawn as a path, left to right
        return {v: np.array([float(k), 0.0]) for k, v in enumerate(chain)}
    ring = ring_order(sc)
    if ring is not None:  # a ring on a circle, in its order, clockwise from the top
        ang = np.pi / 2 - 2 * np.pi * np.arange(sc.p) / sc.p
        return {v: np.array([np.cos(a), np.sin(a)]) for v, a in zip(ring, ang, strict=True)}
    if sc.p <= 12:
        return nx.circular_layout(G)
    return nx.kamada_kawai_layout(nx.Graph(G))


def plot_network(scenario: Scenario | Decomposition, ax: Axes | None = None) -> Figure:
    """The communication graph, with each agent's hop depth ``l_i`` and ``dim W_{i,r}``.

    Parameters
    ----------
    scenario : Scenario or Decomposition
        A scenario is decomposed at its design rate. If it is not
        collectively detectable, the graph is drawn without ``l_i``, the
        failing agents in red, with a warning.
    ax : Axes, optional
        Axes to draw on; default a new figure.

    Returns
    -------
    Figure

    Notes
    -----
    An arrow ``j -> i`` means ``j`` sends its estimate to ``i`` (``j in N_i``).
    Next to each node: ``l_i`` and the dimensions ``n_{i,0} n_{i,1} ...
    n_{i,l_i+1}`` of the multi-hop decomposition (the last one unobservable);
    node colours group agents by ``l_i``; a white dashed node has no sensor.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop import examples
    >>> fig = plot_network(examples.paper())
    >>> fig.axes[0].get_title(loc="left")
    "network of 'paper-example'"
    >>> plt.close(fig)
    """
    import networkx as nx

    sc, dec, failing = _decomposition(scenario)
    G = sc.network.to_digraph(sc.names)
    pos = _layout(sc)
    hops = dec.hops if dec is not None else None
    levels = sorted(set(hops)) if hops is not None else []

    def colour(i: int) -> str:
        if sc.names[i] in failing:
            return "#f4a6a6"
        if hops is None:
            return "#d9d9d9"
        return LEVEL_COLOURS[levels.index(hops[i]) % len(LEVEL_COLOURS)]

    chain = _path_order(sc)
    # a larger network gets a larger figure and smaller nodes: labels stay readable
    side = max(SIZE_GRAPH[0], 0.38 * sc.p)
    with styled():
        fig, a = figure_axes(ax, (side, side * SIZE_GRAPH[1] / SIZE_GRAPH[0]) if chain is None
                             else (max(4.0, 1.1 * sc.p), 2.6))
        a.grid(False)
        size = 650 if sc.p <= 12 else 420
        nodes = list(sc.names)
        nx.draw_networkx_nodes(G, pos, ax=a, nodelist=nodes, node_size=size,
                               node_color=[colour(i) for i in range(sc.p)],
                               edgecolors="0.2", linewidths=0.9)
        hollow = [v for i, v in enumerate(nodes) if sc.agents[i].m == 0]
        if hollow:  # no sensor: dashed outline
            nx.draw_networkx_nodes(G, pos, ax=a, nodelist=hollow, node_size=size,
                                   node_color="white", edgecolors="0.2", linewidths=0.9,
                                   node_shape="o").set_linestyle("--")
        nx.draw_networkx_labels(G, pos, ax=a, font_size=9)
        nx.draw_networkx_edges(G, pos, ax=a, arrows=True, arrowstyle="-|>", arrowsize=12,
                               node_size=size, connectionstyle="arc3,rad=0.12",
                               edge_color="0.35", width=1.0)
        centre = np.array([pos[v] for v in nodes]).mean(axis=0)
        for i, name in enumerate(nodes):
            if dec is not None:
                ag = dec.agents[i]
                text = f"$\\ell$ = {ag.hops}\n" + "·".join(map(str, ag.dims))
            else:
                text = "not detectable" if name in failing else "?"
            if sc.agents[i].m == 0:
                text += "\n(no sensor)"
            out = np.asarray(pos[name]) - centre
            norm = float(np.linalg.norm(out))
            dx, dy = out / norm if norm > 1e-9 else (0.0, -1.0)
            if chain is not None:  # along a path: above and below in turn, never overlapping
                dx, dy = 0.0, (1.0 if chain.index(name) % 2 == 0 else -1.0) * 1.1
            a.annotate(text, xy=pos[name], xytext=(30 * dx, 30 * dy),
                       textcoords="offset points", ha="center", va="center", fontsize=7.5,
                       color="0.15", linespacing=1.1)
        if hops is not None and len(levels) > 1:
            from matplotlib.patches import Patch

            a.legend(handles=[Patch(facecolor=LEVEL_COLOURS[k % len(LEVEL_COLOURS)],
                                    edgecolor="0.2", label=f"$\\ell_i$ = {lv}")
                              for k, lv in enumerate(levels)],
                     loc="upper right", fontsize=7)
        a.set_title(f"network of {sc.name!r}", loc="left")
        a.text(0.0, 0.0, f"T = {sc.network.period:g} s, rate α = {sc.design.rate:g}; next to"
               " each agent: $\\ell_i$ and dim $W_{i,r}$, r = 0..$\\ell_i$+1",
               transform=a.transAxes, fontsize=7, color="0.3", va="top", wrap=True)
        if chain is not None:  # one row: room above and below for the labels
            a.set_xlim(-0.6, sc.p - 0.4)
            a.set_ylim(-1.0, 1.0)
        else:
            a.set_aspect("equal")
            a.margins(0.3)
        a.set_axis_off()
    return fig
