"""Baselines of the comparison: each against its defining property (multihop.baselines)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from helpers import shared_sensor
from multihop import design, examples
from multihop.baselines import Traffic, build_problem, dt_multihop, hybrid, kalman, kcf, kim_shim
from multihop.baselines._common import entry_variance, with_period
from multihop.baselines.kalman_sampled import sampled_kalman, van_loan
from multihop.examples import PAPER_A
from multihop.simulation import BallNoise, BoxNoise, GaussianNoise, Overrides, simulate

X0 = [1.0, 0.5, -1.0, 0.5]
NOISE = {"process": 0.0179, "measurement": 0.0179, "communication": 0.01, "kind": "gaussian"}


def _problem(sc, runs=2, **over):
    kw = {"duration": 2.0, "x0": X0, "hold_step": sc.network.period / 100, **NOISE, **over}
    return build_problem(sc, runs, Overrides(**kw))


def _at(period, **spec):
    return with_period(examples.paper(**spec), period)


# -- shared problem ---------------------------------------------------------------------------
def test_entry_variance_matches_sampled_noise():
    rng = np.random.default_rng(3)
    for model in (BallNoise(0.7), BoxNoise(0.7), GaussianNoise(0.7)):
        v = model.draw(rng, 40000, [3], 3)[:, 0]
        var = entry_variance(model, 3)
        assert np.var(v, axis=0) == pytest.approx([var] * 3, rel=0.05)


def test_noise_is_the_simulators():
    """Feeding the problem's draws to simulate as arrays reproduces simulate's own draws."""
    sc = examples.paper()
    pb = _problem(sc, runs=3)
    obs = design(sc)
    kw = {"duration": 2.0, "x0": X0, "hold_step": 0.001, "record": "jumps"}
    own = simulate(sc, obs, runs=3, **kw, **NOISE)
    real = pb.noisy
    meas = np.concatenate([real.dm[:, :-1, i, : a.m] for i, a in enumerate(sc.agents)], axis=-1)
    fed = simulate(sc, obs, runs=3, process=real.d0[:, :-1], measurement=meas,
                   communication=real.w, **kw)
    np.testing.assert_array_equal(own.xhat, fed.xhat)
    np.testing.assert_allclose(own.x[:, -1], real.x[:, -1], rtol=0, atol=1e-12)


def test_unsupported_settings_are_named():
    sc = examples.paper()
    assert _problem(sc, jitter=0.01).schedule is not None   # supported: the event schedule
    assert _problem(sc).schedule is None
    with pytest.raises(ValueError, match="random disturbances"):
        _problem(sc, process=lambda t: np.zeros(4))
    with pytest.raises(ValueError, match=r"`runs`"):
        build_problem(sc, 0, Overrides(duration=1.0, x0=X0))


def test_traffic_counts_header_and_payload():
    t = Traffic.periodic([4, 4, 0], 0.1)        # the empty message is not sent
    assert t.messages_per_second == pytest.approx(20.0)
    assert t.bits_per_second == pytest.approx(20 * (4 * 64 + 28 * 8))


# -- hybrid -----------------------------------------------------------------------------------
def test_hybrid_sends_projections_only():
    sc = examples.paper()
    pb = _problem(sc)
    obs = design(sc)
    floats = hybrid.edge_floats(pb, obs)
    assert len(floats) == len(sc.network.edges)
    assert all(0 < f <= sc.n for f in floats)
    # agent i uses W_{j,r-1}^T xhat_j: dim O_{j,0} = 2 on the paper's ring
    assert floats == [2, 2, 2, 2]


# -- kalman -----------------------------------------------------------------------------------
def test_kalman_covariance_equals_control_lqe():
    pb = _problem(examples.paper())
    kb = kalman.kalman_bucy(pb)
    L, P, _ = control.lqe(np.asarray(PAPER_A, float), np.eye(4), kb.C, kb.Q, kb.R)
    np.testing.assert_allclose(kb.P, P, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(kb.K, L, rtol=1e-7, atol=1e-12)
    assert kb.abscissa < 0


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_kalman_error_covariance_matches_riccati():
    """Monte Carlo steady error variance of the exact simulation against trace P."""
    pb = _problem(examples.paper(), runs=16, duration=4.0)
    run = kalman.run(pb)
    late = pb.times >= 2.0
    mse = np.mean(np.sum(run.error[:, late, 0] ** 2, axis=-1))
    assert mse == pytest.approx(np.trace(kalman.kalman_bucy(pb).P), rel=0.5)


def test_van_loan_matches_quadrature():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    Q = np.diag([0.0, 1.0])
    Ad, Qd = van_loan(A, Q, 0.7)
    s = np.linspace(0.0, 0.7, 2001)
    from scipy.linalg import expm
    vals = np.array([expm(A * si) @ Q @ expm(A * si).T for si in s])
    np.testing.assert_allclose(Qd, np.trapezoid(vals, s, axis=0), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(Ad, expm(A * 0.7), rtol=1e-12)


def test_sampled_kalman_is_stable_and_sends_samples():
    pb = _problem(examples.paper())
    f = sampled_kalman(pb)
    assert f.radius < 1
    run = kalman_sampled_run(pb)
    assert run.traffic.messages_per_second == pytest.approx(4 / 0.1)
    assert run.traffic.floats_per_message == 1.0


def kalman_sampled_run(pb):
    from multihop.baselines import kalman_sampled

    return kalman_sampled.run(pb)


# -- dt-multihop ------------------------------------------------------------------------------
@pytest.mark.parametrize("period", [0.1, 0.5, 1.0, 2.0])
def test_dt_multihop_radius_is_exp_minus_alpha_T(period):
    sc = _at(period, consensus="paper")
    pb = _problem(sc, duration=3 * period)
    dt = dt_multihop.design_dt(pb)
    assert dt.feasible
    assert dt.radius == pytest.approx(math.exp(-period), rel=1e-4)


def test_dt_multihop_pathological_period_is_detected():
    """Paper plant at T = pi: every sampled pair (C_i, e^{AT}) loses a direction, the ring
    restores it (deeper hops), and the observer still meets e^{-alpha T}."""
    sc = _at(math.pi, consensus="paper")
    pb = _problem(sc, duration=4 * math.pi)
    dt = dt_multihop.design_dt(pb)
    assert dt.pathological == ("1", "2", "3", "4")
    assert dt.hops == (3, 3, 3, 3)
    assert dt.radius == pytest.approx(math.exp(-math.pi), rel=1e-3)


def test_dt_multihop_infeasible_when_sampling_hides_modes():
    pb = _problem(shared_sensor(math.pi), runs=1, duration=20 * math.pi)
    run = dt_multihop.run(pb)
    assert not run.stable
    assert run.error is None
    assert "Pathological sampling" in run.reason
    assert "'1'" in run.reason
    assert run.traffic.bits_per_second is None
    # away from the pathological period the same network is fine
    ok = dt_multihop.design_dt(_problem(shared_sensor(1.0), runs=1, duration=10.0))
    assert ok.feasible


def test_hybrid_keeps_its_rate_at_the_pathological_period():
    from multihop.experiments import fit_decay

    sc = shared_sensor(math.pi)
    tr = simulate(sc, duration=20 * math.pi, x0=X0, hold_step=math.pi / 100).run(0)
    fit = fit_decay(tr.t, tr.stacked_error_norm, floor=1e-10 * tr.stacked_error_norm.max())
    assert fit.rate >= sc.design.rate


def test_dt_multihop_simulation_contracts_at_the_radius():
    sc = _at(0.5, consensus="paper")
    pb = _problem(sc, runs=1, duration=10.0)
    run = dt_multihop.run(pb)
    e = np.linalg.norm(run.nominal_error[0], axis=(-2, -1))
    t = pb.times
    k1, k2 = np.searchsorted(t, 5.0), np.searchsorted(t, 10.0) - 1
    rate = -math.log(e[k2] / e[k1]) / (t[k2] - t[k1])
    # radius e^{-alpha T} on defective (Jordan) hop chains: t^k e^{-t}, a little slower
    assert 0.7 < rate < 1.0


# -- kcf --------------------------------------------------------------------------------------
def test_kcf_gain_rule_minimises_the_radius():
    pb = _problem(examples.paper())
    g = kcf.kcf_gains(pb)
    radii = [np.max(np.abs(np.linalg.eigvals(kcf.error_matrix(pb, g.K[-1], g.M[-1], e))))
             for e in kcf.EPS_GRID]
    assert g.radius == pytest.approx(min(radii))
    assert g.radius < 1
    assert g.eps in kcf.EPS_GRID


# -- kim-shim ---------------------------------------------------------------------------------
def test_kim_shim_coupling_is_rate_matched():
    sc = examples.paper()
    pb = _problem(sc)
    obs = design(sc)
    ks = kim_shim.design_kim_shim(pb, obs)
    assert ks.abscissa <= -sc.design.rate
    smaller = [g for g in kim_shim.GAMMA_GRID if g < ks.gamma]
    mats = kim_shim.ObserverMatrices.from_design(obs)
    for g in smaller[-3:]:   # the next smaller gains do not reach the rate
        base = np.zeros((16, 16))
        for i in range(4):
            base[4 * i:4 * i + 4, 4 * i:4 * i + 4] = mats.A - mats.K[i]
        Lk = np.kron(kim_shim._laplacian(pb), np.eye(4))
        assert np.max(np.linalg.eigvals(base - g * Lk).real) > -sc.design.rate


def test_kim_shim_predictive_loses_stability_above_its_maximum_period():
    sc = _at(0.3)
    pb = _problem(sc, runs=1, duration=3.0)
    obs = design(sc)
    run = kim_shim.run(pb, obs, "model")
    assert run.name == "kim-shim-predictive"
    assert not run.stable
    assert "maximum period" in run.reason
    assert run.diagnostics["max_period"] < 0.3
    T = run.diagnostics["max_period"]
    mats = kim_shim.ObserverMatrices.from_design(obs)
    gamma = run.diagnostics["gamma"]
    assert kim_shim.monodromy_radius(pb, mats, gamma, 0.99 * T, "model") < 1
    assert kim_shim.monodromy_radius(pb, mats, gamma, 1.01 * T, "model") > 1


def test_kim_shim_zero_order_hold_has_an_error_floor():
    """Sample-and-hold emulation is bounded but not consistent: no noise, no decay, not stable.

    ``stable`` comes from its own error dynamics with the forcing of the moving
    plant (``forcing_gain``), not from the radius with ``x = 0`` alone.
    """
    sc = examples.paper()
    pb = _problem(sc, runs=1, duration=6.0)
    run = kim_shim.run(pb, design(sc), "zoh")
    assert run.diagnostics["radius"] < 1
    assert not run.stable
    assert "does not converge" in run.reason
    assert run.diagnostics["forcing_gain"] > 0.1
    e = np.linalg.norm(run.nominal_error[0], axis=(-2, -1))
    assert e[-1] > 0.1 * e[0]
    mats = kim_shim.ObserverMatrices.from_design(design(sc))
    gamma = run.diagnostics["gamma"]
    # the model-based hold is consistent: no forcing where its emulation is stable
    assert kim_shim.forcing_gain(pb, mats, gamma, 0.01, "model") < kim_shim.FORCING_TOL
