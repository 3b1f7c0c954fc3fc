"""The exact stationary covariance against Monte Carlo of the simulator and closed forms."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from multihop import design, examples
from multihop.exceptions import InvalidInputError
from multihop.gains import assemble_design
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.simulation import simulate
from multihop.stationary_covariance import (
    NoiseCovariance,
    StationaryLimitError,
    entry_variance,
    stationary,
    stationary_monte_carlo,
)


def _paper_noise(d, **kw):
    args = dict(process=0.0179, measurement=0.0179, communication=0.01, kind="gaussian")
    args.update(kw)
    return NoiseCovariance.from_scenario(d.scenario, **args)


def test_prediction_matches_a_monte_carlo_of_the_simulator() -> None:
    """The simulator's own runs (truncated Gaussian, held on h): within 4 standard errors."""
    d = design(examples.paper())
    h, T = 0.01, d.period
    nz = _paper_noise(d, hold_step=h)
    st = stationary(d, nz)
    burn, dur = 4.0, 9.0
    # records on hold boundaries strictly between exchanges (no before/after ambiguity)
    q = np.arange(1, round(T / h))
    times = np.concatenate([k * T + q * h for k in range(round(burn / T), round(dur / T))])
    x0 = np.array([1.0, 0.5, -1.0, 0.5])
    runs = 120
    tr = simulate(d.scenario, d, runs=runs, sample_times=times, record="samples",
                  duration=dur, hold_step=h, x0=x0, xhat0=np.tile(x0, (4, 1)), seed=3,
                  process=0.0179, measurement=0.0179, communication=0.01, kind="gaussian")
    sq = (tr.error ** 2).sum(-1)                     # (runs, K, p)
    per_run = sq.mean(axis=(1, 2))
    mc, se = per_run.mean(), per_run.std(ddof=1) / math.sqrt(runs)
    phase_ms = st.mean_square[np.isin(np.round(st.phases / h, 9), q)].mean(axis=1)
    predicted = phase_ms.mean()
    assert abs(mc - predicted) < 4 * se + 1e-3 * predicted, (mc, predicted, se)
    assert se / mc < 0.02        # the check is sharp: 2 % per standard error
    assert abs(math.sqrt(mc / predicted) - 1) < 0.05     # the RMS within 5 %


def test_own_monte_carlo_interval_covers_the_exact_value() -> None:
    d = design(examples.paper())
    nz = NoiseCovariance.held(d.scenario, 0.01, 1e-4, [1e-4, 4e-4, 1e-4, 0.0], 1e-5)
    st = stationary(d, nz)
    mc = stationary_monte_carlo(d, nz, runs=60, periods=40, seed=1)
    lo, hi = mc.interval
    half = (hi - lo) / 2
    assert lo - half < st.rms < hi + half
    assert abs(mc.rms / st.rms - 1) < 0.05


def _scalar(a: float, l: float, T: float = 0.1) -> tuple:
    sc = Scenario(Plant([[a]]), (Agent("s", [[1.0]]),), Network((), T), DesignSpec(0.5))
    d0 = design(sc)
    return assemble_design(sc, d0.decomposition, (np.array([[l]]),), ((),)), sc


@pytest.mark.parametrize("a", [0.0, -0.3, 0.7])
def test_scalar_closed_form_held(a: float) -> None:
    l, h, s0, s1 = 2.5, 0.02, 3e-3, 2e-3
    d, sc = _scalar(a, l)
    st = stationary(d, NoiseCovariance.held(sc, h, s0, s1))
    f = a - l
    phi, gam, S = math.exp(f * h), (math.exp(f * h) - 1) / f, s0 + l * l * s1
    P = gam * gam * S / (1 - phi * phi)                      # at the hold boundaries
    i1 = (math.exp(2 * f * h) - 1) / (2 * f)                 # int phi(t)^2
    i2 = (i1 - 2 * (math.exp(f * h) - 1) / f + h) / f ** 2   # int gamma(t)^2
    avg = (P * i1 + S * i2) / h
    assert st.rms == pytest.approx(math.sqrt(avg), rel=1e-9)
    assert st.mean_square[0, 0] == pytest.approx(P, rel=1e-9)


def test_scalar_closed_form_white() -> None:
    a, l, q, r = 0.4, 3.0, 2e-3, 1e-3
    d, sc = _scalar(a, l)
    st = stationary(d, NoiseCovariance.white(sc, q, r))
    var = (q + l * l * r) / (2 * (l - a))
    assert st.rms == pytest.approx(math.sqrt(var), rel=1e-9)
    assert st.peak == pytest.approx(math.sqrt(var), rel=1e-9)


def test_white_is_the_limit_of_held_noise() -> None:
    """Held noise of variance S/h on steps h tends to white noise of intensity S."""
    d = design(examples.paper())
    q, r, w = 1e-4, 2e-4, 1e-5
    white = stationary(d, NoiseCovariance.white(d.scenario, q, r, w)).rms
    h = 0.1 / 400
    held = stationary(d, NoiseCovariance.held(d.scenario, h, q / h, r / h, w)).rms
    assert held == pytest.approx(white, rel=5e-3)


def test_invariant_under_renaming_and_reordering_the_agents() -> None:
    sc = examples.paper()
    perm = [2, 0, 3, 1]
    names = {a.name: n for a, n in zip(sc.agents, "wxyz", strict=True)}
    agents = tuple(Agent(names[sc.agents[k].name], sc.agents[k].C) for k in perm)
    edges = tuple((names[s], names[r]) for s, r in reversed(sc.network.edges))
    sc2 = dataclasses.replace(sc, agents=agents, network=Network(edges, sc.network.period))
    kw = dict(process=0.0179, measurement=0.0179, communication=0.01, kind="gaussian")
    a = stationary(design(sc), NoiseCovariance.from_scenario(sc, **kw))
    b = stationary(design(sc2), NoiseCovariance.from_scenario(sc2, **kw))
    by_name = dict(zip((names[a_.name] for a_ in sc.agents), a.rms_agents, strict=True))
    for k, ag in enumerate(sc2.agents):
        assert b.rms_agents[k] == pytest.approx(by_name[ag.name], rel=1e-8)
    assert b.rms == pytest.approx(a.rms, rel=1e-8)
    assert b.peak == pytest.approx(a.peak, rel=1e-8)


def test_entry_variance_of_the_truncated_gaussian() -> None:
    from multihop.simulation import GaussianNoise

    rng = np.random.default_rng(0)
    v = GaussianNoise(0.3).draw(rng, 200000, [4], 4)
    assert entry_variance(GaussianNoise(0.3), 4) == pytest.approx(v.var(axis=(0, 1)).mean(),
                                                                  rel=0.01)


def test_errors_name_the_field_and_the_fix() -> None:
    d = design(examples.paper())
    with pytest.raises(InvalidInputError, match="not a multiple of `hold_step`"):
        NoiseCovariance.held(d.scenario, 0.03)
    with pytest.raises(InvalidInputError, match=r"expected 4 \(one per edge"):
        NoiseCovariance.held(d.scenario, 0.01, communication=[0.1, 0.2])
    with pytest.raises(InvalidInputError, match="positive semidefinite"):
        NoiseCovariance.white(d.scenario, -np.eye(4))
    with pytest.raises(InvalidInputError, match="timer0"):
        NoiseCovariance.from_scenario(d.scenario, process=0.01, timer0=0.0005, hold_step=0.001)
    other = NoiseCovariance.white(examples.oscillators(), 1e-3)
    with pytest.raises(InvalidInputError, match="another scenario"):
        stationary(d, other)
    with pytest.raises(StationaryLimitError, match="stationary_monte_carlo"):
        stationary(d, NoiseCovariance.white(d.scenario, 1e-3), exact_limit=8)
    with pytest.raises(InvalidInputError, match="needs held noise"):
        stationary_monte_carlo(d, NoiseCovariance.white(d.scenario, 1e-3))


@pytest.mark.slow
def test_one_hundred_agents_with_sixteen_states_are_solved_exactly() -> None:
    """The 1600-state loop of the issue's target (its time is a benchmark row, section (f))."""
    from benchmarks.cases import ring

    d = design(ring(100, 16).scenario)
    st = stationary(d, NoiseCovariance.held(d.scenario, d.period / 100, 1e-4, 1e-4, 1e-6))
    assert math.isfinite(st.rms)
    assert st.rms > 0
    assert st.method == "exact"
    assert st.rms_agents.shape == (100,)
    # the overall mean square is the mean of the agents'
    assert math.isclose(st.rms**2, float(np.mean(st.rms_agents**2)), rel_tol=1e-9)


@pytest.mark.parametrize("eig_limit", [800, 0])
def test_an_unstable_loop_has_no_stationary_covariance(monkeypatch, eig_limit) -> None:
    """Both stability checks: the eigenvalues (small), definiteness and residual (large)."""
    import multihop.stationary_covariance as stc
    from multihop.exceptions import MultihopError

    monkeypatch.setattr(stc, "EIG_CHECK_LIMIT", eig_limit)
    d, sc = _scalar(0.5, 0.2)                 # a - l = 0.3 > 0: the local loop diverges
    with pytest.raises(MultihopError, match="not stable"):
        stationary(d, NoiseCovariance.held(sc, 0.02, 1e-3, 1e-3))
    d, sc = _scalar(0.5, 2.0)
    assert math.isfinite(stationary(d, NoiseCovariance.held(sc, 0.02, 1e-3, 1e-3)).rms)


@pytest.mark.parametrize("family", ["graded", "deadbeat", "min-gain", "radius"])
def test_the_communication_floor_is_below_every_design(family: str) -> None:
    """No design meeting Property 1 beats the fresh-message-noise floor (exact RMS)."""
    from multihop.noise_bounds import communication_floor

    sc = examples.paper(consensus=family)
    d = design(sc)
    nz = NoiseCovariance.held(sc, 0.01, communication=2e-5)
    floor = communication_floor(d, nz)
    assert len(floor.blocks) == 4
    st = stationary(d, nz)
    assert floor.rms <= st.rms
    assert all(f <= a for f, a in zip(floor.per_agent_rms, st.rms_agents, strict=True))


def test_adjoint_gradient_of_the_loop_matches_central_differences() -> None:
    """The adjoint Lyapunov gradient in F_i, B_i and G_e, on random directions."""
    from multihop.noise_gradient import stationary_gradient
    from multihop.simulation import ObserverMatrices

    d = design(examples.paper())
    sc = d.scenario
    nz = NoiseCovariance.held(sc, 0.01, 1e-4 * np.diag([1.0, 2.0, 3.0, 4.0]), 1e-4,
                              [1e-6 * (k + 1) for k in range(4)])
    mt = ObserverMatrices.from_design(d)
    base = {"F": np.asarray(mt.A)[None] - mt.K, "B": np.array(mt.B), "G": np.array(mt.G)}

    def f(**kw):
        return stationary_gradient(kw["F"], kw["B"], kw["G"], mt.receivers, mt.senders,
                                   d.period, nz)

    g = f(**base)
    assert g.mean_square == pytest.approx(stationary(d, nz).rms ** 2, rel=1e-10)
    rng = np.random.default_rng(5)
    for name in ("F", "B", "G"):
        D = rng.standard_normal(base[name].shape)
        eps = 1e-6
        up = f(**{**base, name: base[name] + eps * D}).mean_square
        down = f(**{**base, name: base[name] - eps * D}).mean_square
        fd = (up - down) / (2 * eps)
        assert float(np.sum(getattr(g, name) * D)) == pytest.approx(fd, rel=1e-5)
    white = NoiseCovariance.white(sc, 1e-3)
    with pytest.raises(InvalidInputError, match="held noise only"):
        stationary_gradient(base["F"], base["B"], base["G"], mt.receivers, mt.senders,
                            d.period, white)
