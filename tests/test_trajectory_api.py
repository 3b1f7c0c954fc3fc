"""The simulation API: typed keywords, the run axis whatever the number of runs,
Trajectory.run, the trajectory files (multihop.io.trajectory) and the output-path check."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import multihop
from multihop.cli.entry import main
from multihop.exceptions import InvalidInputError, MultihopError, OutputExistsError
from multihop.io import (
    atomic_write,
    check_output_path,
    load_trajectory,
    save_trajectory,
    trajectory_to_dataset,
)
from multihop.io.trajectory import trajectory_arrays
from multihop.simulation import Overrides, Trajectory, TrajectoryRun, simulate
from multihop.simulation.settings import resolve_settings

NPZ_KEYS = {"format", "t", "j", "x", "xhat", "agents", "jump_times", "seed", "d_sup", "w_sup",
            "messages_sent", "messages_delivered", "discretisations", "record", "notes",
            "scenario_toml", "design_json"}


@pytest.fixture(scope="module")
def batch(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    return simulate(sc, obs, duration=0.5, runs=3, seed=5, process=0.01, communication=0.01,
                    loss=0.2)


# -- the run axis -----------------------------------------------------------------------
@pytest.mark.parametrize("runs", [1, 3])
def test_shapes_and_types_do_not_depend_on_the_number_of_runs(paper_radius_design, runs):
    obs = paper_radius_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.3, runs=runs, process=0.01)
    K = tr.t.size
    assert type(tr) is Trajectory
    assert tr.runs == runs
    assert tr.x.shape == (runs, K, 4)
    assert tr.xhat.shape == (runs, K, 4, 4)
    assert tr.error_norm.shape == (runs, K, 4)
    assert tr.stacked_error_norm.shape == (runs, K)
    for name in ("d_sup", "w_sup", "messages_delivered"):
        value = getattr(tr, name)
        assert isinstance(value, np.ndarray), name
        assert value.shape == (runs,), name
    assert isinstance(tr.messages_sent, int)
    assert all(type(tr.run(k)) is TrajectoryRun for k in range(runs))


def test_run_k_is_a_view_of_the_batch(batch):
    for k in range(batch.runs):
        one = batch.run(k)
        assert one.seed == batch.seed + k
        assert np.shares_memory(one.x, batch.x)
        assert np.shares_memory(one.xhat, batch.xhat)
        np.testing.assert_array_equal(one.x, batch.x[k])
        np.testing.assert_array_equal(one.xhat, batch.xhat[k])
        np.testing.assert_array_equal(one.error_norm, batch.error_norm[k])
        np.testing.assert_array_equal(one.stacked_error_norm, batch.stacked_error_norm[k])
        assert one.d_sup == batch.d_sup[k]
        assert isinstance(one.d_sup, float)
        assert one.w_sup == batch.w_sup[k]
        assert isinstance(one.w_sup, float)
        assert one.messages_delivered == batch.messages_delivered[k]
        assert isinstance(one.messages_delivered, int)
        assert one.t is batch.t
        assert one.names == batch.names
        assert np.array_equal(one.jump_index, batch.jump_index)
    assert not batch.run(0).x.flags.writeable


@pytest.mark.parametrize("k", [-1, 3, 1.0, True])
def test_run_outside_the_batch_is_an_index_error(batch, k):
    with pytest.raises(IndexError, match=r"outside 0\.\.2 \(this trajectory has 3 run"):
        batch.run(k)


def test_run_r_of_a_batch_is_the_single_run_with_its_seed(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    kw = dict(duration=0.5, process=0.01, measurement=0.01, deterministic=True)
    batch = simulate(sc, obs, runs=2, seed=7, **kw)
    alone = simulate(sc, obs, seed=8, **kw)
    np.testing.assert_array_equal(batch.run(1).xhat, alone.run(0).xhat)
    np.testing.assert_array_equal(batch.xhat[1:], alone.xhat)


def test_trajectory_checks_its_shapes(batch):
    with pytest.raises(InvalidInputError, match=r"x \(runs, K, n\)"):
        Trajectory(batch.t, batch.j, batch.x[0], batch.xhat[0], batch.jump_times,
                   batch.scenario, batch.design, 0)
    with pytest.raises(InvalidInputError, match=r"`d_sup` has shape \(2,\); expected \(3,\)"):
        Trajectory(batch.t, batch.j, batch.x, batch.xhat, batch.jump_times, batch.scenario,
                   batch.design, 0, d_sup=np.zeros(2))
    scalar = Trajectory(batch.t, batch.j, batch.x, batch.xhat, batch.jump_times,
                        batch.scenario, batch.design, 0)
    assert scalar.d_sup.shape == (3,)
    assert scalar.messages_delivered.dtype == np.int64


# -- typed keyword arguments -------------------------------------------------------------
def test_simulate_settings_are_typed_keyword_only_arguments():
    params = inspect.signature(simulate).parameters
    settings = list(Overrides.__dataclass_fields__)
    for name in settings:
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY, name
        assert params[name].annotation != inspect.Parameter.empty, name
        assert f"{name}" in simulate.__doc__, name
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def test_unknown_keyword_is_a_clear_type_error(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    with pytest.raises(TypeError, match=r"simulate\(\) got an unexpected keyword argument"
                                        r" 'jiter'"):
        simulate(sc, obs, duration=0.2, jiter=0.01)
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        Overrides(speed=2)  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        multihop.compare(sc, "kalman", runs=1, speed=2)  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="positional"):
        simulate(sc, obs, 1)  # type: ignore[misc]


def test_overrides_replace_the_scenario_settings(paper_radius_design):
    sc = paper_radius_design.scenario
    s = resolve_settings(sc, Overrides(duration=0.4, jitter=0.01, loss=0.1, process=0.02,
                                       dropout=[("2", 0.1, 0.2)]))
    assert s.spec.duration == 0.4
    assert (s.spec.timing.jitter, s.spec.timing.loss) == (0.01, 0.1)
    assert s.spec.disturbances.process == 0.02
    assert s.spec.dropout[0].agent == "2"
    assert resolve_settings(sc).spec.duration == sc.simulation.duration
    with pytest.raises(InvalidInputError, match="must be an Overrides"):
        resolve_settings(sc, {"jitter": 0.01})  # type: ignore[arg-type]
    assert Overrides(seed=3).keywords()["seed"] == 3


# -- files -------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:consensus_radius")
@pytest.mark.parametrize("suffix", [".npz", ".nc"])
@pytest.mark.parametrize("runs", [1, 3])
def test_files_keep_the_run_axis(tmp_path, paper_radius_design, suffix, runs):
    obs = paper_radius_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.3, runs=runs, seed=4, process=0.01)
    back = load_trajectory(save_trajectory(tr, tmp_path / f"t{suffix}"))
    assert back.x.shape == tr.x.shape
    assert back.runs == runs
    np.testing.assert_array_equal(back.xhat, tr.xhat)
    np.testing.assert_array_equal(back.d_sup, tr.d_sup)
    np.testing.assert_array_equal(back.messages_delivered, tr.messages_delivered)


def test_npz_keys_are_the_format(tmp_path, paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.2)
    assert set(trajectory_arrays(tr)) == NPZ_KEYS
    with np.load(save_trajectory(tr, tmp_path / "t.npz")) as z:
        assert set(z.files) == NPZ_KEYS
        assert str(z["format"]) == "multihop-trajectory-1"
    ds = trajectory_to_dataset(tr)
    assert ds.attrs["format"] == "multihop-trajectory-1"
    assert ds.attrs["Conventions"].startswith("CF-")
    assert ds["x"].dims == ("run", "time", "state")
    assert ds["run"].values.tolist() == [0]


@pytest.mark.filterwarnings("ignore:consensus_radius")
def test_a_file_without_the_run_axis_is_read_as_one_run(tmp_path, paper_radius_design):
    """Files of one run written before the axis was kept: ``x`` (K, n), scalar sup norms."""
    obs = paper_radius_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.2, process=0.01)
    arrays = trajectory_arrays(tr)
    arrays.update(x=tr.x[0], xhat=tr.xhat[0], d_sup=tr.d_sup[0], w_sup=tr.w_sup[0],
                  messages_delivered=tr.messages_delivered[0])
    old = tmp_path / "old.npz"
    np.savez_compressed(old, **arrays)
    back = load_trajectory(old)
    assert back.x.shape == tr.x.shape
    np.testing.assert_array_equal(back.xhat, tr.xhat)
    assert back.d_sup.shape == (1,)


# -- the output-path check and the atomic writer ---------------------------------------
def test_check_output_path_names_the_argument_not_a_flag(tmp_path):
    out = tmp_path / "a.json"
    assert check_output_path(out) == out
    out.write_text("{}")
    with pytest.raises(OutputExistsError, match=r"a\.json' exists; pass force=True to"
                                                r" overwrite it, or choose another path") as err:
        check_output_path(out)
    assert err.value.path == out
    assert err.value.field == "output"
    assert "--" not in str(err.value)
    assert check_output_path(out, force=True) == out
    with pytest.raises(InvalidInputError, match=r"folder .*does not exist; create it first"):
        check_output_path(tmp_path / "no" / "a.json")
    with pytest.raises(InvalidInputError, match="it is a folder; give a file name"):
        check_output_path(tmp_path, force=True)
    store = tmp_path / "s.zarr"
    store.mkdir()
    assert check_output_path(store, force=True, folder_output=True) == store


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    out = atomic_write(tmp_path / "a.txt", lambda p: p.write_text("one"))

    def broken(p):
        p.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(out, broken)
    assert out.read_text() == "one"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]   # no temporary left
    with pytest.raises(OutputExistsError):
        atomic_write(out, lambda p: p.write_text("two"), force=False)


def test_messages_are_plain_strings():
    """No templates: braces in a message are kept as written."""
    err = MultihopError("plain {braces} and force=True")
    assert str(err) == "plain {braces} and force=True"
    assert not hasattr(err, "render")



def test_cli_says_its_flag_for_an_existing_output(capsys, tmp_path):
    out = tmp_path / "e.json"
    out.write_text("{}")
    toml = tmp_path / "paper.toml"
    toml.write_text(multihop.io.scenario.example_text("paper"))
    assert main(["design", str(toml), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {str(out)!r} exists; pass --force to overwrite it, or choose"
                   " another path"]


def test_atomic_write_of_a_folder_replaces_it_whole(tmp_path):
    """A Zarr store is a folder: it is written beside and renamed once complete."""
    store = tmp_path / "s.zarr"

    def fill(text):
        def write(p):
            (p / "part").write_text(text)
        return write

    atomic_write(store, fill("one"), folder_output=True)
    atomic_write(store, fill("two"), folder_output=True)
    assert (store / "part").read_text() == "two"

    def broken(p):
        (p / "part").write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(store, broken, folder_output=True)
    assert (store / "part").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]
    with pytest.raises(OutputExistsError):
        atomic_write(store, fill("three"), force=False, folder_output=True)
    with pytest.raises(InvalidInputError, match="it is a folder; give a file name"):
        atomic_write(store, fill("four"))


def test_errors_pickle_with_their_options(tmp_path):
    import pickle

    err = pickle.loads(pickle.dumps(OutputExistsError(tmp_path / "a.nc")))
    assert err.path == tmp_path / "a.nc"
    assert str(err).endswith("a.nc' exists; pass force=True to overwrite it, or choose"
                             " another path")
    plain = pickle.loads(pickle.dumps(InvalidInputError("`x` must be > 0", "x")))
    assert str(plain) == "`x` must be > 0"
