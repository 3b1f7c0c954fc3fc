"""The runtime's datagram codec, receiver checks, settings and local observer (no network)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import paper_scenario
from multihop import design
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
from multihop.runtime.plant import PlantServer, plant_state
from multihop.runtime.record import AgentRecord, load_checkpoint, record_path
from multihop.simulation.engine import Discretisation, ObserverMatrices

KEY = b"0123456789abcdef-shared-key"


@pytest.fixture(scope="module")
def paper():
    sc = paper_scenario()
    return sc, design(sc)


@pytest.fixture(scope="module")
def mats(paper):
    return ObserverMatrices.from_design(paper[1])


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
def node(paper, mats, tmp_path):
    sc, _ = paper
    cfg = config(sc, key=KEY)
    n = AgentNode(LocalObserver(mats, 1), cfg, tmp_path / "a.npz", 0, np.zeros(4))
    n.record = AgentRecord(1, 0, 4, 1, 0, np.zeros(4))
    return n


def _estimate(node, sender=0, receiver=1, round_=0, values=None):
    v = np.ones(4) if values is None else values
    return encode(Message(KIND_ESTIMATE, sender, receiver, node.K0 + round_, 1000.0, v), KEY)


def test_agent_accepts_an_estimate_and_rejects_replays_and_strangers(node):
    node.datagram(_estimate(node))
    assert node.pending == {0: {0: 0}}
    assert node.rejections.total == 0
    node.datagram(_estimate(node))                              # duplicate / replay
    node.datagram(_estimate(node, sender=2, round_=1))          # not an in-neighbour
    node.datagram(_estimate(node, receiver=3, round_=1))        # for another agent
    node.datagram(_estimate(node, round_=1, values=np.ones(3)))  # wrong size
    node.datagram(_estimate(node, round_=50))                   # far ahead
    node.datagram(encode(Message(KIND_REQUEST, 0, 1, 9, 0.0, np.zeros(0)), KEY))
    node.datagram(encode(Message(KIND_REPLY, 3, 1, 9, 0.0, np.zeros(1)), KEY))  # not the plant
    node.datagram(b"\x00" * 3)
    assert node.rejections.as_dict() == {"truncated": 1, "kind": 1, "sender": 2, "receiver": 1,
                                         "dimension": 1, "stale": 1, "future": 1}
    assert node.pending == {0: {0: 0}}                          # nothing else entered


def test_agent_counts_late_estimates_and_never_applies_them(node):
    node.step = node.N + node.D                     # the jump of round 1 is done
    node.datagram(_estimate(node, round_=1))
    assert node.rejections.as_dict() == {"late": 1}
    assert not node.pending
    assert node.record.applied == [-1]              # recorded, not applied


def test_agent_sample_checks(node):
    good = encode(Message(KIND_REPLY, PLANT, 1, 4, 1000.5, np.array([0.25])), KEY)
    node.datagram(good)
    assert node.y.tolist() == [0.25]
    assert node.y_time == 0.5
    node.datagram(good)                                              # stale
    node.datagram(encode(Message(KIND_REPLY, PLANT, 1, 5, 0.0, np.zeros(2)), KEY))
    assert node.rejections.as_dict() == {"dimension": 1, "stale": 1}


def test_plant_answers_requests_and_counts_the_rest(paper):
    sc, _ = paper
    cfg = config(sc)
    plant = PlantServer(sc, np.array([1.0, 0.5, -1.0, 0.5]), cfg)
    reply = plant.answer(encode(Message(KIND_REQUEST, 2, PLANT, 7, 0.0, np.zeros(0))), 1001.0)
    msg = decode(reply)
    assert (msg.kind, msg.receiver, msg.seq) == (KIND_REPLY, 2, 7)
    x1 = plant_state(np.array(sc.plant.A), np.array([1.0, 0.5, -1.0, 0.5]), 1.0)
    np.testing.assert_allclose(msg.values, x1[2:3], rtol=1e-14)
    for bad in (encode(Message(KIND_ESTIMATE, 2, PLANT, 7, 0.0, np.zeros(0))),
                encode(Message(KIND_REQUEST, 9, PLANT, 7, 0.0, np.zeros(0))),
                encode(Message(KIND_REQUEST, 1, 3, 7, 0.0, np.zeros(0))),
                encode(Message(KIND_REQUEST, 1, PLANT, 7, 0.0, np.ones(2))), b"junk"):
        assert plant.answer(bad, 1001.0) is None
    assert plant.rejections.as_dict() == {"truncated": 1, "kind": 1, "sender": 1,
                                          "receiver": 1, "dimension": 1}


# -- the local observer is the engine's --------------------------------------------------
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
def test_config_grid_and_ports(paper):
    sc, _ = paper
    cfg = RuntimeConfig.build(sc, {"agents": {"3": "10.0.0.3:5000"}, "plant": "10.0.0.9:5001"},
                              base_port=48000, duration=2.0)
    assert cfg.agents[2] == ("10.0.0.3", 5000)
    assert cfg.agents[0] == ("127.0.0.1", 48000)
    assert cfg.plant == ("10.0.0.9", 5001)
    assert cfg.steps_per_period == 100
    assert cfg.steps == 2000
    assert cfg.apply_steps == 10
    assert RuntimeConfig.from_dict(cfg.to_dict()) == cfg
    lo = RuntimeConfig.build(sc, {"agents": {"3": "10.0.0.3:5000"}}, base_port=48000,
                             loopback=True)
    assert lo.agents[2] == ("127.0.0.1", 48002)
    assert lo.plant == ("127.0.0.1", 48004)
    started = cfg.with_start(1000.05)
    assert started.start == pytest.approx(1000.1)
    assert started.first_round == 10001


@pytest.mark.parametrize(("table", "kw", "match"), [
    ({"bogus": 1}, {}, "unknown key `runtime.bogus`"),
    ({"agents": {"9": "h:1"}}, {}, "no agent '9'"),
    ({"plant": "nohost"}, {}, "host:port"),
    ({"sample_period": "fast"}, {}, "must be a number"),
    ({}, {"sample_period": 0.03}, "must divide the period"),
    ({}, {"loss": 1.0}, "below 1"),
    ({}, {"delay": 0.095}, "below the period"),
    ({}, {"base_port": 80}, "`base_port` must be in"),
    ({}, {"duration": -1.0}, "duration"),
])
def test_config_errors_name_the_field(paper, table, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        RuntimeConfig.build(paper[0], table, **kw)


def test_parse_address_fault_and_key_errors(paper, tmp_path):
    sc, _ = paper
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


def test_record_flush_and_checkpoint(tmp_path):
    rec = AgentRecord(2, 0, 4, 1, 0, np.zeros(4))
    rec.steps.append(1)
    rec.xhat.append(np.ones(4))
    rec.y.append(np.array([0.5]))
    rec.y_time.append(0.01)
    rec.final_step, rec.final_xhat = 1, np.full(4, 2.0)
    rec.flush(record_path(tmp_path, 2, 0))
    assert load_checkpoint(tmp_path, 2, 1) == (1, pytest.approx(np.full(4, 2.0)))
    assert load_checkpoint(tmp_path, 3, 1) is None
    assert sorted(p.name for p in Path(tmp_path).iterdir()) == ["agent-2-0.npz"]


# -- scenario [runtime] table and CLI errors (no processes start) -------------------------
RUNTIME_TABLE = """
[runtime]
sample_period = 0.005
plant = "127.0.0.1:47504"
[runtime.agents]
"3" = "10.1.2.3:47502"
"""


@pytest.fixture
def runtime_file(tmp_path):
    from multihop.scenario import example_text
    path = tmp_path / "rt.toml"
    path.write_text(example_text("paper") + RUNTIME_TABLE)
    return path


def test_runtime_table_is_read_and_other_commands_accept_it(runtime_file):
    from multihop.runtime import load_runtime_scenario
    from multihop.scenario import load_scenario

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
    (["replay", "{d}/sim.npz", "-o", "{d}/r.npz"], "without a live trace"),
])
def test_cli_errors_exit_2_with_one_line(capsys, runtime_file, tmp_path, args, message):
    from multihop.cli import main
    from multihop.io import save_trajectory
    from multihop.simulation import simulate

    save_trajectory(simulate(paper_scenario(), duration=0.2, x0=[1.0, 0, 0, 0]),
                    tmp_path / "sim.npz")
    argv = [a.format(f=runtime_file, d=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[0]
    assert err[0].startswith("error:")
