"""Multi-hop decomposition: the paper's example and invariants on random networks."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import assume, given

from multihop import NotDetectableError, best_rate, decompose, examples
from multihop.examples import PAPER_A
from multihop.exceptions import NumericalWarning
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.subspaces import complement
from strategies import literal_stack, obsv_rank, scenarios


def test_paper_example_hops_and_dims():
    """Sec. V: l = (1, 2, 1, 2), dims (2, 2, 0) and (2, 0, 2, 0)."""
    dec = decompose(examples.paper())
    assert dec.hops == (1, 2, 1, 2)
    assert dec["1"].dims == (2, 2, 0)
    assert dec["3"].dims == (2, 2, 0)
    assert dec["2"].dims == (2, 0, 2, 0)
    assert dec["4"].dims == (2, 0, 2, 0)
    assert math.isinf(dec.best_rate)
    # agent 3 measures x3, so it observes the second oscillator (x3, x4) locally
    W0 = dec["3"].W[0]
    assert np.allclose(W0 @ W0.T, np.diag([0, 0, 1, 1]), atol=1e-12)


def test_unknown_agent_lookup():
    with pytest.raises(KeyError, match="unknown agent 'x'"):
        decompose(examples.paper())["x"]


def test_not_detectable_names_agents_and_modes():
    # a path 1 -> 2 -> 3 -> 4: agents 1 and 2 never see the second oscillator; the
    # sensors of 3 and 4 see it, so an edge helps; the modes are named once, not per agent
    with pytest.raises(NotDetectableError, match=r"agents '1', '2' cannot see the mode 0±2j,"
                       r" which the sensor of agents '3', '4' see: add an edge") as info:
        decompose(examples.paper(edges=(("1", "2"), ("2", "3"), ("3", "4"))))
    assert str(info.value).count("0±2j") == 1
    assert set(info.value.failing) == {"1", "2"}
    (mode,) = info.value.modes
    assert (mode.remedy, mode.sensed_by, mode.missing) == ("edge", ("3", "4"), ("1", "2"))
    assert [a.detectable for a in info.value.agents] == [False, False, True, True]
    assert isinstance(info.value, ValueError)
    assert "No positive rate" in str(info.value)


def test_not_detectable_reports_best_rate():
    # second oscillator replaced by a stable pair at -0.5: rates below 0.5 are fine
    A = np.array(PAPER_A, dtype=float)
    A[2:, 2:] = [[-0.5, 2.0], [-2.0, -0.5]]
    sc = examples.paper(edges=(("1", "2"), ("2", "3"), ("3", "4")), A=A)
    assert best_rate(sc) == pytest.approx(0.5)
    with pytest.raises(NotDetectableError, match=r"fastest rate this network can certify is 0\.5"):
        decompose(sc)
    assert decompose(sc, rate=0.49).hops == (0, 0, 1, 2)


def test_mode_exactly_at_minus_rate_fails():
    A = np.diag([-1.0, 0.0])
    sc = Scenario(Plant(A), (Agent("a", [[0.0, 1.0]]),), Network((), 0.1), DesignSpec(1.0))
    with pytest.raises(NotDetectableError, match=r"not faster than -rate = -1\): no agent's"
                       r" sensor sees the mode -1, so no edge can help \(agent 'a' misses it\)"):
        decompose(sc)
    assert decompose(sc, rate=0.999).hops == (0,)


def test_rate_must_be_positive():
    with pytest.raises(ValueError, match="rate"):
        decompose(examples.paper(), rate=0.0)


def test_agent_without_sensor_and_no_spanning_tree():
    # two sensing agents feeding a third that has no sensor; no spanning tree
    C = np.zeros((4, 4))
    C[0, 0] = 1
    C[1, 2] = 1
    agents = (Agent("s1", C[0:1]), Agent("s2", C[1:2]), Agent("blind", []))
    sc = Scenario(Plant(PAPER_A), agents, Network((("s1", "blind"), ("s2", "blind")), 0.1),
                  DesignSpec(0.5))
    with pytest.raises(NotDetectableError, match=r"agent 's1'.*agent 's2'"):
        decompose(sc)
    # with a fast second mode pair and a sensor that sees both, all is fine
    A = np.array(PAPER_A, dtype=float)
    A[2:, 2:] = [[-3.0, 1.0], [-1.0, -3.0]]
    C2 = np.array([[1.0, 0.0, 1.0, 0.0]])
    sc2 = sc.replace(plant=Plant(A), agents=(agents[0], Agent("s2", C2), agents[2]))
    dec = decompose(sc2)
    assert dec["blind"].dims == (0, 4, 0)
    assert dec["s1"].dims == (2, 2)  # fast leftover allowed at hop 0
    assert dec["s2"].dims == (4, 0)
    assert dec.hops == (0, 0, 1)


def _detectable_or_skip(sc):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)  # random cases: close rank calls
            return decompose(sc)
    except NotDetectableError as err:
        failing = err.failing
    # the error must be consistent with the best achievable rate
    assert best_rate(sc) <= sc.design.rate + 1e-6
    assert failing
    return None


@pytest.mark.slow  # 40 random scenarios (~2 s)
@given(scenarios())
def test_random_decomposition_invariants(sc):
    dec = _detectable_or_skip(sc)
    assume(dec is not None)  # the not-detectable case was checked in the helper
    A, n = sc.plant.A, sc.n
    assert best_rate(sc) > sc.design.rate
    for i, ag in enumerate(dec.agents):
        Wi = ag.basis
        assert Wi.shape == (n, n)
        np.testing.assert_allclose(Wi.T @ Wi, np.eye(n), atol=1e-9)
        for r in range(ag.hops + 1):
            O = np.hstack(ag.W[: r + 1])
            # dimension agrees with the literal stacked C_{i,r} (independent computation)
            if r <= 3 and literal_stack(sc, i, r).shape[0] <= 200:
                assert O.shape[1] == obsv_rank(literal_stack(sc, i, r), A)
            P = O @ O.T
            # O_{i,r} is A^T-invariant
            assert np.linalg.norm(A.T @ O - P @ A.T @ O) < 1e-7 * max(1, np.linalg.norm(A))
            if r >= 1:
                for j in sc.in_neighbours[i]:
                    Oj = np.hstack(dec.agents[j].W[:r])  # O_{j,r-1}
                    assert np.linalg.norm(Oj - P @ Oj) < 1e-7
        # the leftover block is alpha-stable
        eig = ag.unobservable_eigenvalues
        assert np.all(eig.real < -sc.design.rate)
        Wl = ag.W[-1]
        if Wl.shape[1]:
            e2 = np.linalg.eigvals(Wl.T @ A @ Wl)
            assert np.all(e2.real < -sc.design.rate)
        # l_i is minimal: one hop earlier some unobservable mode is too slow
        if ag.hops > 0:
            Wc = complement(np.hstack(ag.W[: ag.hops]))
            e_prev = np.linalg.eigvals(Wc.T @ A @ Wc)
            assert np.max(e_prev.real) >= -sc.design.rate - 1e-9
        for j in sc.in_neighbours[i]:
            assert ag.hops <= dec.agents[j].hops + 1
