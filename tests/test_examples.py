"""The example scenarios beyond the paper: the packaged ``multihop/examples/*.toml`` (one copy).

Each file must load without warnings; the detectable ones must design and
certify at their rate, the not-detectable one must fail naming its agents,
and the fixes its comments suggest must work.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

import multihop
from multihop.cli.entry import main
from multihop.io.scenario import example_text, list_examples, load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "src" / "multihop" / "examples"
NAMES = ("ring20", "no-spanning-tree", "not-detectable", "robots")
DETECTABLE = (pytest.param("ring20", marks=pytest.mark.slow),  # 160 states (~2 s)
              "no-spanning-tree", "robots")


def _load(name: str, overrides: list[str] | tuple[str, ...] = ()) -> multihop.Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the examples must load without any warning
        return load_scenario(EXAMPLES / f"{name}.toml", overrides=list(overrides))


@pytest.mark.parametrize("name", NAMES)
def test_the_packaged_file_is_what_example_prints(name: str) -> None:
    assert name in list_examples()
    assert example_text(name) == (EXAMPLES / f"{name}.toml").read_text(encoding="utf-8")


def test_one_copy_of_each_example() -> None:
    """The repository's ``examples/`` holds the notebook; the scenario files live in the package."""
    root = Path(__file__).resolve().parents[1] / "examples"
    assert sorted(p.name for p in root.glob("*.toml")) == []


@pytest.mark.parametrize("name", NAMES)
def test_example_command_prints_it(name: str, capsys) -> None:
    assert main(["example", name]) == 0
    assert capsys.readouterr().out == example_text(name)


@pytest.mark.parametrize("name", DETECTABLE)
def test_detectable_examples_design_and_certify(name: str) -> None:
    sc = _load(name)
    obs = multihop.design(sc)
    assert obs.meets_property1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default targets certify the full rate
        cert = multihop.certify(obs, method="lyapunov")
    assert cert.rate == pytest.approx(sc.design.rate)
    assert np.isfinite([cert.kappa, cert.gamma_c, cert.gamma_d]).all()


@pytest.mark.parametrize("name", DETECTABLE)
def test_detectable_examples_simulate(name: str) -> None:
    sc = _load(name)
    traj = multihop.simulate(sc, record="jumps").run(0)   # the file's [simulation] section
    e = traj.stacked_error_norm
    assert traj.t[-1] == pytest.approx(sc.simulation.duration)
    assert e[-1] < 1e-2 * e[0]


def test_ring20_is_large_and_deep() -> None:
    sc = _load("ring20")
    assert (sc.p, sc.n) == (20, 8)
    assert all(a.m == 1 for a in sc.agents)
    g = sc.network.to_digraph(sc.names)
    ring = {(str(i), str(i % 20 + 1)) for i in range(1, 21)}
    assert ring <= set(g.edges)
    assert len(g.edges) == 24                                 # the ring and four chords
    dec = multihop.decompose(sc)
    assert set(dec.hops) == {2, 3, 4, 5, 6}
    assert dec["1"].dims == (2, 4, 2, 0)                      # as the file's comment says


def test_no_spanning_tree_has_none_and_is_detectable() -> None:
    sc = _load("no-spanning-tree")
    g = sc.network.to_digraph(sc.names)
    # a directed spanning tree exists iff some node reaches every other node
    assert not any(len(nx.descendants(g, v)) == sc.p - 1 for v in g)
    assert nx.number_weakly_connected_components(g) == 3
    assert any(a.m == 0 for a in sc.agents)                   # n3 has no sensor
    dec = multihop.decompose(sc)
    assert multihop.best_rate(sc) == pytest.approx(6.0)       # the unmeasured mode at -6
    assert all(a.margin == pytest.approx(5.0) for a in dec.agents)
    assert dec["lone"].hops == 0


def test_not_detectable_names_the_agents() -> None:
    sc = _load("not-detectable")
    with pytest.raises(multihop.NotDetectableError,
                       match=r"agents 'a', 'b' cannot see the mode 0±2j, which the sensor of"
                             r" agent 'c' sees: add an edge .*no agent's sensor sees the mode"
                             r" -0\.5, so no edge can help") as info:
        multihop.decompose(sc)
    assert set(info.value.failing) == {"a", "b", "c"}
    assert info.value.best_rate == 0.0
    with pytest.raises(multihop.NotDetectableError):
        multihop.design(sc)


def test_not_detectable_cli_is_one_line(capsys) -> None:
    assert main(["analyze", str(EXAMPLES / "not-detectable.toml")]) == 2
    out, err = capsys.readouterr()
    assert out.count("x NO") == 3  # the table, with the failing agents marked
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("error: the plant is not collectively alpha-detectable")


def _suggested_overrides() -> dict[str, str]:
    """The ``--set`` assignments the comments of not-detectable.toml suggest, by key."""
    text = (EXAMPLES / "not-detectable.toml").read_text(encoding="utf-8")
    pattern = r"--set '?((network\.edges|agents\[2\]\.C|design\.rate)=[^'\n)]*)"
    found = {key: assignment for assignment, key in re.findall(pattern, text)}
    assert set(found) == {"network.edges", "agents[2].C", "design.rate"}, found
    return found


def test_not_detectable_fixes_from_its_comments_work() -> None:
    fix = _suggested_overrides()
    edge = _load("not-detectable", [fix["network.edges"]])
    assert multihop.best_rate(edge) == pytest.approx(0.5)
    with pytest.raises(multihop.NotDetectableError, match=r"lower `design\.rate` below 0\.5"):
        multihop.decompose(edge)
    slower = _load("not-detectable", [fix["network.edges"], fix["design.rate"]])
    assert multihop.decompose(slower).hops == (1, 2, 1)
    sensor = _load("not-detectable", [fix["network.edges"], fix["agents[2].C"]])
    assert multihop.best_rate(sensor) == np.inf
    assert multihop.design(sensor).meets_property1
