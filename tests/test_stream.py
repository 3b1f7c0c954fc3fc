"""Streamed huge studies: chunks on disk, a killed study resumes to the same summaries."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from multihop import design
from multihop.examples import oscillators
from multihop.exceptions import InvalidInputError
from multihop.io.initial_states import save_initial_states
from multihop.sweeps.engine import local_cluster
from multihop.sweeps.stream import (
    SUMMARIES,
    chunk_summaries,
    load_runs,
    remove_store,
    store_progress,
    stream_runs,
)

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
    other = sc.replace(network=sc.network.__class__(sc.network.edges, 0.15))
    with pytest.raises(InvalidInputError, match="another `scenario_sha256`"):
        stream_runs(other, runs=4, chunk=2, path=tmp_path / "s", **OPTIONS)
    with pytest.raises(InvalidInputError, match="`chunk` must be an integer"):
        stream_runs(sc, runs=4, chunk=0, path=tmp_path / "t", **OPTIONS)
    with pytest.raises(InvalidInputError, match="not a store"):
        load_runs(tmp_path)


@pytest.mark.slow
@pytest.mark.integration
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
    a = load_runs(killed)
    assert a.sizes["run"] == runs
    assert np.array_equal(a["run"].values, np.arange(runs))
    # an uninterrupted study writes chunk_summaries of each chunk: compare the first and last
    # chunks the killed process wrote and the first and last the resumed one wrote
    sc = oscillators()
    obs = design(sc)
    for first in (0, 2 * chunk, 3 * chunk, runs - chunk):
        ref = chunk_summaries(sc, obs, chunk, first, first, None, OPTIONS)
        part = a.isel(run=slice(first, first + chunk))
        for name in SUMMARIES:
            assert np.array_equal(part[name].values, ref[name].values), (first, name)


class Killed(BaseException):
    """Stands for a kill between two chunks (not an Exception: nothing catches it)."""


def test_a_study_stopped_mid_way_resumes_to_the_same_summaries(tmp_path):
    sc = oscillators()
    path = tmp_path / "s"

    def stop(first, count):
        if first == 2:
            (path / ".chunk-000000000004.nc.abc.nc").write_bytes(b"half")  # a killed write
            raise Killed

    with pytest.raises(Killed):
        stream_runs(sc, runs=6, chunk=2, path=path, seed=1, on_chunk=stop, **OPTIONS)
    assert store_progress(path) == (2, 3)
    with pytest.raises(InvalidInputError, match="unfinished: 1 of 3 chunks missing"):
        load_runs(path)
    resumed = stream_runs(sc, runs=6, chunk=2, path=path, seed=1, **OPTIONS)
    assert (resumed.computed, resumed.skipped) == (1, 2)
    whole = stream_runs(sc, runs=6, chunk=2, path=tmp_path / "w", seed=1, **OPTIONS).load()
    a = load_runs(path)
    for name in SUMMARIES:
        assert np.array_equal(a[name].values, whole[name].values), name
    remove_store(path)
    assert not path.exists()


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_per_run_states_in_a_stream_are_the_batch_and_the_single_runs(tmp_path):
    sc = oscillators()
    rng = np.random.default_rng(5)
    X0, XH0 = rng.standard_normal((5, sc.n)), rng.standard_normal((5, sc.p, sc.n))
    file = save_initial_states(tmp_path / "starts.npz", x0=X0, xhat0=XH0)
    kw = dict(OPTIONS, deterministic=True)
    ds = stream_runs(sc, runs=5, chunk=2, path=tmp_path / "s", seed=9, initial_states=file,
                     **kw).load()
    from multihop import simulate

    ref = simulate(sc, runs=5, seed=9, record="final", **{**kw, "x0": X0, "xhat0": XH0})
    assert np.array_equal(ds["error_per_agent"].values, ref.error_norm[:, -1])
    for r in (0, 4):
        one = simulate(sc, seed=9 + r, record="final", **{**kw, "x0": X0[r], "xhat0": XH0[r]})
        assert np.array_equal(ds["error_per_agent"].values[r], one.error_norm[0, -1])
    e0 = np.sqrt(((X0[:, None, :] - XH0) ** 2).sum(axis=(1, 2)))
    assert np.array_equal(ds["initial_error"].values, e0)
    # a spread: the same numbers whatever the chunking
    a = stream_runs(sc, runs=5, chunk=2, path=tmp_path / "a", initial_spread=["error=normal:1"],
                    **kw).load()
    b = stream_runs(sc, runs=5, chunk=5, path=tmp_path / "b", initial_spread=["error=normal:1"],
                    **kw).load()
    assert np.array_equal(a["error"].values, b["error"].values)
    assert np.unique(a["initial_error"].values).size == 5
    with pytest.raises(InvalidInputError, match="another `initial`"):
        stream_runs(sc, runs=5, chunk=2, path=tmp_path / "a",
                    initial_spread=["error=normal:2"], **kw)


@pytest.mark.parametrize(("kw", "match"), [
    (dict(x0=np.zeros((4, 2))), r"`x0` of shape \(4, 2\) gives one per run: pass per-run"),
    (dict(workers=0), "`workers` must be an integer >= 1"),
    (dict(scheduler="nowhere"), "is not an address"),
    (dict(initial_spread=["x0=normal:0"]), "the scale must be a finite number > 0"),
    (dict(jitter=0.01), "a streamed study needs jitter = 0"),
    (dict(hold_step=0.03), "hold_step"),
])
def test_bad_stream_requests(tmp_path, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        stream_runs(oscillators(), runs=4, path=tmp_path / "s", **{**OPTIONS, **kw})
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
@pytest.mark.integration
def test_a_stream_on_a_dask_cluster_equals_the_one_in_process(tmp_path):
    distributed = pytest.importorskip("distributed")
    sc = oscillators()
    kw = dict(OPTIONS, deterministic=True, initial_spread=["x0=uniform:1"])
    here = stream_runs(sc, runs=9, chunk=2, path=tmp_path / "here", **kw).load()
    with local_cluster(2) as cluster, \
            distributed.Client(cluster) as client:
        seen = []
        done = stream_runs(sc, runs=9, chunk=2, path=tmp_path / "dask", scheduler=client,
                           on_chunk=lambda f, c: seen.append(f), **kw)
    assert (done.computed, sorted(seen)) == (5, [0, 2, 4, 6, 8])
    there = done.load()
    for name in SUMMARIES:
        assert np.array_equal(here[name].values, there[name].values), name


# -- multihop sweep --store ---------------------------------------------------------------


def _scenario_file(tmp_path):
    from helpers import osc_toml

    scen = tmp_path / "osc.toml"
    scen.write_text(osc_toml(0.3, "[simulation.disturbances]\nprocess = 0.02\n"))
    return scen


def test_cli_store_checks_before_any_work(cli, tmp_path):
    scen, store = _scenario_file(tmp_path), tmp_path / "study"
    base = ("sweep", scen, "--store", store, "--runs", 7, "--chunk-runs", 3)
    code, out, _ = cli(*base, "--dry-run")
    assert code == 0
    assert "a streamed study of 7 runs in 3 chunks of 3" in out
    for extra, match in ((("--vary", "network.period=0.1,0.2"), "leave out --vary"),
                         (("-o", tmp_path / "x.nc"), "leave out -o"),
                         (("--initial-spread", "x0=normal"), "cannot read it"),
                         (("--initial-states", tmp_path / "none.npz"), "does not exist"),
                         (("--runs", 0), "`--runs` must be an integer >= 1"),
                         (("--set", "simulation.timing.jitter=0.01"),
                          "a streamed study needs jitter = 0 (simulation.timing.jitter")):
        code, _, err = cli(*base, *extra)
        assert code == 2
        assert match in err
        assert len(err.strip().splitlines()) == 1
    assert not store.exists()


@pytest.mark.slow
def test_cli_streams_a_study_to_a_store(cli, tmp_path):
    scen, store = _scenario_file(tmp_path), tmp_path / "study"
    base = ("sweep", scen, "--store", store, "--runs", 7, "--chunk-runs", 3, "--scheduler",
            "inline")
    code, _, err = cli(*base, "--initial-spread", "error=normal:0.5")
    assert code == 0, err
    assert f"wrote {store}: 7 runs in 3 chunks (3 computed, 0 found on disk)" in err
    ds = load_runs(store)
    assert ds.sizes["run"] == 7
    assert np.unique(ds["initial_error"].values).size == 7
    code, _, err = cli(*base, "--initial-spread", "error=normal:0.5")
    assert code == 2
    assert "holds a streamed study (3 of 3 chunks done): pass --resume" in err
    code, _, err = cli(*base, "--initial-spread", "error=normal:0.5", "--resume", "--json")
    assert code == 0
    assert "(0 computed, 3 found on disk)" in err
    code, _, err = cli(*base, "--resume")
    assert code == 2
    assert "holds a study with another `initial`" in err
    code, _, err = cli(*base, "--force")
    assert code == 0
    assert "(3 computed, 0 found on disk)" in err
    assert np.unique(load_runs(store)["initial_error"].values).size == 1
