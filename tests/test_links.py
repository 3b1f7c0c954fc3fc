"""Link models (per-edge loss, Gilbert-Elliott, switching graphs) and delay compensation."""

from __future__ import annotations

import numpy as np
import pytest

from multihop import example_scenario
from multihop.exceptions import InvalidInputError
from multihop.robust import certify_robust
from multihop.simulation import EdgeLoss, GilbertElliott, SwitchingGraph, simulate
from multihop.simulation.links import edge_names

KW = dict(x0=[1.0, 0.0, 0.5, 0.0], process=0.0, measurement=0.0, communication=0.0)


def test_edge_loss_rates_per_edge(paper_own_design):
    obs = paper_own_design
    names = edge_names(obs.scenario)
    links = EdgeLoss({names[0]: 0.5, names[1]: 1.0})
    traj = simulate(obs.scenario, obs, duration=40.0, links=links, record="jumps", **KW).run(0)
    rounds = traj.jump_times.size
    # edge 1 never delivers, edge 0 about half the time, the others always
    expected = rounds * 2 + rounds * 0.5
    assert abs(traj.messages_delivered - expected) < 4 * np.sqrt(rounds * 0.25)
    assert traj.messages_sent == 4 * rounds


def test_gilbert_elliott_bursts_and_rate():
    sc = example_scenario("paper")
    ge = GilbertElliott(0.1, 0.25)
    draw = ge.sampler(sc)
    rng = np.random.default_rng(0)
    flags = np.concatenate([draw(rng, 256) for _ in range(40)])[:, 0, 0]  # one edge
    lost = flags == 0
    assert abs(lost.mean() - ge.loss_rate) < 0.03
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]
    assert abs(runs.mean() - 1 / 0.25) < 0.5   # mean burst length 1 / p_bad_good


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_switching_graph_is_losses_on_the_union_graph(paper_own_design):
    obs = paper_own_design
    names = edge_names(obs.scenario)
    g = SwitchingGraph([names, names[:2]], dwell=3)
    flags = np.concatenate([g.sampler(obs.scenario)(np.random.default_rng(1), 6)])
    assert flags[:3, 0].tolist() == [[1.0, 1.0, 1.0, 1.0]] * 3
    assert flags[3:6, 0].tolist() == [[1.0, 1.0, 0.0, 0.0]] * 3
    a = simulate(obs.scenario, obs, duration=5.0, links=g, record="jumps", **KW).run(0)
    b = simulate(obs.scenario, obs, duration=5.0, links=g, record="jumps",
                 engine="events", **KW).run(0)
    assert np.allclose(a.xhat, b.xhat, atol=1e-12)
    # at most 3 consecutive losses per edge: the worst-case certificate holds
    cert = certify_robust(obs, max_consecutive_losses=3)
    e = a.stacked_error_norm
    assert np.all(e <= cert.bound(a.t, e[0]) * (1 + 1e-9))
    with pytest.raises(InvalidInputError, match="not an edge"):
        SwitchingGraph([[("x", "y")]]).sampler(obs.scenario)


def test_markov_switching_and_bad_inputs(paper_own_design):
    obs = paper_own_design
    names = edge_names(obs.scenario)
    g = SwitchingGraph([names, []], transition=[[0.8, 0.2], [0.5, 0.5]])
    traj = simulate(obs.scenario, obs, duration=5.0, links=g, seed=2, record="jumps",
                    **KW).run(0)
    assert 0 < traj.messages_delivered < traj.messages_sent
    with pytest.raises(InvalidInputError, match="row-stochastic"):
        SwitchingGraph([names], transition=[[0.5]])
    with pytest.raises(InvalidInputError, match="not both"):
        simulate(obs.scenario, obs, duration=1.0, links=g, loss=0.1, **KW)
    with pytest.raises(InvalidInputError, match="probability"):
        EdgeLoss({names[0]: 1.5})


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_time_stamp_compensation(paper_own_design):
    """With compensation the delayed error dynamics are autonomous: the error of a moving
    plant converges (the compensated certificate holds); without, it stalls at the
    plant-motion floor."""
    obs = paper_own_design
    kw = dict(duration=20.0, delay=0.05, **KW)
    comp = simulate(obs.scenario, obs, compensated=True, **kw).run(0)
    plain = simulate(obs.scenario, obs, **kw).run(0)
    cert = certify_robust(obs, delay=0.05, compensated=True)
    e = comp.stacked_error_norm
    assert np.all(e <= cert.bound(comp.t, e[0]) * (1 + 1e-9))
    assert e[-1] < 1e-5
    assert plain.stacked_error_norm[-1] > 100 * e[-1]


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_clock_offset_and_drift(paper_own_design):
    obs = paper_own_design
    from multihop.simulation import AgentClocks

    T = obs.period
    sc = obs.scenario
    names = sc.names
    clocks = AgentClocks(offset={names[1]: 0.03}, drift={names[2]: 0.08, names[3]: -0.08})
    traj = simulate(sc, obs, duration=3.0, clocks=clocks, record="jumps", timer0=0.0, **KW).run(0)
    jt = traj.jump_times
    for off, d in ((0.0, 0.0), (0.03, 0.0), (0.0, 0.08), (0.0, -0.08)):
        mine = np.array([(r + 1) * T * (1 + d) + off for r in range(40)])
        mine = mine[mine <= 3.0]
        # every instant of this agent is a jump of the run
        assert np.all(np.min(np.abs(jt[None, :] - mine[:, None]), axis=1) < 1e-9)
    # drift 0.08 T = 0.008 <= eps: the jitter certificate covers these runs
    cert = certify_robust(obs, jitter=0.0081)
    traj = simulate(sc, obs, duration=6.0, clocks=clocks, **KW).run(0)
    e = traj.stacked_error_norm
    assert np.all(e <= cert.bound(traj.t, e[0]) * (1 + 1e-9))
    with pytest.raises(InvalidInputError, match="unknown agent"):
        simulate(sc, obs, duration=1.0, clocks=AgentClocks(offset={"zz": 0.0}), **KW)
    with pytest.raises(InvalidInputError, match="drift"):
        AgentClocks(drift={names[0]: 0.7})


def test_event_triggered_sends(paper_own_design):
    obs = paper_own_design
    from multihop.certificate import certify
    from multihop.simulation import EventTrigger

    trig = EventTrigger(0.2)
    kw = dict(duration=15.0, trigger=trig, **KW)
    a = simulate(obs.scenario, obs, **kw).run(0)
    b = simulate(obs.scenario, obs, engine="events", **kw).run(0)
    assert np.allclose(a.xhat, b.xhat, atol=1e-10)
    assert a.messages_delivered == b.messages_delivered
    saved = a.messages_sent - a.messages_delivered
    assert 0 < saved < a.messages_sent
    cert = certify(obs)
    ub = trig.ultimate_bound(cert.gamma_d, len(edge_names(obs.scenario)))
    e = a.stacked_error_norm
    assert np.all(e <= cert.bound(a.t, e[0]) + ub)
    # a zero threshold sends everything: the nominal run
    c = simulate(obs.scenario, obs, duration=3.0, trigger=EventTrigger(0.0), **KW).run(0)
    d = simulate(obs.scenario, obs, duration=3.0, **KW).run(0)
    assert np.allclose(c.xhat, d.xhat, atol=1e-12)
    assert c.messages_delivered == d.messages_delivered
