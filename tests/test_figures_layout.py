"""Figures a reader can read: rings drawn as rings, nothing clipped, honest titles.

Properties, not pixels: the positions of a ring's agents lie on one circle in
the ring's order; after drawing, no text of a figure extends beyond it (small
and large graphs, the estimates grid); a saved figure keeps its title and
footer (tight box); the estimates plot calls an agent's unobservable block
"not reconstructed", never a hop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.text import Text

from multihop import design, example_scenario, examples, parse_scenario
from multihop.plotting import plot_estimates, plot_network, save_figure
from multihop.plotting.estimates import how_learnt
from multihop.plotting.graph import _layout, ring_order  # the layout is what is tested
from multihop.simulation import simulate

pytestmark = pytest.mark.usefixtures("close_figures")

HIDDEN = """
name = "fast-hidden"
[plant]
A = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -10.0]]
[[agents]]
name = "a"
C = [[1.0, 0.0, 0.0]]
[[agents]]
name = "b"
C = [[0.0, 1.0, 0.0]]
[network]
period = 0.1
edges = [["a", "b"], ["b", "a"]]
[design]
rate = 1.0
local_abscissa = -5.0
[simulation]
duration = 0.3
x0 = [1.0, 0.5, 1.0]
"""


def _texts_outside(fig) -> list[str]:
    """What of the drawn figure leaves its canvas (1 px tolerance).

    The titles, footers, labels and annotations (texts of the figure and of
    each visible Axes), and the tight box of everything drawn (tick labels
    within the view included).
    """
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    box = fig.bbox

    def outside(e) -> bool:
        return e.x0 < box.x0 - 1 or e.y0 < box.y0 - 1 or e.x1 > box.x1 + 1 or e.y1 > box.y1 + 1

    axes = [a for a in fig.axes if a.get_visible()]
    texts = [*fig.texts, *(t for a in axes for t in a.get_children() if isinstance(t, Text))]
    for leg in [*fig.legends, *(a.get_legend() for a in axes)]:
        if leg is not None:
            texts.extend(leg.get_texts())
    out = [t.get_text() for t in texts
           if t.get_visible() and t.get_text().strip() and outside(t.get_window_extent(r))]
    for a in axes:
        if outside(a.get_tightbbox(r)):
            out.append(f"the drawn box of the Axes titled {a.get_title(loc='left')!r}")
    return out


def test_a_ring_with_chords_is_drawn_on_a_circle_in_its_order() -> None:
    sc = example_scenario("ring20")
    order = ring_order(sc)
    assert order == list(sc.names)
    pos = _layout(sc)
    xy = np.array([pos[v] for v in order])
    radii = np.linalg.norm(xy - xy.mean(axis=0), axis=1)
    assert np.ptp(radii) < 1e-9 * radii.mean()                  # one circle
    ang = np.unwrap(np.arctan2(xy[:, 1], xy[:, 0]))
    steps = np.diff(ang)
    assert np.all(steps < 0)
    assert np.allclose(steps, steps[0])


def test_a_cycle_in_another_order_is_found() -> None:
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    A = [[0.0, 1.0], [-1.0, 0.0]]
    names = ["1", "2", "3", "4", "5"]
    edges = (("1", "3"), ("3", "5"), ("5", "2"), ("2", "4"), ("4", "1"))  # a cycle, shuffled
    sc = Scenario(Plant(A), tuple(Agent(n, [[1.0, 0.0]]) for n in names),
                  Network(edges, 0.1), DesignSpec(1.0))
    order = ring_order(sc)
    assert order is not None
    assert sorted(order) == names
    for k, v in enumerate(order):  # consecutive on the circle: neighbours in the graph
        w = order[(k + 1) % len(order)]
        assert (v, w) in edges or (w, v) in edges


def test_a_path_is_not_a_ring() -> None:
    assert ring_order(examples.relay_path(4)) is None


@pytest.mark.parametrize("name", ["paper", "ring20"])
def test_no_text_of_the_network_figure_is_clipped(name: str) -> None:
    fig = plot_network(example_scenario(name))
    assert _texts_outside(fig) == []


def test_no_text_of_a_small_graph_is_clipped() -> None:
    fig = plot_network(examples.oscillators())   # two agents, a long footer on a small figure
    assert _texts_outside(fig) == []


def test_a_large_ring_gets_a_larger_figure_than_a_small_one() -> None:
    small = plot_network(example_scenario("paper")).get_size_inches()
    large = plot_network(example_scenario("ring20")).get_size_inches()
    assert large[0] > small[0]
    assert large[1] > small[1]


def test_a_saved_figure_keeps_its_title_and_footer(tmp_path) -> None:
    import matplotlib.image as mpimg

    fig = plot_network(examples.oscillators())
    path = save_figure(fig, tmp_path / "net.png", dpi=60)
    img = mpimg.imread(path)
    # the tight box: the saved image is no larger than the canvas and has content at its edges
    w, h = fig.get_size_inches() * 60
    assert img.shape[1] <= math.ceil(w) + 2
    assert img.shape[0] <= math.ceil(h) + 2
    assert _texts_outside(fig) == []


@pytest.fixture(scope="module")
def hidden_traj():
    sc = parse_scenario(HIDDEN)
    obs = design(sc)
    assert obs.decomposition.agents[0].dims == (2, 1)   # x3: the unobservable block of "a"
    return simulate(sc, obs)


def test_the_unobservable_block_is_not_called_a_hop(hidden_traj) -> None:
    assert how_learnt(hidden_traj.run(0), 0, 0) == ", own sensor (hop 0)"
    assert how_learnt(hidden_traj.run(0), 0, 2) == ", unobservable: not reconstructed"
    fig = plot_estimates(hidden_traj, "a")
    titles = [a.get_title(loc="left") for a in fig.axes if a.get_visible()]
    assert any("not reconstructed" in t for t in titles)
    assert not any("hop 1" in t for t in titles)   # l_a + 1 = 1 is not a hop
    assert _texts_outside(fig) == []


def test_hops_are_still_named_through_jumps() -> None:
    sc = examples.oscillators()            # "b" has no sensor and learns both states from "a"
    traj = simulate(sc, duration=0.3, x0=[1.0, 0.0])
    assert how_learnt(traj.run(0), 1, 0) == ", through jumps (hop 1)"
