"""Exact period-map certificates (delay, Bernoulli loss): tight, and nominal in the limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from multihop import certify, design
from multihop.errordyn import error_dynamics
from multihop.examples import triple_integrator
from multihop.exceptions import CertificateError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.robust import Imperfections, certify_robust, search
from multihop.robust.periodmap import period_constants, period_limit, period_maps
from multihop.robust.search import ms_rate, run_schedule


def _ring(p: int = 6) -> Scenario:
    """A directed ring of ``p`` agents on three oscillators, three sensing agents (depth 4)."""
    names = [str(k + 1) for k in range(p)]
    A = np.zeros((6, 6))
    for k, w in enumerate((1.0, 2.0, 3.0)):
        A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[0.0, w], [-w, 0.0]]
    rows = [np.zeros((0, 6)) for _ in range(p)]
    rows[0], rows[3], rows[p - 1] = np.eye(6)[[0]], np.eye(6)[[2]], np.eye(6)[[4]]
    agents = tuple(Agent(n, r) for n, r in zip(names, rows, strict=True))
    edges = tuple((names[k], names[(k + 1) % p]) for k in range(p))
    return Scenario(Plant(A), agents, Network(edges, 0.1), DesignSpec(1.0), name="ring")


@pytest.fixture(scope="module")
def ring6():
    return design(_ring(6))


def test_period_map_reduces_to_the_monodromy_and_the_second_moment(paper_own_design):
    obs = paper_own_design
    ed = error_dynamics(obs)
    T = obs.period
    pm = period_maps(ed)
    assert np.allclose(pm.Qbar, ed.full.J_eps @ ed.full.flow_matrix(T))
    assert period_limit(pm) == pytest.approx(-math.log(ed.eta) / T, rel=1e-6)
    # Bernoulli loss: the same rate as the simulator's second-moment operator
    assert period_limit(period_maps(ed, loss=0.2)) == pytest.approx(ms_rate(obs, 0.2), rel=1e-6)
    # delay: Q = (D E_delay + G) E_{T - delay} is the simulator's map over one period
    d = 0.03
    pmd = period_maps(ed, delay=d)
    basis = np.eye(ed.size)
    e0 = ed.from_eps(basis)                      # (N, p, n)
    _, _, xh, ls = run_schedule(obs, e0, lambda i, k: T, None, T + d + 1e-12 * T, d)
    x1 = ed.to_eps(-xh * np.exp(ls)[:, None, None]).T   # columns: e(T + delay^+)
    assert np.allclose(x1, pmd.Qbar @ pmd.E_d, atol=1e-9)


@pytest.mark.slow  # ~10 s: the (own-gain) paper design decays slowly
def test_period_constants_without_imperfections_are_the_exact_rung(paper_own_design,
                                                                   own_certificate):
    pc = period_constants(period_maps(error_dynamics(paper_own_design)), own_certificate.rate,
                          grid=16)
    # two upper bounds of the same exact sup (grids of 16 and 32 cells)
    assert pc.kappa == pytest.approx(own_certificate.kappa, rel=0.05)
    assert pc.gamma_d == pytest.approx(own_certificate.gamma_d, rel=0.05)
    assert pc.gamma_motion == 0.0


@pytest.fixture(scope="module")
def own_certificate(paper_own_design):
    return certify(paper_own_design)


@pytest.mark.slow  # eight robust certificates (each with its nominal and block parts)
@pytest.mark.parametrize("case", ["paper", "ring6"])
def test_every_robust_constant_tends_to_the_nominal_one(case, paper_design, ring6):
    """Issue 20: at imperfections 1e-6 every constant within 1.1x of the nominal one (the
    issue's cases: the packaged paper design, kappa 46.6 against 3.49 before, and a ring)."""
    obs = paper_design if case == "paper" else ring6
    nominal = certify(obs)
    for kw in ({"delay": 1e-6}, {"delay": 1e-6, "compensated": True}, {"loss": 1e-6},
               {"max_consecutive_losses": 0}):
        c = certify(obs, **kw)
        assert c.rate == pytest.approx(nominal.rate, rel=1e-9), kw
        for k in ("kappa", "gamma_c", "gamma_d"):
            ratio = getattr(c, k) / getattr(nominal, k)
            assert 1 / 1.1 <= ratio <= 1.1, (kw, k, ratio)
        if "max_consecutive_losses" in kw:
            continue
        assert c.details.source == "period map"
        assert c.kappa >= nominal.kappa * (1 - 1e-4)  # never below the exact nominal sup


@pytest.mark.slow  # certificates and exact schedules
def test_period_map_certificates_hold_on_the_simulator(paper_design):
    obs = paper_design
    for imp in (Imperfections(delay=0.05), Imperfections(delay=0.05, compensated=True)):
        c = certify_robust(obs, delay=imp.delay, compensated=imp.compensated)
        assert c.details.source == "period map"
        found = search(obs, imp, c.rate, periods=60, starts=3, seed=2)
        assert found.kappa <= c.kappa
    # mean square: exact second moment at the jumps, from the basis (no sampling error)
    c = certify_robust(obs, loss=0.3)
    assert c.kind == "mean-square"
    assert c.rate <= ms_rate(obs, 0.3) * (1 + 1e-9)
    assert c.details.source == "period map"
    # the block certificate alone is never better than the choice
    block = certify_robust(obs, loss=0.3, period_map=False)
    assert c.rate >= block.rate * (1 - 1e-6)      # one rate (rounding apart) ...
    assert c.kappa <= block.kappa                  # ... then the smaller kappa
    assert c.gamma_c <= block.gamma_c * (1 + 1e-12)
    assert c.details.sources["kappa"] == "period map"



@pytest.mark.slow  # ~3 s on a loaded machine
def test_messages_name_agents_not_positions():
    """Issue 20 item 5: the agent named '3' sits at position 2."""
    obs = design(triple_integrator())
    with pytest.raises(CertificateError, match=r"agent '3', hop \d+ hears 2 senders"):
        certify_robust(obs, jitter=0.02, max_consecutive_losses=1)


@pytest.mark.slow  # two robust certificates
def test_gamma_motion_is_zero_without_delay(paper_design):
    """Issue 20 item 5: ``details.gamma_motion`` is 0 on jitter-only and loss-only certificates."""
    for kw in ({"jitter": 0.02}, {"loss": 0.2}):
        c = certify_robust(paper_design, **kw)
        assert c.details.gamma_motion == 0.0, kw
        assert c.as_dict()["details"]["gamma_motion"] == 0.0
    assert certify_robust(paper_design, delay=0.05).details.gamma_motion > 0


@pytest.mark.slow  # a bisection of robust certificates
def test_margin_is_what_certify_gives_on_the_triple_integrator():
    """Issue 20 item 3: ``certify`` at the jitter margin reaches the rate the margin promised."""
    from multihop.certificate import certified_rate
    from multihop.robust import margin

    obs = design(triple_integrator())
    m = margin(obs, "jitter", evidence=False)
    assert m.requested_rate is not None
    target = certified_rate(obs)
    assert certify_robust(obs, jitter=m.requested_rate).rate >= target * (1 - 1e-12)
    assert certify(obs, jitter=m.requested_rate).rate >= target * (1 - 1e-12)


@pytest.mark.slow  # two block certificates of 68 states (~6 s)
def test_large_errors_skip_the_period_map_unless_asked():
    """Above AUTO_LIMIT error states the default certificate is the block one, with a note."""
    from multihop.examples import deep_chain
    from multihop.robust.periodmap import AUTO_LIMIT

    obs = design(deep_chain(17, 2))          # n = 4, p = 17: 68 error states
    assert obs.scenario.n * obs.scenario.p > AUTO_LIMIT
    cert = certify_robust(obs, delay=0.01)
    assert cert.details.source == "blocks"
    assert any("period map was not tried" in n and "period_map=True" in n for n in cert.notes)
    assert not any("not tried" in n for n in certify_robust(obs, delay=0.01,
                                                              period_map=False).notes)
