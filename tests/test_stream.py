"""Streamed huge studies: chunks on disk, a killed study resumes to the same summaries."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from multihop.examples import oscillators
from multihop.exceptions import InvalidInputError
from multihop.sweeps.stream import load_runs, stream_runs

OPTIONS = dict(duration=0.3, x0=[1.0, 0.0], process=0.02, measurement=0.01, kind="box")


def test_chunks_equal_one_batch_and_resume_skips_them(tmp_path):
    sc = oscillators()
    done = stream_runs(sc, runs=7, chunk=3, path=tmp_path / "s", seed=4, **OPTIONS)
    assert (done.computed, done.skipped) == (3, 0)
    ds = done.load()
    assert ds["run"].values.tolist() == list(range(7))
    from multihop import simulate

    ref = simulate(sc, runs=7, seed=4, record="final", **OPTIONS)
    assert np.allclose(ds["error_per_agent"].values, ref.error_norm[:, -1], rtol=1e-12)
    assert np.array_equal(ds["d_sup"].values, ref.d_sup)
    again = stream_runs(sc, runs=7, chunk=3, path=tmp_path / "s", seed=4, **OPTIONS)
    assert (again.computed, again.skipped) == (0, 3)


def test_a_store_of_another_study_is_refused(tmp_path):
    sc = oscillators()
    stream_runs(sc, runs=4, chunk=2, path=tmp_path / "s", **OPTIONS)
    with pytest.raises(InvalidInputError, match="another `seed`"):
        stream_runs(sc, runs=4, chunk=2, path=tmp_path / "s", seed=1, **OPTIONS)
    with pytest.raises(InvalidInputError, match="`record` is decided by the store"):
        stream_runs(sc, runs=4, path=tmp_path / "t", record="all", **OPTIONS)
    with pytest.raises(InvalidInputError, match="`chunk` must be an integer"):
        stream_runs(sc, runs=4, chunk=0, path=tmp_path / "t", **OPTIONS)
    with pytest.raises(InvalidInputError, match="not a store"):
        load_runs(tmp_path)


@pytest.mark.slow
def test_a_killed_1e5_run_study_resumes_to_the_same_summaries(tmp_path):
    runs, chunk = 10**5, 10**4
    killed = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import os, signal
        from multihop.examples import oscillators
        from multihop.sweeps.stream import stream_runs

        def hook(first, count):      # killed (SIGKILL: no clean-up) after the third chunk
            if first == {2 * chunk}:
                os.kill(os.getpid(), signal.SIGKILL)

        stream_runs(oscillators(), runs={runs}, chunk={chunk}, path={str(killed)!r},
                    on_chunk=hook, **{OPTIONS!r})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=600)
    assert proc.returncode == -9
    with pytest.raises(InvalidInputError, match="unfinished: 7 of 10 chunks missing"):
        load_runs(killed)
    resumed = stream_runs(oscillators(), runs=runs, chunk=chunk, path=killed, **OPTIONS)
    assert (resumed.computed, resumed.skipped) == (7, 3)
    whole = stream_runs(oscillators(), runs=runs, chunk=chunk, path=tmp_path / "whole",
                        **OPTIONS)
    a, b = load_runs(killed), load_runs(whole.path)
    assert a.sizes["run"] == runs
    for name in ("error", "error_per_agent", "d_sup", "w_sup", "delivered"):
        assert np.array_equal(a[name].values, b[name].values), name
