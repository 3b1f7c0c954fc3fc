"""Known inputs ``B u`` in the live runtime: plant model, agents' observers, record, replay.

The fast tests run the agents in one process with an in-memory network (no
sockets, no clock): every step is taken in order, so the run is exactly
reproducible. The live run over loopback is in the integration tier.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import free_base
from multihop import design
from multihop.cli.entry import main
from multihop.exceptions import InvalidInputError
from multihop.io.scenario import example_scenario, example_text
from multihop.model import InputSignal
from multihop.runtime import FileSource, RuntimeConfig, ScenarioSource, load_live, replay
from multihop.runtime.agent import AgentNode, RateLimit
from multihop.runtime.inputs import known_inputs, scenario_source
from multihop.runtime.observer import LocalObserver
from multihop.runtime.plant import PlantModel
from multihop.runtime.record import AgentRecord, record_path
from multihop.runtime.sensors import ModelSensor
from multihop.runtime.trace import assemble
from multihop.simulation import simulate
from multihop.simulation.engine import Discretisation, ObserverMatrices

H = 0.01          # sample period and hold step of the fast tests (N = 10 steps per period)


def robots(*overrides):
    """The 2-robot formation (double integrators, 2 acceleration inputs), hold step H."""
    return example_scenario("robots", [f"simulation.hold_step={H}", *overrides])


@pytest.fixture(scope="module")
def partial():
    """r1 knows only its own command u1; r2 knows both."""
    sc = robots("agents[0].inputs=[0]")
    return sc, design(sc)


# -- the observer's flow ---------------------------------------------------------------
def test_local_flow_with_inputs_is_the_engine_and_the_agent_observer(partial):
    sc, d = partial
    mats = ObserverMatrices.from_design(d)
    rng = np.random.default_rng(7)
    xh = rng.normal(size=(1, sc.p, sc.n))
    y = rng.normal(size=(1, sc.p, 1))
    u = rng.normal(size=2)
    # the engine's held flow of all agents with x = 0, d_0 = 0, (d_i, u) = (y, u)
    _, own = mats.with_inputs(np.zeros((1, sc.n)), y, u)
    full = Discretisation(mats, held=True).flow(np.zeros((1, sc.n)), xh, H, np.zeros((1, sc.n)),
                                                own)[1][0]
    for i, name in enumerate(sc.names):
        obs = LocalObserver(mats, i)
        mine = obs.flow(xh[0, i], y[0, i], H, u)
        np.testing.assert_allclose(mine, full[i], rtol=1e-13, atol=1e-15)
        ao = d.agent(name)
        ao.reset(xh[0, i])
        assert np.array_equal(mine, ao.flow(y[0, i], u, H))       # one code path, bit for bit
        # composed over many steps = step by step, to rounding
        Y, U = rng.normal(size=(45, 1)), rng.normal(size=(45, 2))
        steps = obs.flow_steps(xh[0, i], Y, H, U)
        x = xh[0, i]
        for k in range(45):
            x = obs.flow(x, Y[k], H, U[k])
            np.testing.assert_allclose(steps[k], x, rtol=1e-11, atol=1e-13)


def test_an_agent_copies_only_the_inputs_it_knows(partial):
    sc, d = partial
    mats = ObserverMatrices.from_design(d)
    r1, r2 = LocalObserver(mats, 0), LocalObserver(mats, 1)
    x0, y = np.zeros(4), np.zeros(1)
    assert np.array_equal(r1.flow(x0, y, H, np.array([1.0, 5.0])),
                          r1.flow(x0, y, H, np.array([1.0, 0.0])))    # u2 unknown to r1
    assert not np.array_equal(r2.flow(x0, y, H, np.array([1.0, 5.0])),
                              r2.flow(x0, y, H, np.array([1.0, 0.0])))
    assert known_inputs(sc, 0) == (0,)
    assert known_inputs(sc, 1) == (0, 1)
    # without inputs the flow is the one of a plant without B
    assert np.array_equal(r1.flow_steps(x0, np.ones((3, 1)), H),
                          r1.flow_steps(x0, np.ones((3, 1)), H, np.zeros((3, 2))))


# -- sources and the plant model -------------------------------------------------------
def test_scenario_source_samples_the_table_as_the_simulator_does():
    sig = InputSignal([0.0, 0.05, 0.1], [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    src = ScenarioSource(sig, (1,), 0.005, 0.01)              # hold step = 2 sample periods
    assert src.r == 2
    U = src.read_steps(0, 24)
    assert U.shape == (24, 1)
    assert U[:10, 0].tolist() == [2.0] * 10
    assert U[10:20, 0].tolist() == [4.0] * 10
    assert U[20:, 0].tolist() == [6.0] * 4
    assert src.read(0.0501).tolist() == [4.0]
    with pytest.raises(InvalidInputError, match="not a multiple of the sample period"):
        ScenarioSource(sig, (0,), 0.003, 0.01)
    assert scenario_source(example_scenario("paper"), 0, H) is None


def test_run_live_takes_an_input_table_in_place_of_the_scenarios():
    from multihop.runtime.launcher import _with_inputs

    sig = InputSignal([0.0], [[1.0, -1.0]])
    sc = _with_inputs(robots(), sig)
    assert sc.simulation.inputs == sig
    assert sc.simulation.x0.tolist() == [0.0, 0.0, 2.0, 0.0]
    with pytest.raises(InvalidInputError, match="has 1 column"):
        _with_inputs(robots(), InputSignal([0.0], [[1.0]]))
    with pytest.raises(InvalidInputError, match="must be an InputSignal"):
        _with_inputs(robots(), np.ones((3, 2)))


def test_file_source(tmp_path):
    f = tmp_path / "u.npz"
    np.savez(f, t=np.array([0.0, 1.0]), u=np.array([[1.0, 2.0], [3.0, 4.0]]))
    src = FileSource.load(f, 2)
    assert src.read(0.5).tolist() == [1.0, 2.0]
    assert src.read(2.0).tolist() == [3.0, 4.0]
    with pytest.raises(InvalidInputError, match="one column per input this agent knows"):
        FileSource.load(f, 1)
    with pytest.raises(InvalidInputError, match=r"need an \.npz with arrays t"):
        FileSource.load(tmp_path / "missing.npz", 1)


@pytest.mark.parametrize("ratio", [1, 2])
def test_plant_model_integrates_b_u_as_the_simulator(ratio):
    sc = robots(f"simulation.hold_step={H * ratio}")
    d = design(sc)
    obs = LocalObserver(ObserverMatrices.from_design(d), 0)
    x0 = np.asarray(sc.simulation.x0, dtype=float)
    pm = PlantModel.for_run(sc, obs.disc.maps(H).plant, x0, H, 0)
    grid = np.arange(1001) * H
    sim = simulate(sc, d, duration=10.0, sample_times=grid, record="samples").run(0)
    _, first = np.unique(sim.t, return_index=True)           # a jump instant is recorded twice
    X = pm.states(0, 1001)
    np.testing.assert_allclose(X, sim.x[first], rtol=1e-9, atol=1e-9)
    assert X[-1, 0] > 5.0                     # robot 1 moved: 0.5 m/s^2 for 2 s, cruise, brake


# -- agents in one process, an in-memory network ---------------------------------------
def _in_memory_run(sc, d, folder, duration=2.0):
    """Every agent of ``sc`` stepped in order, datagrams handed over directly."""
    cfg = RuntimeConfig.build(sc, None, base_port=47800, loopback=True, duration=duration,
                              sample_period=H, key=b"0123456789abcdef").with_start(1000.0)
    mats = ObserverMatrices.from_design(d)
    x0 = np.asarray(sc.simulation.x0, dtype=float)
    obs0 = LocalObserver(mats, 0)
    plant = PlantModel.for_run(sc, obs0.disc.maps(H).plant, x0, H, cfg.seed)
    nodes = []
    for i in range(sc.p):
        obs = LocalObserver(mats, i)
        node = AgentNode(obs, cfg, record_path(folder, i, 0), 0, np.zeros(sc.n),
                         ModelSensor(plant, i), RateLimit(1e9, 10**9),  # no real time here
                         inputs=scenario_source(sc, i, H), known=known_inputs(sc, i))
        node.record = AgentRecord(node.head, i, 0, sc.n, obs.m, 0, node.xhat, q=obs.q)
        nodes.append(node)
    where = {a: k for k, a in enumerate(cfg.agents)}

    def network(data, addr, estimate=False):
        nodes[where[addr]].datagram(data, ("127.0.0.1", 1))

    for nd in nodes:
        nd._send = network
    for nd in nodes:
        nd.exchange(0)
    events = sorted({m for m in range(1, cfg.steps + 1)
                     if m % cfg.steps_per_period in (0, cfg.apply_steps)} | {cfg.steps})
    for e in events:
        for nd in nodes:
            nd._advance_to(e)
    for nd in nodes:
        nd.record.status = "finished"
        nd._sync_head()
        nd.record.close()
    return assemble(sc, d, cfg, folder, x0)


def _agent_files(sc, live, folder):
    """The records of an in-memory run as `multihop agent -o` writes them, one .npz each."""
    from multihop.runtime.merge import agent_record_arrays
    from multihop.runtime.record import read_record

    paths = []
    for i in range(sc.p):
        rec = read_record(record_path(folder, i, 0))
        path = folder / f"agent{i}.npz"
        np.savez(path, **agent_record_arrays(rec, {}, live.config))
        paths.append(path)
    return paths


def test_in_memory_run_with_inputs_replays_bit_for_bit_and_is_the_simulator(partial, tmp_path):
    sc, d = partial
    live = _in_memory_run(sc, d, tmp_path)
    t = live.trace
    assert t["sample_input"].shape == (t["sample_step"].size, 2)
    r1 = t["sample_agent"] == 0
    assert np.all(t["sample_input"][r1, 1] == 0.0)             # r1 does not know u2
    assert set(t["sample_input"][r1, 0].tolist()) == {0.5}      # the command until t = 2 s
    assert int(t["count_applied"].sum()) == int(t["count_expected"].sum()) > 0
    res = replay(live)
    assert res.max_rel_error == 0.0
    assert np.array_equal(res.trace.trajectory.xhat, live.trajectory.xhat)
    assert res.content_error == 0.0
    # the simulator with the runtime's jump delay (D h): the same error up to the
    # zero-order hold of the sampled measurement (O(h)); the plant itself to rounding
    cfg = live.config
    sim = simulate(sc, d, duration=cfg.duration, delay=cfg.apply_steps * H,
                   sample_times=np.arange(cfg.steps + 1) * H, record="samples").run(0)
    _, first = np.unique(sim.t, return_index=True)
    tr = live.trajectory.run(0)
    _, lfirst = np.unique(tr.t, return_index=True)
    np.testing.assert_allclose(tr.x[lfirst], sim.x[first], rtol=1e-9, atol=1e-9)
    e_live, e_sim = tr.stacked_error_norm[lfirst], sim.stacked_error_norm[first]
    assert np.max(np.abs(e_live - e_sim)) <= 0.01 * e_sim[0]         # 3e-3 measured


def test_in_memory_run_of_a_plant_at_rest_is_the_simulator_to_rounding(tmp_path):
    """With u = 0 the robots stand still, the held samples are exact: only rounding is left."""
    sc = robots("simulation.inputs.u=[[0, 0], [0, 0], [0, 0], [0, 0]]")
    d = design(sc)
    live = _in_memory_run(sc, d, tmp_path)
    cfg = live.config
    sim = simulate(sc, d, duration=cfg.duration, delay=cfg.apply_steps * H,
                   sample_times=np.arange(cfg.steps + 1) * H, record="samples").run(0)
    _, first = np.unique(sim.t, return_index=True)
    tr = live.trajectory.run(0)
    _, lfirst = np.unique(tr.t, return_index=True)
    np.testing.assert_allclose(tr.xhat[lfirst], sim.xhat[first], rtol=0, atol=1e-12)


def test_replay_needs_the_recorded_inputs(partial, tmp_path):
    sc, d = partial
    live = _in_memory_run(sc, d, tmp_path, duration=0.3)
    del live.trace["sample_input"]
    with pytest.raises(InvalidInputError, match="records none"):
        replay(live)


def test_standalone_agent_records_merge_into_a_trace_that_replays(partial, tmp_path, capsys):
    from multihop.runtime.merge import merge_agents

    sc, d = partial
    live = _in_memory_run(sc, d, tmp_path, duration=1.0)
    paths = _agent_files(sc, live, tmp_path)
    merged = merge_agents(sc, d, paths[::-1], sc.simulation.x0)
    assert merged.status == "ok"
    assert np.array_equal(merged.trajectory.xhat, live.trajectory.xhat)
    assert np.array_equal(merged.trace["sample_input"], live.trace["sample_input"])
    assert replay(merged).max_rel_error == 0.0
    with pytest.raises(InvalidInputError, match="both records of agent 'r1'"):
        merge_agents(sc, d, [paths[0], paths[0]], sc.simulation.x0)
    with pytest.raises(InvalidInputError, match=r"no record of agent\(s\) r2"):
        merge_agents(sc, d, paths[:1], sc.simulation.x0)
    with np.load(paths[1]) as z:
        other = {k: z[k] for k in z.files}
    other["runtime_json"] = str(other["runtime_json"]).replace('"seed": 0', '"seed": 5')
    np.savez(paths[1], **other)
    with pytest.raises(InvalidInputError, match="records of different runs"):
        merge_agents(sc, d, paths, sc.simulation.x0)
    scenario = tmp_path / "robots.toml"
    scenario.write_text(example_text("robots"))
    code = main(["merge", str(scenario), str(paths[0]), "-o", str(tmp_path / "m.npz")])
    assert code == 2
    assert "no record of agent(s) r2" in capsys.readouterr().err


def test_a_late_wake_up_computes_the_same_flow(partial, tmp_path):
    """Advancing in pieces (flush wake-ups mid-period, the precomputed flow missing at an
    event) changes no bit: the flow from an event to the next is one computation."""
    sc, d = partial
    mats = ObserverMatrices.from_design(d)
    cfg = RuntimeConfig.build(sc, None, base_port=47800, loopback=True, duration=1.0,
                              sample_period=H).with_start(1000.0)
    plant = PlantModel.for_run(sc, LocalObserver(mats, 0).disc.maps(H).plant,
                               np.asarray(sc.simulation.x0, dtype=float), H, 0)
    rows = []
    for cut in ([100], [3, 4, 17, 55, 100]):
        node = AgentNode(LocalObserver(mats, 1), cfg, record_path(tmp_path, 1, len(rows)), 0,
                         np.zeros(4), ModelSensor(plant, 1), inputs=scenario_source(sc, 1, H))
        node.record = AgentRecord(node.head, 1, 0, 4, 1, 0, node.xhat, q=2)
        for due in cut:
            if node.step % node.N in (0, node.D):     # the flow ahead not computed yet
                node._ahead = None
            node._advance_to(due)
        rows.append(np.concatenate(node.record.rows["steps"]))
    assert np.array_equal(rows[0], rows[1])


def test_run_refuses_inputs_off_the_sample_grid_before_starting(tmp_path, capsys):
    scenario = tmp_path / "robots.toml"
    scenario.write_text(example_text("robots"))           # hold step T / 100 = 0.001 s
    code = main(["run", str(scenario), "--duration", "1", "-o", str(tmp_path / "l.npz"),
                 "--sample-period", "0.004", "--base-port", str(free_base())])
    err = capsys.readouterr().err
    assert code == 2
    assert "is not a multiple of the sample period 0.004: with inputs" in err
    assert len(err.strip().splitlines()) == 1


class _Joystick:
    """A live input source (a device): read at the time, held in between."""

    live = True

    def __init__(self):
        self.reads = 0

    def read(self, t):
        self.reads += 1
        return np.array([0.25, -0.25])


def test_an_agent_with_a_live_source_wakes_every_step_and_holds_its_reads(tmp_path):
    import asyncio
    import time

    from multihop.runtime.record import read_record
    from multihop.runtime.worker import build_nodes

    sc = robots()
    d = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(), loopback=True, duration=0.3,
                              sample_period=H, key=b"0123456789abcdef").with_start(
                                  time.time() + 0.3)
    node = build_nodes(sc, d, cfg, [1], 0, tmp_path, np.zeros(4), np.zeros((2, 4)))[0]
    node.inputs = _Joystick()
    asyncio.run(node.run(cfg.agents[1], 0))
    rec = read_record(node.head)
    steps = rec["steps"]
    assert steps[:, 0].tolist() == list(range(1, 31))
    assert node.inputs.reads >= 10                       # at (about) every step it woke at
    assert np.all(steps[1:, -2:] == [0.25, -0.25])      # the held command, after its first read
    assert rec["q"] == 2


# -- a live run over loopback ----------------------------------------------------------


@pytest.mark.integration
def test_live_run_with_inputs_replays_bit_for_bit(tmp_path, capsys):
    scenario = tmp_path / "robots.toml"
    scenario.write_text(example_text("robots"))
    out = tmp_path / "live.npz"
    code = main(["run", str(scenario), "--duration", "3", "-o", str(out), "--base-port",
                 str(free_base()), "--sample-period", "0.005", "--set",
                 "simulation.hold_step=0.005", "--set", "agents[0].inputs=[0]"])
    err = capsys.readouterr().err
    assert code == 0, err
    live = load_live(out)
    t = live.trace
    assert live.status == "ok"
    assert t["sample_input"].shape[1] == 2
    res = replay(live)
    assert res.max_rel_error == 0.0
    assert np.array_equal(res.trace.trajectory.xhat, live.trajectory.xhat)
    code = main(["replay", str(out), "-o", str(tmp_path / "replay.nc")])
    assert code == 0, capsys.readouterr().err
    # the simulator with the same inputs and the runtime's jump delay
    sc = robots("agents[0].inputs=[0]", "simulation.hold_step=0.005")
    cfg = live.config
    grid = np.arange(cfg.steps + 1) * cfg.step
    sim = simulate(sc, duration=3.0, delay=cfg.apply_steps * cfg.step, sample_times=grid,
                   record="samples").run(0)
    _, first = np.unique(sim.t, return_index=True)
    tr = live.trajectory.run(0)
    _, lfirst = np.unique(tr.t, return_index=True)
    np.testing.assert_allclose(tr.x[lfirst], sim.x[first], rtol=1e-9, atol=1e-9)
    if int(t["msg_lost"].sum()) == 0:          # late estimates under CPU load: only roughly
        e_live, e_sim = tr.stacked_error_norm[lfirst], sim.stacked_error_norm[first]
        assert np.max(np.abs(e_live - e_sim)) <= 0.01 * e_sim[0]      # the ZOH of y: O(h)


@pytest.mark.integration
def test_one_agent_alone_reads_its_inputs_from_a_file(tmp_path, capsys):
    scenario = tmp_path / "robots.toml"
    scenario.write_text(example_text("robots"))
    inputs = tmp_path / "u.npz"
    np.savez(inputs, t=np.array([0.0, 0.25]), u=np.array([[1.0, -1.0], [2.0, -2.0]]))
    out = tmp_path / "r1.npz"
    code = main(["agent", str(scenario), "--name", "r1", "--duration", "0.5", "-o", str(out),
                 "--base-port", str(free_base()), "--inputs", str(inputs), "--sample-period",
                 "0.005", "--set", "simulation.hold_step=0.005", "--insecure"])
    err = capsys.readouterr().err
    assert code == 0, err
    with np.load(out) as z:
        assert str(z["status"]) == "finished"
        steps = z["steps"]
        assert int(z["q"]) == 2
    m = steps[:, 0].astype(int)
    u = steps[:, -2:]                                   # held on m - 1 -> m: u((m - 1) h)
    early, late = (m - 1) * 0.005 < 0.25 - 1e-9, (m - 1) * 0.005 >= 0.25 - 1e-9
    assert np.all(u[early] == [1.0, -1.0])
    assert np.all(u[late] == [2.0, -2.0])
