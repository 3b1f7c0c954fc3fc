"""Gain design: Property 1 on the paper's example and on random networks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given

from helpers import design_or_none
from multihop import design, examples, target_from_poles
from multihop.examples import PAPER_A
from multihop.exceptions import InvalidInputError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from strategies import scenarios


def radius_paper(consensus="radius", **spec):
    """Section V (:func:`multihop.examples.paper`) with the ``"radius"`` consensus family."""
    return examples.paper(consensus=consensus, **spec)


def test_paper_property1():
    obs = design(radius_paper(local_abscissa=-5.0, consensus_radius=math.exp(-0.1)))
    assert obs.meets_property1
    assert all(v for v in obs.property1().values())
    np.testing.assert_allclose(obs.local_abscissa, -5.0, rtol=1e-9)
    for i, radii in enumerate(obs.consensus_radius):
        nonempty = [r for r, d in zip(radii, obs.decomposition.agents[i].dims[1:-1],
                                      strict=True) if d]
        np.testing.assert_allclose(nonempty, math.exp(-0.1), rtol=1e-9)
    # agent 2's hop 1 adds nothing: an empty gain
    assert obs.gain("2", "1", 1).shape == (0, 2)
    assert obs.gain("2", "1", 2).shape == (2, 2)


def test_gain_lookup_errors():
    obs = design(radius_paper())
    with pytest.raises(KeyError, match="unknown agent 'zz'"):
        obs.gain("zz", "1", 1)
    with pytest.raises(KeyError, match="not an in-neighbour"):
        obs.gain("2", "3", 1)


def test_user_poles_and_targets():
    target = target_from_poles([0.5 + 0.2j, 0.5 - 0.2j])
    obs = design(radius_paper(), local_poles={"1": [-7.0, -8.0]},
                 consensus_targets={("2", 2): target})
    assert obs.local_abscissa[0] == pytest.approx(-7.0)
    assert obs.consensus_radius[1][1] == pytest.approx(abs(0.5 + 0.2j))
    with pytest.raises(InvalidInputError, match=r"3 local poles given; .* n_i0 = 2"):
        design(radius_paper(), local_poles={"3": [-6.0, -7.0, -8.0]})
    with pytest.raises(InvalidInputError, match="slower than -rate"):
        design(radius_paper(), local_poles={"3": [-6.0, -0.5]})
    with pytest.raises(InvalidInputError, match="unknown agent"):
        design(radius_paper(), local_poles={"nobody": [-6.0]})


def test_redundant_and_multi_output_sensors():
    C = np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0], [0, 1.0, 1.0, 0]])  # redundant rows
    agents = (Agent("a", C), Agent("b", np.zeros((0, 4))))
    sc = Scenario(Plant(PAPER_A), agents, Network((("a", "b"),), 0.1), DesignSpec(1.0))
    obs = design(sc)
    assert obs.decomposition["a"].dims == (4, 0)
    assert obs.local_abscissa[0] <= -5.0 + 1e-6
    assert obs.L[1].shape == (0, 0)
    assert obs.meets_property1


def test_single_output_deep_local_block():
    # 6 states seen through one output: place_poles needs distinct poles
    A = np.diag(np.ones(5), 1) - np.diag(np.ones(5), -1)
    sc = Scenario(Plant(A), (Agent("a", np.eye(6)[:1]),), Network((), 0.1), DesignSpec(1.0))
    obs = design(sc)
    assert obs.decomposition["a"].dims == (6, 0)
    assert obs.local_abscissa[0] <= -5.0 * (1 - 1e-6)


@given(scenarios())
def test_random_property1(sc):
    obs = design_or_none(sc)
    assume(obs is not None)  # not detectable: checked by test_decomposition
    p1 = obs.property1()
    assert p1["local_request"], p1
    assert p1["consensus_request"], p1
    assert obs.meets_property1
    for i, ag in enumerate(obs.decomposition.agents):
        assert obs.L[i].shape == (ag.dims[0], sc.agents[i].m)
        for r, sv in enumerate(obs.cbar_min_sv[i], start=1):
            if ag.dims[r]:
                assert sv > 1e-8  # Cbar_{i,r} has full column rank
        for g in obs.N[i]:
            assert g.gain.shape == (ag.dims[g.hop], obs.decomposition.agents[g.sender]
                                    .dims[g.hop - 1])


def test_theorem2_inclusion_is_false_but_cbar_has_full_rank():
    """docs/theory.md: the counterexample to the inclusion claimed in Thm. 2's proof."""
    agents = (Agent("i", [[1.0, 0.0]]), Agent("j", [[1.0, 1.0]]))
    edges = (("j", "i"), ("i", "j"))
    sc = Scenario(Plant(np.eye(2)), agents, Network(edges, 0.1), DesignSpec(1.0))
    obs = design(sc)
    W_i1 = obs.decomposition["i"].W[1]
    W_j0 = obs.decomposition["j"].W[0]
    # Im W_{i,1} is not inside Im W_{j,0}
    residual = W_i1 - W_j0 @ (W_j0.T @ W_i1)
    assert np.linalg.norm(residual) > 0.5
    # ... yet Cbar_{i,1} = W_{j,0}^T W_{i,1} has full column rank and Property 1 holds
    assert obs.cbar_min_sv[0][0] == pytest.approx(1 / np.sqrt(2))
    assert obs.meets_property1


def test_min_gain_is_zero_when_the_open_loop_block_already_meets_the_radius():
    from multihop.gains import consensus_target

    E = np.diag([0.5, 0.3])
    assert np.array_equal(consensus_target("min-gain", E, 0.8, 1, 0.9), E)
    scaled = consensus_target("min-gain", 2 * E, 0.8, 1, 0.9)
    assert max(abs(np.linalg.eigvals(scaled))) == pytest.approx(0.8)
