"""The runtime's datagram codec, receiver checks, settings and local observer (no network)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from multihop.exceptions import InvalidInputError
from multihop.runtime import REASONS, DecodeError, Message, RuntimeConfig, decode, encode
from multihop.runtime.agent import AgentNode
from multihop.runtime.codec import (
    HEADER,
    KIND_ESTIMATE,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_VALUES,
    PLANT,
    TAG_BYTES,
    Rejections,
)
from multihop.runtime.config import load_key, parse_address
from multihop.runtime.launcher import parse_fault
from multihop.runtime.observer import LocalObserver
from multihop.runtime.plant import plant_state
from multihop.runtime.record import AgentRecord, load_checkpoint, record_path
from multihop.simulation.engine import Discretisation, ObserverMatrices

KEY = b"0123456789abcdef-shared-key"


@pytest.fixture(scope="module")
def mats(paper_design):
    return ObserverMatrices.from_design(paper_design)


def config(sc, **kw):
    base = dict(base_port=47900, loopback=True, duration=1.0, sample_period=0.01)
    base.update(kw)
    return RuntimeConfig.build(sc, None, **base).with_start(1000.0)


# -- codec ----------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(kind=st.sampled_from([KIND_ESTIMATE, KIND_REQUEST, KIND_REPLY]),
       sender=st.integers(0, 0xFFFF), receiver=st.integers(0, 0xFFFF),
       seq=st.integers(0, 2**64 - 1), time=finite,
       values=st.lists(finite, max_size=20), key=st.sampled_from([None, KEY]))
def test_codec_round_trips(kind, sender, receiver, seq, time, values, key):
    msg = Message(kind, sender, receiver, seq, time, np.array(values, dtype=float))
    data = encode(msg, key)
    assert len(data) == HEADER.size + 8 * len(values) + (TAG_BYTES if key else 0)
    back = decode(data, key)
    assert (back.kind, back.sender, back.receiver, back.seq) == (kind, sender, receiver, seq)
    assert back.send_time == time
    np.testing.assert_array_equal(back.values, np.array(values, dtype=float))


def _valid(key=KEY, values=(1.0, 2.0)):
    return encode(Message(KIND_ESTIMATE, 0, 1, 5, 1.5, np.array(values)), key)


def _patch(data, offset, fmt, value):
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def _retag(body):
    import hashlib
    import hmac
    body = _patch(body, 4, ">B", 1)              # the tag flag
    return body + hmac.new(KEY, body, hashlib.sha256).digest()


CASES = {
    "truncated": lambda: _valid()[:10],
    "foreign": lambda: b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + bytes(40),
    "version": lambda: _patch(_valid(None), 2, ">B", 9),
    "kind": lambda: _patch(_valid(None), 3, ">B", 77),
    "flags": lambda: _patch(_valid(None), 4, ">B", 0x80),
    "oversized": lambda: _valid() + b"\x00" * 100,
    "length": lambda: _valid()[:-1],
    "unauthenticated": lambda: _valid(None),
    "bad-tag": lambda: _valid()[:-1] + bytes([_valid()[-1] ^ 1]),
    "non-finite": lambda: _retag(encode(Message(KIND_ESTIMATE, 0, 1, 5, 1.5,
                                                np.array([np.nan, 1.0])))),
}


@pytest.mark.parametrize("reason", list(CASES))
def test_decode_rejects_each_malformed_input_with_its_reason(reason):
    with pytest.raises(DecodeError) as info:
        decode(CASES[reason](), KEY)
    assert info.value.reason == reason
    assert reason in REASONS


def test_decode_rejects_a_tag_without_key_and_too_many_values():
    with pytest.raises(DecodeError) as info:
        decode(_valid(KEY), None)
    assert info.value.reason == "unauthenticated"
    huge = HEADER.pack(b"MH", 1, KIND_ESTIMATE, 0, 0, 1, 1, 0.0, MAX_VALUES + 1)
    with pytest.raises(DecodeError) as info:
        decode(huge + bytes(8 * (MAX_VALUES + 1)), None)
    assert info.value.reason == "oversized"
    with pytest.raises(ValueError, match="at most"):
        encode(Message(KIND_ESTIMATE, 0, 1, 0, 0.0, np.zeros(MAX_VALUES + 1)))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(data=st.binary(max_size=200))
def test_decode_of_random_bytes_only_raises_decode_error(data):
    with pytest.raises(DecodeError) as info:
        decode(data, KEY)
    assert info.value.reason in REASONS


def test_rejections_count_by_reason():
    r = Rejections()
    for reason in ("stale", "foreign", "stale"):
        r.add(DecodeError(reason))
    assert r.as_dict() == {"foreign": 1, "stale": 2}
    assert r.total == 3


# -- receiver checks (an agent without a network) --------------------------------------
@pytest.fixture
def node(paper_design, mats, tmp_path):
    sc = paper_design.scenario
    cfg = config(sc, key=KEY)
    head = record_path(tmp_path, 1, 0)
    n = AgentNode(LocalObserver(mats, 1), cfg, head, 0, np.zeros(4))
    n.record = AgentRecord(head, 1, 0, 4, 1, 0, np.zeros(4))
    return n


def _estimate(node, sender=0, receiver=1, round_=0, values=None):
    v = np.ones(4) if values is None else values
    return encode(Message(KIND_ESTIMATE, sender, receiver, node.K0 + round_, 1000.0, v), KEY)


def test_agent_accepts_an_estimate_and_rejects_replays_and_strangers(node):
    node.datagram(_estimate(node))
    assert {k: set(v) for k, v in node.pending.items()} == {0: {0}}
    assert node.rejections.total == 0
    node.datagram(_estimate(node))                              # duplicate / replay
    node.datagram(_estimate(node, sender=2, round_=1))          # not an in-neighbour
    node.datagram(_estimate(node, receiver=3, round_=1))        # for another agent
    node.datagram(_estimate(node, round_=1, values=np.ones(3)))  # wrong size
    node.datagram(_estimate(node, round_=50))                   # far ahead
    node.datagram(encode(Message(KIND_REQUEST, 0, 1, 9, 0.0, np.zeros(0)), KEY))  # no receiver
    node.datagram(encode(Message(KIND_REPLY, 3, 1, 9, 0.0, np.zeros(2)), KEY))  # not a sender
    node.datagram(b"\x00" * 3)
    assert node.rejections.as_dict() == {"truncated": 1, "sender": 3, "receiver": 1,
                                         "dimension": 1, "stale": 1, "future": 1}
    assert {k: set(v) for k, v in node.pending.items()} == {0: {0}}   # nothing else entered


def test_agent_records_late_estimates_with_their_arrival_and_never_applies_them(node):
    node.step = node.N + node.D                     # the jump of round 1 is done
    node.datagram(_estimate(node, round_=1), ("127.0.0.1", 5), arrival=0.2345)
    assert node.rejections.as_dict() == {"late": 1}
    assert not node.pending
    row = node.record.rows["recv"][0]
    assert row[:5].tolist() == [0, 1, 0.0, 0.2345, -1]    # sender, round, stamp, arrival, unused
    assert node.record.counts["late"] == 1


def test_a_late_estimate_reaches_the_trace_with_its_arrival_time(node, paper_design, tmp_path):
    from multihop.runtime.trace import assemble

    obs = paper_design

    sc = obs.scenario
    node.datagram(_estimate(node, round_=0), ("127.0.0.1", 5), arrival=0.004)   # on time
    node._advance_to(node.N + node.D)               # jumps of rounds 0 and 1 are done
    node.datagram(_estimate(node, round_=1), ("127.0.0.1", 5), arrival=0.2345)  # late
    node._sync_head()
    node.record.close()
    live = assemble(sc, obs, node.cfg, tmp_path, np.zeros(4))
    t = live.trace
    mine = t["msg_receiver"] == "2"                 # agent index 1 is named "2"
    assert t["msg_round"][mine].tolist() == [0, 1]
    assert t["msg_late"][mine].tolist() == [False, True]
    assert t["msg_recv_time"][mine].tolist() == [0.004, 0.2345]   # real arrival, not NaN
    assert t["msg_applied_step"][mine].tolist() == [node.D, -1]
    assert t["count_expected"][1] == 2
    assert t["count_applied"][1] == 1
    assert t["count_late"][1] == 1
    assert t["count_missed"][1] == 0                # late is not missed


def test_agent_rate_limit_counts_a_flood_from_one_source(node, monkeypatch):
    import types

    import multihop.runtime.agent as agent

    # the bucket refills with the wall clock: stop it, so a loaded machine passes no more
    frozen = agent.time.time()
    monkeypatch.setattr(agent, "time", types.SimpleNamespace(time=lambda: frozen,
                                                             monotonic=agent.time.monotonic))
    for r in range(200):
        node.datagram(_estimate(node, round_=r % 2), ("127.0.0.1", 9))
    got = node.rejections.as_dict()
    assert got["rate"] == 200 - 64                  # a burst of 64, no time to refill
    node.datagram(_estimate(node, round_=1), ("127.0.0.1", 10))     # another source: fine
    assert 1 in node.pending


def test_clock_probe_reply_gives_offset_and_round_trip(node):
    t0 = node.cfg.start + 1.0
    t1 = t0 + 0.001 + 0.3                            # the peer's clock is 0.3 s ahead
    t2 = t1 + 0.0005
    t3 = t2 - 0.3 + 0.001
    reply = encode(Message(KIND_REPLY, 0, 1, 0, t2, np.array([t0, t1])), KEY)
    node.datagram(reply, ("127.0.0.1", 1), arrival=t3 - node.cfg.start)
    off, rtt = node.clock_offsets[0]
    assert off == pytest.approx(0.3, abs=1e-9)
    assert rtt == pytest.approx(0.002, abs=1e-9)


def test_next_event_and_catch_up_process_every_overdue_step(node):
    from multihop.runtime.agent import next_event

    N, D = node.N, node.D
    assert [next_event(s, N, D) for s in (1, D, D + 1, N)] == [D, D, N, N]
    node.datagram(_estimate(node, round_=0))
    node._advance_to(N + 3)                          # a late wake-up: every step at once
    rec = node.record
    steps = np.concatenate([r.reshape(-1, rec.widths["steps"]) for r in rec.rows["steps"]])
    assert steps[:, 0].tolist() == list(range(1, N + 4))
    assert rec.counts["applied"] == 1
    assert rec.counts["jumps"] == 2
    assert [r[4] for r in rec.rows["recv"]] == [D]              # applied at its jump step


# -- the plant model --------------------------------------------------------------------
def test_plant_model_is_the_simulators_plant(paper_design, mats):
    from multihop.runtime.plant import PlantModel
    from multihop.simulation import simulate
    from multihop.simulation.disturbances import BallNoise

    obs = paper_design

    sc = obs.scenario
    h, x0 = 0.01, np.array([1.0, 0.5, -1.0, 0.5])
    pm0 = PlantModel(sc, LocalObserver(mats, 0).disc.maps(h).plant, x0, h, 3)
    np.testing.assert_allclose(pm0.states(0, 101), plant_state(np.array(sc.plant.A), x0,
                                                               np.arange(101) * h),
                               rtol=1e-11, atol=1e-12)
    proc, meas = BallNoise(0.05), BallNoise(0.02)
    pm = PlantModel(sc, LocalObserver(mats, 0).disc.maps(h).plant, x0, h, 3, proc, meas, h)
    sim = simulate(sc, obs, duration=1.0, x0=x0, hold_step=h, seed=3, process=proc,
                   sample_times=np.arange(101) * h, record="samples")
    run = sim.run(0)
    _, first = np.unique(run.t, return_index=True)      # a jump instant is recorded twice
    np.testing.assert_allclose(pm.states(0, 101), run.x[first], rtol=1e-9, atol=1e-12)
    other = PlantModel(sc, LocalObserver(mats, 2).disc.maps(h).plant, x0, h, 3, proc, meas, h)
    for i in range(4):              # every process computes the same y_i, bit for bit
        y = np.array([pm.measure(i, m) for m in range(300)])
        assert np.array_equal(y, np.array([other.measure(i, m) for m in range(300)]))
        d = y - np.array([np.asarray(sc.agents[i].C) @ pm.state(m) for m in range(300)])
        assert 0 < np.abs(d).max() <= 0.02
    far = pm.state(5000)                            # beyond the kept blocks: recomputed
    assert np.array_equal(far, other.state(5000))
    assert np.array_equal(pm.state(3), other.state(3))


def test_plant_model_needs_a_hold_step_multiple_of_the_sample_period(paper_design, mats):
    from multihop.runtime.plant import PlantModel
    from multihop.simulation.disturbances import BallNoise

    sc = paper_design.scenario
    with pytest.raises(InvalidInputError, match="not a multiple of the sample period"):
        PlantModel(sc, LocalObserver(mats, 0).disc.maps(0.01).plant, np.zeros(4), 0.01, 0,
                   BallNoise(0.1), None, 0.015)


def test_file_and_udp_sensors(tmp_path):
    import socket
    import time

    from multihop.runtime.sensors import FileSensor, UdpSensor

    f = tmp_path / "y.npz"
    np.savez(f, t=np.array([0.0, 0.5]), y=np.array([[1.0], [2.0]]))
    s = FileSensor.load(f, 1)
    assert s.live is False
    assert s.read(0.2).tolist() == [1.0]
    assert s.read(0.7).tolist() == [2.0]
    with pytest.raises(InvalidInputError, match="must be"):
        FileSensor.load(f, 2)
    u = UdpSensor(("127.0.0.1", 0), 1, KEY)
    try:
        addr = u.sock.getsockname()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(encode(Message(KIND_REPLY, PLANT, 0, 1, time.time(), np.array([0.5])),
                             KEY), addr)
            tx.sendto(encode(Message(KIND_REPLY, PLANT, 0, 1, time.time(), np.array([9.0])),
                             KEY), addr)                          # an old seq: ignored
            tx.sendto(b"junk", addr)
            deadline = time.monotonic() + 5
            while u.rejected < 2 and time.monotonic() < deadline:
                u.read(0.0)
                time.sleep(0.01)
        assert u.read(0.0).tolist() == [0.5]
        assert u.rejected == 2
        assert u.age() < 5
    finally:
        u.close()


# -- the local observer is the engine's --------------------------------------------------
def test_flow_steps_is_the_held_flow_step_by_step(mats):
    rng = np.random.default_rng(4)
    obs = LocalObserver(mats, 2)
    Y = rng.normal(size=(75, 1))                     # more than two composed blocks
    x = rng.normal(size=4)
    got = obs.flow_steps(x, Y, 0.01)
    for k in range(75):
        x = obs.flow(x, Y[k], 0.01)
        np.testing.assert_allclose(got[k], x, rtol=1e-13, atol=1e-15)


def test_local_observer_matches_the_engine_for_all_agents(mats):
    rng = np.random.default_rng(3)
    xh = rng.normal(size=(4, 4))
    y = rng.normal(size=(4, 1))
    disc = Discretisation(mats, held=True)
    full = disc.flow(np.zeros((1, 4)), xh[None], 0.01, np.zeros((1, 4)), y[None])[1][0]
    for i in range(4):
        np.testing.assert_allclose(LocalObserver(mats, i).flow(xh[i], y[i], 0.01), full[i],
                                   rtol=1e-13, atol=1e-15)
    edges = np.arange(mats.edges)
    msgs = xh[mats.senders][None]
    jumped = mats.jump(full[None], edges, msgs)[0]
    for i in range(4):
        obs = LocalObserver(mats, i)
        got = obs.jump(full[i], {j: xh[j] for j in obs.senders})
        np.testing.assert_allclose(got, jumped[i], rtol=1e-13, atol=1e-15)


def test_held_flow_is_the_exact_zero_order_hold(mats):
    import scipy.linalg as sla
    i = 0
    A, K, B = mats.A, mats.K[i], mats.B[i, :, :1]
    xh, y, s = np.array([0.3, -0.2, 0.1, 0.5]), np.array([0.7]), 0.02
    F = np.zeros((5, 5))
    F[:4, :4], F[:4, 4:] = A - K, B
    ref = (sla.expm(F * s) @ np.concatenate([xh, y]))[:4]
    np.testing.assert_allclose(LocalObserver(mats, i).flow(xh, y, s), ref, rtol=1e-12)


# -- settings ----------------------------------------------------------------------------
def test_config_grid_and_ports(paper_design):
    sc = paper_design.scenario
    cfg = RuntimeConfig.build(sc, {"agents": {"3": "10.0.0.3:5000"}},
                              base_port=48000, duration=2.0)
    assert cfg.agents[2] == ("10.0.0.3", 5000)
    assert cfg.agents[0] == ("127.0.0.1", 48000)
    assert cfg.steps_per_period == 100
    assert cfg.steps == 2000
    assert cfg.apply_steps == 10
    assert RuntimeConfig.from_dict(cfg.to_dict()) == cfg
    lo = RuntimeConfig.build(sc, {"agents": {"3": "10.0.0.3:5000"}}, base_port=48000,
                             loopback=True)
    assert lo.agents[2] == ("127.0.0.1", 48002)
    started = cfg.with_start(1000.05)
    assert started.start == pytest.approx(1000.1)
    assert started.first_round == 10001


@pytest.mark.parametrize(("table", "kw", "match"), [
    ({"bogus": 1}, {}, "unknown key `runtime.bogus`"),
    ({"agents": {"9": "h:1"}}, {}, "no agent '9'"),
    ({"agents": {"1": "nohost"}}, {}, "host:port"),
    ({"plant": "127.0.0.1:1"}, {}, "unknown key `runtime.plant`"),
    ({"sample_period": "fast"}, {}, "must be a number"),
    ({}, {"sample_period": 0.03}, "must divide the period"),
    ({}, {"loss": 1.0}, "below 1"),
    ({}, {"delay": 0.095}, "below the period"),
    ({}, {"base_port": 80}, "`base_port` must be in"),
    ({}, {"duration": -1.0}, "duration"),
])
def test_config_errors_name_the_field(paper_design, table, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        RuntimeConfig.build(paper_design.scenario, table, **kw)


def test_parse_address_fault_and_key_errors(paper_design, tmp_path):
    sc = paper_design.scenario
    assert parse_address("::1:80", "x") == ("::1", 80)
    with pytest.raises(InvalidInputError, match=r"port in 1\.\.65535"):
        parse_address("h:99999", "runtime.plant")
    for text, match in (("9:1-2", "no agent '9'"), ("1:2-1", "START-STOP"),
                        ("1:x", "START-STOP"), ("1:1-9", "duration")):
        with pytest.raises(InvalidInputError, match=match):
            parse_fault(text, sc, 3.0)
    short = tmp_path / "k"
    short.write_bytes(b"abc")
    with pytest.raises(InvalidInputError, match="at least 16"):
        load_key(short)
    with pytest.raises(InvalidInputError, match="cannot read"):
        load_key(tmp_path / "missing")
    good = tmp_path / "good"
    good.write_bytes(KEY + b"\n")
    assert load_key(good) == KEY
    assert load_key(None) is None


def test_record_appends_in_chunks_and_keeps_a_checkpoint(tmp_path):
    from multihop.runtime.record import read_record

    head = record_path(tmp_path, 2, 0)
    rec = AgentRecord(head, 2, 0, 4, 1, 0, np.zeros(4))
    rec.add("steps", np.array([1, 0.01, 1, 1, 1, 1, 0.5]))
    rec.flush()
    assert load_checkpoint(tmp_path, 2, 1) == (1, pytest.approx(np.ones(4)))
    size = rec.table_path("steps").stat().st_size
    rec.add("steps", np.array([[2, 0.02, 2, 2, 2, 2, 0.6], [3, 0.03, 3, 3, 3, 3, 0.7]]))
    rec.flush()
    assert rec.table_path("steps").stat().st_size == 3 * size      # appended, not rewritten
    assert not rec.rows["steps"]                                    # memory: one flush
    rec.add("jumps", np.array([3, 0, 5, 5, 5, 5]))      # the jump of the last step wins
    rec.flush()
    assert load_checkpoint(tmp_path, 2, 1) == (3, pytest.approx(np.full(4, 5.0)))
    assert load_checkpoint(tmp_path, 3, 1) is None
    with open(rec.table_path("steps"), "ab") as fh:                 # a torn last row
        fh.write(b"\x00" * 12)
    back = read_record(head)
    assert back["steps"][:, 0].tolist() == [1, 2, 3]
    assert back["jumps"].shape == (1, 6)
    assert back["sent"].shape == (0, 4)
    rec.close()


def test_sensorless_record_has_no_sample_columns(tmp_path):
    from multihop.runtime.record import read_record

    rec = AgentRecord(record_path(tmp_path, 0, 0), 0, 0, 2, 0, 0, np.zeros(2))
    rec.add("steps", np.array([1, np.nan, 0.1, 0.2]))
    rec.close()
    assert read_record(record_path(tmp_path, 0, 0))["steps"].shape == (1, 4)


def test_process_plan_and_ready_timeout():
    from multihop.runtime.launcher import (
        default_agents_per_process,
        plan_processes,
        ready_timeout,
    )

    assert plan_processes(7, 3) == [(0, 1, 2), (3, 4, 5), (6,)]
    assert plan_processes(4, 2, alone=[2]) == [(2,), (0, 1), (3,)]
    assert default_agents_per_process(200, 2) == 50
    assert ready_timeout(20) > ready_timeout(2)
    with pytest.raises(InvalidInputError, match="agents_per_process"):
        plan_processes(3, 0)


def test_hosts_map(paper_design, tmp_path):
    from multihop.runtime.config import load_hosts

    sc = paper_design.scenario
    good = tmp_path / "hosts.toml"
    good.write_text("[agents]\n" + "".join(f'"{k}" = "127.0.0.{k + 1}:27000"\n'
                                            for k in range(1, 5)))
    hosts = load_hosts(good, sc)
    cfg = RuntimeConfig.build(sc, None, duration=1.0, hosts=hosts)
    assert cfg.agents == tuple((f"127.0.0.{k + 1}", 27000) for k in range(1, 5))
    for text, match in (('[agents]\n"9" = "h:1"', "no agent '9'"),
                        ('[agents]\n"1" = "h:1"', "no address for agent"),
                        ("x = 1", "table"),
                        ("[agents]\n" + "".join(f'"{k}" = "h:1"\n' for k in range(1, 5)),
                         "share the address")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(InvalidInputError, match=match):
            load_hosts(bad, sc)


# -- scenario [runtime] table and CLI errors (no processes start) -------------------------
RUNTIME_TABLE = """
[runtime]
sample_period = 0.005
[runtime.agents]
"3" = "10.1.2.3:47502"
"""


@pytest.fixture
def runtime_file(tmp_path):
    from multihop.io.scenario import example_text
    path = tmp_path / "rt.toml"
    path.write_text(example_text("paper") + RUNTIME_TABLE)
    return path


def test_runtime_table_is_read_and_other_commands_accept_it(runtime_file):
    from multihop import load_scenario
    from multihop.runtime import load_runtime_scenario

    sc, table = load_runtime_scenario(runtime_file)
    assert table["agents"] == {"3": "10.1.2.3:47502"}
    cfg = RuntimeConfig.build(sc, table, duration=1.0)
    assert cfg.agents[2] == ("10.1.2.3", 47502)
    assert cfg.sample_period == 0.005
    assert load_scenario(runtime_file).names == sc.names


@pytest.mark.parametrize(("args", "message"), [
    (["run", "{f}", "--duration", "1", "-o", "{d}/x.txt"], "use a .npz or .nc"),
    (["run", "{f}", "--duration", "1", "-o", "{d}/no/x.npz"], "does not exist"),
    (["run", "{f}", "--duration", "1", "-o", "{d}/x.npz", "--fault", "7:0.1-0.2"],
     "no agent '7'"),
    (["run", "{f}", "--duration", "1", "-o", "{d}/x.npz", "--delay", "0.2"],
     "below the period"),
    (["run", "{f}", "--duration", "1", "-o", "{d}/x.npz", "--restart", "later"],
     "'checkpoint' or 'zero'"),
    (["agent", "{f}", "--name", "9", "--duration", "1", "-o", "{d}/a.npz"], "no such agent"),
    (["agent", "{f}", "--name", "1", "--duration", "1", "-o", "{d}/a.nc"], "use a .npz"),
    (["agent", "{f}", "--name", "1", "--duration", "1", "-o", "{d}/a.npz"], "--key-file"),
    (["run", "{f}", "--duration", "1", "-o", "{d}/x.npz", "--insecure", "--key-file",
      "{f}"], "not both"),
    (["replay", "{d}/sim.npz", "-o", "{d}/r.npz"], "without a live trace"),
])
def test_cli_errors_exit_2_with_one_line(capsys, runtime_file, tmp_path, args, message,
                                         paper_scenario):
    from multihop.cli.entry import main
    from multihop.io import save_trajectory
    from multihop.simulation import simulate

    save_trajectory(simulate(paper_scenario, duration=0.2, x0=[1.0, 0, 0, 0]),
                    tmp_path / "sim.npz")
    argv = [a.format(f=runtime_file, d=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[0]
    assert err[0].startswith("error:")


def test_run_refuses_disturbances_off_the_sample_grid_before_starting(capsys, runtime_file):
    from multihop.cli.entry import main

    code = main(["run", str(runtime_file), "--duration", "1", "-o",
                 str(runtime_file.with_suffix(".npz")), "--set",
                 "simulation.disturbances.measurement=0.01", "--set",
                 "simulation.hold_step=0.0125", "--sample-period", "0.005"])
    err = capsys.readouterr().err
    assert code == 2
    assert "not a multiple of the sample period" in err


class _Device:
    """A live sensor: read at the time, counts its reads."""

    live = True

    def __init__(self):
        self.reads = []

    def read(self, t):
        self.reads.append(t)
        return np.array([0.5])


def test_an_agent_with_a_live_sensor_wakes_every_step_and_holds_its_reads(paper_design, tmp_path):
    import asyncio
    import time

    from multihop.runtime.record import read_record
    from multihop.runtime.worker import build_nodes

    obs = paper_design

    sc = obs.scenario
    cfg = RuntimeConfig.build(sc, None, base_port=47950, loopback=True, duration=0.3,
                              sample_period=0.01, key=KEY).with_start(time.time() + 0.3)
    node = build_nodes(sc, obs, cfg, [1], 0, tmp_path, np.zeros(4), np.zeros((4, 4)))[0]
    node.sensor = _Device()
    asyncio.run(node.run(cfg.agents[1], 0))
    rec = read_record(node.head)
    steps = rec["steps"]
    assert steps[:, 0].tolist() == list(range(1, 31))
    assert rec["status"] == "finished"
    assert len(node.sensor.reads) >= 10              # at (about) every step it woke at
    assert np.all(steps[:, 6] == 0.5)                # the held reading
    assert np.all(np.isfinite(steps[:, 1]))          # and when it was read
    assert rec["counts"]["jumps"] == 3
