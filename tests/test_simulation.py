"""Exact engine: against solve_ivp, against Lemma 1, hybrid arcs, caching, sampling."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, given, settings

from helpers import X0, design_or_none, edge_list, held_samples, paper_at_radius, reference
from multihop import design, error_dynamics
from multihop.simulation import Discretisation, ObserverMatrices, simulate
from strategies import scenarios


def _compare(traj, ref, rel=1e-8):
    idx = traj.jump_index
    assert idx.size == len(ref)
    scale = max(1.0, max(np.abs(b[1]).max() for _, b, _ in ref), np.abs(ref[0][1][0]).max())
    for k, (t, before, after) in zip(idx, ref, strict=True):
        assert traj.t[k] == pytest.approx(t, abs=1e-12)
        for rec, (x, xh) in ((k, before), (k + 1, after)):
            assert np.abs(traj.x[rec] - x).max() <= rel * scale
            assert np.abs(traj.xhat[rec] - xh).max() <= rel * scale


def test_paper_noise_free_equals_solve_ivp(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=1.0).run(0)
    ref = reference(obs, X0, np.zeros((4, 4)), 1.0)
    _compare(traj, ref)


def test_paper_held_noise_equals_solve_ivp_with_split_hold_steps():
    # timer0 = 0.0335 puts every jump inside a hold step of h = 0.01: the step is split there
    sc = paper_at_radius(hold_step=0.01)
    obs = design(sc)
    d0, dm, w = held_samples(sc, 1.0, 0.01, 12, seed=3)
    traj = simulate(sc, obs, duration=1.0, timer0=0.0335, process=d0, measurement=dm,
                    communication=w).run(0)
    ref = reference(obs, X0, np.zeros((4, 4)), 1.0, timer0=0.0335, h=0.01, d0=d0, dm=dm, w=w)
    assert traj.jump_times[0] == pytest.approx(0.1 - 0.0335, abs=1e-15)
    _compare(traj, ref)
    # the realised sup-norms are those of the stacked vectors actually used
    steps = int(np.floor(1.0 / 0.01 - 1e-9)) + 1
    d = np.hstack([d0, dm])[:steps]
    assert traj.d_sup == pytest.approx(np.linalg.norm(d, axis=1).max(), rel=1e-14)
    rounds = traj.jump_times.size
    assert traj.w_sup == pytest.approx(np.linalg.norm(w[:rounds].reshape(rounds, -1),
                                                      axis=1).max(), rel=1e-14)


@settings(max_examples=8)
@given(scenarios(max_agents=4, max_modes=3))
def test_random_scenarios_equal_solve_ivp(sc):
    obs = design_or_none(sc)
    assume(obs is not None)  # not detectable: checked by test_decomposition
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal(sc.n)
    T = sc.network.period
    dur = 3 * T
    ref = reference(obs, x0, np.zeros((sc.p, sc.n)), dur)
    traj = simulate(sc, obs, duration=dur, x0=x0).run(0)
    _compare(traj, ref)
    h = T / 4
    d0, dm, w = held_samples(sc, dur, h, 4, seed=1)
    ref = reference(obs, x0, np.zeros((sc.p, sc.n)), dur, h=h, d0=d0, dm=dm, w=w)
    traj = simulate(sc, obs, duration=dur, x0=x0, hold_step=h, process=d0, measurement=dm,
                    communication=w).run(0)
    _compare(traj, ref)


def _eps_reference(ed, eps, s, d):
    """Exact flow of d eps/dt = A_eps eps + R d over s with d held."""
    ne = ed.size
    F = np.zeros((ne + 1, ne + 1))
    F[:ne, :ne] = ed.A_eps
    F[:ne, ne] = ed.R @ d
    return (sla.expm(F * s) @ np.append(eps, 1.0))[:ne]


def test_errors_at_jumps_follow_lemma_1():
    sc = paper_at_radius(hold_step=0.025)
    obs = design(sc)
    ed = error_dynamics(obs)
    d0, dm, w = held_samples(sc, 1.0, 0.025, 12, seed=7)
    traj = simulate(sc, obs, duration=1.0, process=d0, measurement=dm, communication=w,
                    xhat0=np.ones((4, 4))).run(0)
    idx = traj.jump_index
    err = traj.error
    eps = ed.to_eps(err[0])
    t = 0.0
    for k, i in enumerate(idx):
        # flow hold step by hold step up to the jump
        while t < traj.t[i] - 1e-12:
            g = int(np.floor(t / 0.025 + 1e-9))
            step = min((g + 1) * 0.025, traj.t[i]) - t
            eps = _eps_reference(ed, eps, step, np.concatenate([d0[g], dm[g]]))
            t += step
        np.testing.assert_allclose(ed.to_eps(err[i]), eps, atol=1e-12, rtol=0)
        eps = ed.J_eps @ eps + ed.S @ w[k].reshape(-1)
        np.testing.assert_allclose(ed.to_eps(err[i + 1]), eps, atol=1e-12, rtol=0)


def test_hybrid_arc_convention(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=1.0, timer0=0.04).run(0)
    assert traj.t[0] == 0.0
    assert traj.j[0] == 0
    assert np.all(np.diff(traj.t) >= 0)
    assert np.all(np.diff(traj.j) >= 0)
    np.testing.assert_allclose(traj.jump_times, 0.06 + 0.1 * np.arange(10), atol=1e-14)
    idx = traj.jump_index
    assert idx.size == 10
    assert np.array_equal(traj.t[idx], traj.t[idx + 1])
    assert np.array_equal(traj.j[idx + 1], traj.j[idx] + 1)
    assert np.array_equal(traj.x[idx], traj.x[idx + 1])        # the plant does not jump
    assert traj.t[-1] == 1.0
    # default: no jump at t = 0, first one at T
    nominal = simulate(sc, obs, duration=0.35).run(0)
    assert nominal.jump_times.tolist() == pytest.approx([0.1, 0.2, 0.3])
    assert traj.error.shape == traj.xhat.shape
    assert traj.error_norm.shape == (*traj.t.shape, 4)
    assert traj.stacked_error_norm.shape == traj.t.shape


@pytest.mark.parametrize("deterministic", [True, False])
def test_sampling_never_changes_the_values(paper_radius_design, deterministic):
    """Bitwise with the step-by-step kernels; to rounding when hold steps are composed."""
    obs = paper_radius_design
    sc = obs.scenario
    kw = dict(duration=2.0, process=0.01, measurement=0.01, communication=0.01,
              deterministic=deterministic)
    full = simulate(sc, obs, **kw).run(0)
    jumps = simulate(sc, obs, record="jumps", **kw).run(0)
    odd = simulate(sc, obs, sample_times=np.random.default_rng(0).uniform(0, 2, 37), **kw).run(0)
    a, b, c = full.jump_index, jumps.jump_index, odd.jump_index
    same = np.array_equal if deterministic else \
        (lambda u, v: np.allclose(u, v, rtol=0, atol=1e-12))
    assert same(full.xhat[a], jumps.xhat[b])
    assert same(full.xhat[a + 1], odd.xhat[c + 1])
    assert same(full.x[a], odd.x[c])
    # a sample strictly between events equals the exact propagation from the last event
    mats = ObserverMatrices.from_design(obs)
    disc = Discretisation(mats, held=False)
    ref = reference(obs, X0, np.zeros((4, 4)), 0.1)
    _x, xh = disc.flow(np.array([X0]), np.zeros((1, 4, 4)), 0.0375)
    s = simulate(sc, obs, duration=0.1, sample_times=[0.0375], record="samples").run(0)
    np.testing.assert_array_equal(s.xhat[0], xh[0])
    assert ref  # one jump at 0.1
    assert s.t.tolist() == [0.0375]


def test_one_exponential_per_distinct_step():
    sc = paper_at_radius()                        # a fresh design: nothing cached yet
    obs = design(sc)
    assert simulate(sc, obs, duration=10.0, record="jumps").run(0).discretisations == 1
    noisy = simulate(sc, obs, duration=10.0, record="jumps", process=0.01).run(0)
    assert noisy.discretisations <= 100     # at most one per hold-step offset in a period
    # per-agent generators: (p, 2n, 2n) noise free, (p, 3n + m, 3n + m) with held noise
    mats = ObserverMatrices.from_design(obs)
    assert Discretisation(mats, held=False)._F.shape == (4, 8, 8)
    assert Discretisation(mats, held=True)._F.shape == (4, 13, 13)


def test_jump_map_matches_the_paper_formula(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    mats = ObserverMatrices.from_design(obs)
    rng = np.random.default_rng(2)
    xh = rng.standard_normal((2, 4, 4))
    w = rng.standard_normal((2, 4, 4))
    edges = np.arange(4)
    msgs = xh[:, mats.senders] + w
    out = mats.jump(xh, edges, msgs)
    dec = obs.decomposition
    for r in range(2):
        for e, (i, j) in enumerate(edge_list(sc)):
            expect = xh[r, i].copy()
            for g in obs.N[i]:
                if g.sender == j:
                    expect += dec.agents[i].W[g.hop] @ g.gain @ dec.agents[j].W[g.hop - 1].T \
                        @ (xh[r, j] + w[r, e] - xh[r, i])
            np.testing.assert_allclose(out[r, i], expect, atol=1e-13)
    lost = mats.jump(xh, edges, msgs, np.zeros((2, 4), bool))
    np.testing.assert_array_equal(lost, xh)


def test_zero_error_is_invariant_noise_free(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = simulate(sc, obs, duration=1.0, xhat0=np.tile(X0, (4, 1))).run(0)
    assert traj.stacked_error_norm.max() < 1e-13
