"""Sweeps (multihop.sweeps): definitions, bad input, Dask execution, resuming, plots, CLI.

The Dask tests share one real LocalCluster of two worker processes. The
resume tests compare an interrupted sweep (parts deleted; a client killed
mid-way; tasks lost on the cluster) with an uninterrupted one: the datasets
must be identical, and finished parts must not be recomputed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

xr = pytest.importorskip("xarray")
distributed = pytest.importorskip("distributed")

from helpers import osc_toml  # noqa: E402
from multihop import sweep  # noqa: E402
from multihop.exceptions import InvalidInputError  # noqa: E402
from multihop.io.scenario import parse_scenario  # noqa: E402
from multihop.simulation import simulate  # noqa: E402
from multihop.sweeps import (  # noqa: E402
    SweepDefinition,
    SweepError,
    load_sweep,
    parse_values,
    plot_decay_rate,
    plot_envelopes,
    plot_steady_heatmap,
    save_figures,
)
from multihop.sweeps.engine import UnfinishedSweepError, local_cluster  # noqa: E402
from multihop.sweeps.tasks import summarise  # noqa: E402

OSC = osc_toml(2.0, """seed = 3
[simulation.disturbances]
process = 0.01
measurement = 0.01
communication = 0.01
""")

# agent 'b' has no sensor and no in-neighbour: detectable only for rate < 1
LONELY = """
name = "lonely"
[plant]
A = [[-1.0, 0.0], [0.0, -3.0]]
[[agents]]
name = "a"
C = [[1.0, 0.0]]
[[agents]]
name = "b"
C = []
[network]
period = 0.1
edges = [["b", "a"]]
[design]
rate = 0.5
[simulation]
duration = 1.0
x0 = [1.0, -1.0]
"""

VARY = {"network.period": "0.1,0.2", "simulation.timing.loss": "0,0.3"}
RUNS, CHUNK, SAMPLES = 6, 2, 40


@pytest.fixture(scope="module")
def osc_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "osc.toml"
    path.write_text(OSC)
    return path


@pytest.fixture(scope="module")
def client():
    cluster = local_cluster(2)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _sweep(path, out, client, **kw):
    args = dict(runs=RUNS, samples=SAMPLES, chunk_runs=CHUNK, output=out, scheduler=client)
    args.update(kw)
    return sweep(path, VARY, **args)


@pytest.fixture(scope="module")
def reference(osc_file, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref.nc"
    ds = _sweep(osc_file, out, client)
    return ds, out


def _parts(out: Path) -> dict[str, int]:
    folder = out.with_name(out.name + ".parts")
    return {f.name: f.stat().st_mtime_ns for f in folder.glob("*.npz")}


# -- definitions and bad input ------------------------------------------------------------


@pytest.mark.parametrize(("spec", "values"), [
    ("0.05:0.5:10", [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]),
    ("log:0.001:0.1:3", [0.001, 0.01, 0.1]),
    ("0,0.1,0.3", [0, 0.1, 0.3]),
    ("0:10:6", [0, 2, 4, 6, 8, 10]),
    ("[1, 0],[0, 1]", [[1, 0], [0, 1]]),
    ([0.1, np.float64(0.2)], [0.1, 0.2]),
    (np.array([1.0, 2.0]), [1.0, 2.0]),
    ("graded, paper", ["graded", "paper"]),
])
def test_parse_values(spec, values):
    got, texts = parse_values("p", spec)
    assert got == values
    assert len(texts) == len(values)


@pytest.mark.parametrize(("spec", "match"), [
    ("", "no values given"),
    ("0.1:0.5", "cannot read the range '0.1:0.5'; write start:stop:count"),
    ("0.1:0.5:0", "is empty"),
    ("0.1:0.5:x", "count 'x' must be an integer"),
    ("a:0.5:3", "range start 'a' is not a number"),
    ("0.1:0.5:1", "count 1 but start != stop"),
    ("log:0:1:3", "log range needs start and stop > 0"),
    ("0.1,,0.2", "value 2 of the list"),
    ("0.1,0.2,0.1", "appears twice"),
    ([], "empty sequence"),
])
def test_parse_values_rejects(spec, match):
    with pytest.raises(InvalidInputError, match=match) as info:
        parse_values("network.period", spec)
    assert str(info.value).startswith("vary `network.period`:")


@pytest.mark.parametrize(("vary", "kw", "match"), [
    ({"network.perod": "0.1,0.2"}, {}, r"vary `network.perod`: unknown key `perod` at"
                                       r" `network`; allowed keys there: period, edges"),
    ({"network.period": "fast,0.2"}, {}, r"vary `network.period`: value fast: .*must be a"
                                         r" number; got a string 'fast'"),
    ({"simulation.seed": "0.5,1"}, {}, r"`simulation.seed` must be an integer"),
    ({"simulation.timing.loss": "true"}, {}, "got a boolean"),
    ({}, {}, "at least one varied parameter"),
    (["network.period"], {}, "write path=values"),
    ({"network.period": "0.05:0.5:10"}, {"runs": 0}, r"`runs` must be an integer >= 1"),
    ({"network.period": "0.1"}, {"seeds": "same"}, "`seeds` = 'same' is unknown"),
])
def test_bad_requests_are_rejected_before_any_work(osc_file, vary, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        sweep(osc_file, vary, scheduler="inline", **kw)


def test_memory_budget_names_the_parameters(osc_file):
    vary = {"network.period": "0.05:0.5:10", "simulation.timing.loss": "0,0.1,0.3"}
    defn = SweepDefinition.build(osc_file, vary, runs=1000, samples=200)
    assert defn.estimate_bytes() == 30 * (1000 * 208 * 8 + 1024)
    with pytest.raises(InvalidInputError, match=r"about 47.64 MiB \(network.period \(10\) x"
                       r" simulation.timing.loss \(3\) = 30 points x 1000 runs"):
        sweep(osc_file, vary, runs=1000, max_memory="10MB", scheduler="inline")
    with pytest.raises(InvalidInputError, match="cannot read the memory budget"):
        defn.check_memory("lots")


def test_scenario_without_simulation_is_rejected():
    import tomllib

    text = OSC.split("[simulation]")[0]
    with pytest.raises(InvalidInputError, match=r"no \[simulation\] section"):
        sweep(tomllib.loads(text), {"network.period": "0.1"}, scheduler="inline")


def test_infeasible_points_are_recorded_not_raised(tmp_path):
    import tomllib

    data = tomllib.loads(LONELY)
    ds = sweep(data, {"design.rate": "0.5,2", "simulation.timing.jitter": "0,0.02"},
               runs=2, samples=5, scheduler="inline")
    status = ds["status"].values
    assert status.tolist() == [["ok", "ok"], ["not-detectable", "not-detectable"]]
    assert "agent 'b' cannot see the mode" in str(ds["reason"].values[1, 0])
    assert np.isnan(ds["error_norm"].values[1]).all()
    assert np.isfinite(ds["certified_rate"].values[0]).all()
    # jitter = 0.06 >= period/2 at period 0.1: invalid, with the scenario's own message
    ds = sweep(data, {"simulation.timing.jitter": "0.01,0.06"}, runs=2, samples=5,
               scheduler="inline")
    assert ds["status"].values.tolist() == ["ok", "invalid"]
    assert "`simulation.timing.jitter` = 0.06 must be < period/2" in str(ds["reason"][1].values)
    # jitter > 0 cannot batch: runs are simulated one by one with seeds seed + r
    seeds = ds["seed"].values[0]
    assert seeds[1] == seeds[0] + 1
    assert np.isfinite(ds["error_norm"].values[0]).all()


def test_a_failing_computation_is_recorded(monkeypatch, osc_file):
    import multihop.simulation as sim

    real = sim.simulate

    def flaky(sc, *a, **kw):
        if sc.simulation.timing.loss > 0:
            raise RuntimeError("boom")
        return real(sc, *a, **kw)

    monkeypatch.setattr(sim, "simulate", flaky)
    ds = sweep(osc_file, {"simulation.timing.loss": "0,0.3"}, runs=2, samples=5,
               scheduler="inline")
    assert ds["status"].values.tolist() == ["ok", "error"]
    assert "simulation of runs 0..1: RuntimeError: boom" in str(ds["reason"][1].values)
    assert np.isfinite(ds["kappa"].values).all()  # the certificate still stands


def test_summaries_of_a_known_decay():
    t = np.linspace(0, 5, 501)
    err = np.vstack([3 * np.exp(-1.5 * t), 2 + 0 * t])
    s = summarise(t, err, 5.0, 0.2, 0.01)
    np.testing.assert_allclose(s["decay_rate"][0], 1.5, rtol=1e-9)
    assert np.isnan(s["decay_rate"][1])
    assert np.isnan(s["settling_time"][1])
    np.testing.assert_allclose(s["steady_max"], [3 * np.exp(-6.0), 2.0])


# -- Dask: results, seeds, resume ---------------------------------------------------------


@pytest.mark.integration
@pytest.mark.slow
def test_cluster_results_match_inline_and_a_rerun_point(reference, osc_file, tmp_path):
    ds, out = reference
    assert dict(ds.sizes) == {"period": 2, "loss": 2, "run": RUNS, "time": SAMPLES}
    assert ds["status"].values.ravel().tolist() == ["ok"] * 4
    assert not out.with_name(out.name + ".parts").exists()  # removed once written
    xr.testing.assert_identical(load_sweep(out), ds)
    inline = _sweep(osc_file, None, "inline", chunk_runs=4)  # other chunks, same numbers
    assert inline.attrs["definition"] != ds.attrs["definition"]  # chunk_runs differ
    xr.testing.assert_identical(inline.assign_attrs(ds.attrs), ds)
    # one point alone: a one-point sweep, and simulate() with the stored seed
    alone = sweep(osc_file, {"simulation.timing.loss": [0.3]}, runs=RUNS, samples=SAMPLES,
                  overrides=["network.period=0.2"], scheduler="inline")
    np.testing.assert_array_equal(alone["error_norm"].values[0],
                                  ds["error_norm"].sel(period=0.2, loss=0.3).values)
    sc = parse_scenario(OSC, overrides=["network.period=0.2", "simulation.timing.loss=0.3"])
    seed = int(ds["seed"].sel(period=0.2, loss=0.3).values[0])
    traj = simulate(sc, runs=RUNS, seed=seed, sample_times=ds["time"].values,
                    record="samples")
    last = np.r_[traj.t[1:] != traj.t[:-1], True]
    np.testing.assert_allclose(traj.stacked_error_norm[:, last],
                               ds["error_norm"].sel(period=0.2, loss=0.3).values, rtol=1e-9)
    # the bound of Theorem 1 holds along every run
    k, r = ds["kappa"], ds["certified_rate"]
    bound = k * np.exp(-r * ds["time"]) * ds["initial_error"] + ds["gamma_c"] * ds["d_sup"] \
        + ds["gamma_d"] * ds["w_sup"]
    assert bool((ds["error_norm"] <= bound * (1 + 1e-9)).all())
    assert (ds["d_sup"].sel(loss=0) > 0).all()
    assert (ds["certified_rate"] > 0.9).all()


@pytest.mark.integration
@pytest.mark.slow
def test_resume_after_deleting_parts(reference, osc_file, client, tmp_path):
    ds, _ = reference
    out = tmp_path / "s.nc"
    _sweep(osc_file, out, client, keep_parts=True)
    parts = _parts(out)
    # 2 distinct designs (the loss is a simulation setting): one certificate each
    assert len(parts) == 2 + 4 * (RUNS // CHUNK)
    gone = sorted(parts)[::3]
    for name in gone:
        (out.with_name(out.name + ".parts") / name).unlink()
    out.unlink()
    with pytest.raises(UnfinishedSweepError, match="holds an unfinished sweep: pass resume=True") \
            as caught:
        _sweep(osc_file, out, client)
    assert caught.value.folder == out.with_name(out.name + ".parts")
    with pytest.raises(InvalidInputError, match=r"another definition \(different runs\)"):
        _sweep(osc_file, out, client, resume=True, runs=RUNS + 1)
    resumed = _sweep(osc_file, out, client, resume=True, keep_parts=True)
    xr.testing.assert_identical(resumed, ds)
    xr.testing.assert_identical(load_sweep(out), load_sweep(reference[1]))
    after = _parts(out)
    assert after.keys() == parts.keys()
    assert all(after[n] == parts[n] for n in parts if n not in gone)  # not recomputed
    with pytest.raises(InvalidInputError, match=r"s\.nc' exists; pass force=True to overwrite"):
        _sweep(osc_file, out, client)


_KILLED = """
import sys, time
import multihop.sweeps.engine as engine
put = engine.FolderStore.put
def slow(self, name, arrays):
    put(self, name, arrays)
    time.sleep(0.25)
engine.FolderStore.put = slow
from multihop import sweep
sweep(sys.argv[1], {vary!r}, runs={runs}, samples={samples}, chunk_runs={chunk},
      output=sys.argv[2], scheduler=sys.argv[3])
"""


@pytest.mark.integration
@pytest.mark.slow
def test_resume_after_killing_the_client(reference, osc_file, client, tmp_path):
    ds, _ = reference
    out = tmp_path / "k.nc"
    script = tmp_path / "run.py"
    script.write_text(_KILLED.format(vary=VARY, runs=RUNS, samples=SAMPLES, chunk=CHUNK))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, str(script), str(osc_file), str(out),
                             client.scheduler.address], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    folder = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and proc.poll() is None:
        if folder.is_dir() and len(list(folder.glob("*.npz"))) >= 3:
            break
        time.sleep(0.01)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    assert not out.exists()
    before = _parts(out)
    assert 3 <= len(before) < 4 + 4 * (RUNS // CHUNK)
    resumed = _sweep(osc_file, out, client, resume=True, keep_parts=True)
    xr.testing.assert_identical(resumed, ds)
    after = _parts(out)
    assert all(after[n] == before[n] for n in before)


@pytest.mark.integration
@pytest.mark.slow
def test_worker_death_and_lost_tasks(reference, osc_file, client, tmp_path):
    ds, _ = reference
    marker = tmp_path / "died"
    patch = textwrap.dedent(f"""
        import os, multihop.simulation as sim
        real = getattr(sim, "_real_simulate", sim.simulate)
        sim._real_simulate = real
        def patched(sc, *a, **kw):
            mode = {{mode!r}}
            if mode == "die":
                try:
                    os.close(os.open({str(marker)!r}, os.O_CREAT | os.O_EXCL))
                except FileExistsError:
                    return real(sc, *a, **kw)
                os._exit(1)
            if mode == "oserror" and sc.simulation.timing.loss > 0:
                raise OSError("disk gone")
            return real(sc, *a, **kw)
        sim.simulate = patched
    """)
    restore = ("import multihop.simulation as sim\n"
               "sim.simulate = getattr(sim, '_real_simulate', sim.simulate)")
    try:
        client.run(exec, patch.format(mode="die"), {})
        out = tmp_path / "d.nc"
        died = _sweep(osc_file, out, client)
        assert marker.exists()  # a worker did die, and its task was rescheduled
        xr.testing.assert_identical(died, ds)
        client.wait_for_workers(2, timeout=30)
        client.run(exec, patch.format(mode="oserror"), {})
        out = tmp_path / "l.nc"
        with pytest.raises(SweepError, match=r"6 of 14 tasks failed on the cluster .*OSError:"
                           r" disk gone.*with resume=True"):
            _sweep(osc_file, out, client, retries=1)
        assert len(_parts(out)) == 8
    finally:
        client.run(exec, restore, {})
    resumed = _sweep(osc_file, out, client, resume=True)
    xr.testing.assert_identical(resumed, ds)


# -- plots and files ----------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.slow
def test_plots(reference, tmp_path):
    ds, _ = reference
    fig = plot_envelopes(ds)
    assert len([a for a in fig.axes if a.get_visible()]) == 4
    assert any(line.get_label() == "certified bound" for line in fig.axes[0].lines)
    ax = plot_steady_heatmap(ds, x="loss", y="period")
    assert ax.get_xlabel().startswith("loss")
    ax = plot_decay_rate(ds)
    labels = [line.get_label() for line in ax.lines]
    assert "certified rate" in labels
    assert any(lb.startswith("requested rate") for lb in labels)
    files = save_figures(ds, tmp_path / "figs")
    assert sorted(f.name for f in files) == ["sweep_decay.png", "sweep_envelopes.png",
                                             "sweep_heatmap.png"]
    with pytest.raises(InvalidInputError, match="heat map needs two swept parameters"):
        plot_steady_heatmap(ds.isel(loss=0, drop=True))  # a sweep over the period only
    with pytest.raises(InvalidInputError, match="`speed` is not a swept parameter"):
        plot_steady_heatmap(ds, x="speed", y="loss")


@pytest.mark.integration
@pytest.mark.slow
def test_zarr_output(reference, osc_file, tmp_path):
    pytest.importorskip("zarr")
    out = tmp_path / "s.zarr"
    ds = sweep(osc_file, {"simulation.timing.loss": "0"}, runs=2, samples=5, output=out,
               scheduler="inline")
    xr.testing.assert_identical(load_sweep(out), ds)


def test_output_names_are_checked(osc_file, tmp_path):
    with pytest.raises(InvalidInputError, match=r"use a '\.nc'"):
        sweep(osc_file, {"simulation.timing.loss": "0"}, output=tmp_path / "s.csv",
              scheduler="inline")
    with pytest.raises(InvalidInputError, match="no such sweep file"):
        load_sweep(tmp_path / "missing.nc")


# -- CLI ----------------------------------------------------------------------------------


@pytest.fixture
def cli(capsys):
    from multihop.cli.entry import app, main
    from multihop.cli.sweep import register

    register(app)
    register(app)  # twice is harmless

    def run(*args):
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.mark.slow
def test_cli_sweep_and_plot(cli, osc_file, tmp_path):
    out = tmp_path / "c.nc"
    code, _, err = cli("sweep", osc_file, "--vary", "network.period=0.1:0.2:2", "--vary",
                       "simulation.timing.loss=0,0.3", "--runs", 2, "--samples", 10,
                       "--scheduler", "inline", "-o", out)
    assert code == 0, err
    assert f"wrote {out}: 4 points (period 2 x loss 2) x 2 runs" in err
    assert load_sweep(out)["status"].values.ravel().tolist() == ["ok"] * 4
    code, _, err = cli("sweep-plot", out, "-o", tmp_path / "figs")
    assert code == 0, err
    assert (tmp_path / "figs" / "sweep_heatmap.png").is_file()
    code, out_text, err = cli("sweep", osc_file, "--vary", "network.period=0.05:0.5:10",
                              "--dry-run")
    assert code == 0, err
    assert out_text.startswith("10 points (period 10) x 100 runs: 10 valid")


@pytest.mark.parametrize(("args", "match"), [
    (["--vary", "network.perod=0.1,0.2"], "error: vary `network.perod`: unknown key `perod`"),
    (["--vary", "network.period=0.1:0.5"], "cannot read the range"),
    (["--vary", "network.period=0.1:0.5:0"], "is empty"),
    (["--vary", "network.period=x,y"], "must be a number; got a string 'x'"),
    (["--vary", "network.period=0.05:0.5:10", "--runs", "10000", "--max-memory", "1MB"],
     "over the memory budget of 0.95 MiB"),
    ([], "give at least one --vary"),
    (["--vary", "network.period=0.1"], "give the results file with -o"),
])
def test_cli_rejects_bad_input_in_one_line(cli, osc_file, tmp_path, args, match):
    extra = [] if "-o" in args or "give the results" in match else ["-o", tmp_path / "x.nc"]
    code, _, err = cli("sweep", osc_file, "--scheduler", "inline", *args, *extra)
    assert code == 2
    assert match in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.nc.parts").exists()


def test_cli_interrupt_says_how_to_resume(cli, osc_file, tmp_path, monkeypatch):
    import multihop.sweeps

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(multihop.sweeps, "sweep", interrupted)
    code, _, err = cli("sweep", osc_file, "--vary", "network.period=0.1", "-o",
                       tmp_path / "i.nc")
    assert code == 130  # Ctrl-C exits 130 everywhere, with one line
    assert "interrupted: the finished tasks are kept in" in err
    assert "--resume" in err
    assert len(err.strip().splitlines()) == 1
