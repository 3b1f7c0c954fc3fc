"""The default recording: samples evaluated after the jumps, a grid sized for a figure."""

from __future__ import annotations

import numpy as np
import pytest

from multihop.simulation import simulate
from multihop.simulation.runner import PLOT_SAMPLES, SAMPLES_PER_PERIOD, grid_per_period

NOISE = dict(process=0.04, measurement=0.04, communication=0.02, kind="box")

CASES = [
    dict(),
    dict(NOISE),
    dict(NOISE, hold_step=0.001),
    dict(NOISE, loss=0.3, timer0=0.03),
    dict(process=0.04, hold_step=0.025, timer0=0.01),
]


def _at_jumps(traj):
    one = traj.run(0)
    idx = np.r_[one.jump_index, one.jump_index + 1]
    return one.t[idx], one.j[idx], one.x[idx], one.xhat[idx]


@pytest.mark.parametrize("kw", CASES)
@pytest.mark.parametrize("deterministic", [False, True])
def test_default_recording_equals_jumps_recording_at_the_jumps(paper_radius_design, kw,
                                                              deterministic):
    obs = paper_radius_design
    sc = obs.scenario
    full = simulate(sc, obs, duration=3.0, seed=5, deterministic=deterministic, **kw)
    jumps = simulate(sc, obs, duration=3.0, seed=5, deterministic=deterministic,
                     record="jumps", **kw)
    assert full.record == "all"
    assert np.array_equal(full.jump_times, jumps.jump_times)
    t, j, x, xh = _at_jumps(full)
    t2, j2, x2, xh2 = _at_jumps(jumps)
    assert np.array_equal(t, t2)
    assert np.array_equal(j, j2)
    scale = np.abs(xh2).max()
    assert np.abs(xh - xh2).max() <= 1e-13 * scale
    assert np.abs(x - x2).max() <= 1e-13 * np.abs(x2).max()
    # the samples between the jumps are there too, and lie on the grid
    assert full.t.size > jumps.t.size
    grid = full.t[np.isin(full.t, jumps.t, invert=True)]
    step = sc.network.period / grid_per_period(3.0, sc.network.period)
    assert np.allclose(grid / step, np.round(grid / step), atol=1e-9)


def test_default_samples_are_the_exact_flow_from_the_last_jump(paper_radius_design):
    """A deferred sample equals the same time asked for alone (it is never fed back)."""
    obs = paper_radius_design
    sc = obs.scenario
    full = simulate(sc, obs, duration=2.0, seed=1, deterministic=True, **NOISE).run(0)
    pick = full.t[(full.j > 3) & np.isin(full.t, full.jump_times, invert=True)][::7]
    alone = simulate(sc, obs, duration=2.0, seed=1, deterministic=True, sample_times=pick,
                     record="samples", **NOISE).run(0)
    rows = np.searchsorted(full.t, pick)
    assert np.array_equal(alone.t, pick)
    assert np.array_equal(alone.xhat, full.xhat[rows])
    assert np.array_equal(alone.x, full.x[rows])


def test_grid_size_is_what_a_figure_needs():
    T = 0.1
    assert grid_per_period(1.0, T) == SAMPLES_PER_PERIOD          # short runs: dense
    assert grid_per_period(1e4, T) == 1                           # long runs: one per period
    for periods in (10, 50, 100, 1000):
        points = periods * grid_per_period(periods * T, T)
        assert points >= min(PLOT_SAMPLES, SAMPLES_PER_PERIOD * periods)
        assert points <= max(PLOT_SAMPLES + periods, periods)


def test_long_default_run_keeps_about_plot_samples(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=50.0)           # 500 periods
    # the paper's agents exchange at k T, on the grid: the times are the grid points
    assert np.unique(tr.t).size == 500 * grid_per_period(50.0, 0.1) + 1
    assert tr.t.size == 2 * tr.jump_times.size + 1           # before and after each jump
