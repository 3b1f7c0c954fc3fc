"""Networks from networkx, edge lists and GraphML; state names and units in figures and files."""

from __future__ import annotations

import control
import networkx as nx
import numpy as np
import pytest

from multihop.exceptions import InvalidInputError
from multihop.io.scenario import example_text, load_scenario, parse_scenario
from multihop.model import Plant, Scenario

RING = [("1", "2"), ("2", "3"), ("3", "4"), ("4", "1")]


def test_from_networkx_digraph_with_sensor_attributes():
    g = nx.DiGraph()
    for k in range(3):
        g.add_node(f"r{k}", C=np.eye(3)[k:k + 1], inputs=[k % 2])
    g.add_edges_from([("r0", "r1"), ("r1", "r2"), ("r2", "r0")])
    plant = Plant(-np.eye(3), np.eye(3)[:, :2])
    sc = Scenario.from_networkx(g, plant, 0.1, 0.5)
    assert sc.names == ("r0", "r1", "r2")
    assert sc.network.edges == (("r0", "r1"), ("r1", "r2"), ("r2", "r0"))
    assert [a.inputs for a in sc.agents] == [(0,), (1,), (0,)]
    assert np.array_equal(sc.agents[2].C, [[0, 0, 1.0]])


def test_from_networkx_undirected_statespace_and_explicit_sensors():
    sys = control.ss([[0, 1], [-1, 0]], [[0], [1]], [[1, 0], [0, 1]], 0)
    g = nx.path_graph(["a", "b", "c"])
    sc = Scenario.from_networkx(g, sys, 0.1, 1.0, sensors={"a": [0], "c": [1]},
                                inputs={"b": []})
    assert set(sc.network.edges) == {("a", "b"), ("b", "a"), ("b", "c"), ("c", "b")}
    assert [a.m for a in sc.agents] == [1, 0, 1]
    assert sc.agents[1].inputs == ()
    assert sc.plant.ninputs == 1
    with pytest.raises(InvalidInputError, match=r"`graph` must be a networkx Graph"):
        Scenario.from_networkx([("a", "b")], sys, 0.1, 1.0)


def _paper_with_graph(tmp_path, graph_file: str) -> str:
    text = example_text("paper")
    start = text.index("edges = ")
    stop = text.index("]]", start) + 2
    return text[:start] + f'graph = "{graph_file}"' + text[stop:]


@pytest.mark.parametrize("kind", ["edgelist", "graphml", "graphml-undirected"])
def test_network_graph_file(tmp_path, kind):
    ref = parse_scenario(example_text("paper"))
    if kind == "edgelist":
        (tmp_path / "ring.txt").write_text("# sender receiver\n" + "\n".join(
            f"{s} {r}" for s, r in ref.network.edges) + "\n")
        name = "ring.txt"
    else:
        g = nx.DiGraph(list(ref.network.edges)) if kind == "graphml" else \
            nx.Graph([("1", "2"), ("2", "3")])
        nx.write_graphml(g, tmp_path / "ring.graphml")
        name = "ring.graphml"
    (tmp_path / "s.toml").write_text(_paper_with_graph(tmp_path, name))
    sc = load_scenario(tmp_path / "s.toml")
    if kind == "graphml-undirected":
        assert set(sc.network.edges) == {("1", "2"), ("2", "1"), ("2", "3"), ("3", "2")}
    else:
        assert sc.network.edges == ref.network.edges


def test_network_graph_errors(tmp_path):
    (tmp_path / "s.toml").write_text(_paper_with_graph(tmp_path, "nope.txt"))
    with pytest.raises(InvalidInputError, match=r"`network.graph` = 'nope.txt': no such file"):
        load_scenario(tmp_path / "s.toml")
    both = example_text("paper").replace("[network]", '[network]\ngraph = "g.txt"')
    with pytest.raises(InvalidInputError, match=r"`network.graph` and `network.edges` are both"):
        parse_scenario(both, "s.toml")
    (tmp_path / "g.txt").write_text("1 9\n")
    (tmp_path / "t.toml").write_text(_paper_with_graph(tmp_path, "g.txt"))
    with pytest.raises(InvalidInputError, match=r"names unknown receiver '9'"):
        load_scenario(tmp_path / "t.toml")


NAMED = ["p1", "v1", "p2", "v2"]
UNITS = ["m", "m/s", "m", "m/s"]


def _named_scenario():
    text = example_text("paper").replace(
        "[plant]", f"[plant]\nstates = {NAMED!r}\nunits = {UNITS!r}".replace("'", '"'))
    return parse_scenario(text)


@pytest.mark.usefixtures("close_figures")
def test_state_names_in_figures_and_netcdf(tmp_path):
    from multihop.io import load_trajectory, save_trajectory, trajectory_to_dataset
    from multihop.plotting import plot_estimates
    from multihop.simulation import simulate

    sc = _named_scenario()
    traj = simulate(sc, duration=0.5)
    fig = plot_estimates(traj, "1")
    titles = [a.get_title(loc="left") for a in fig.axes]
    assert any(t.startswith("v1 [m/s]") for t in titles), titles
    legends = [t.get_text() for a in fig.axes for t in (a.get_legend().get_texts()
                                                        if a.get_legend() else [])]
    legends += [t.get_text() for lg in fig.legends for t in lg.get_texts()]
    assert all("x_" not in t for t in titles + legends), legends
    ds = trajectory_to_dataset(traj)
    assert ds["state"].values.tolist() == NAMED
    assert ds["state_units"].values.tolist() == UNITS
    save_trajectory(traj, tmp_path / "t.nc")
    back = load_trajectory(tmp_path / "t.nc")
    assert back.scenario.plant.states == tuple(NAMED)
    assert np.array_equal(back.x, traj.x)
