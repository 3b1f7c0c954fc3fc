"""``design.agent(name)``: the embeddable observer equals the simulator, step by step."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg as sla

import multihop as mh
from multihop import example_scenario
from multihop.exceptions import InvalidInputError
from multihop.model import Agent, DesignSpec, InputSignal, Network, Plant, Scenario
from multihop.simulation import simulate


def static_output_scenario() -> Scenario:
    """``C A = 0`` and ``C B = 0``: the measured output is constant along every flow.

    Then the sampled measurement an embedded observer holds is the simulator's
    continuous one exactly, and the two must agree to rounding.
    """
    A = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, -2.0]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    agents = (Agent("a", [[1.0, 0.0, 0.0]]), Agent("b", np.zeros((0, 3)), (0,)),
              Agent("c", np.zeros((0, 3))))
    edges = (("a", "b"), ("b", "c"), ("c", "a"), ("a", "c"))
    return Scenario(Plant(A, B), agents, Network(edges, 0.1), DesignSpec(0.5))


@pytest.mark.parametrize("projected", [False, True])
def test_stepping_agent_observers_by_hand_reproduces_simulate(projected):
    sc = static_output_scenario()
    d = mh.design(sc)
    rng = np.random.default_rng(1)
    T, h, periods = 0.1, 0.01, 20
    steps = periods * 10 + 1
    noise = rng.uniform(-0.05, 0.05, (steps, 1))          # d_a per hold step
    sig = InputSignal(np.arange(0, 2.0, 0.05), rng.uniform(-1, 1, (40, 2)))
    x0, xh0 = np.array([1.0, -0.5, 0.3]), rng.standard_normal((3, 3))
    traj = simulate(sc, d, duration=periods * T, x0=x0, xhat0=xh0, hold_step=h,
                    measurement=noise, inputs=sig, record="jumps", deterministic=True)
    obs = [d.agent(nm) for nm in sc.names]
    for o, x in zip(obs, xh0, strict=True):
        o.reset(x)
    got = []
    for g in range(periods * 10):
        u = sig.at(g * h + 1e-9 * h)
        for o in obs:
            y = o.C @ x0 + (noise[g] if o.m else 0.0)      # x_1 never moves
            o.flow(y[: o.m], u, h)
        if (g + 1) % 10 == 0:                               # the exchange at (k + 1) T
            sent = {o.name: {lk.peer: (o.message(lk.peer) if projected else o.xhat.copy())
                             for lk in o.sends} for o in obs}
            for o in obs:
                o.jump({s: sent[s][o.name] for s in sent if o.name in sent[s]})
            got.append(np.array([o.xhat for o in obs]))
    after = traj.run(0).xhat[2::2]                          # t = 0, then (before, after)
    assert np.allclose(np.array(got), after, rtol=0, atol=1e-12)


def test_matrices_are_in_state_coordinates_and_match_the_design():
    d = mh.design(example_scenario("paper"))
    dec = d.decomposition
    for i, nm in enumerate(d.scenario.names):
        o = d.agent(nm)
        W0 = dec.agents[i].W[0]
        assert o.L.shape == (4, d.scenario.agents[i].m)
        assert np.allclose(o.L, W0 @ d.L[i])
        local = W0.T @ (o.A - o.L @ o.C) @ W0           # Abar_{i,0}
        if local.size:
            assert max(np.linalg.eigvals(local).real) == pytest.approx(d.local_abscissa[i],
                                                                       abs=1e-9)
        G = sum(lk.gain for lk in o.receives)
        assert all(np.allclose(lk.weights @ lk.projection, lk.gain) for lk in o.receives)
        assert np.asarray(G).shape == (4, 4)
        for lk in o.sends:
            assert np.allclose(lk.projection @ lk.projection.T, np.eye(lk.projection.shape[0]))


def test_to_statespace_matches_the_flow_matrices():
    sc = static_output_scenario()
    o = mh.design(sc).agent("b")
    sys = o.to_statespace()
    assert np.allclose(sys.A, o.A - o.L @ o.C)
    assert np.allclose(sys.B, np.hstack([o.L, o.B]))
    assert np.array_equal(o.B[:, 1], [0.0, 0.0, 0.0])     # b does not know u_1
    dt = 0.013
    zoh = control.c2d(sys, dt, "zoh")
    Ad, By, Bu = o.step_maps(dt)
    assert np.allclose(zoh.A, Ad, atol=1e-13)
    assert np.allclose(zoh.B, np.hstack([By, Bu]), atol=1e-13)
    assert np.allclose(Ad, sla.expm((o.A - o.L @ o.C) * dt), atol=1e-13)


def test_agent_observer_errors_name_the_problem():
    d = mh.design(example_scenario("paper"))
    with pytest.raises(InvalidInputError, match=r"unknown agent 'x'; known agents"):
        d.agent("x")
    o = d.agent("2")
    with pytest.raises(InvalidInputError, match=r"`y` of agent '2' has 2 entries; expected"):
        o.flow([1.0, 2.0], None, 0.1)
    with pytest.raises(InvalidInputError, match=r"receives from \['1'\]; got messages from"):
        o.jump({"3": np.zeros(4)})
    with pytest.raises(InvalidInputError, match=r"sends to \['3'\]; not to '1'"):
        o.message("1")
