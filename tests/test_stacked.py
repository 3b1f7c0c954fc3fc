"""The stacked path of small networks (:mod:`multihop.simulation.stacked`) against the others."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import designed_or_skip
from multihop.simulation import runner, simulate, stacked
from multihop.simulation.engine import ObserverMatrices
from multihop.simulation.plan import RunOptions, RunPlan
from multihop.simulation.settings import Overrides, resolve_settings
from multihop.simulation.stacked import STACKED_MAX, use_stacked
from strategies import scenarios

NOISE = dict(process=0.04, measurement=0.04, communication=0.02, kind="box")


def _per_agent(monkeypatch: pytest.MonkeyPatch, sc, obs, **kw):
    """The same call on the per-agent kernels (the stacked path switched off)."""
    with monkeypatch.context() as m:
        m.setattr(runner, "use_stacked", lambda plan, deterministic: False)
        return simulate(sc, obs, **kw)


def _check_same(a, b, tol=1e-12):
    """Schedules, counters and records identical; states equal to rounding."""
    for k in ("t", "j", "jump_times", "messages_delivered"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.messages_sent == b.messages_sent
    np.testing.assert_allclose(a.d_sup, b.d_sup, rtol=1e-14, atol=0)
    np.testing.assert_allclose(a.w_sup, b.w_sup, rtol=1e-14, atol=0)
    scale = max(1.0, float(np.abs(b.xhat).max()), float(np.abs(b.x).max()))
    assert float(np.abs(a.x - b.x).max()) <= tol * scale
    assert float(np.abs(a.xhat - b.xhat).max()) <= tol * scale


def _plan(obs, record="jumps", times=None, **kw):
    sc = obs.scenario
    return RunPlan.build(resolve_settings(sc, Overrides(duration=1.0, **kw)), obs,
                         ObserverMatrices.cached(obs), RunOptions(times, record), runs=1)


def test_the_choice(paper_radius_design):
    obs = paper_radius_design
    assert use_stacked(_plan(obs), False)
    assert use_stacked(_plan(obs, "final", **NOISE), False)
    assert not use_stacked(_plan(obs), True)                 # the bitwise contract: RowKernels
    assert use_stacked(_plan(obs, "all"), False)             # the default grid, nothing held
    assert use_stacked(_plan(obs, "samples", communication=0.02), False)
    assert use_stacked(_plan(obs, "all", **NOISE), False)       # held noise too
    assert not use_stacked(_plan(obs, "all", timer0=0.0305, **NOISE), False)  # off the grid
    with pytest.MonkeyPatch.context() as m:   # the held values the samples keep: bounded
        m.setattr(stacked, "SAMPLED_HELD_BYTES", 1024)
        assert not use_stacked(_plan(obs, "all", **NOISE), False)
        assert use_stacked(_plan(obs, "all"), False)
        assert use_stacked(_plan(obs, "jumps", **NOISE), False)
    assert not use_stacked(_plan(obs, "all", times=np.array([0.0, 0.5])), False)  # given times
    assert not use_stacked(_plan(obs, loss=0.2), False)      # loss masks: BlasKernels
    assert not use_stacked(_plan(obs, dropout=[("2", 0.5, 0.7)]), False)
    assert use_stacked(_plan(obs, dropout=[("2", 5.0, 6.0)]), False)  # after the end: nothing
    assert not use_stacked(_plan(obs, timer0=0.0305, **NOISE), False)  # off the hold grid
    assert use_stacked(_plan(obs, timer0=0.03, **NOISE), False)
    mats = ObserverMatrices.cached(obs)
    assert mats.n * (mats.p + 1) <= STACKED_MAX


@pytest.mark.parametrize("record", ["jumps", "final"])
@pytest.mark.parametrize("kw", [dict(), dict(NOISE), dict(communication=0.02),
                                dict(NOISE, timer0=0.03, hold_step=0.01),
                                dict(NOISE, duration=1.055, hold_step=0.005)])
def test_paper_against_the_event_queue(paper_radius_design, monkeypatch, record, kw):
    obs = paper_radius_design
    sc = obs.scenario
    run = dict(dict(duration=1.0, seed=4, record=record, runs=3), **kw)
    a = simulate(sc, obs, **run)
    _check_same(a, simulate(sc, obs, engine="events", **run))
    _check_same(a, _per_agent(monkeypatch, sc, obs, **run))


def test_hold_steps_of_one_design_are_kept_apart(paper_radius_design, monkeypatch):
    obs = paper_radius_design
    sc = obs.scenario
    for h in (0.01, 0.02, 0.01, 0.005):
        run = dict(duration=0.6, seed=1, record="jumps", hold_step=h, **NOISE)
        _check_same(simulate(sc, obs, **run), _per_agent(monkeypatch, sc, obs, **run))


def test_per_run_initial_states(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    rng = np.random.default_rng(5)
    x0, xh0 = rng.standard_normal((4, sc.n)), rng.standard_normal((4, sc.p, sc.n))
    run = dict(duration=0.7, record="jumps", **NOISE)
    batch = simulate(sc, obs, runs=4, seed=2, x0=x0, xhat0=xh0, **run)
    for r in range(4):
        alone = simulate(sc, obs, seed=2 + r, x0=x0[r], xhat0=xh0[r], **run).run(0)
        scale = float(np.abs(alone.xhat).max())
        assert float(np.abs(batch.xhat[r] - alone.xhat).max()) <= 1e-13 * scale
        assert batch.d_sup[r] == alone.d_sup


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(sc=scenarios(max_agents=5, max_modes=3), periods=st.integers(1, 12),
       extra=st.sampled_from([0.0, 0.5]), noisy=st.booleans(), timer=st.integers(0, 4),
       runs=st.integers(1, 3), record=st.sampled_from(["jumps", "final"]))
def test_random_networks_equal_the_per_agent_kernels(sc, periods, extra, noisy, timer, runs,
                                                     record):
    obs = designed_or_skip(sc)
    T = sc.network.period
    rng = np.random.default_rng(periods)
    run = dict(duration=(periods + extra) * T, x0=rng.standard_normal(sc.n), record=record,
               runs=runs, seed=3, timer0=timer * T / 5)
    if noisy:
        run.update(process=0.01, measurement=0.01, communication=0.01, hold_step=T / 10)
    a = simulate(sc, obs, **run)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(runner, "use_stacked", lambda plan, deterministic: False)
        b = simulate(sc, obs, **run)
    _check_same(a, b, tol=1e-11)
    ev = simulate(sc, obs, engine="events", **run)
    _check_same(a, ev, tol=1e-11)


@pytest.mark.parametrize("shape", [(3, 256, 1, 4), (5, 256, 4, 1), (2, 7, 2, 3), (2, 7, 3, 2),
                                   (1, 9, 1, 7), (4, 3, 7, 1), (2, 5, 1, 1), (2, 5, 3, 3)])
def test_sum_squares_is_numpys_sum_bitwise(shape):
    from multihop.simulation.disturbances import sum_squares

    rng = np.random.default_rng(sum(shape))
    a = rng.standard_normal(shape) * 10.0 ** rng.integers(-6, 6, shape)
    assert np.array_equal(sum_squares(a), np.sum(a * a, axis=(2, 3)))


@pytest.mark.parametrize(("dims", "width"),
                         [([3], 3), ([1, 2, 0, 2], 2), ([2, 2, 2], 2), ([1, 3], 4)])
def test_box_draw_runs_is_the_stacked_draw_bitwise(dims, width):
    from multihop.simulation.disturbances import BoxNoise

    noise = BoxNoise(0.3)
    gens = [np.random.default_rng(s) for s in range(3)]
    again = [np.random.default_rng(s) for s in range(3)]
    got = noise.draw_runs(gens, 17, dims, width)
    want = np.stack([noise.draw(g, 17, dims, width) for g in again])
    assert np.array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def _sampled_on_stacked(sc, obs, **kw):
    """``simulate(sc, obs, **kw)``, asserting that its samples were taken on the stacked path."""
    from multihop.simulation.stacked import StackedLoop

    seen = []
    real = StackedLoop._sampled

    def spy(self):
        seen.append(self.plan.record)
        return real(self)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(StackedLoop, "_sampled", spy)
        out = simulate(sc, obs, **kw)
    assert seen, "the stacked path did not take the samples"
    return out


def _check_at_jumps(default, jumps):
    """The default's records at ``t = 0`` and at the jumps are record='jumps'' bitwise."""
    at = np.flatnonzero(np.isin(default.t, default.jump_times))
    assert at.size == 2 * default.jump_times.size
    want = np.arange(1, 1 + at.size)
    assert np.array_equal(default.t[at], jumps.t[want])
    assert np.array_equal(default.j[at], jumps.j[want])
    assert np.array_equal(default.x[:, at], jumps.x[:, want])
    assert np.array_equal(default.xhat[:, at], jumps.xhat[:, want])
    assert np.array_equal(default.xhat[:, 0], jumps.xhat[:, 0])
    assert default.t[0] == 0.0


@pytest.mark.parametrize("kw", [dict(), dict(communication=0.02, seed=3),
                                dict(timer0=0.0), dict(timer0=0.05), dict(timer0=0.0305),
                                dict(duration=1.055), dict(duration=10.0),
                                dict(duration=0.03, timer0=0.05), dict(runs=3, duration=0.97,
                                                                       communication=0.02),
                                dict(record="samples"), dict(record="samples", timer0=0.05),
                                dict(NOISE), dict(NOISE, duration=10.0),
                                dict(NOISE, timer0=0.03, hold_step=0.01),
                                dict(NOISE, duration=1.055, hold_step=0.005),
                                dict(NOISE, hold_step=0.0125), dict(NOISE, hold_step=0.1),
                                dict(NOISE, runs=3, duration=0.97, record="samples")])
def test_default_recording_paper(paper_radius_design, monkeypatch, kw):
    obs = paper_radius_design
    sc = obs.scenario
    run = dict(dict(duration=1.0, process=0.0, measurement=0.0, communication=0.0, seed=4),
               **kw)
    a = _sampled_on_stacked(sc, obs, **run)
    b = _per_agent(monkeypatch, sc, obs, **run)
    _check_same(a, b)
    assert a.record == b.record
    assert a.discretisations == b.discretisations
    _check_same(a, simulate(sc, obs, engine="events", **run))
    if run.get("record", "all") == "all":
        _check_at_jumps(a, simulate(sc, obs, **dict(run, record="jumps")))


@settings(max_examples=16, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(sc=scenarios(max_agents=5, max_modes=3), periods=st.integers(1, 12),
       extra=st.sampled_from([0.0, 0.37, 0.5]), link=st.booleans(), timer=st.integers(0, 4),
       runs=st.integers(1, 3), held=st.booleans())
def test_default_recording_of_random_networks(sc, periods, extra, link, timer, runs, held):
    obs = designed_or_skip(sc)
    T = sc.network.period
    rng = np.random.default_rng(periods + 7 * timer)
    run = dict(duration=(periods + extra) * T, x0=rng.standard_normal(sc.n), runs=runs,
               seed=5, timer0=timer * T / 5, process=0.0, measurement=0.0,
               communication=0.01 if link else 0.0)
    if held:                   # held noise on hold steps of T / 10 (the end on their grid)
        run.update(process=0.01, measurement=0.01, hold_step=T / 10,
                   duration=(periods + (0.5 if extra else 0.0)) * T)
    a = _sampled_on_stacked(sc, obs, **run)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(runner, "use_stacked", lambda plan, deterministic: False)
        b = simulate(sc, obs, **run)
    _check_same(a, b)
    assert a.discretisations == b.discretisations
    _check_at_jumps(a, simulate(sc, obs, **dict(run, record="jumps")))


@pytest.mark.parametrize(("record", "kw"), [("all", {}), ("all", NOISE), ("jumps", {}),
                                            ("jumps", NOISE), ("final", {}), ("final", NOISE)])
def test_the_plant_does_not_jump(paper_radius_design, record, kw):
    obs = paper_radius_design
    run = dict(dict(duration=1.0, timer0=0.0, seed=2, record=record), **kw)  # a jump at t = 1
    if not kw:
        run.update(process=0.0, measurement=0.0, communication=0.0)
    assert use_stacked(_plan(obs, record, **{k: v for k, v in run.items()
                                             if k not in ("duration", "record")}), False)
    traj = simulate(obs.scenario, obs, **run)
    idx = traj.jump_index
    assert idx.size >= 1
    assert np.array_equal(traj.x[:, idx], traj.x[:, idx + 1])       # bitwise, as per-agent
