"""Robust certificates: jitter, worst-case losses, delay, Bernoulli loss; margins; CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from multihop import certify, design, example_scenario
from multihop.cli.entry import main
from multihop.errordyn import error_dynamics
from multihop.examples import deep_chain
from multihop.exceptions import CertificateError, InvalidInputError
from multihop.robust import Imperfections, certify_robust, margin, search
from multihop.robust.blocks import block_data
from multihop.robust.search import ms_rate, run_schedule
from multihop.simulation import simulate

from .helpers import designed_or_skip
from .strategies import scenarios

PAPER_TOML = "src/multihop/examples/paper.toml"
PAPER_SET = ["--set", "design.consensus=paper"]


@pytest.fixture(scope="module")
def own_certificate(paper_own_design):
    """``certify(paper_own_design)``: the nominal ladder's certificate."""
    return certify(paper_own_design)


@pytest.fixture(scope="module")
def jitter_certificate(paper_own_design):
    """``certify_robust(paper_own_design, jitter=0.02)``: the Sec. V jitter case."""
    return certify_robust(paper_own_design, jitter=0.02)


def _schedules_hold(obs, cert, imp, periods=60, starts=2, seed=0):
    """max over adversarial + random schedules of e^{rate t}|e(t)|/|e(0)| <= kappa."""
    found = search(obs, imp, cert.rate, periods=periods, starts=starts, seed=seed)
    assert found.kappa <= cert.kappa
    assert found.decay >= cert.rate * (1 - 1e-9)  # periodic schedules: exact Floquet rates
    return found


def test_blocks_rebuild_the_monodromy_diagonal(paper_own_design):
    obs = paper_own_design
    import scipy.linalg as sla

    ed = error_dynamics(obs)
    blocks = block_data(ed)
    diag = [d for d in ed.diagonal_blocks if d.size]
    mine = [b.jump((False,) * len(b.senders)) @ sla.expm(b.Abar * obs.period)
            for b in sorted(blocks, key=lambda b: (b.hop, b.agent))]
    assert len(diag) == len(mine)
    for a, b in zip(diag, mine, strict=True):
        assert np.allclose(a, b, atol=1e-12)


@pytest.mark.slow  # three robust certificates, two schedule searches
def test_paper_example_certificates_and_conservatism(paper_own_design, jitter_certificate):
    """Sec. V example: jitter 0.02, M = 2, q = 0.2, each with its conservatism."""
    obs = paper_own_design
    T = obs.period
    cj = jitter_certificate
    assert (cj.kind, cj.covers, cj.method) == ("worst-case", {"jitter": 0.02}, "robust")
    fj = _schedules_hold(obs, cj, Imperfections(jitter=0.02))
    # the rate limit of the block norms is within 2 % of the worst periodic schedule
    assert fj.decay / cj.details.rate_limit < 1.02
    assert fj.decay == pytest.approx(1.0 * T / (T + 0.02), rel=1e-6)  # all intervals T + eps
    cm = certify_robust(obs, max_consecutive_losses=2)
    fm = _schedules_hold(obs, cm, Imperfections(max_consecutive_losses=2))
    assert cm.details.rate_limit == pytest.approx(fm.decay, rel=1e-3)   # exact here
    cq = certify_robust(obs, loss=0.2)
    assert cq.kind == "mean-square"
    assert cq.covers == {"loss": 0.2}
    assert cq.details.rate_limit == pytest.approx(ms_rate(obs, 0.2), rel=1e-3)
    for c in (cj, cm, cq):
        assert math.isfinite(c.kappa)
        assert c.kappa >= 1
        assert c.rate > 0


@pytest.mark.slow  # a combined certificate and a schedule search
def test_jitter_with_worst_case_losses(paper_own_design):
    obs = paper_own_design
    imp = Imperfections(jitter=0.02, max_consecutive_losses=2)
    cert = certify_robust(obs, jitter=0.02, max_consecutive_losses=2)
    assert cert.covers == {"jitter": 0.02, "max_consecutive_losses": 2}
    found = _schedules_hold(obs, cert, imp, periods=60)
    assert found.decay / cert.details.rate_limit < 1.02     # all long, bursts in phase
    with pytest.raises(InvalidInputError, match="Bernoulli"):
        Imperfections(jitter=0.02, loss=0.1)


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_nominal_request_is_the_ladder(paper_own_design, own_certificate):
    obs = paper_own_design
    c = certify_robust(obs)
    assert c.covers == {}
    assert c.method == own_certificate.method


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_jitter_certificate_holds_on_the_simulator(paper_own_design, jitter_certificate):
    obs = paper_own_design
    cert = jitter_certificate
    e0 = None
    for seed in range(3):
        traj = simulate(obs.scenario, obs, duration=6.0, jitter=0.02, seed=seed,
                        x0=[1.0, 0.0, 0.5, 0.0], xhat0=np.zeros((4, 4)), process=0.0,
                        measurement=0.0, communication=0.0).run(0)
        e = traj.stacked_error_norm
        e0 = e[0]
        assert np.all(e <= cert.bound(traj.t, e0) * (1 + 1e-9))


@pytest.mark.slow  # a robust certificate (~1.5 s of CPU)
def test_jitter_iss_bound_with_noise(paper_own_design, jitter_certificate):
    """The gains: process, measurement and communication noise on jittered runs."""
    obs = paper_own_design
    cert = jitter_certificate
    for seed in range(2):
        traj = simulate(obs.scenario, obs, duration=4.0, jitter=0.02, seed=seed,
                        x0=[1.0, 0.0, 0.5, 0.0], xhat0=np.zeros((4, 4)), process=0.05,
                        measurement=0.05, communication=0.05).run(0)
        e = traj.stacked_error_norm
        bound = cert.bound(traj.t, e[0], float(traj.d_sup), float(traj.w_sup))
        assert np.all(e <= bound * (1 + 1e-9))


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_cli_timing_from_scenario(capsys):
    args = ["certify", PAPER_TOML, *PAPER_SET, "--set", "simulation.timing.jitter=0.02",
            "--timing-from-scenario", "--json"]
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["covers"] == {"jitter": 0.02}


@pytest.mark.slow  # two delay certificates and their schedules
def test_delay_certificates(paper_own_design, own_certificate):
    obs = paper_own_design
    certs = {comp: certify_robust(obs, delay=0.05, compensated=comp) for comp in (False, True)}
    for comp, cert in certs.items():
        assert cert.covers == {"delay": 0.05, "compensated": comp}
        assert cert.rate == pytest.approx(own_certificate.rate, rel=0.01)
        t, logs, _, _ = run_schedule(obs, np.eye(16).reshape(16, 4, 4)[:4],
                                     lambda i, k: obs.period, None, 8.0, 0.05, comp)
        assert np.all(np.exp(logs + cert.rate * t) <= cert.kappa)
    # uncompensated, moving plant: the motion term of the bound covers it
    cert = certs[False]
    traj = simulate(obs.scenario, obs, duration=5.0, delay=0.05, x0=[1.0, 0.0, 1.0, 0.0],
                    xhat0=np.zeros((4, 4)), process=0.0, measurement=0.0,
                    communication=0.0).run(0)
    from scipy.linalg import expm

    A = obs.scenario.plant.A
    motion = np.linalg.norm(expm(A * 0.05) - np.eye(4), 2) * np.abs(traj.x).max() * 2
    e = traj.stacked_error_norm
    assert np.all(e <= cert.bound(traj.t, e[0]) + cert.details.gamma_motion * motion)


@pytest.mark.slow  # the exact period-map certificate of Bernoulli loss (~10 s) and 300 runs
def test_mean_square_certificate_on_monte_carlo(paper_own_design):
    obs = paper_own_design
    cert = certify_robust(obs, loss=0.2)
    runs = 300
    traj = simulate(obs.scenario, obs, runs=runs, duration=5.0, loss=0.2, seed=3,
                    x0=[1.0, 0.0, 0.0, 1.0], xhat0=np.zeros((4, 4)), process=0.0,
                    measurement=0.0, communication=0.0, record="jumps")
    ms = np.mean(traj.stacked_error_norm ** 2, axis=0)
    e0 = traj.stacked_error_norm[0, 0]
    # sampling tolerance: 5 standard errors of the mean
    se = np.std(traj.stacked_error_norm ** 2, axis=0) / math.sqrt(runs)
    assert np.all(ms - 5 * se <= (cert.kappa * np.exp(-cert.rate * traj.t) * e0) ** 2)


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(sc=scenarios(max_agents=4, max_modes=3), eps=st.sampled_from([0.005, 0.02]),
       M=st.integers(1, 2), q=st.sampled_from([0.1, 0.3]))
def test_property_random_networks(sc, eps, M, q):
    obs = designed_or_skip(sc)   # a random network that cannot be designed: not applicable
    for kw in ({"jitter": eps}, {"max_consecutive_losses": M}):
        try:
            cert = certify_robust(obs, **kw)
        except CertificateError:
            continue
        _schedules_hold(obs, cert, Imperfections(**kw), periods=40, starts=2)
    try:
        cq = certify_robust(obs, loss=q)
    except CertificateError:
        cq = None   # no mean-square certificate at this loss: nothing more to compare
    if cq is not None:
        assert ms_rate(obs, q) >= cq.rate * (1 - 1e-9)


@pytest.mark.slow
def test_margins_certify_at_099(paper_own_design):
    obs = paper_own_design
    for which, key in (("jitter", "jitter"), ("loss", "loss")):
        m = margin(obs, which)
        assert m.requested_rate is not None
        assert m.any_rate >= m.requested_rate
        target = certify(obs).rate
        c = certify_robust(obs, rate=target, **{key: 0.99 * m.requested_rate})
        assert c.rate == target
        certify_robust(obs, **{key: 0.99 * m.any_rate})
        # the search violates the requested rate just above the margin (tight within 10 %)
        assert m.rate_violated_at is not None
        assert 1.0 <= m.conservatism < 1.1
    d = margin(obs, "delay")
    assert d.supremum
    assert d.requested_rate == obs.period


def test_bad_declarations():
    with pytest.raises(InvalidInputError, match="jitter"):
        Imperfections(jitter=-1.0)
    with pytest.raises(InvalidInputError, match="not both"):
        Imperfections(max_consecutive_losses=2, loss=0.1)
    with pytest.raises(InvalidInputError, match="period/2"):
        Imperfections(jitter=0.06).check(0.1)


@pytest.mark.slow  # four CLI runs, margins among them (~5 s)
def test_cli_certify_and_margins(capsys):
    assert main(["certify", PAPER_TOML, *PAPER_SET, "--jitter", "0.02", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["covers"] == {"jitter": 0.02}
    assert rep["kind"] == "worst-case"
    for k in ("rate", "kappa", "gamma_c", "gamma_d", "eta"):
        assert k in rep
    assert main(["certify", PAPER_TOML, "--loss", "0.2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["kind"] == "mean-square"
    assert main(["certify", PAPER_TOML, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["covers"] == {}
    assert rep["kind"] == "worst-case"
    assert main(["margins", PAPER_TOML, "--json", "--no-evidence"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"jitter", "delay", "delay_compensated", "max_consecutive_losses", "loss"} <= set(rep)


def test_cli_exit_3_gives_the_largest_value(capsys, tmp_path):
    # an unstable plant observed by one agent only: long loss bursts cannot be certified
    toml = tmp_path / "unstable.toml"
    toml.write_text(
        'name = "unstable"\n[plant]\nA = [[1.5, 0.0], [0.0, -1.0]]\n'
        '[[agents]]\nname = "a"\nC = [[1.0, 0.0], [0.0, 1.0]]\n'
        '[[agents]]\nname = "b"\nC = []\n'
        '[network]\nedges = [["a", "b"]]\nperiod = 0.5\n[design]\nrate = 0.5\n')
    code = main(["certify", str(toml), "--max-consecutive-losses", "12"])
    err = capsys.readouterr().err
    assert code == 3, err
    assert "largest certifiable max_consecutive_losses" in err
    assert err.count("\n") == 1


@pytest.mark.slow
def test_thirty_agents_sparse():
    """Every imperfection on 30 agents (the margins and jitter: test_cli_on_thirty_agents)."""
    obs = design(deep_chain(30, 2))
    for kw in ({"max_consecutive_losses": 1}, {"loss": 0.05},
               {"delay": 0.03, "compensated": True}):
        cert = certify_robust(obs, **kw)
        assert cert.rate > 0
        assert math.isfinite(cert.kappa)


@pytest.mark.slow  # the jitter certificate of the own-gain design (event frame, ~40 s of CPU)
def test_figures_draw_a_bound_only_where_it_applies(paper_own_design, own_certificate,
                                                    jitter_certificate):
    obs = paper_own_design
    import matplotlib.pyplot as plt

    from multihop.plotting import plot_error_comparison

    kw = dict(duration=2.0, x0=[1.0, 0.0, 0.5, 0.0], process=0.0, measurement=0.0,
              communication=0.0)
    nom = simulate(obs.scenario, obs, **kw)
    jit = simulate(obs.scenario, obs, jitter=0.02, seed=1, **kw)

    def labels(fig):
        return [str(h.get_label()) for h in fig.axes[0].get_lines()]

    fig = plot_error_comparison(nom, jit, certificate=own_certificate, label="jitter")
    assert not any("kappa" in x for x in labels(fig))
    assert any("not certified for this case" in x for x in labels(fig))
    plt.close(fig)
    fig = plot_error_comparison(nom, jit, certificate=jitter_certificate, label="jitter")
    assert any("kappa" in x for x in labels(fig))
    assert not any("not certified" in x for x in labels(fig))
    plt.close(fig)


@pytest.mark.slow  # two robust certificates
def test_certify_forwards_imperfections(paper_own_design):
    obs = paper_own_design
    c = certify(obs, jitter=0.02)
    assert c.covers == {"jitter": 0.02}
    assert c.method == "robust"
    assert certify(obs, loss=0.2).kind == "mean-square"


@pytest.mark.slow
def test_cli_on_thirty_agents(tmp_path, capsys):
    from multihop.io.scenario import dumps_scenario

    toml = tmp_path / "chain30.toml"
    toml.write_text(dumps_scenario(deep_chain(30, 2)))
    assert main(["certify", str(toml), "--jitter", "0.005", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["covers"] == {"jitter": 0.005}
    assert rep["rate"] > 0
    assert main(["margins", str(toml), "--json", "--no-evidence"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["loss"]["any_rate"] > 0


@pytest.mark.slow  # the block certificate at jitter 0.02 and at M = 1 (~2 s each, 5 s loaded)
@pytest.mark.parametrize(("route", "declared", "source", "named"), [
    ("frame_constants", {"jitter": 0.02}, "event frame", "event-frame route"),
    ("loss_word_certificate", {"max_consecutive_losses": 1}, "loss words", "loss-word route"),
])
def test_an_overflow_in_an_exact_route_keeps_the_block_certificate_with_a_note(
        monkeypatch, route, declared, source, named):
    """A numerical failure of an exact route is a note, and the block certificate stands."""
    import importlib

    rc = importlib.import_module("multihop.robust.certify")  # the module, not the function

    def overflow(*_a, **_k):
        raise OverflowError("math range error")
    monkeypatch.setattr(rc, route, overflow)
    c = certify_robust(design(example_scenario("paper")), **declared)
    assert c.details.source != source
    assert any(named in n and "overflowed" in n for n in c.notes)
