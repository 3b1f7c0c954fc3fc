"""Per-run initial states: the file reader, the spreads, sweeps and ``multihop simulate``.

A batch whose runs start from their own states must equal the single runs
(bitwise with ``deterministic=True``), whether the states come from a file or
from a spread drawn from each run's seed, and whatever the chunking.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from helpers import osc_toml
from multihop.exceptions import InvalidInputError
from multihop.io.initial_states import InitialStates, load_initial_states, save_initial_states
from multihop.io.scenario import parse_scenario
from multihop.simulation import simulate
from multihop.sweeps import SweepDefinition, sweep
from multihop.sweeps.initial import RunStarts, Spread
from multihop.sweeps.tasks import simulate_chunk

OSC = osc_toml(0.6, """seed = 3
[simulation.disturbances]
process = 0.01
measurement = 0.01
communication = 0.01
""")
DATA = tomllib.loads(OSC)
SC = parse_scenario(DATA, "osc")
RUNS = 4


def _rows(runs=RUNS, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((runs, SC.n)), rng.standard_normal((runs, SC.p, SC.n))


@pytest.fixture
def starts_file(tmp_path):
    X0, XH0 = _rows()
    return save_initial_states(tmp_path / "starts.npz", x0=X0, xhat0=XH0), X0, XH0


# -- the reader ---------------------------------------------------------------------------


def test_npz_and_csv_round_trip(tmp_path, starts_file):
    path, X0, XH0 = starts_file
    st = load_initial_states(path, n=SC.n, p=SC.p, runs=RUNS)
    assert np.array_equal(st.x0, X0)
    assert np.array_equal(st.xhat0, XH0)
    assert st.runs == RUNS
    assert not st.x0.flags.writeable
    csv = tmp_path / "x0.csv"
    csv.write_text("# one run per line\n" + "\n".join(",".join(repr(float(v)) for v in row)
                                                       for row in X0) + "\n")
    from_csv = load_initial_states(csv, n=SC.n, p=SC.p)
    assert np.array_equal(from_csv.x0, X0)
    assert from_csv.xhat0 is None
    assert st.digest() != from_csv.digest()
    assert st.rows(1, 3).digest() == InitialStates(X0[1:3], XH0[1:3]).digest()


def _npz(tmp_path, **arrays):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(("make", "match"), [
    (lambda t: _npz(t, x0=np.full((3, 2), np.nan)),
     r"`x0` in 'bad.npz' holds 6 NaN or infinite value\(s\) \(the first at index \(0, 0\)\);"
     " every initial state must be finite"),
    (lambda t: _npz(t, xhat0=np.array([[[0.0, np.inf], [0, 0]]])),
     r"`xhat0` in 'bad.npz' holds 1 NaN .* index \(0, 0, 1\)"),
    (lambda t: _npz(t, x0=np.zeros((3, 5))),
     r"`x0` in 'bad.npz' has 5 columns; the plant has n = 2 states: give shape \(runs, 2\)"),
    (lambda t: _npz(t, x0=np.zeros(2)), r"`x0` in 'bad.npz' has shape \(2,\); expected"
                                        r" \(runs, n\), one row per run"),
    (lambda t: _npz(t, xhat0=np.zeros((3, 3, 2))),
     r"`xhat0` in 'bad.npz' has shape \(3, 3, 2\); expected \(runs, p, n\) = \(3, 2, 2\)"),
    (lambda t: _npz(t, x0=np.zeros((3, 2)), xhat0=np.zeros((2, 2, 2))),
     "`x0` has 3 rows and `xhat0` 2; give one row per run in both"),
    (lambda t: _npz(t, x0=np.zeros((3, 2)), seed=np.arange(3)),
     "holds the array `seed`; an initial-states file holds only x0"),
    (lambda t: _npz(t), "gives neither `x0` .* nor `xhat0`"),
    (lambda t: _npz(t, x0=np.zeros((5, 2))),
     "'bad.npz' gives 5 runs; the study has runs = 3: give one row per run"),
    (lambda t: t / "missing.npz", "the initial-states file .*missing.npz' does not exist"),
    (lambda t: t / "starts.json", r"the file must end in \.npz or \.csv"),
    (lambda t: (t / "bad.npz").write_bytes(b"not a zip") and t / "bad.npz",
     "cannot read 'bad.npz' as NPZ"),
    (lambda t: (t / "bad.csv").write_text("1.0, x\n") and t / "bad.csv",
     "cannot read 'bad.csv' as CSV"),
    (lambda t: (t / "bad.csv").write_text("1.0, 2.0\n1.0\n") and t / "bad.csv",
     "cannot read 'bad.csv' as CSV"),
])
def test_bad_files_name_the_field_and_the_fix(tmp_path, make, match):
    with pytest.raises(InvalidInputError, match=match) as err:
        load_initial_states(make(tmp_path), n=2, p=2, runs=3)
    assert err.value.field == "initial_states"


def test_save_refuses_other_suffixes_and_existing_files(tmp_path, starts_file):
    path, X0, _ = starts_file
    with pytest.raises(InvalidInputError, match=r"written as \.npz"):
        save_initial_states(tmp_path / "s.csv", x0=X0)
    with pytest.raises(InvalidInputError, match="exists"):
        save_initial_states(path, x0=X0)


# -- spreads ------------------------------------------------------------------------------


@pytest.mark.parametrize(("spread", "match"), [
    ("error=normal", "cannot read it"),
    ("speed=normal:1", "unknown name 'speed'"),
    ("x0=cauchy:1", "unknown law 'cauchy'"),
    ("x0=normal:-1", "the scale must be a finite number > 0"),
    ("x0=normal:big", "the scale 'big' is not a number"),
    (["x0=normal:1", "x0=uniform:1"], "initial spread of `x0` given twice"),
    (["error=normal:1", "xhat0=uniform:1"], "`error` and `xhat0` both set the estimates"),
])
def test_bad_spreads(spread, match):
    with pytest.raises(InvalidInputError, match=match) as err:
        RunStarts.build(spread=spread)
    assert err.value.field == "initial_spread"


def test_spreads_are_per_run_and_do_not_depend_on_the_chunking():
    starts = RunStarts.build(spread=["x0=uniform:0.5", "error=normal:0.1"])
    x0, xhat0 = np.array([1.0, 0.0]), np.zeros((2, 2))
    X0, XH0 = starts.starts(x0, xhat0, seeds=[10, 11, 12])
    assert np.all(np.abs(X0 - x0) <= 0.5)
    assert not np.array_equal(X0[0], X0[1])
    for r, seed in enumerate([10, 11, 12]):
        one = starts.starts(x0, xhat0, seeds=[seed])
        assert np.array_equal(one[0][0], X0[r])
        assert np.array_equal(one[1][0], XH0[r])
    # error=normal:s is the law of x0 - xhat0_i
    X0, XH0 = RunStarts.build(spread="error=normal:0.1").starts(x0, xhat0, np.arange(2000))
    e = X0[:, None, :] - XH0
    assert np.array_equal(X0, np.broadcast_to(x0, X0.shape))
    assert abs(e.std() - 0.1) < 0.005
    assert abs(e.mean()) < 0.005
    assert str(Spread.parse(" error = normal : 0.1")) == "error=normal:0.1"


# -- sweeps -------------------------------------------------------------------------------


def _chunk(starts, seed0, runs):
    grid = np.linspace(0.0, 0.6, 7)
    return simulate_chunk(DATA, (), "osc", seed0, runs, grid, 0.2, 0.01, starts)


@pytest.mark.parametrize("kind", ["file", "spread"])
def test_a_batch_with_per_run_states_is_bitwise_the_single_runs(starts_file, kind):
    path, X0, XH0 = starts_file
    starts = RunStarts.build(path) if kind == "file" else \
        RunStarts.build(spread=["x0=normal:1", "error=uniform:0.5"])
    batch = _chunk(starts, 100, RUNS)
    assert str(batch["status"]) == "ok", batch["reason"]
    for r in range(RUNS):
        one = _chunk(starts.rows(r, r + 1), 100 + r, 1)
        for key in ("error_norm", "steady_mean", "decay_rate", "d_sup", "initial_error"):
            assert np.array_equal(batch[key][r], one[key][0], equal_nan=True), key
    if kind == "file":
        e0 = np.sqrt(((X0[:, None, :] - XH0) ** 2).sum(axis=(1, 2)))
        assert np.array_equal(batch["initial_error"], e0)
    # the same run by simulate() itself: the final error, to rounding
    sx, sxh = starts.starts(SC.simulation.x0, np.zeros((SC.p, SC.n)),
                            100 + np.arange(RUNS))
    for r in (0, RUNS - 1):
        ref = simulate(SC, seed=100 + r, x0=sx[r], xhat0=sxh[r], record="final",
                       deterministic=True)
        assert np.allclose(batch["error_norm"][r, -1], ref.stacked_error_norm[0, -1],
                           rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_a_sweep_from_a_file_and_a_spread(starts_file):
    path, _X0, _XH0 = starts_file
    vary = {"simulation.timing.loss": [0.0, 0.5]}
    a = sweep(DATA, vary, runs=RUNS, samples=7, chunk_runs=3, scheduler="inline",
              initial_states=path, initial_spread=["x0=normal:0.1"])
    b = sweep(DATA, vary, runs=RUNS, samples=7, chunk_runs=1, scheduler="inline",
              initial_states=path, initial_spread=["x0=normal:0.1"])
    assert a["status"].values.tolist() == ["ok", "ok"]
    for name in ("error_norm", "initial_error", "steady_mean", "d_sup"):
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name
    plain = sweep(DATA, vary, runs=RUNS, samples=7, scheduler="inline")
    assert np.unique(plain["initial_error"].values).size == 1
    assert np.unique(a["initial_error"].values[0]).size == RUNS
    assert '"spread": ["x0=normal:0.1"]' in a.attrs["definition"]


def test_a_sweep_over_x0_entries_varies_the_points():
    ds = sweep(DATA, ["simulation.x0[0]=0:1:3"], runs=2, samples=5, scheduler="inline")
    assert ds["x0"].values.tolist() == [0, 0.5, 1]
    e0 = ds["initial_error"].values                                # (points, runs)
    assert np.allclose(e0[:, 0], [0.0, 0.5 * np.sqrt(2), np.sqrt(2)])


def test_a_sweep_checks_the_file_before_any_work(tmp_path, starts_file):
    path, _X0, _ = starts_file
    with pytest.raises(InvalidInputError, match="gives 4 runs; the study has runs = 3"):
        SweepDefinition.build(DATA, {"network.period": "0.1"}, runs=3, initial_states=path)
    wide = save_initial_states(tmp_path / "wide.npz", x0=np.zeros((RUNS, 3)))
    with pytest.raises(InvalidInputError, match="has 3 columns; the plant has n = 2"):
        sweep(DATA, {"network.period": "0.1"}, runs=RUNS, initial_states=wide,
              scheduler="inline")
    d1 = SweepDefinition.build(DATA, {"network.period": "0.1"}, runs=RUNS, initial_states=path)
    d2 = SweepDefinition.build(DATA, {"network.period": "0.1"}, runs=RUNS,
                               initial_spread=["error=normal:1"])
    assert d1.differences(d2.to_dict()) == ["initial"]
    assert d1.differences(d1.to_dict()) == []


# -- multihop simulate --initial-states ---------------------------------------------------


def test_cli_simulate_from_a_file(cli, tmp_path, starts_file):
    path, X0, XH0 = starts_file
    scen = tmp_path / "osc.toml"
    scen.write_text(OSC)
    out = tmp_path / "run.npz"
    code, _, err = cli("simulate", scen, "--initial-states", path, "-o", out)
    assert code == 0, err
    from multihop.io.trajectory import load_trajectory

    tr = load_trajectory(out)
    assert tr.runs == RUNS
    assert np.array_equal(tr.x[:, 0], X0)
    assert np.array_equal(tr.xhat[:, 0], XH0)
    code, _, err = cli("simulate", scen, "--initial-states", path, "--runs", 2, "-o",
                       tmp_path / "b.npz")
    assert code == 2
    assert "`--runs` 2 and --initial-states" in err
    bad = _npz(tmp_path, x0=np.full((2, 2), np.nan))
    code, _, err = cli("simulate", scen, "--initial-states", bad, "-o", tmp_path / "c.npz")
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "`x0` in 'bad.npz' holds 4 NaN" in err
    assert not (tmp_path / "c.npz").exists()


@pytest.mark.slow
def test_cli_sweep_with_per_run_states(cli, tmp_path, starts_file):
    path, _, _ = starts_file
    scen = tmp_path / "osc.toml"
    scen.write_text(OSC)
    out = tmp_path / "s.nc"
    code, _, err = cli("sweep", scen, "--vary", "simulation.timing.loss=0,0.5", "--runs",
                       RUNS, "--samples", 5, "--scheduler", "inline", "--initial-states",
                       path, "--initial-spread", "x0=normal:0.1", "-o", out)
    assert code == 0, err
    from multihop.sweeps import load_sweep

    assert np.unique(load_sweep(out)["initial_error"].values[0]).size == RUNS
    code, _, err = cli("sweep", scen, "--vary", "simulation.timing.loss=0,0.5", "--runs",
                       3, "--initial-states", path, "-o", tmp_path / "t.nc")
    assert code == 2
    assert "gives 4 runs; the study has runs = 3" in err
    code, _, err = cli("sweep", scen, "--vary", "simulation.timing.loss=0", "--initial-spread",
                       "error=gauss:1", "-o", tmp_path / "t.nc")
    assert code == 2
    assert "unknown law 'gauss'" in err
