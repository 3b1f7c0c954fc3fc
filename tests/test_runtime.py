"""Live runs on loopback (real processes, real UDP, real time): run, replay, fuzz, faults.

Each run lasts a few seconds of real time plus the processes' start-up.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import KEY, free_base
from multihop import design
from multihop.cli.entry import main
from multihop.io.scenario import example_scenario, example_text
from multihop.runtime import Message, RuntimeConfig, encode, load_live, replay, run_live
from multihop.runtime.codec import KIND_ESTIMATE, KIND_REQUEST
from multihop.simulation import simulate

pytestmark = [pytest.mark.integration]

def run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def paper_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live")
    scenario = folder / "paper.toml"
    scenario.write_text(example_text("paper"))
    key = folder / "key"
    key.write_bytes(KEY)
    return folder, scenario, key


@pytest.fixture(scope="module")
def nominal(paper_files):
    folder, scenario, key = paper_files
    out = folder / "live.npz"
    code = main(["run", str(scenario), "--duration", "2.5", "-o", str(out), "--base-port",
                 str(free_base()), "--key-file", str(key), "--sample-period", "0.005"])
    return code, out


def test_live_run_converges_and_writes_the_trace(nominal):
    code, out = nominal
    assert code == 0
    live = load_live(out)
    tr, t = live.trajectory.run(0), live.trace
    assert live.status == "ok"
    assert tr.names == ("1", "2", "3", "4")
    assert tr.x.shape == (tr.t.size, 4)
    assert tr.xhat.shape == (tr.t.size, 4, 4)
    assert tr.t[0] == 0.0
    assert tr.t[-1] == pytest.approx(2.5)
    e = tr.stacked_error_norm
    assert np.all(np.isfinite(e))
    assert e[-1] < 0.45 * e[0]                     # 3.16 -> about 1 in 2.5 s
    # one message per edge and round whose jump falls inside the run (rounds 0..24)
    assert t["msg_sender"].size == 4 * 25
    assert set(zip(t["msg_sender"], t["msg_receiver"], strict=True)) == \
        {("1", "2"), ("2", "3"), ("3", "4"), ("4", "1")}
    assert np.all(t["msg_recv_time"] >= t["msg_send_time"] - 1e-3)
    assert t["msg_lost"].dtype == bool
    # late messages (a process held up by a loaded CPU) are the only losses on loopback
    assert t["msg_lost"].sum() <= 0.25 * t["msg_lost"].size
    assert set(t["sample_agent"].tolist()) == {0, 1, 2, 3}
    assert t["sample_step"].size == 4 * 500
    assert np.isfinite(t["sample_time"][t["sample_step"] > 5]).all()
    assert t["exchange_round"].size == 4 * 25
    assert t["jump_step"].size == 4 * 25
    assert t["edge_min_latency"].size == 4
    assert np.all(t["edge_min_latency"] > -1e-3)
    assert set(t["reject_reason"].tolist()) <= {"late"}
    assert int(np.sum(t["reject_count"])) == int(np.sum(~np.isnan(t["msg_recv_time"])
                                                    & t["msg_lost"]))
    # one traffic figure: what the agents put on the wire is what `compare` reports
    from multihop.runtime.codec import estimate_bits_per_second, wire_bytes

    assert int(t["count_estimate_bytes"].sum()) == 100 * wire_bytes(4, tagged=True)
    measured = 8 * int(t["count_estimate_bytes"].sum()) / 2.5
    assert measured == pytest.approx(estimate_bits_per_second(4, 4, 0.1, tagged=True))


def test_live_run_stays_close_to_the_simulator(nominal):
    """The simulator with the live run's jump delay (D h) and exact measurements."""
    live = load_live(nominal[1])
    cfg = live.config
    sim = simulate(example_scenario("paper"), duration=2.5, delay=cfg.apply_steps * cfg.step,
                   record="jumps").run(0)
    e_live = live.trajectory.run(0).stacked_error_norm[-1]
    lost = int(live.trace["msg_lost"].sum())      # late under CPU load: then only roughly
    assert e_live == pytest.approx(sim.stacked_error_norm[-1], rel=0.1 if lost == 0 else 0.5)


def test_replay_reproduces_the_live_estimates(capsys, nominal, paper_files):
    folder = paper_files[0]
    out = folder / "replay.nc"
    code, _, err = run(capsys, "replay", nominal[1], "-o", out, "--plot", folder / "r.png")
    assert code == 0, err
    assert "max relative difference" in err
    rep = load_live(out)
    live = load_live(nominal[1])
    np.testing.assert_allclose(rep.trajectory.xhat, live.trajectory.xhat, rtol=1e-6, atol=0)
    assert float(rep.trace["replay_max_rel_error"]) <= 1e-6
    assert float(rep.trace["replay_content_error"]) <= 1e-12
    assert (folder / "r.png").stat().st_size > 0
    code, _, err = run(capsys, "replay", nominal[1], "-o", out)
    assert code == 2
    assert "exists" in err


def test_replay_detects_a_tampered_trace(nominal, tmp_path):
    live = load_live(nominal[1])
    t = dict(live.trace)
    applied = np.flatnonzero(t["msg_applied_step"] >= 0)[3]
    t["msg_value"] = t["msg_value"].copy()
    t["msg_value"][applied] += 0.5
    forged = type(live)(live.trajectory, t, live.config, live.status)
    res = replay(forged)
    assert res.max_rel_error > 1e-3
    assert res.content_error > 1e-3


def _udp_bound(port):
    """Some socket is bound to UDP ``port`` on loopback (read from /proc: never binding it).

    Probing by binding would race with the launcher's own check that the ports are free.
    """
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:  # pragma: no cover - not Linux
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return True
        return False
    return any(line.split()[1].endswith(f":{port:04X}") for line in lines if line.split())


def _fuzz(stop, ports, other_port, rng, counts):
    """Send hostile datagrams until ``stop`` (at most 3000)."""
    good_looking = [
        encode(Message(KIND_ESTIMATE, 0, 1, 0, time.time(), np.ones(4)), KEY),        # stale
        encode(Message(KIND_ESTIMATE, 0, 1, 2**62, time.time(), np.ones(4)), KEY),    # future
        encode(Message(KIND_ESTIMATE, 0, 1, 2**40, time.time(), np.ones(4)), b"x" * 20),
        encode(Message(KIND_ESTIMATE, 2, 1, 2**40, time.time(), np.ones(4)), KEY),    # sender
        encode(Message(KIND_ESTIMATE, 0, 1, 2**40, time.time(), np.ones(4))),         # no tag
        encode(Message(KIND_REQUEST, 9, 1, 5, time.time(), np.zeros(1)), KEY),      # sender
    ]
    deadline = time.monotonic() + 150
    while not stop.is_set() and time.monotonic() < deadline:    # until agent 2 is listening
        if _udp_bound(ports[1]):
            break
        time.sleep(0.02)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for n in range(3000):
            if stop.is_set():
                break
            kind = n % 5
            if kind == 0:
                data = rng.bytes(int(rng.integers(0, 200)))
            elif kind == 1:
                g = good_looking[int(rng.integers(len(good_looking)))]
                data = g[: int(rng.integers(0, len(g)))]            # truncated
            elif kind == 2:
                data = good_looking[int(rng.integers(len(good_looking)))] + b"\x00" * 9
            else:
                data = good_looking[int(rng.integers(len(good_looking)))]
            port = other_port if n % 7 == 0 else ports[1]
            s.sendto(data, ("127.0.0.1", port))
            counts[port] = counts.get(port, 0) + 1
            time.sleep(0.002)


def test_fuzzed_agents_reject_everything_hostile_and_keep_the_estimate_exact():
    sc = example_scenario("paper")
    obs = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(), loopback=True, duration=2.0,
                              sample_period=0.005, key=KEY)
    stop, counts = threading.Event(), {}
    ports = [p for _, p in cfg.agents]
    th = threading.Thread(target=_fuzz, args=(stop, ports, ports[3],
                                              np.random.default_rng(7), counts))
    th.start()
    try:
        live = run_live(sc, obs, cfg, x0=sc.simulation.x0)
    finally:
        stop.set()
        th.join(10)
    t = live.trace
    rejected = dict(zip(t["reject_reason"], t["reject_count"], strict=True))
    mine = {str(r): int(c) for a, r, c in zip(t["reject_agent"], t["reject_reason"],
                                              t["reject_count"], strict=True) if a == 1}
    sent = counts.get(cfg.agents[1][1], 0)
    assert sent > 100
    assert {"rate", "foreign", "truncated", "oversized", "bad-tag", "stale", "future",
            "sender", "unauthenticated"} <= set(mine), rejected
    # loopback delivers nearly everything; those that arrived during the run are all counted
    assert sum(mine.values()) > 0.5 * sent
    res = replay(live)
    assert res.max_rel_error <= 1e-6
    assert res.content_error <= 1e-12             # every applied message was a real estimate
    e = live.trajectory.run(0).stacked_error_norm
    assert e[-1] < 0.6 * e[0]


def test_fault_kills_and_restarts_an_agent_from_its_checkpoint(capsys, paper_files):
    folder, scenario, _key = paper_files
    out = folder / "fault.nc"
    code, _, err = run(capsys, "run", scenario, "--duration", "3", "-o", out, "--base-port",
                       free_base(), "--sample-period", "0.005", "--fault", "3:0.8-1.4",
                       "--loss", "0.05", "--delay", "0.002", "--jitter", "0.001")
    assert code == 0, err
    live = load_live(out)
    tr, t = live.trajectory.run(0), live.trace
    i = 2
    assert np.sum(t["segment_agent"] == i) == 2
    assert list(t["fault_agent"]) == ["3"]
    dead = ~np.isfinite(tr.xhat[:, i, 0])
    gap = tr.t[dead]
    assert gap.size
    assert 0.2 < gap.min() <= 0.8 + 1e-9
    assert 1.4 <= gap.max() < 2.5
    assert np.isfinite(tr.xhat[:, [0, 1, 3]]).all()          # the others kept running
    restart = t["segment_step"][t["segment_agent"] == i].max()
    before = np.flatnonzero(np.isfinite(tr.xhat[:, i, 0]) & (tr.t < gap.min()))[-1]
    np.testing.assert_array_equal(t["segment_xhat"][t["segment_agent"] == i][-1],
                                  tr.xhat[before, i])        # restarted from its checkpoint
    # while it was dead, agent 4 got nothing from it
    k_dead = (gap.min() + 0.1) / live.config.period, restart * live.config.step / 0.1
    quiet = (t["msg_sender"] == "3") & (t["msg_round"] > k_dead[0]) & \
        (t["msg_round"] < k_dead[1] - 1)
    assert not quiet.any()
    assert t["msg_dropped"].any() or t["msg_lost"].any()
    res = replay(live)
    assert res.max_rel_error <= 1e-6
    assert res.content_error <= 1e-12


@pytest.mark.parametrize("victim", ["agent-1-0"])
def test_an_unscheduled_death_ends_the_run_with_the_files_kept(capsys, paper_files, tmp_path,
                                                               victim):
    _, scenario, _ = paper_files
    out, keep = tmp_path / "dead.npz", tmp_path / "run"
    pid_file = keep / f"{victim}.pid"
    done = threading.Event()

    def killer():
        deadline = time.monotonic() + 150
        while not done.is_set() and time.monotonic() < deadline:
            go = keep / "agent-0-0.steps.f8"    # the agents have started and flushed
            if pid_file.is_file() and go.is_file() and go.stat().st_size > 0:
                time.sleep(0.6)
                os.kill(int(pid_file.read_text()), signal.SIGKILL)
                return
            time.sleep(0.05)

    th = threading.Thread(target=killer)
    th.start()
    try:
        code, _, err = run(capsys, "run", scenario, "--duration", "3", "-o", out,
                           "--base-port", free_base(), "--sample-period", "0.005",
                           "--keep-run", keep)
    finally:
        done.set()
        th.join(10)
    assert code == 2
    who = victim.split("-")[0]
    assert "ended early" in err
    assert who in err
    assert str(out) in err
    live = load_live(out)
    assert who in live.status
    assert live.trajectory.t.size > 0
    assert np.isfinite(live.trajectory.run(0).xhat[1]).all()
    assert (keep / "agent-0-0.json").is_file()


def test_one_agent_alone_reads_a_recorded_sensor(capsys, paper_files, tmp_path):
    _, scenario, key = paper_files
    samples = tmp_path / "y.npz"
    t = np.linspace(0.0, 2.0, 201)
    np.savez(samples, t=t, y=np.cos(t)[:, None])
    out = tmp_path / "agent1.npz"
    code, _, err = run(capsys, "agent", scenario, "--name", "1", "--duration", "0.5", "-o",
                       out, "--base-port", free_base(), "--samples", samples,
                       "--sample-period", "0.005", "--key-file", key)
    assert code == 0, err
    assert "status finished" in err
    with np.load(out) as z:
        assert str(z["status"]) == "finished"
        steps = z["steps"]
        assert steps[-1, 0] == 100
        assert z["exch"].shape[0] >= 4                # it kept its schedule with no peers
        y, y_time = steps[5:, 6], steps[5:, 1]
        assert np.all(np.abs(y - np.cos(y_time)) < 1e-2)         # held within 10 ms


def test_a_sensorless_relay_runs_and_replays():
    """Agent "b" has no sensor (C = []): it learns the plant from "a" alone."""
    from multihop.examples import oscillators

    sc = oscillators()
    obs = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(2), loopback=True, duration=2.0,
                              sample_period=0.005, key=KEY)
    live = run_live(sc, obs, cfg, x0=[1.0, 0.0])
    assert live.status == "ok"
    tr = live.trajectory.run(0)
    assert np.isfinite(tr.xhat).all()
    assert set(live.trace["sample_agent"].tolist()) == {0, 1}
    e = tr.error_norm
    assert e[-1, 1] < 0.5 * e[0, 1]                 # the relay's error falls too
    res = replay(live)
    assert res.max_rel_error <= 1e-6
    assert res.content_error <= 1e-12


def test_a_stalled_agent_catches_up_and_the_others_stay_within_the_certified_bound(
        capsys, paper_files, tmp_path):
    """SIGSTOP agent 3 for 2 s: the run completes, its late estimates are in the trace."""
    from multihop.robust.certify import certify_robust

    _, scenario, key = paper_files
    out, keep = tmp_path / "stall.npz", tmp_path / "run"
    victim = keep / "agent-2-0.pid"
    done, when = threading.Event(), {}

    def staller():
        deadline = time.monotonic() + 150
        while not done.is_set() and time.monotonic() < deadline:
            go = keep / "agent-0-0.steps.f8"    # the agents have started and flushed
            if victim.is_file() and go.is_file() and go.stat().st_size > 0:
                time.sleep(0.75)
                pid = int(victim.read_text())
                os.kill(pid, signal.SIGSTOP)
                when["stop"] = time.time()
                try:
                    time.sleep(2.0)
                finally:
                    os.kill(pid, signal.SIGCONT)
                when["cont"] = time.time()
                return
            time.sleep(0.02)

    th = threading.Thread(target=staller)
    th.start()
    try:
        code, _, err = run(capsys, "run", scenario, "--duration", "5", "-o", out,
                           "--base-port", free_base(), "--key-file", key, "--keep-run", keep,
                           "--agents-per-process", "1")
    finally:
        done.set()
        th.join(10)
    assert code == 0, err
    assert "cont" in when
    assert "late" in err                              # the summary names the late estimates
    live = load_live(out)
    assert live.status == "ok"
    tr, t, cfg = live.trajectory.run(0), live.trace, live.config
    assert np.isfinite(tr.xhat).all()                 # every agent recorded every step
    assert t["count_agent"].tolist() == ["1", "2", "3", "4"]
    stall = (when["stop"] - cfg.start, when["cont"] - cfg.start)
    # agent 4 got agent 3's estimates of the stalled rounds late, with their arrival times
    # (judged on the rounds that fell in the stall: on a busy machine a sender behind the clock
    # makes a message late at another time too, the load's and not the stall's)
    into4 = t["msg_receiver"] == "4"
    late = t["msg_late"] & into4
    assert int(t["count_late"][3]) == int(late.sum())
    assert np.isfinite(t["msg_recv_time"][late]).all()
    jump_time = (t["msg_round"] * cfg.steps_per_period + cfg.apply_steps) * cfg.step
    assert np.all(t["msg_recv_time"][late] >= jump_time[late] - 1e-3)
    assert np.all(t["msg_applied_step"][late] == -1)
    stalled = late & (t["msg_sender"] == "3") & (jump_time >= stall[0]) \
        & (jump_time < stall[1] - 0.05)
    assert stalled.sum() >= 10
    assert np.all(t["msg_recv_time"][stalled] >= stall[1] - 0.05)
    # the stalled agent used the estimates that waited in its socket: of those sent to it while
    # it stood still, at most a quarter are late (a late one is the load's: its sender, not the
    # stall, was behind; that happens on a busy machine; a stall that lost them would lose all)
    held = (t["msg_receiver"] == "3") & (t["msg_send_time"] >= stall[0]) \
        & (t["msg_send_time"] < stall[1])
    assert held.sum() >= 10
    assert int((t["msg_late"] & held).sum()) <= held.sum() // 4
    # the certificate for at most L consecutive losses on every edge, with the jump delay D h
    L = int(np.ceil((stall[1] - stall[0]) / cfg.period)) + 3
    delay = cfg.apply_steps * cfg.step
    cert = certify_robust(live.trajectory.design, max_consecutive_losses=L, delay=delay)
    X = tr.x
    shift = cfg.apply_steps
    step_x = X[np.r_[True, np.diff(tr.t) > 0]]
    motion = float(np.max(np.linalg.norm(step_x[shift:] - step_x[:-shift], axis=1)))
    e = tr.stacked_error_norm
    bound = cert.bound(tr.t, float(e[0])) + cert.details.gamma_motion * motion
    assert np.all(e <= bound)
    res = replay(live)
    assert res.max_rel_error <= 1e-6
    assert res.content_error <= 1e-12
    assert not res.problems(1e-6)


def _inject(stop, port, counts):
    """Untagged estimates that would move agent 2's estimate a lot (until ``stop``, <= 2000)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for n in range(2000):
            if stop.is_set():
                break
            data = encode(Message(KIND_ESTIMATE, 0, 1, 2**33 + n, time.time(),
                                  np.full(4, 1e3)))
            s.sendto(data, ("127.0.0.1", port))
            counts["sent"] = counts.get("sent", 0) + 1
            time.sleep(0.005)


def test_a_run_without_a_key_file_authenticates_with_a_fresh_key(capsys, paper_files):
    _, scenario, _ = paper_files
    out = paper_files[0] / "fresh.npz"
    base = free_base()
    stop, counts = threading.Event(), {}
    th = threading.Thread(target=_inject, args=(stop, base + 1, counts))
    th.start()
    try:
        code, _, err = run(capsys, "run", scenario, "--duration", "2", "-o", out,
                           "--base-port", base, "--sample-period", "0.005")
    finally:
        stop.set()
        th.join(10)
    assert code == 0, err
    live = load_live(out)
    t = live.trace
    mine = {str(r): int(c) for a, r, c in zip(t["reject_agent"], t["reject_reason"],
                                              t["reject_count"], strict=True) if a == 1}
    assert mine.get("unauthenticated", 0) + mine.get("rate", 0) > 50, mine
    assert live.config.key is None                    # the fresh key is never written
    res = replay(live)
    assert res.content_error <= 1e-12                 # nothing injected was applied
    assert res.forged == mine.get("unauthenticated", 0)
    e = live.trajectory.run(0).stacked_error_norm
    assert e.max() < 10


def test_insecure_warns(capsys, paper_files):
    _, scenario, _ = paper_files
    out = paper_files[0] / "insecure.npz"
    code, _, err = run(capsys, "run", scenario, "--duration", "1", "-o", out, "--base-port",
                       free_base(), "--sample-period", "0.005", "--insecure")
    assert code == 0, err
    assert "warning: --insecure" in err
    assert load_live(out).status == "ok"


def test_replay_exits_2_on_non_finite_estimates_and_forged_datagrams(capsys, nominal,
                                                                     tmp_path):
    import dataclasses

    live = load_live(nominal[1])
    tr = live.trajectory
    xhat = tr.xhat.copy()
    xhat[0, 40:, 2] = np.nan                           # agent 3 crashed into NaN
    broken = type(live)(dataclasses.replace(tr, xhat=xhat), live.trace, live.config,
                        live.status)
    bad = tmp_path / "nan.npz"
    broken.save(bad)
    code, _, err = run(capsys, "replay", bad, "-o", tmp_path / "r1.npz")
    assert code == 2
    assert "non-finite estimates of agent(s) 3" in err
    t = dict(live.trace)
    t["reject_agent"] = np.append(t["reject_agent"], 1)
    t["reject_reason"] = np.append(t["reject_reason"], "bad-tag")
    t["reject_count"] = np.append(t["reject_count"], 4)
    forged = tmp_path / "forged.npz"
    type(live)(tr, t, live.config, live.status).save(forged)
    code, _, err = run(capsys, "replay", forged, "-o", tmp_path / "r2.npz")
    assert code == 2
    assert "4 datagrams failed authentication" in err


def _hosts_file(folder, base):
    hosts = folder / "hosts.toml"
    hosts.write_text("[agents]\n" + "".join(f'"{k + 1}" = "127.0.0.{k + 2}:{base}"\n'
                                            for k in range(4)))
    return hosts


def test_agents_started_one_by_one_from_a_hosts_map_on_loopback_aliases(paper_files,
                                                                        tmp_path):
    """Four `multihop agent` processes, each on its own address 127.0.0.2-5, as on 4 hosts."""
    import subprocess
    import sys

    _, scenario, key = paper_files
    hosts = _hosts_file(tmp_path, free_base(1))
    design_file = tmp_path / "design.json"      # designed once: the agents only load it
    assert main(["design", str(scenario), "-o", str(design_file)]) == 0
    start = time.time() + 20.0                  # four processes starting on a loaded machine
    procs = []
    for name in "1234":
        cmd = [sys.executable, "-c", "import sys; from multihop.cli import main;"
               " sys.exit(main(sys.argv[1:]))", "agent", str(scenario), "--name", name,
               "--duration", "3", "-o", str(tmp_path / f"agent{name}.npz"), "--hosts",
               str(hosts), "--key-file", str(key), "--start-at", repr(start),
               "--sample-period", "0.005", "--design", str(design_file)]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, env={**os.environ,
                                                      "OPENBLAS_NUM_THREADS": "1"}))
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=120))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    # the four records make one live file that replays (whatever arrived in time)
    merged = tmp_path / "merged.npz"
    assert main(["merge", str(scenario), *(str(tmp_path / f"agent{nm}.npz") for nm in "1234"),
                 "-o", str(merged), "--design", str(design_file)]) == 0
    assert main(["replay", str(merged), "-o", str(tmp_path / "replay.npz")]) == 0
    assert replay(load_live(merged)).max_rel_error == 0.0
    for _, err in outs:
        assert "clock offset of" in err
    for k, name in enumerate("1234"):
        with np.load(tmp_path / f"agent{name}.npz") as z:
            assert str(z["status"]) == "finished"
            assert z["steps"][-1, 0] == 600
            assert int(z["count_expected"]) == 30
            assert int(z["count_applied"]) >= 15               # loaded CI: most arrive
            recv = z["recv"]
            assert set(recv[:, 0].astype(int)) == {(k - 1) % 4}   # from its in-neighbour
            off = z["clock_offset"]
            assert off.shape == (1, 3)
            assert off[0, 0] == (k - 1) % 4
            assert abs(off[0, 1]) < 0.01                    # one machine: one clock
            assert 0 <= off[0, 2] < 0.05


def test_run_binds_the_addresses_of_a_hosts_map(capsys, paper_files, tmp_path):
    _, scenario, key = paper_files
    hosts = _hosts_file(tmp_path, free_base(1))
    out = tmp_path / "hosts.npz"
    code, _, err = run(capsys, "run", scenario, "--duration", "1.5", "-o", out, "--hosts",
                       hosts, "--key-file", key, "--sample-period", "0.005")
    assert code == 0, err
    live = load_live(out)
    assert [h for h, _ in live.config.agents] == [f"127.0.0.{k}" for k in range(2, 6)]
    t = live.trace
    assert t["clock_agent"].tolist() == ["1", "2", "3", "4"]
    assert np.all(np.abs(t["clock_offset"]) < 0.01)
    assert replay(live).max_rel_error <= 1e-6
