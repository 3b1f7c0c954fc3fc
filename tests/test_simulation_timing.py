"""Non-ideal timing (jitter, delay, loss, dropout), seeding and batches."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import X0, reference
from multihop import Dropout
from multihop.simulation import ObserverMatrices, simulate

NOISE = dict(process=0.04, measurement=0.04, communication=0.02, kind="gaussian")


def _same(a, b):
    return (np.array_equal(a.t, b.t) and np.array_equal(a.j, b.j) and np.array_equal(a.x, b.x)
            and np.array_equal(a.xhat, b.xhat))


def test_zero_imperfections_reproduce_the_nominal_run(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    nominal = simulate(sc, obs, duration=3.0, **NOISE).run(0)
    zero = simulate(sc, obs, duration=3.0, jitter=0.0, delay=0.0, loss=0.0, **NOISE).run(0)
    late = simulate(sc, obs, duration=3.0, dropout=[("2", 5.0, 6.0)], **NOISE).run(0)
    assert _same(nominal, zero)
    assert _same(nominal, late)
    assert nominal.d_sup == zero.d_sup
    assert nominal.w_sup == late.w_sup
    # a tiny delay gives a nearby run (a tiny jitter does not: the agents then jump one
    # after the other, each using its in-neighbours' estimates after their jumps)
    between = 0.0123 + 0.05 * np.arange(58)          # never at an exchange instant
    ref = simulate(sc, obs, duration=3.0, record="samples", sample_times=between, **NOISE).run(0)
    near = simulate(sc, obs, duration=3.0, record="samples", sample_times=between, delay=1e-10,
                    **NOISE).run(0)
    assert near.t.shape == ref.t.shape
    np.testing.assert_allclose(near.xhat, ref.xhat, atol=1e-8)


@pytest.mark.parametrize("kw", [dict(jitter=0.01), dict(delay=0.005), dict(loss=0.3)])
def test_imperfect_runs_are_reproducible_and_seeded(paper_radius_design, kw):
    obs = paper_radius_design
    sc = obs.scenario
    a = simulate(sc, obs, duration=1.0, seed=4, record="jumps", **kw).run(0)
    b = simulate(sc, obs, duration=1.0, seed=4, record="jumps", **kw).run(0)
    c = simulate(sc, obs, duration=1.0, seed=5, record="jumps", **kw).run(0)
    assert _same(a, b)
    if "delay" in kw:   # a fixed delay is deterministic
        assert _same(a, c)
    else:
        assert not _same(a, c)


def test_streams_are_independent(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    base = simulate(sc, obs, duration=2.0, seed=9, communication=0.02).run(0)
    more = simulate(sc, obs, duration=2.0, seed=9, communication=0.02, process=0.01).run(0)
    lossy = simulate(sc, obs, duration=2.0, seed=9, communication=0.02, loss=0.2).run(0)
    assert base.w_sup == more.w_sup  # same w samples whether d is on or not
    # loss draws from its own stream: the delivered messages carry the same w
    assert lossy.w_sup <= base.w_sup
    assert lossy.messages_delivered < lossy.messages_sent == base.messages_sent


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_batch_equals_single_runs(paper_radius_design):
    """Bitwise with the deterministic kernels; to rounding with the default BLAS kernels."""
    obs = paper_radius_design
    sc = obs.scenario
    batch = simulate(sc, obs, runs=3, duration=2.0, seed=20, loss=0.2, deterministic=True,
                     **NOISE)
    fast = simulate(sc, obs, runs=3, duration=2.0, seed=20, loss=0.2, **NOISE)
    assert batch.x.shape == (3, batch.t.size, 4)
    assert batch.xhat.shape == (3, batch.t.size, 4, 4)
    for r in range(3):
        single = simulate(sc, obs, duration=2.0, seed=20 + r, loss=0.2, deterministic=True,
                          **NOISE).run(0)
        assert _same(batch.run(r), single)
        alone = simulate(sc, obs, duration=2.0, seed=20 + r, loss=0.2, **NOISE).run(0)
        np.testing.assert_allclose(fast.xhat[r], alone.xhat, rtol=0, atol=1e-13)
        np.testing.assert_allclose(alone.xhat, single.xhat, rtol=0, atol=1e-13)
        assert fast.d_sup[r] == single.d_sup
        assert fast.messages_delivered[r] == single.messages_delivered
        assert batch.d_sup[r] == single.d_sup
        assert batch.w_sup[r] == single.w_sup
        assert batch.messages_delivered[r] == single.messages_delivered
        assert batch.run(r).seed == 20 + r
    assert not np.array_equal(batch.xhat[0], batch.xhat[1])


def test_jitter_timers_and_intervals(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=2.0, jitter=0.01, seed=1, record="jumps").run(0)
    # one jump per agent firing (the agents no longer fire together)
    assert traj.jump_times.size in range(4 * 19, 4 * 21 + 1)
    assert traj.messages_sent == traj.jump_times.size  # one in-neighbour each
    assert traj.jump_times.min() >= 0.09
    assert np.all(np.diff(traj.jump_times) >= 0)
    with pytest.raises(ValueError, match="runs"):
        simulate(sc, obs, runs=2, jitter=0.01)
    with pytest.raises(ValueError, match="timer0"):
        simulate(sc, obs, jitter=0.04, timer0=0.07)


def test_delay_applies_old_messages_to_current_estimates(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    delta = 0.005
    traj = simulate(sc, obs, duration=0.31, delay=delta, record="jumps").run(0)
    np.testing.assert_allclose(traj.jump_times, [0.105, 0.205, 0.305], atol=1e-14)
    # reference: flow to kT, keep messages, flow to kT + delta, apply
    mats = ObserverMatrices.from_design(obs)
    from multihop.simulation import Discretisation

    disc = Discretisation(mats, held=False)
    x, xh = np.array([X0]), np.zeros((1, 4, 4))
    x, xh = disc.flow(x, xh, 0.1)
    for k in range(3):
        msgs = xh[:, mats.senders]
        x, xh = disc.flow(x, xh, delta)
        xh = mats.jump(xh, np.arange(4), msgs)
        i = traj.jump_index[k]
        np.testing.assert_allclose(traj.xhat[i + 1], xh[0], atol=1e-13)
        x, xh = disc.flow(x, xh, 0.1 - delta)
    assert traj.messages_sent == 12
    assert traj.messages_delivered == 12


def test_loss_and_dropout_drop_messages(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    lossy = simulate(sc, obs, duration=5.0, loss=0.5, seed=3).run(0)
    assert lossy.messages_sent == 200
    assert 60 < lossy.messages_delivered < 140
    drop = simulate(sc, obs, duration=5.0, dropout=[Dropout("2", 1.0, 2.0)]).run(0)
    assert drop.messages_delivered == 200 - 10       # agent 2 silent at 1.0, ..., 1.9
    # while agent 3 hears nothing, its estimate of the oscillator it cannot see drifts
    ref = simulate(sc, obs, duration=5.0).run(0)
    k = np.searchsorted(ref.t, 1.95)
    assert drop.error_norm[k, 2] > ref.error_norm[k, 2]
    # and it recovers
    assert drop.error_norm[-1, 2] < 10 * ref.error_norm[-1, 2] + 1e-6


def test_lost_messages_keep_the_estimate(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    # loss close to 1: almost nothing arrives, each agent runs its local observer only
    traj = simulate(sc, obs, duration=0.1, loss=0.999999, seed=0, record="jumps").run(0)
    ref = reference(obs, X0, np.zeros((4, 4)), 0.1)
    i = traj.jump_index[0]
    np.testing.assert_allclose(traj.xhat[i + 1], ref[0][1][1], atol=1e-12)
    assert traj.messages_delivered == 0
