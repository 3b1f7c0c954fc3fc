"""Theorem 1: every rung's bound along exact propagations; the audit's reproducers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, given, settings

from helpers import design_or_none, propagate
from multihop import certify, design, error_dynamics, examples
from multihop.certificate import (
    METHODS,
    CertificateError,
    certified_rate,
    certify_all,
    combine,
    worst_case,
)
from multihop.certificate.direct import direct_constants
from multihop.examples import oscillators, relay_path
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from strategies import scenarios

FAST = ("direct", "cascade", "lyapunov")


def paper_design_at(radius=None, rate=1.0):
    """Sec. V at ``rate``: graded targets, or the paper's own at consensus radius ``radius``."""
    sc = examples.paper(local_abscissa=-5.0 * rate, consensus_radius=radius, rate=rate,
                        consensus="graded" if radius is None else "paper")
    return design(sc)


def ball(rng, dim, radius):
    if dim == 0:
        return np.zeros(0)
    v = rng.standard_normal(dim)
    return v / np.linalg.norm(v) * radius * rng.uniform() ** (1 / dim)


def scaled_kappa_lower_bound(ed, rate, periods):
    """max_k e^{rate k T} |M^k| from scaled exact powers (a rigorous lower bound of kappa)."""
    T = ed.design.period
    M = ed.J_eps @ ed.flow_matrix(T)
    X = np.eye(ed.size)
    best = 1.0
    for _ in range(periods):
        X = (M @ X) * math.exp(rate * T)
        best = max(best, float(np.linalg.norm(X, 2)))
    return best


def test_paper_rung_values_and_rate():
    obs = paper_design_at(radius=math.exp(-0.1))
    cert = certify(obs, method="paper")
    det = cert.details
    assert cert.eta == pytest.approx(math.exp(-0.1), rel=1e-12)
    assert cert.eta_used > cert.eta
    assert cert.rate == pytest.approx(-math.log(cert.eta_used) / 0.1)
    assert any("below the requested" in note for note in cert.notes)
    # the rung runs a hair faster than the certified rate (certificate/perturbation.py)
    assert cert.kappa == pytest.approx(det.c2 / det.c1 * math.exp(cert.rate * 0.1), rel=1e-3)
    ed = error_dynamics(obs)
    assert cert.gamma_d == pytest.approx(
        det.M * np.linalg.norm(ed.S, 2) / (det.c1 * (1 - cert.eta_used)), rel=1e-6)
    Phi = ed.monodromy()
    gap = cert.eta_used**2 * det.P - Phi.T @ det.P @ Phi
    assert np.linalg.eigvalsh((gap + gap.T) / 2)[0] > 0


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_default_radius_certifies_requested_rate(method):
    cert = certify(paper_design_at(), method=method)
    assert cert.rate == pytest.approx(1.0)
    assert cert.method == method
    assert cert.kind == "worst-case"
    assert cert.covers == {}


def test_auto_picks_direct_on_small_and_says_why():
    cert = certify(paper_design_at())
    assert cert.method == "direct"
    assert any(note.startswith("auto: direct") for note in cert.notes)


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_auto_falls_back_to_cascade_when_budget_is_tiny():
    cert = certify(paper_design_at(), budget=1e-6)
    assert cert.method == "cascade"
    assert any("budget" in note for note in cert.notes)


@pytest.mark.slow
@pytest.mark.parametrize("method", [*FAST, "paper"])
@pytest.mark.parametrize("radius", [None, math.exp(-0.1)])
def test_paper_bound_holds_with_and_without_disturbances(radius, method):
    obs = paper_design_at(radius)
    cert = certify(obs, method=method)
    ed = error_dynamics(obs)
    rng = np.random.default_rng(1)
    for _ in range(6):
        eps0 = rng.standard_normal(ed.size)
        ts, norms = propagate(ed, eps0, periods=40, substeps=10)
        assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0)) * (1 + 1e-9))
        ts, norms = propagate(ed, eps0, 40, 10, lambda: ball(rng, ed.R.shape[1], 0.04),
                              lambda: ball(rng, ed.S.shape[1], 0.02))
        assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0), 0.04, 0.02))


@pytest.mark.slow
@pytest.mark.parametrize("method", FAST)
@settings(max_examples=10, deadline=None, derandomize=True)
@given(sc=scenarios(max_agents=4))
def test_random_bound_holds_and_beats_no_worst_case(sc, method):
    obs = design_or_none(sc)
    assume(obs is not None)
    if method == "lyapunov":  # only the LMI rung may refuse (its P is checked, not assumed)
        try:
            cert = certify(obs, method=method, grid=8)
        except CertificateError:
            assume(False)   # the LMI rung refused this case: not applicable
            raise
    else:
        cert = certify(obs, method=method, grid=8)
    assert cert.rate == pytest.approx(sc.design.rate)  # default radius keeps the rate
    ed = error_dynamics(obs)
    wc = worst_case(ed, cert.rate, grid=16)
    for part in ("kappa", "gamma_c", "gamma_d"):
        assert getattr(cert, part) >= getattr(wc, part) * (1 - 1e-9), part
    rng = np.random.default_rng(0)
    eps0 = rng.standard_normal(ed.size)
    ts, norms = propagate(ed, eps0, periods=15, substeps=5,
                          d_draw=lambda: ball(rng, ed.R.shape[1], 0.1),
                          w_draw=lambda: ball(rng, ed.S.shape[1], 0.1))
    assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0), 0.1, 0.1) * (1 + 1e-9))


@pytest.mark.slow
def test_ladder_on_paper_example_and_best_per_constant():
    obs = paper_design_at()
    ladder, skipped = certify_all(obs)
    assert set(ladder) == set(METHODS)
    assert skipped == {}
    wc = worst_case(error_dynamics(obs), ladder["direct"].rate, grid=16)
    for cert in ladder.values():
        for part in ("kappa", "gamma_c", "gamma_d"):
            assert getattr(cert, part) >= getattr(wc, part)
    best = combine(ladder)
    for part in ("kappa", "gamma_c", "gamma_d"):
        assert getattr(best, part) == min(getattr(c, part) for m, c in ladder.items()
                                          if m != "paper")
    d, ly, pa = ladder["direct"], ladder["lyapunov"], ladder["paper"]
    assert d.kappa < ly.kappa < pa.kappa


def test_all_skips_rungs_over_budget_by_name():
    ladder, skipped = certify_all(paper_design_at(), budget=1e-6)
    assert ladder == {}
    assert set(skipped) == set(METHODS)
    assert all("budget" in why for why in skipped.values())


@pytest.mark.slow
@pytest.mark.parametrize("radius", [None, math.exp(-0.1)])
def test_direct_tightness_on_paper_example(radius):
    obs = paper_design_at(radius)
    cert = certify(obs, method="direct")
    wc = worst_case(error_dynamics(obs), cert.rate)
    limits = {"kappa": 1.1, "gamma_c": 1.5, "gamma_d": 1.1}
    for part, lim in limits.items():
        ratio = getattr(cert, part) / getattr(wc, part)
        assert 1.0 <= ratio <= lim, (part, ratio)


@pytest.mark.slow
def test_direct_constants_agree_with_brute_force():
    """kappa and gamma_D against a fine time grid over a long horizon."""
    obs = paper_design_at()
    ed = error_dynamics(obs)
    kappa, _, gamma_d, _ = direct_constants(ed, 1.0, grid=32)
    T = 0.1
    fine = np.linspace(0, T, 201)
    Es = np.stack([sla.expm(ed.A_eps * x) for x in fine])
    M = ed.J_eps @ sla.expm(ed.A_eps * T)
    X = np.eye(ed.size)
    kappa_bf, acc = 0.0, np.zeros(len(fine))
    for k in range(300):
        kappa_bf = max(kappa_bf, float(np.max(
            np.linalg.norm(Es @ X, 2, axis=(-2, -1)) * np.exp(k * T + fine))))
        acc += np.linalg.norm(Es @ (X @ ed.S), 2, axis=(-2, -1))
        X = M @ X
    assert kappa_bf <= kappa <= kappa_bf * 1.1
    assert acc.max() <= gamma_d <= acc.max() * 1.1


# -- the audit's reproducers (issue 10) -------------------------------------------------

@pytest.mark.slow
def test_no_underflow_on_deep_relay_path_with_long_period():
    """Gram underflow below 1e-154 once stopped the kappa search early (kappa 1.18e17 < 1.65e17)."""
    obs = design(relay_path(consensus="paper"))
    ed = error_dynamics(obs)
    cert = certify(obs, method="direct")
    lower = scaled_kappa_lower_bound(ed, cert.rate, periods=1500)
    assert lower > 1e12  # reached after |M^k| itself is far below 1e-154
    assert cert.kappa >= lower


@pytest.mark.slow
def test_small_slack_kappa_is_not_below_the_true_sup():
    obs = paper_design_at(radius=math.exp(-0.1))
    with pytest.raises(CertificateError, match="too close"):
        certify(obs, method="direct", slack=1e-4)  # |N^k| stays above 1 for ~1e5 periods
    cert = certify(obs, slack=1e-4)  # auto falls back to the cascade, whose tail is closed
    assert cert.method == "cascade"
    # the cost estimate sees the ~1e5 periods (skipped), or the exact search gives up
    assert any("direct failed" in note or "direct would take" in note for note in cert.notes)
    lower = scaled_kappa_lower_bound(error_dynamics(obs), cert.rate, periods=6000)
    assert cert.kappa >= lower > 1500


@pytest.mark.slow
def test_small_alpha_T_is_certified_at_the_requested_rate():
    obs = paper_design_at(rate=0.02)
    for method in ("direct", "cascade"):
        cert = certify(obs, method=method)
        assert cert.rate == pytest.approx(0.02)
        assert math.isfinite(cert.kappa)


@pytest.mark.slow  # a 5-state design and the full ladder (~1.1 s)
def test_slow_unobserved_mode_keeps_the_requested_rate():
    """A mode at -alpha - 1e-6 that nobody sees: no slack is needed, rate = alpha."""
    A = sla.block_diag(np.array(examples.paper().plant.A), [[-1.0 - 1e-6]])
    C = np.hstack([np.eye(4), np.zeros((4, 1))])
    agents = tuple(Agent(str(i + 1), C[i:i + 1]) for i in range(4))
    sc = Scenario(Plant(A), agents, Network(examples.paper().network.edges, 0.1),
                  DesignSpec(1.0))
    obs = design(sc)
    assert certified_rate(obs) == pytest.approx(1.0)
    cert = certify(obs)
    assert cert.rate == pytest.approx(1.0)
    assert cert.kappa < 100


@pytest.mark.slow
def test_large_local_gains_give_sane_constants():
    """e^{mu h} with the log-norm of A_eps once gave kappa 1e9 against 162 found.

    The grid is refined until sup_{δ<=h} |E_δ| <= 1.1 (within a cost cap), so
    kappa and gamma_D are tight again; gamma_C (log-norm 5e3 against a spectral
    abscissa of -5) once had a Taylor remainder scaling with |A_eps^2 R| (3.8e8
    against 380): exact cell Gramians remove it.
    """
    obs = design(oscillators([1.0, 2.0, 3.0, 4.0]))
    ed = error_dynamics(obs)
    cert = certify(obs)
    wc = worst_case(ed, cert.rate)
    for part, limit in (("kappa", 10.0), ("gamma_d", 10.0), ("gamma_c", 10.0)):
        ratio = getattr(cert, part) / getattr(wc, part)
        assert 1.0 <= ratio <= limit, (part, ratio)
    assert math.isfinite(cert.gamma_c)


@pytest.mark.slow
@pytest.mark.xdist_group("five_oscillators")  # one worker computes the shared direct rung
def test_five_oscillators_do_not_overflow(five_oscillators_design, five_oscillators_direct):
    obs = five_oscillators_design
    for method in FAST:
        try:
            cert = five_oscillators_direct if method == "direct" else certify(obs, method=method)
        except CertificateError:
            continue  # a clean refusal is acceptable, an OverflowError is not
        assert all(math.isfinite(getattr(cert, p)) for p in ("kappa", "gamma_c", "gamma_d"))


def test_lyapunov_rung_verifies_its_inequality():
    obs = paper_design_at()
    cert = certify(obs, method="lyapunov")
    det = cert.details
    assert det.eta_verified <= cert.eta_used
    Phi = error_dynamics(obs).monodromy()
    gap = cert.eta_used**2 * det.P - Phi.T @ det.P @ Phi
    assert np.linalg.eigvalsh((gap + gap.T) / 2)[0] >= 0


def test_unstable_design_is_a_certificate_error():
    obs = paper_design_at()
    ed = error_dynamics(obs)
    from dataclasses import replace
    bad = replace(ed, eta=1.2)
    with pytest.raises(CertificateError, match="not stable"):
        certify(obs, dynamics=bad)


def test_unknown_method_and_bad_budget():
    with pytest.raises(CertificateError, match="unknown certificate method"):
        certify(paper_design_at(), method="nope")
    with pytest.raises(CertificateError, match="budget"):
        certify(paper_design_at(), budget=0)


@settings(max_examples=15, deadline=None, derandomize=True)
@given(sc=scenarios(max_agents=5))
def test_radius_from_design_equals_the_monodromy_radius(sc):
    from multihop.certificate.rate import design_radius

    obs = design_or_none(sc)
    assume(obs is not None)
    assert design_radius(obs) == pytest.approx(error_dynamics(obs).eta, rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_worst_case_on_a_large_network_uses_the_sparse_search():
    """Beyond the dense search limit the worst case comes from the matrix-free search."""
    from multihop.certificate.tightness import DENSE_SEARCH_LIMIT

    sc = Scenario(Plant(np.array([[0.0, 1.0], [-1.0, 0.0]])),
                  tuple(Agent(str(k), np.array([[1.0, 0.0]]) if k == 0 else np.zeros((0, 2)))
                        for k in range(120)),
                  Network(tuple((str(k), str(k + 1)) for k in range(119)), 0.1),
                  DesignSpec(1.0))
    obs = design(sc)
    ed = error_dynamics(obs)
    assert ed.size > DENSE_SEARCH_LIMIT
    wc = worst_case(ed, 1.0)
    cert = certify(obs, method="cascade", dynamics=ed)
    for part in ("kappa", "gamma_c", "gamma_d"):
        assert getattr(cert, part) >= getattr(wc, part)
