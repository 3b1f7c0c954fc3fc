"""The fused synchronous path against the event queue, and its kernels' reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from helpers import designed_or_skip
from multihop import design
from multihop.exceptions import InvalidInputError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.simulation import ObserverMatrices, simulate
from multihop.simulation.engine import Discretisation
from multihop.simulation.kernels import BlasKernels, RowKernels
from multihop.simulation.runner import chunk_runs
from strategies import scenarios

NOISE = dict(process=0.04, measurement=0.04, communication=0.02, kind="gaussian")

SCHEDULES = [
    dict(),
    dict(NOISE),
    dict(NOISE, loss=0.3),
    dict(NOISE, dropout=[("2", 0.5, 1.2)], timer0=0.03),
    dict(process=0.04, hold_step=0.025, timer0=0.01),
]


def _same(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("t", "j", "x", "xhat", "jump_times", "d_sup", "w_sup",
                         "messages_delivered")) and a.messages_sent == b.messages_sent \
        and a.discretisations == b.discretisations


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("kw", SCHEDULES)
@pytest.mark.parametrize("record", [pytest.param("all", marks=pytest.mark.slow),  # the fast
                                    "jumps",  # tier keeps two of the four recordings
                                    pytest.param("samples", marks=pytest.mark.slow), "final"])
def test_fused_deterministic_is_bitwise_the_event_queue(paper_radius_design, kw, record):
    obs = paper_radius_design
    sc = obs.scenario
    ev = simulate(sc, obs, duration=2.0, record=record, engine="events", seed=3, **kw).run(0)
    fd = simulate(sc, obs, duration=2.0, record=record, engine="fused", deterministic=True,
                  seed=3, **kw).run(0)
    assert _same(ev, fd)
    fb = simulate(sc, obs, duration=2.0, record=record, seed=3, **kw).run(0)
    assert np.array_equal(fb.t, ev.t)
    assert np.array_equal(fb.j, ev.j)
    assert fb.d_sup == ev.d_sup
    assert fb.messages_delivered == ev.messages_delivered
    # noise-free: one step map per period; held noise: composed hold steps
    tol = 1e-14 if not kw else 1e-13
    assert _rel(fb.xhat, ev.xhat) <= tol
    assert _rel(fb.x, ev.x) <= tol


def test_sample_times_and_runs(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    times = np.random.default_rng(0).uniform(0, 1.5, 23)
    ev = simulate(sc, obs, duration=1.5, sample_times=times, runs=3, engine="events", **NOISE)
    fd = simulate(sc, obs, duration=1.5, sample_times=times, runs=3, deterministic=True,
                  **NOISE)
    assert _same(ev, fd)


def test_final_records_only_the_end(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=1.05, record="final").run(0)
    full = simulate(sc, obs, duration=1.05, record="jumps").run(0)
    assert traj.t.tolist() == [1.05]
    assert traj.jump_times.size == full.jump_times.size == 10
    np.testing.assert_allclose(traj.xhat[-1], full.xhat[-1], rtol=0, atol=1e-14)
    with pytest.raises(InvalidInputError, match="sample_times"):
        simulate(sc, obs, duration=1.0, record="final", sample_times=[0.5])


def test_engine_choice_is_validated(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    with pytest.raises(InvalidInputError, match="engine"):
        simulate(sc, obs, duration=1.0, engine="fast")
    with pytest.raises(InvalidInputError, match="synchronous"):
        simulate(sc, obs, duration=1.0, engine="fused", jitter=0.01)
    with pytest.raises(InvalidInputError, match="chunk"):
        simulate(sc, obs, duration=1.0, runs=2, chunk=0)
    # asynchronous schedules go to the event queue with engine="auto"
    a = simulate(sc, obs, duration=1.0, delay=0.01, record="jumps").run(0)
    b = simulate(sc, obs, duration=1.0, delay=0.01, record="jumps", engine="events").run(0)
    assert _same(a, b)


def test_chunks_do_not_change_the_runs(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    whole = simulate(sc, obs, duration=1.0, runs=5, seed=7, loss=0.2, record="jumps",
                     deterministic=True, **NOISE)
    parts = simulate(sc, obs, duration=1.0, runs=5, seed=7, loss=0.2, record="jumps",
                     deterministic=True, chunk=2, **NOISE)
    assert _same(whole, parts)
    assert parts.runs == 5
    assert parts.run(4).seed == 11
    # user arrays with a leading runs axis are split with the runs
    d0 = np.random.default_rng(1).normal(0, 0.01, (5, 1000, 4))
    a = simulate(sc, obs, duration=1.0, runs=5, process=d0, record="jumps",
                 deterministic=True)
    b = simulate(sc, obs, duration=1.0, runs=5, process=d0, record="jumps",
                 deterministic=True, chunk=3)
    assert _same(a, b)
    one = simulate(sc, obs, duration=1.0, process=d0[3], record="jumps", deterministic=True).run(0)
    assert np.array_equal(b.xhat[3], one.xhat)


def test_chunk_size_respects_the_budget(paper_radius_design):
    obs = paper_radius_design
    mats = ObserverMatrices.from_design(obs)
    assert chunk_runs(mats, 100, 10_000, budget=1) == 1
    assert chunk_runs(mats, 100, 7, budget=10**12) == 7
    assert 1 <= chunk_runs(mats, 100, 10_000) <= 10_000


def _uneven():
    """Four agents, in-degrees 0, 1, 2, 3 (the padded jump), one sensor each, n = 2."""
    A = [[0.0, 1.0], [-1.0, 0.0]]
    agents = tuple(Agent(str(i), [[1.0, 0.0]] if i == 0 else [[0.0, 1.0]]) for i in range(4))
    edges = (("0", "1"), ("0", "2"), ("1", "2"), ("0", "3"), ("1", "3"), ("2", "3"),
             ("3", "1"))
    return Scenario(Plant(A), agents, Network(edges, 0.1), DesignSpec(1.0), name="uneven")


@pytest.mark.parametrize("kw", [dict(), dict(NOISE), dict(NOISE, loss=0.4)])
def test_uneven_degrees(kw):
    sc = _uneven()
    obs = design(sc)
    run = dict(duration=2.0, x0=[1.0, -0.5], runs=3, **kw)
    ev = simulate(sc, obs, engine="events", **run).run(0)
    fd = simulate(sc, obs, deterministic=True, **run).run(0)
    fb = simulate(sc, obs, **run).run(0)
    assert _same(ev, fd)
    assert _rel(fb.xhat, ev.xhat) <= 1e-13


@settings(max_examples=6, deadline=None, derandomize=True)
@given(scenarios(max_agents=5, max_modes=3))
def test_random_networks_batch_equals_single(sc):
    obs = designed_or_skip(sc)
    x0 = np.random.default_rng(0).standard_normal(sc.n)
    kw = dict(duration=10 * sc.network.period, x0=x0, record="jumps", loss=0.2, process=0.01,
              measurement=0.01, communication=0.01, hold_step=sc.network.period / 5)
    batch = simulate(sc, obs, runs=20, **kw)          # >= 16 runs: composed hold steps
    det = simulate(sc, obs, runs=20, deterministic=True, **kw)
    for r in (0, 7, 19):
        alone = simulate(sc, obs, seed=r, deterministic=True, **kw).run(0)
        assert np.array_equal(det.xhat[r], alone.xhat)        # the bitwise guarantee
        scale = max(1.0, float(np.abs(alone.xhat).max()))
        assert float(np.abs(batch.xhat[r] - alone.xhat).max()) <= 1e-12 * scale


def test_kernels_agree_on_one_period(paper_radius_design):
    obs = paper_radius_design
    mats = ObserverMatrices.from_design(obs)
    rng = np.random.default_rng(2)
    x, xh = rng.standard_normal((5, 4)), rng.standard_normal((5, 4, 4))
    d0, dm = rng.standard_normal((5, 4)), rng.standard_normal((5, 4, 1))
    disc = Discretisation(mats, held=True)
    row, blas = RowKernels(mats, disc), BlasKernels(mats, disc)
    steps = [(0.01, d0 * (k + 1), dm * (k - 1)) for k in range(10)]
    a = row.flow_steps(x, xh, steps)
    b = blas.flow_steps(x, xh, steps)      # 5 runs: step by step
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-13)
    big = 20                               # composed: pushes unit inputs through the steps
    X, XH = np.tile(x, (4, 1))[:big], np.tile(xh, (4, 1, 1))[:big]
    S = [(s, np.tile(u, (4, 1))[:big], np.tile(v, (4, 1, 1))[:big]) for s, u, v in steps]
    c = blas.flow_steps(X, XH, S)
    np.testing.assert_allclose(c[1][:5], a[1], rtol=0, atol=1e-13)
    w = rng.standard_normal((5, mats.edges, 4)) * 0.01
    ok = rng.random((5, mats.edges)) > 0.3
    for kw in (dict(w=None, ok=None), dict(w=w, ok=None), dict(w=w, ok=ok)):
        np.testing.assert_allclose(blas.jump(xh, **kw), row.jump(xh, **kw), rtol=0, atol=1e-14)


def test_design_matrices_are_cached_per_design(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    assert ObserverMatrices.cached(obs) is ObserverMatrices.cached(obs)
    first = simulate(sc, obs, duration=1.0, record="jumps").run(0)
    again = simulate(sc, obs, duration=1.0, record="jumps").run(0)
    assert first.discretisations == again.discretisations == 1
    assert np.array_equal(first.xhat, again.xhat)
