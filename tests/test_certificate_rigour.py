"""Issue 20 regressions: margins and certify agree, names not positions, honest failures."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from multihop import (
    Agent,
    CertificateError,
    DesignError,
    DesignSpec,
    Network,
    Plant,
    Scenario,
    certified_rate,
    certify,
    design,
    error_dynamics,
    example_scenario,
)
from multihop.blas import blas_threads
from multihop.robust import Imperfections, certify_robust, margin
from multihop.robust.blocks import block_data
from multihop.robust.contraction import block_model


@pytest.fixture(scope="module")
def jitter_certificate(paper_design):
    """``certify(paper_design, jitter=0.02)``."""
    return certify(paper_design, jitter=0.02)


@pytest.mark.slow  # a margin search per case (~2 s)
@pytest.mark.parametrize("which", ["jitter", "loss"])
def test_margin_value_certifies_the_rate_margins_promised(paper_design, which):
    m = margin(paper_design, which, evidence=False)
    assert m.requested_rate is not None
    cert = certify_robust(paper_design, **{which: m.requested_rate})
    assert cert.rate >= certified_rate(paper_design) * (1 - 1e-12)


def test_robust_block_messages_name_the_agent():
    A = np.array([[0.4, 1.5, 0.0], [-1.5, 0.4, 0.0], [0.0, 0.0, 0.2]])
    agents = (Agent("north", [[1.0, 0.0, 0.0]]), Agent("east", [[0.0, 0.0, 1.0]]),
              Agent("south", np.zeros((0, 3))))
    sc = Scenario(Plant(A), agents,
                  Network((("north", "east"), ("east", "south"), ("south", "north")), 0.25),
                  DesignSpec(0.5))
    blocks = block_data(error_dynamics(design(sc)))
    local = next(b for b in blocks if not b.senders)
    with pytest.raises(CertificateError, match=rf"agent '{local.name}', hop 0: its block"):
        block_model(local, Imperfections(jitter=0.01), 0.25, 10.0)
    assert {b.name for b in blocks} <= {"north", "east", "south"}


@pytest.mark.parametrize("kw", [{"jitter": 0.02}, {"loss": 0.2}, {"max_consecutive_losses": 1}])
@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_gamma_motion_is_zero_without_delay(paper_design, kw):
    assert certify(paper_design, **kw).details.gamma_motion == 0.0


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_gamma_motion_with_delay_is_positive(paper_design):
    assert certify(paper_design, delay=0.01).details.gamma_motion > 0


@pytest.mark.slow  # T = 10: the rounding check (~1.5 s)
def test_long_period_fast_modes_fail_with_a_certificate_error_not_numpy():
    A = np.diag([-8.0, -0.2, 0.3, 1.0])
    A[2, 3] = 1.0
    names = ("1", "2", "3", "4")
    agents = tuple(Agent(k, np.eye(4)[[int(k) - 1]]) for k in names)
    edges = tuple((names[k], names[(k + 1) % 4]) for k in range(4))
    sc = Scenario(Plant(A), agents, Network(edges, 10.0), DesignSpec(0.1))
    with pytest.raises(CertificateError, match="rounding alone defeats the certificate"):
        certify(design(sc))


def test_riccati_fallback_failure_is_a_design_error(monkeypatch):
    import scipy.signal as ssig

    def fail(*_a, **_k):
        raise np.linalg.LinAlgError("Failed to find a finite solution.")

    monkeypatch.setattr(ssig, "place_poles", fail)
    monkeypatch.setattr(sla, "solve_continuous_are", fail)
    with pytest.raises(DesignError, match=r"agent '1': no local gain.*both failed.*local_abscissa"):
        design(example_scenario("paper"))


def test_certificates_run_on_one_blas_thread_on_small_blocks():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    with blas_threads(16):
        info = [x for x in threadpoolctl.threadpool_info() if x["user_api"] == "blas"]
        assert all(x["num_threads"] == 1 for x in info)


@pytest.mark.slow  # certify_all and the CLI's --method all (~4 s)
def test_a_rung_registered_in_one_place_appears_in_method_all(paper_design, tmp_path, capsys):
    from multihop.certificate import certify_all
    from multihop.certificate.rungs import Constants, Rung, register, rung, unregister
    from multihop.cli.entry import main
    from multihop.io.scenario import example_text

    direct = rung("direct")

    def doubled(ed, rate, grid, progress):
        c = direct.run(ed, rate, grid, progress)
        return Constants(2 * c.kappa, 2 * c.gamma_c, 2 * c.gamma_d, c.details)

    register(Rung("doubled", "doubled: the direct rung, twice as loose", True,
                  direct.estimate, doubled))
    try:
        certs, skipped = certify_all(paper_design)
        assert "doubled" in certs
        assert not skipped
        assert certs["doubled"].kappa == pytest.approx(2 * certs["direct"].kappa, rel=1e-9)
        assert certify(paper_design, method="doubled").notes[0].startswith("doubled:")
        path = tmp_path / "paper.toml"
        path.write_text(example_text("paper"))
        assert main(["certify", str(path), "--method", "all", "--json"]) == 0
        assert "doubled" in capsys.readouterr().out
    finally:
        unregister("doubled")
    with pytest.raises(CertificateError, match="unknown certificate method 'doubled'"):
        certify(paper_design, method="doubled")


def test_certificate_records_its_cost_estimate(paper_design, paper_certificate):
    cert = paper_certificate
    assert cert.estimated_seconds is not None
    assert cert.estimated_seconds > 0
    assert cert.as_dict()["estimated_seconds"] == cert.estimated_seconds


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_clock_offsets_and_async_start_within_the_jitter_are_covered(paper_design,
                                                                     jitter_certificate):
    cert = certify(paper_design, jitter=0.02, clock_offset=0.01, start_window=0.005)
    assert cert.covers == {"jitter": 0.02, "clock_offset": 0.01, "start_window": 0.005}
    assert cert.rate == pytest.approx(jitter_certificate.rate)
    assert any("clock offsets" in n for n in cert.notes)


def test_clock_offsets_beyond_the_jitter_are_refused_with_one_line(paper_design, paper_file,
                                                                    capsys):
    from multihop.cli.entry import main

    with pytest.raises(CertificateError, match=r"not certified.*declare --jitter >= 0.03"):
        certify(paper_design, jitter=0.01, clock_offset=0.02, start_window=0.01)
    assert main(["certify", str(paper_file), "--start-window", "0.02"]) == 3
    err = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
    assert len(err) == 1
    assert "start times up to 0.02 are not certified" in err[0]


def test_bernoulli_loss_with_jitter_is_refused_with_one_line(paper_design):
    from multihop import MultihopError

    with pytest.raises(MultihopError, match="jitter combined with Bernoulli loss is not certified"):
        certify(paper_design, jitter=0.01, loss=0.1)


def test_zero_consecutive_losses_is_the_nominal_certificate(paper_design, paper_certificate):
    nominal = paper_certificate
    cert = certify(paper_design, max_consecutive_losses=0)
    assert cert.covers == {"max_consecutive_losses": 0}
    assert (cert.rate, cert.kappa, cert.gamma_c, cert.gamma_d) == (
        nominal.rate, nominal.kappa, nominal.gamma_c, nominal.gamma_d)


def test_certificate_carries_gamma_u_for_inputs_some_agents_do_not_know():
    import dataclasses

    from multihop.unknown_inputs import input_gain

    sc = example_scenario("robots")
    assert certify(design(sc)).gamma_u is None  # every robot knows every command
    own = sc.replace(agents=tuple(dataclasses.replace(a, inputs=[k])
                                  for k, a in enumerate(sc.agents)))
    obs = design(own)
    cert = certify(obs)
    assert cert.gamma_u == pytest.approx(input_gain(obs, rate=cert.rate).gamma_u, rel=1e-12)
    assert cert.gamma_u > 0
    assert cert.as_dict()["gamma_u"] == cert.gamma_u


@pytest.mark.slow  # a robust certificate (~3 s)
def test_applies_to_is_the_one_coverage_rule(paper_design, paper_certificate, jitter_certificate):
    from multihop.scope import uncertified

    sc = example_scenario("paper", ["simulation.timing.jitter=0.01"])
    nominal = paper_certificate
    robust = jitter_certificate
    assert not nominal.applies_to(sc.simulation)
    assert nominal.coverage_gaps(sc.simulation) == ("jitter 0.01 s",)
    assert uncertified(sc.simulation).endswith("(jitter 0.01 s)")
    assert robust.applies_to(sc.simulation)
    assert not robust.applies_to(example_scenario(
        "paper", ["simulation.timing.jitter=0.03"]).simulation)
    assert nominal.applies_to(example_scenario("paper").simulation)
    ms = certify(paper_design, loss=0.1)
    assert not ms.applies_to(example_scenario("paper").simulation)
