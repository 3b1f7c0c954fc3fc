"""Per-run initial states in a batch: ``x0`` (runs, n), ``xhat0`` (runs, p, n)."""

from __future__ import annotations

import numpy as np
import pytest

from multihop.exceptions import InvalidInputError
from multihop.simulation import simulate

NOISE = dict(process=0.04, measurement=0.04, communication=0.02, kind="box")


def _starts(sc, runs, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((runs, sc.n)), rng.standard_normal((runs, sc.p, sc.n))


@pytest.mark.parametrize("kw", [dict(), dict(NOISE), dict(NOISE, delay=0.01, loss=0.2)])
@pytest.mark.parametrize("record", ["all", "final"])
def test_batch_with_per_run_states_is_bitwise_the_single_runs(paper_radius_design, kw, record):
    obs = paper_radius_design
    sc = obs.scenario
    X0, XH0 = _starts(sc, 4)
    batch = simulate(sc, obs, runs=4, duration=1.5, seed=7, x0=X0, xhat0=XH0, record=record,
                     deterministic=True, **kw)
    for r in range(4):
        one = simulate(sc, obs, duration=1.5, seed=7 + r, x0=X0[r], xhat0=XH0[r],
                       record=record, deterministic=True, **kw).run(0)
        got = batch.run(r)
        assert np.array_equal(got.t, one.t)
        assert np.array_equal(got.x, one.x)
        assert np.array_equal(got.xhat, one.xhat)
        assert got.d_sup == one.d_sup


def test_default_kernels_and_chunks_agree_to_rounding(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    X0, XH0 = _starts(sc, 5, seed=1)
    batch = simulate(sc, obs, runs=5, duration=1.0, seed=2, x0=X0, xhat0=XH0, chunk=2, **NOISE)
    for r in (0, 3, 4):
        one = simulate(sc, obs, duration=1.0, seed=2 + r, x0=X0[r], xhat0=XH0[r],
                       **NOISE).run(0)
        scale = np.abs(one.xhat).max()
        assert np.abs(batch.run(r).xhat - one.xhat).max() <= 1e-13 * scale
        assert np.array_equal(batch.run(r).x[0], X0[r])


def test_shared_and_per_run_states_mix(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    X0, _ = _starts(sc, 3)
    tr = simulate(sc, obs, runs=3, duration=0.45, x0=X0, record="final")
    assert tr.x.shape == (3, 1, sc.n)
    assert not np.array_equal(tr.x[0], tr.x[1])
    start = simulate(sc, obs, runs=3, duration=0.5, x0=X0, sample_times=[0.0],
                     record="samples")
    assert np.array_equal(start.x[:, 0], X0)
    assert np.array_equal(start.xhat[:, 0], np.broadcast_to(np.zeros((sc.p, sc.n)),
                                                            (3, sc.p, sc.n)))


@pytest.mark.parametrize(("kw", "match"), [
    (dict(x0=np.zeros((2, 4))), r"`x0` has 2 rows .* runs = 3"),
    (dict(xhat0=np.zeros((4, 4, 4))), r"`xhat0` has 4 rows .* runs = 3"),
    (dict(x0=np.zeros((3, 5))), r"`x0` as per-run initial states .* n = 4.*\(3, 5\)"),
    (dict(xhat0=np.zeros((3, 2, 4))), r"`xhat0` as per-run .* p = 4"),
    (dict(x0=np.full((3, 4), np.nan)), r"`x0` as per-run initial states must be finite"),
])
def test_per_run_states_are_validated(paper_radius_design, kw, match):
    obs = paper_radius_design
    sc = obs.scenario
    with pytest.raises(InvalidInputError, match=match):
        simulate(sc, obs, runs=3, duration=0.5, **kw)
