"""One scheduler task per process (:mod:`multihop.runtime.group`): batched flow and jump."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from helpers import KEY, free_base, robots, shared_sensor
from multihop import design
from multihop.examples import deep_chain
from multihop.exceptions import InvalidInputError
from multihop.runtime import RuntimeConfig, replay
from multihop.runtime.group import AgentGroup
from multihop.runtime.observer import LocalObserver, ObserverGroup
from multihop.runtime.plant import PlantModel
from multihop.runtime.record import read_record
from multihop.runtime.trace import assemble
from multihop.runtime.worker import build_nodes, run_nodes
from multihop.simulation.disturbances import noise
from multihop.simulation.engine import ObserverMatrices


@pytest.mark.parametrize("case", ["ring", "relays", "inputs"])
def test_a_group_flows_and_jumps_each_agent_bit_for_bit_as_alone(case):
    sc = {"ring": lambda: deep_chain(5), "relays": lambda: shared_sensor(0.1),
          "inputs": lambda: robots()}[case]()
    mats = ObserverMatrices.from_design(design(sc))
    obs = [LocalObserver(mats, i) for i in range(sc.p)]
    group = ObserverGroup(obs)
    if case == "relays":
        assert sorted(group.parts) == [0, 1]          # a sensorless relay is its own part
    rng = np.random.default_rng(5)
    X0 = rng.normal(size=(sc.p, sc.n))
    for S in (1, 10, 32, 33, 90):
        Z = [o.held_inputs(rng.normal(size=(S, o.m)), rng.normal(size=(S, o.q)) if o.q
                           else None) for o in obs]
        out = group.flow_steps(X0, Z, 0.001)
        for i, o in enumerate(obs):
            Y, U = Z[i][:, :o.m], Z[i][:, o.m:] if o.q else None
            assert np.array_equal(out[i], o.flow_steps(X0[i], Y, 0.001, U)), (case, S, i)
    msgs = [{j: rng.normal(size=sc.n) for j in o.senders[: i % 3]} for i, o in enumerate(obs)]
    got = group.jump(X0, msgs)
    for i, o in enumerate(obs):
        assert np.array_equal(got[i], o.jump(X0[i], msgs[i])), (case, i)


def test_the_composed_flow_is_the_held_flow_step_by_step():
    sc = deep_chain(4)
    o = LocalObserver(ObserverMatrices.from_design(design(sc)), 2)
    Y = np.random.default_rng(1).normal(size=(70, o.m))
    x = np.ones(sc.n)
    steps = []
    for y in Y:
        x = o.flow(x, y, 0.002)
        steps.append(x)
    got = o.flow_steps(np.ones(sc.n), Y, 0.002)
    assert np.abs(got - np.array(steps)).max() <= 1e-12 * np.abs(got).max()


def test_measure_group_is_each_agents_measurement():
    sc = deep_chain(5)
    mats = ObserverMatrices.from_design(design(sc))
    maps = LocalObserver(mats, 0).disc.maps(0.01)
    pm = PlantModel(sc, maps.plant, np.ones(sc.n), 0.01, seed=3,
                    process=noise("box", 0.1), measurement=noise("box", 0.05))
    got = pm.measure_group([1, 3, 4], 250, 530)     # across blocks of plant states
    assert got.shape == (3, 280, 1)
    for a, i in enumerate((1, 3, 4)):
        ref = pm.measure_steps(i, 250, 530)
        assert np.abs(got[a] - ref).max() <= 1e-14 * np.abs(ref).max()
        assert not np.array_equal(ref, np.ones_like(ref) * ref[0])   # the noise is in it
    relay = shared_sensor(0.1)
    rm = ObserverMatrices.from_design(design(relay))
    pr = PlantModel(relay, LocalObserver(rm, 0).disc.maps(0.01).plant, np.ones(4), 0.01, 0)
    with pytest.raises(InvalidInputError, match="one measurement size"):
        pr.measure_group([0, 1], 0, 10)


class _Device:
    live = True

    def read(self, t):
        return np.zeros(1)


def test_a_group_takes_only_agents_read_after_the_fact(paper_design, tmp_path):
    sc = paper_design.scenario
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(4), loopback=True, duration=0.2,
                              key=KEY)
    nodes = build_nodes(sc, paper_design, cfg, range(4), 0, tmp_path, np.zeros(4),
                        np.zeros((4, 4)))
    try:
        nodes[1].sensor = _Device()
        with pytest.raises(ValueError, match="live device"):
            AgentGroup(nodes)
        with pytest.raises(ValueError, match="at least one"):
            AgentGroup([])
    finally:
        for nd in nodes:
            nd.sock.close()


@pytest.mark.slow
def test_a_stalled_group_catches_up_in_event_order_and_replays(tmp_path):
    """The loop blocked for 0.35 s (3.5 periods): every overdue exchange reaches its jump."""
    sc = deep_chain(6)
    obs = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(6), loopback=True, duration=1.2,
                              key=KEY).with_start(time.time() + 0.5)
    nodes = build_nodes(sc, obs, cfg, range(6), 0, tmp_path, np.ones(sc.n),
                        np.zeros((6, sc.n)))

    async def main():
        loop = asyncio.get_running_loop()
        loop.call_at(loop.time() + 0.5 + 0.3, time.sleep, 0.35)   # a stall inside the run
        return await run_nodes(nodes, 0)

    assert asyncio.run(main()) == 0
    late_sends = 0
    for i in range(6):
        rec = read_record(nodes[i].head)
        c = rec["counts"]
        assert rec["status"] == "finished"
        assert c["jumps"] == c["expected"] == 12
        assert (c["applied"], c["late"]) == (12, 0)          # in-process: none lost to the stall
        ex = rec["exch"]
        late_sends += int(np.sum(ex[:, 1] - ex[:, 0] * cfg.period > 0.15))
    assert late_sends >= 6                      # the stall did hold up the exchanges
    live = assemble(sc, obs, cfg, tmp_path, np.ones(sc.n))
    res = replay(live)
    assert max(res.max_rel_error, res.content_error) <= 1e-12
    assert not res.problems(1e-6)
