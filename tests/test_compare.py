"""``multihop.compare`` and ``multihop compare``: same seeds, same noise, honest numbers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import shared_sensor
from multihop import examples
from multihop.baselines.comparison import (
    compare,
    compare_periods,
    load_comparison,
    parse_methods,
    save_comparison,
    summary,
)
from multihop.cli.entry import main
from multihop.exceptions import InvalidInputError
from multihop.io.scenario import example_scenario, example_text
from multihop.simulation import Overrides, simulate

X0 = [1.0, 0.5, -1.0, 0.5]
NOISE = {"process": 0.0179, "measurement": 0.0179, "communication": 0.01, "kind": "gaussian"}
KEYS = {"rmse", "rmse_normalised", "rmse_noise", "decay_rate", "ultimate_bound",
        "time_to_1_percent", "disagreement", "messages_per_second", "floats_per_message",
        "bits_per_second", "stable"}


def _compare(sc, methods, runs=2, window=0.5, **over):
    kw = {"duration": 2.0, "x0": X0, "hold_step": 0.001, **NOISE, **over}
    return compare(sc, methods, runs=runs, window=window, overrides=Overrides(**kw))


@pytest.fixture(scope="module")
def small():
    return _compare(examples.paper(), "hybrid,kalman,kalman-sampled,dt-multihop,kcf,kim-shim",
                    runs=3)


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_hybrid_numbers_are_simulates(small):
    sc = examples.paper()
    tr = simulate(sc, runs=3, duration=2.0, x0=X0, hold_step=0.001,
                  sample_times=small["time"].values, record="samples", **NOISE)
    t = tr.t
    keep = np.r_[t[1:] != t[:-1], True]          # after the jump where a sample is a jump
    norms = tr.error_norm[:, keep]
    np.testing.assert_array_equal(small["error"].sel(estimator="hybrid").values, norms)
    late = small["time"].values >= 1.0
    rmse = np.mean(np.sqrt(np.mean(norms[:, late] ** 2, axis=1)))
    assert small["rmse"].sel(estimator="hybrid").item() == rmse
    assert small["run"].values.tolist() == [0, 1, 2]


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_every_method_sees_the_same_plant(small):
    """Same x0, same process noise: the centralised errors differ only by the estimate."""
    e = small["error"].values
    assert np.all(np.isfinite(e))
    assert e.shape == (6, 3, small.sizes["time"], 4)
    # at t = 0 every distributed method has the same initial error |x0 - xhat0|
    np.testing.assert_allclose(e[:, :, 0], np.linalg.norm(X0))


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_json_is_valid_and_complete(small):
    table = summary(small)
    text = json.dumps(table, allow_nan=False)
    assert "Infinity" not in text
    assert "NaN" not in text
    methods = table["methods"]
    assert list(methods) == ["hybrid", "kalman", "kalman-sampled", "dt-multihop", "kcf",
                             "kim-shim"]
    for row in methods.values():
        assert set(row) >= KEYS
        assert isinstance(row["stable"], bool)
        assert row["stable"] or row["reason"]
    assert methods["kalman"]["rmse_normalised"] == 1.0
    assert methods["kalman"]["bits_per_second"] is None          # continuous: null, not inf
    hyb = methods["hybrid"]
    assert hyb["messages_per_second"] == pytest.approx(4 / 0.1)   # |E| / T
    assert hyb["floats_per_message"] == 4                         # the runtime sends n floats
    assert hyb["bits_per_second"] == pytest.approx(40 * 8 * (28 + 27 + 4 * 8 + 32))
    assert methods["kalman-sampled"]["disagreement"] == 0.0
    # the noise-driven part: kalman's transient is over at once, the hybrid observer's is not
    assert methods["kalman"]["rmse_noise"] == pytest.approx(methods["kalman"]["rmse"], rel=1e-3)
    assert methods["hybrid"]["rmse_noise"] < methods["hybrid"]["rmse"]


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_netcdf_roundtrip(small, tmp_path):
    path = save_comparison(small, tmp_path / "cmp.nc")
    back = load_comparison(path)
    np.testing.assert_array_equal(back["error"].values, small["error"].values)
    assert summary(back) == summary(small)
    (tmp_path / "bad.nc").write_bytes(b"")
    import xarray as xr

    xr.Dataset({"a": (("x",), [1.0])}).to_netcdf(tmp_path / "other.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="not a multihop comparison"):
        load_comparison(tmp_path / "other.nc")


def test_bad_requests_name_the_field():
    sc = examples.paper()
    with pytest.raises(ValueError, match="unknown method 'kalmann'"):
        parse_methods("hybrid,kalmann")
    with pytest.raises(ValueError, match=r"`window`"):
        _compare(sc, "kalman", window=0.0)
    with pytest.raises(ValueError, match=r"simulation\.timing\.jitter"):
        _compare(sc, "kalman", jitter=0.5)


def test_settings_are_one_typed_overrides():
    sc = examples.paper()
    with pytest.raises(ValueError, match=r"`overrides` must be a multihop\.simulation\.Overrides"):
        compare(sc, "kalman", runs=1, overrides={"duration": 0.5})  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="unexpected keyword argument 'duration'"):
        compare(sc, "kalman", runs=1, duration=0.5)  # type: ignore[call-arg]
    a = _compare(sc, "kalman", runs=1, duration=0.5)
    b = _compare(sc, "kalman", runs=1, duration=0.5, seed=0)
    assert a["rmse"].item() == b["rmse"].item()
    assert a.attrs["hold_step"] == 0.001
    assert a["time"].values[-1] == 0.5


def test_noise_free_scenario_gets_the_papers_noise():
    ds = compare(example_scenario("paper"), "kalman", runs=1, overrides=Overrides(duration=0.5))
    assert "paper's noisy case" in ds.attrs["notes"]
    assert ds["rmse"].item() > 0


def test_infeasible_hybrid_is_reported_not_raised():
    from multihop.examples import PAPER_A, PAPER_EDGES
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    ags = (Agent("1", [[1.0, 0, 0, 0]]), *(Agent(str(i), []) for i in (2, 3, 4)))
    sc = Scenario(Plant(PAPER_A), ags, Network(PAPER_EDGES, 0.1), DesignSpec(1.0))   # x3, x4 unseen
    ds = _compare(sc, "hybrid,kalman-sampled", runs=1, duration=0.5)
    table = summary(ds)["methods"]
    assert not table["hybrid"]["stable"]
    assert "no hybrid design" in table["hybrid"]["reason"]
    assert table["hybrid"]["rmse"] is None


@pytest.mark.slow  # a period sweep (~4 s)
def test_period_sweep_marks_the_pathological_period():

    sw = compare_periods(shared_sensor(1.0), [1.0, math.pi], "hybrid,dt-multihop", runs=1,
                         min_periods=8, overrides=Overrides(x0=X0, duration=10.0,
                                                            hold_step=0.01, **NOISE))
    stable = sw["stable"].sel(estimator="dt-multihop").values.tolist()
    assert stable == [1, 0]
    assert sw["stable"].sel(estimator="hybrid").values.tolist() == [1, 1]
    assert np.all(sw["decay_rate"].sel(estimator="hybrid").values >= 1.0)


# -- CLI -------------------------------------------------------------------------------------
@pytest.fixture
def paper_file(tmp_path):
    path = tmp_path / "paper.toml"
    path.write_text(example_text("paper"))
    return path


@pytest.mark.slow  # the CLI over every estimator, figures (~5 s)
def test_cli_json_output_and_figures(capsys, paper_file, tmp_path):
    out, figs = tmp_path / "cmp.nc", tmp_path / "figs"
    code = main(["compare", str(paper_file), "--methods", "hybrid,kalman,dt-multihop",
                 "--runs", "2", "-o", str(out), "--json", "--plot", str(figs), "--periods",
                 "0.1,pi/8", "--period-runs", "1", "--set", "simulation.duration=1"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    table = json.loads(stdout)
    assert set(table["methods"]) == {"hybrid", "kalman", "dt-multihop"}
    assert load_comparison(out).sizes["run"] == 2
    assert sorted(p.name for p in figs.iterdir()) == [
        "compare_envelopes.png", "compare_pareto.png", "compare_periods.png"]


def test_cli_table_and_errors(capsys, paper_file, tmp_path):
    code = main(["compare", str(paper_file), "--methods", "kalman,kcf", "--runs", "1",
                 "--set", "simulation.duration=0.5"])
    stdout, _ = capsys.readouterr()
    assert code == 0
    assert "kcf" in stdout
    assert "bit/s" in stdout
    for args, match in ((["--methods", "foo"], "unknown method 'foo'"),
                        (["--set", "simulation.timing.jitter=0.5"], "simulation.timing.jitter"),
                        (["--plot", str(tmp_path), "--periods", "0.1,x"], "--periods")):
        code = main(["compare", str(paper_file), "--runs", "1", *args])
        _, err = capsys.readouterr()
        assert code == 2
        assert match in err
        assert "Traceback" not in err
    (tmp_path / "exists.nc").write_text("")
    code = main(["compare", str(paper_file), "-o", str(tmp_path / "exists.nc")])
    _, err = capsys.readouterr()
    assert code == 2
    assert "--force" in err


# -- Monte Carlo checks ----------------------------------------------------------------------
@pytest.mark.slow
def test_kalman_is_a_lower_bound_in_noisy_runs():
    ds = _compare(examples.paper(), "hybrid,kalman,kalman-sampled,dt-multihop,kcf,kim-shim,"
                  "kim-shim-predictive", runs=8, duration=10.0)
    table = summary(ds)["methods"]
    best = table["kalman"]["rmse"]
    se = ds["error"].sel(estimator="kalman").values
    late = ds["time"].values >= 5.0
    per_run = np.sqrt(np.mean(se[:, late] ** 2, axis=1)).mean(axis=-1)
    tol = 3 * per_run.std(ddof=1) / math.sqrt(per_run.size)     # Monte Carlo tolerance
    for name, row in table.items():
        if name != "kalman" and row["rmse"] is not None:
            assert best <= row["rmse"] + tol, name


@pytest.mark.slow
@pytest.mark.integration
def test_twenty_agent_ring():
    ds = compare(example_scenario("ring20"), runs=2, overrides=Overrides(duration=3.0))
    table = summary(ds)["methods"]
    assert ds.sizes["agent"] == 20
    assert table["hybrid"]["messages_per_second"] == pytest.approx(
        len(example_scenario("ring20").network.edges) / 0.1)
    json.dumps(table, allow_nan=False)
    assert all(np.isfinite(ds["error"].sel(estimator=m).values).all()
               for m in ("hybrid", "kalman", "dt-multihop", "kcf"))


@pytest.mark.slow  # the docs page runs comparisons (~2 s)
def test_docs_page_examples():
    """The ``>>>`` examples of docs/compare.md (pathological sampling at T = pi) run."""
    import doctest
    from pathlib import Path

    page = Path(__file__).resolve().parents[1] / "docs" / "compare.md"
    res = doctest.testfile(str(page), module_relative=False, optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0
    assert res.failed == 0


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_netcdf_labels_booleans_and_structured_diagnostics(small, tmp_path):
    """Every variable has units and a long name; stable is boolean; diagnostics are typed."""
    path = save_comparison(small, tmp_path / "c.nc")
    ds = load_comparison(path)
    for name in [*ds.data_vars, *ds.coords]:
        assert ds[name].attrs.get("units"), name
        assert ds[name].attrs.get("long_name"), name
    assert ds["stable"].dtype == bool
    assert ds["reaches_rate"].dtype == bool
    assert "diagnostics" not in ds.data_vars
    assert float(ds.attrs["diagnostics.kcf.radius"]) < 1
    assert list(ds.attrs["diagnostics.hybrid.hops"]) == [1, 2, 1, 2]
    table = summary(ds)["methods"]
    assert table["kcf"]["diagnostics"]["radius"] == pytest.approx(
        float(small.attrs["diagnostics.kcf.radius"]))


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_transient_and_steady_state_are_split_at_the_certified_settling_time(small):
    t = summary(small)
    settle = t["settling_time"]
    kappa = small.attrs["diagnostics.hybrid.kappa"]
    rate = small.attrs["diagnostics.hybrid.certified_rate"]
    # the 2 s run is shorter than ln(100 kappa) / rate: the steady state starts 80 % in
    assert math.log(kappa / 0.01) / rate > 2.0
    assert settle == pytest.approx(1.6)
    assert "run longer" in small.attrs["notes"]
    h = t["methods"]["hybrid"]
    assert h["rmse_transient"] > h["rmse_steady"]
    assert t["methods"]["hybrid"]["reaches_rate"]
    assert t["methods"]["hybrid"]["rate"] >= 1.0


@pytest.mark.slow  # the `small` comparison fixture (~2 s)
def test_kim_shim_is_not_called_stable_when_its_error_does_not_converge(small):
    row = summary(small)["methods"]["kim-shim"]
    assert row["stable"] is False
    assert "does not converge" in row["reason"]
    assert row["diagnostics"]["forcing_gain"] > 0


@pytest.mark.slow
def test_a_noisy_link_is_seen_by_every_method():
    sc = examples.paper()
    over = Overrides(duration=1.0, x0=X0, hold_step=0.001, **NOISE)
    a = compare(sc, "hybrid,kcf", runs=2, overrides=over)
    same = compare(sc, "hybrid,kcf", runs=2, link_noise={("1", "2"): 1.0}, overrides=over)
    assert np.array_equal(a["error"].values, same["error"].values)
    loud = compare(sc, "hybrid,kcf", runs=2, link_noise={("1", "2"): 10.0}, overrides=over)
    assert np.all(loud["rmse_steady"].values > a["rmse_steady"].values)
    with pytest.raises(InvalidInputError, match="link_noise"):
        compare(sc, "kcf", runs=1, link_noise={("2", "1"): 2.0}, overrides=over)


@pytest.mark.slow
def test_hybrid_noise_is_a_method_of_its_own():
    sc = examples.paper()
    ds = _compare(sc, "hybrid,hybrid-noise", duration=4.0)
    t = summary(ds)["methods"]
    assert t["hybrid-noise"]["stable"]
    assert t["hybrid-noise"]["reaches_rate"]
    pred, pred0 = (t["hybrid-noise"]["diagnostics"]["stationary_rms"],
                   t["hybrid"]["diagnostics"]["stationary_rms"])
    assert pred < 0.5 * pred0
    assert t["hybrid-noise"]["diagnostics"]["stationary_rms_default"] == pytest.approx(pred0)


def test_every_method_loses_the_messages_the_simulator_loses():
    from multihop import design
    from multihop.baselines import build_problem

    sc = examples.paper()
    over = Overrides(duration=1.0, x0=X0, hold_step=0.001, loss=0.3, **NOISE)
    pb = build_problem(sc, 3, over)
    tr = simulate(sc, design(sc), runs=3, **over.keywords())
    assert pb.noisy.delivered is not None
    assert pb.noisy.delivered.sum(axis=(1, 2)).tolist() == tr.messages_delivered.tolist()
    ds = compare(sc, "kcf", runs=1, overrides=over)
    assert "message loss 0.3" in ds.attrs["notes"]
    assert np.all(np.isfinite(ds["error"].values))


class _HybridEvents:
    """The hybrid observer written as an event method: its flow, and its jumps at arrivals."""

    def __init__(self, pb, real, mats):
        from multihop.baselines._common import HeldSystem
        from multihop.baselines.events import plant_at

        self.real, self.mats = real, mats
        self.sys = HeldSystem(mats.A, mats.K, mats.A[None] - mats.K, mats.B)
        self.into = [np.flatnonzero(mats.receivers == i) for i in range(mats.p)]
        self.at = plant_at(mats.A)
        self.pending = {}

    def flow(self, xh, g, offset, s):
        r = self.real
        return self.sys.step(xh, self.at(r.x[:, g], r.d0[:, g], offset), r.d0[:, g],
                             r.dm[:, g], s)[0]

    def instant(self, xh, ev):
        out = xh.copy()
        for i, k in ev.fires:
            e = self.into[i]
            msg = xh[:, self.mats.senders[e]] + self.real.w[ev.runs, k][:, e]
            ok = None if self.real.delivered is None else self.real.delivered[ev.runs, k][:, e]
            self.pending[i, k, tuple(ev.runs)] = (msg, ok)
        for i, k in ev.arrivals:
            msg, ok = self.pending.pop((i, k, tuple(ev.runs)))
            out = out + (self.mats.jump(xh, self.into[i], msg, ok) - xh)
        return out


@pytest.mark.parametrize("timing", [{"jitter": 0.01, "delay": 0.004, "loss": 0.2},
                                    {"delay": 0.02, "loss": 0.1}])
def test_the_event_schedule_is_the_simulators(timing):
    """The shared schedule, realisation and event march reproduce simulate() under imperfections."""
    from multihop import design
    from multihop.baselines import build_problem
    from multihop.baselines.events import march_events
    from multihop.simulation import ObserverMatrices

    sc = examples.paper()
    d = design(sc)
    over = Overrides(duration=0.8, x0=X0, hold_step=0.001, **NOISE, **timing)
    pb = build_problem(sc, 2, over)
    assert pb.schedule is not None
    xh0 = np.broadcast_to(pb.xhat0, (2, *pb.xhat0.shape))
    mine = march_events(pb.hold_step, pb.steps, pb.record, pb.schedule, pb.noisy.x, xh0,
                        _HybridEvents(pb, pb.noisy, ObserverMatrices.from_design(d)))
    for r in range(2):
        tr = simulate(sc, d, runs=1, sample_times=pb.times, record="samples",
                      **{**over.keywords(), "seed": r})
        keep = np.r_[tr.t[1:] != tr.t[:-1], True]
        np.testing.assert_allclose(mine[r], tr.error[0, keep], rtol=0, atol=1e-9)


def test_the_event_march_is_the_synchronous_march_on_a_synchronous_schedule():
    import dataclasses

    from multihop.baselines import build_problem, kcf, kim_shim
    from multihop.baselines.events import Schedule
    from multihop.gains import design
    from multihop.simulation import ObserverMatrices

    sc = examples.paper()
    pb = build_problem(sc, 2, Overrides(duration=0.6, x0=X0, hold_step=0.001, loss=0.3,
                                        **NOISE))
    T = pb.period
    fire = np.array([[[(k + 1) * T - pb.settings.spec.timer0] * sc.p
                      for k in range(pb.rounds)]] * 2)
    ev = dataclasses.replace(pb, schedule=Schedule(fire, 0.0, 0.0))
    g = kcf.kcf_gains(pb)
    np.testing.assert_array_equal(kcf._simulate(pb, g, pb.noisy), kcf._simulate(ev, g, ev.noisy))
    d = design(sc)
    mats = ObserverMatrices.from_design(d)
    ks = kim_shim.design_kim_shim(pb, d)
    np.testing.assert_allclose(kim_shim._simulate(pb, mats, ks, pb.noisy, "zoh"),
                               kim_shim._simulate(ev, mats, ks, ev.noisy, "zoh"), atol=1e-12)


@pytest.mark.slow
def test_every_method_runs_under_jitter_delay_and_loss():
    sc = examples.paper()
    timing = {"jitter": 0.01, "delay": 0.005, "loss": 0.2}
    ds = _compare(sc, "hybrid,kalman,kalman-sampled,dt-multihop,kcf,kim-shim", runs=2,
                  duration=1.0, **timing)
    assert np.all(np.isfinite(ds["error"].values))
    line = dict(zip(ds["estimator"].values.tolist(), ds["imperfections"].values.tolist(),
                    strict=True))
    assert "no network" in line["kalman"]
    assert "jitter 0.01 s, delay 0.005 s, loss 0.2" in line["kcf"]
    assert "jitter 0.01" in ds.attrs["notes"]
    assert ds["imperfections"].attrs["long_name"]
    t = summary(ds)["methods"]
    assert t["dt-multihop"]["imperfections"] == line["dt-multihop"]
    assert t["hybrid"]["diagnostics"].get("stationary_rms") is None   # synchronous only
    # the hybrid numbers are simulate's, one seed at a time (its jitter draws)
    tr = simulate(sc, runs=1, sample_times=ds["time"].values, record="samples", duration=1.0,
                  x0=X0, hold_step=0.001, seed=1, **NOISE, **timing)
    keep = np.r_[tr.t[1:] != tr.t[:-1], True]
    np.testing.assert_array_equal(ds["error"].sel(estimator="hybrid").values[1],
                                  tr.error_norm[0, keep])
    # the noise-free kalman filter does not see the network: the same as without imperfections
    ref = _compare(sc, "kalman", runs=2, duration=1.0)
    np.testing.assert_array_equal(ds["error"].sel(estimator="kalman").values,
                                  ref["error"].sel(estimator="kalman").values)
