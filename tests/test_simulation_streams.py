"""Random streams drawn a block of runs at a time are bitwise the per-run draws."""

from __future__ import annotations

import numpy as np
import pytest

from multihop.simulation.disturbances import (
    CHUNK,
    BallNoise,
    BlockStream,
    BoxNoise,
    GaussianNoise,
    run_streams,
)


@pytest.mark.parametrize("model", [BoxNoise(0.04), BallNoise(0.1), GaussianNoise(0.02)])
@pytest.mark.parametrize("dims", [[4], [2, 1, 2], [3, 0]])
def test_draw_runs_is_bitwise_the_stacked_draws(model, dims):
    width = max(dims)
    gens = [np.random.default_rng(s) for s in range(5)]
    ref = np.stack([model.draw(np.random.default_rng(s), 7, dims, width) for s in range(5)])
    assert np.array_equal(model.draw_runs(gens, 7, dims, width), ref)
    out = np.empty_like(ref)
    gens = [np.random.default_rng(s) for s in range(5)]
    assert model.draw_runs(gens, 7, dims, width, out) is out
    assert np.array_equal(out, ref)


def test_blocked_stream_equals_per_run_stream_and_its_norms():
    model, dims, width = BoxNoise(0.04), [2, 2, 1], 2
    runs = 37

    def make(fast):
        gens = [run_streams(s)["measurement"] for s in range(runs)]
        return BlockStream.random("measurement", lambda g, c: model.draw(g, c, dims, width),
                                  gens, dims, width,
                                  (lambda gs, c, out: model.draw_runs(gs, c, dims, width, out))
                                  if fast else None)

    fast, slow = make(True), make(False)
    for g in (0, 5, CHUNK - 1, CHUNK, 3 * CHUNK + 2):
        assert np.array_equal(fast.get(g), slow.get(g))
    v = np.stack([slow.get(g) for g in range(CHUNK, CHUNK + 9)], axis=1)
    assert np.array_equal(fast.sq(CHUNK, CHUNK + 9), np.sum(v * v, axis=(2, 3)))
    assert fast.drawn
    assert not BlockStream("process", 2, [2], 2).drawn
