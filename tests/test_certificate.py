"""Theorem 1: the certificate's bound along exact propagations of the error."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, given, settings

from helpers import design_or_none, paper_scenario, propagate
from multihop import certify, design, error_dynamics
from multihop.certificate import METHODS, certify_all, max_expm_norm
from multihop.direct import direct_constants
from multihop.tightness import worst_case
from strategies import scenarios


def paper_design(radius=None):
    sc = paper_scenario(local_abscissa=-5.0, consensus_radius=radius,
                        consensus="graded" if radius is None else "paper")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(sc)


def ball(rng, dim, radius):
    if dim == 0:
        return np.zeros(0)
    v = rng.standard_normal(dim)
    return v / np.linalg.norm(v) * radius * rng.uniform() ** (1 / dim)


def test_paper_certificate_values_and_rate():
    obs = paper_design(radius=math.exp(-0.1))
    with pytest.warns(UserWarning, match="below the requested"):
        cert = certify(obs, method="paper")
    assert cert.eta == pytest.approx(math.exp(-0.1), rel=1e-12)
    assert cert.eta_used > cert.eta
    assert cert.rate < 1.0
    assert cert.rate == pytest.approx(-math.log(cert.eta_used) / 0.1)
    # the paper's formulas, recomputed from the intermediate constants
    assert cert.kappa == pytest.approx(cert.c2 / cert.c1 * math.exp(cert.rate * 0.1))
    ed = error_dynamics(obs)
    assert cert.gamma_c == pytest.approx(
        cert.M * np.linalg.norm(ed.R, 2) * 0.1 / (cert.c1 * (1 - cert.eta_used)))
    assert cert.gamma_d == pytest.approx(
        cert.M * np.linalg.norm(ed.S, 2) / (cert.c1 * (1 - cert.eta_used)))
    lam = np.linalg.eigvalsh(cert.P)
    assert pytest.approx(lam[-1] * cert.theta2 / (math.sqrt(lam[0]) * cert.theta1)) == cert.M
    # Lyapunov inequality of Proposition 1 (iv)
    Phi = ed.monodromy()
    gap = cert.eta_used**2 * cert.P - Phi.T @ cert.P @ Phi
    assert np.linalg.eigvalsh((gap + gap.T) / 2)[0] > 0


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_default_radius_certifies_requested_rate(method):
    cert = certify(paper_design(), method=method)
    assert cert.rate == pytest.approx(1.0)
    assert cert.method == method
    assert len(cert.notes) == 1  # only the label of the method


def test_max_expm_norm_bounds_a_fine_grid():
    rng = np.random.default_rng(3)
    B = rng.standard_normal((5, 5))
    fine = max(np.linalg.norm(sla.expm(B * s), 2) for s in np.linspace(0, 0.7, 2001))
    bound = max_expm_norm(B, 0.7, grid=16)
    assert fine <= bound <= fine * 1.5


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("radius", [None, math.exp(-0.1)])
def test_paper_bound_holds_with_and_without_disturbances(radius, method):
    obs = paper_design(radius)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cert = certify(obs, method=method)
    ed = error_dynamics(obs)
    rng = np.random.default_rng(1)
    for _ in range(10):
        eps0 = rng.standard_normal(ed.size)
        ts, norms = propagate(ed, eps0, periods=40, substeps=10)
        assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0)) * (1 + 1e-9))
        dd, ww = 0.04, 0.02
        ts, norms = propagate(ed, eps0, 40, 10, lambda: ball(rng, ed.R.shape[1], 0.04),
                              lambda: ball(rng, ed.S.shape[1], 0.02))
        assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0), dd, ww))


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
@settings(max_examples=12)
@given(sc=scenarios(max_agents=4))
def test_random_bound_holds(sc, method):
    obs = design_or_none(sc)
    assume(obs is not None)  # not detectable: checked by test_decomposition
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            cert = certify(obs, method=method, grid=8)
        except ValueError as err:  # the paper's P may be numerically singular
            failure = str(err)
            cert = None
    if cert is None:
        assert method == "paper", failure
        assert "use method='direct'" in failure
        return
    assert cert.rate >= sc.design.rate * (1 - 1e-9)  # default radius keeps the rate
    ed = error_dynamics(obs)
    rng = np.random.default_rng(0)
    eps0 = rng.standard_normal(ed.size)
    ts, norms = propagate(ed, eps0, periods=15, substeps=5,
                          d_draw=lambda: ball(rng, ed.R.shape[1], 0.1),
                          w_draw=lambda: ball(rng, ed.S.shape[1], 0.1))
    assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0), 0.1, 0.1) * (1 + 1e-9))


@pytest.mark.slow
def test_ladder_order_on_paper_example():
    obs = paper_design()
    ladder = certify_all(obs)
    assert set(ladder) == set(METHODS)
    # adversarial initial errors and disturbances never beat any rung
    wc = worst_case(error_dynamics(obs), ladder["direct"].rate, grid=16)
    for cert in ladder.values():
        assert cert.kappa >= wc.kappa
        assert cert.gamma_c >= wc.gamma_c
        assert cert.gamma_d >= wc.gamma_d
    d, ly, pa = ladder["direct"], ladder["lyapunov"], ladder["paper"]
    assert d.kappa < ly.kappa < pa.kappa
    assert d.gamma_c < ly.gamma_c < pa.gamma_c
    assert d.gamma_d < ly.gamma_d < pa.gamma_d


@pytest.mark.slow
@pytest.mark.parametrize("radius", [None, math.exp(-0.1)])
def test_direct_is_within_2x_of_worst_case_on_paper_example(radius):
    """Issue 7: default certificate within 2x of the worst case found."""
    obs = paper_design(radius)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cert = certify(obs)
    assert cert.method == "direct"
    wc = worst_case(error_dynamics(obs), cert.rate)
    for part in ("kappa", "gamma_c", "gamma_d"):
        ratio = getattr(cert, part) / getattr(wc, part)
        assert 1.0 <= ratio <= 2.0, (part, ratio)


@pytest.mark.slow
def test_direct_constants_agree_with_brute_force():
    """kappa and gamma_D against a fine time grid over a long horizon."""
    obs = paper_design()
    ed = error_dynamics(obs)
    dc = direct_constants(ed, 1.0, grid=32)
    T = 0.1
    fine = np.linspace(0, T, 201)
    E = [sla.expm(ed.A_eps * x) for x in fine]
    M = ed.J_eps @ sla.expm(ed.A_eps * T)
    X = np.eye(ed.size)
    kappa_bf, acc = 0.0, np.zeros(len(fine))
    Es = np.stack(E)
    for k in range(300):
        kappa_bf = max(kappa_bf, float(np.max(
            np.linalg.norm(Es @ X, 2, axis=(-2, -1)) * np.exp(k * T + fine))))
        acc += np.linalg.norm(Es @ (X @ ed.S), 2, axis=(-2, -1))
        X = M @ X
    assert kappa_bf <= dc.kappa <= kappa_bf * 1.1
    assert acc.max() <= dc.gamma_d <= acc.max() * 1.1
