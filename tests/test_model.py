"""Boundary objects: validation messages and the python-control / networkx constructors."""

from __future__ import annotations

import math

import control
import networkx as nx
import numpy as np
import pytest

from multihop import Agent, DesignSpec, InvalidInputError, Network, Plant, Scenario, decompose


def one(name="a", C=((1.0, 0.0),)):
    return Agent(name, [list(r) for r in C])


def scenario(agents=None, edges=(), period=0.1, rate=1.0, A=((0.0, 1.0), (-1.0, 0.0))):
    agents = agents if agents is not None else (one("a"), one("b", ((0.0, 1.0),)))
    return Scenario(Plant([list(r) for r in A]), tuple(agents), Network(tuple(edges), period),
                    DesignSpec(rate))


@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (lambda: Plant([[1.0, 2.0]]), r"`plant.A` must be square; got shape 1x2"),
        (lambda: Plant([[1.0, math.nan], [0.0, 1.0]]), r"`plant.A` contains NaN or inf"),
        (lambda: Plant([[1.0, 2.0], [3.0]]), r"`plant.A` must be a matrix"),
        (lambda: Agent("a", [[math.inf, 0.0]]), r"agent 'a'.*NaN or inf"),
        (lambda: Network((("a", "b"),), 0.0), r"`network.period` must be > 0"),
        (lambda: Network((("a", "b"),), -1.0), r"`network.period` must be > 0"),
        (lambda: Network((("a", "a"),), 0.1), r"self-loop"),
        (lambda: Network((("a", "b"), ("a", "b")), 0.1), r"appears twice"),
        (lambda: DesignSpec(0.0), r"`design.rate` must be > 0"),
        (lambda: DesignSpec(-1.0), r"`design.rate` must be > 0"),
        (lambda: DesignSpec(1.0, local_abscissa=-0.5), r"local_abscissa.*<= -rate"),
        (lambda: scenario(agents=()), r"`agents` is empty"),
        (lambda: scenario(agents=(one("a"), one("a"))), r"agents\[1\].name.*duplicate"),
        (lambda: scenario(agents=(one("a", ((1.0, 0.0, 0.0),)),)),
         r'`agents\[0\] \(agent "a"\).C` has 3 columns; expected 2'),
        (lambda: scenario(edges=(("a", "zz"),)), r"edges\[0\].*unknown receiver 'zz'"),
        (lambda: Scenario(Plant([[0.0]]), (one("a", ((1.0,),)),), Network((), 1.0),
                          DesignSpec(1.0, consensus_radius=0.5)),
         r"consensus_radius.*\[0, 0.367"),
    ],
)
def test_rejections(make, pattern):
    with pytest.raises(InvalidInputError, match=pattern):
        make()


def test_invalid_input_is_a_value_error():
    with pytest.raises(ValueError, match="period"):
        Network((), 0.0)


def test_no_sensor_agent_accepts_empty_list():
    sc = scenario(agents=(one("a"), Agent("b", [])), edges=(("a", "b"),))
    assert sc.agents[1].C.shape == (0, 2)
    assert decompose(sc)["b"].dims == (0, 2, 0)


def test_from_statespace_and_digraph():
    sys = control.ss([[0, 1], [-1, 0]], [[0], [1]], [[1, 0], [0, 1]], 0)
    g = nx.DiGraph([("a", "b"), ("b", "a")])
    sc = Scenario.from_statespace(sys, {"a": [0], "b": []}, g, 0.1, 1.0)
    assert sc.in_neighbours == ((1,), (0,))
    np.testing.assert_array_equal(sc.agents[0].C, [[1.0, 0.0]])
    with pytest.raises(InvalidInputError, match="continuous time"):
        Plant.from_statespace(control.ss([[0.5]], [[1]], [[1]], 0, dt=0.1))
    with pytest.raises(InvalidInputError, match="output indices"):
        Scenario.from_statespace(sys, {"a": [5]}, g, 0.1, 1.0)
    with pytest.raises(InvalidInputError, match="DiGraph"):
        Network.from_digraph(nx.Graph([(1, 2)]), 0.1)


def test_equality_with_arrays():
    assert Plant([[1.0, 0.0], [0.0, 1.0]]) == Plant(np.eye(2))
    assert Agent("a", [[1.0, 2.0]]) != Agent("a", [[1.0, 3.0]])
