"""Disturbance generators, settings validation, files of trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from multihop.exceptions import OutputExistsError
from multihop.io import load_trajectory, save_trajectory, trajectory_to_dataset
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.simulation import (
    BallNoise,
    BoxNoise,
    GaussianNoise,
    noise,
    run_streams,
    simulate,
    stacked_bounds,
)


# -- generators -------------------------------------------------------------------
@pytest.mark.parametrize("cls", [BallNoise, BoxNoise, GaussianNoise])
def test_generators_honour_their_bound(cls):
    rng = np.random.default_rng(0)
    v = cls(0.3).draw(rng, 4000, [1, 3, 0, 2], 3)
    assert v.shape == (4000, 4, 3)
    norms = np.linalg.norm(v, axis=-1)
    assert norms.max() <= 0.3
    assert norms[:, 1].max() > 0.25          # the bound is nearly reached
    assert np.all(v[:, 0, 1:] == 0)
    assert np.all(v[:, 2] == 0)
    assert np.all(v[:, 3, 2] == 0)
    assert abs(v[:, 1].mean()) < 0.02        # centred


def test_ball_is_uniform_in_volume():
    v = BallNoise(1.0).draw(np.random.default_rng(1), 20000, [3], 3)[:, 0]
    r = np.linalg.norm(v, axis=-1)
    assert np.mean(r < 0.5) == pytest.approx(0.125, abs=0.01)   # volume fraction 0.5^3


def test_noise_factory_and_streams():
    assert noise("ball", 0.1) == BallNoise(0.1)
    with pytest.raises(ValueError, match="kind"):
        noise("uniform", 0.1)
    with pytest.raises(ValueError, match="bound"):
        BallNoise(-1.0)
    a, b = run_streams(5), run_streams(5)
    assert a["process"].random() == b["process"].random()
    assert run_streams(5)["process"].random() != run_streams(5)["measurement"].random()
    d, w = stacked_bounds(4, 4, 0.04, 0.04, 0.02)
    assert d == pytest.approx(np.sqrt(5) * 0.04)
    assert w == pytest.approx(0.04)


def test_user_callables_and_array_errors(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=0.5, process=lambda t: np.full(4, 0.01),
                    measurement=lambda t: 0.01 * np.ones(4),
                    communication=lambda k: np.zeros((4, 4))).run(0)
    assert traj.d_sup == pytest.approx(np.sqrt(8) * 0.01)
    assert any("user-supplied" in n for n in traj.notes)
    with pytest.raises(ValueError, match=r"process.*rows"):
        simulate(sc, obs, duration=0.5, process=np.zeros((10, 4)))
    with pytest.raises(ValueError, match=r"communication.*row"):
        simulate(sc, obs, duration=0.5, communication=np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match=r"measurement.*shape"):
        simulate(sc, obs, duration=0.5, measurement=lambda t: np.zeros(3))
    with pytest.raises(ValueError, match=r"process.*shape"):
        simulate(sc, obs, duration=0.5, process=np.zeros((600, 3)))


# -- validation -------------------------------------------------------------------
def test_overrides_are_validated(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    with pytest.raises(ValueError, match=r"simulation\.timing\.jitter"):
        simulate(sc, obs, jitter=0.06)
    with pytest.raises(ValueError, match=r"simulation\.timing\.loss"):
        simulate(sc, obs, loss=1.0)
    with pytest.raises(ValueError, match=r"simulation\.timing\.delay"):
        simulate(sc, obs, delay=0.1)
    with pytest.raises(ValueError, match=r"simulation\.hold_step"):
        simulate(sc, obs, hold_step=0.03)
    with pytest.raises(ValueError, match=r"simulation\.x0"):
        simulate(sc, obs, x0=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"simulation\.disturbances\.process"):
        simulate(sc, obs, process=-0.1)
    with pytest.raises(ValueError, match=r"simulation\.disturbances\.kind"):
        simulate(sc, obs, kind="laplace")
    with pytest.raises(ValueError, match=r"simulation\.dropout\[0\]\.agent"):
        simulate(sc, obs, dropout=[("9", 0.0, 1.0)])
    with pytest.raises(TypeError, match=r"simulate\(\) got an unexpected keyword .*'speed'"):
        simulate(sc, obs, speed=2)
    with pytest.raises(ValueError, match="runs"):
        simulate(sc, obs, runs=0)
    with pytest.raises(ValueError, match="record"):
        simulate(sc, obs, record="everything")
    with pytest.raises(ValueError, match="sample_times"):
        simulate(sc, obs, sample_times=[-1.0])


def test_scenario_without_simulation_section():
    sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]), (Agent("a", [[1.0, 0.0]]),),
                  Network((), 0.1), DesignSpec(1.0))
    with pytest.raises(ValueError, match=r"no \[simulation\] section.*duration= and x0="):
        simulate(sc)
    with pytest.raises(ValueError, match="x0="):
        simulate(sc, duration=1.0)
    traj = simulate(sc, duration=1.0, x0=[1.0, 0.0])
    assert traj.scenario.simulation.duration == 1.0
    assert traj.design is not None


def test_design_for_another_scenario_is_rejected(paper_radius_design):
    obs = paper_radius_design
    other = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]), (Agent("a", [[1.0, 0.0]]),),
                     Network((), 0.1), DesignSpec(1.0))
    with pytest.raises(ValueError, match="design"):
        simulate(other, obs, duration=1.0, x0=[1.0, 0.0])


def test_progress_bar_runs(paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    assert simulate(sc, obs, duration=0.5, progress=True).jump_times.size == 5


# -- files ------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:consensus_radius")  # reading the paper scenario back
@pytest.mark.parametrize("suffix", [".npz", ".nc"])
@pytest.mark.parametrize("runs", [1, 2])
def test_round_trip(tmp_path, paper_radius_design, suffix, runs):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=0.5, runs=runs, seed=2, process=0.01, communication=0.01,
                    loss=0.1)
    path = save_trajectory(traj, tmp_path / f"traj{suffix}")
    back = load_trajectory(path)
    for name in ("t", "j", "x", "xhat", "jump_times"):
        assert np.array_equal(getattr(back, name), getattr(traj, name)), name
    assert back.names == traj.names == ("1", "2", "3", "4")
    assert back.seed == 2
    assert back.runs == runs
    np.testing.assert_array_equal(back.d_sup, traj.d_sup)
    np.testing.assert_array_equal(back.w_sup, traj.w_sup)
    np.testing.assert_array_equal(back.messages_delivered, traj.messages_delivered)
    assert back.messages_sent == traj.messages_sent
    assert back.record == traj.record
    assert back.scenario.simulation.timing.loss == 0.1
    assert back.scenario.simulation.disturbances.process == 0.01
    for ga, gb in zip(back.design.N, obs.N, strict=True):
        for a, b in zip(ga, gb, strict=True):
            np.testing.assert_allclose(a.gain, b.gain, rtol=0, atol=0)
    with pytest.raises(OutputExistsError, match="exists; pass force=True"):
        save_trajectory(traj, path, force=False)
    save_trajectory(traj, path)  # force=True replaces it


def test_netcdf_dims(tmp_path, paper_radius_design):
    import xarray as xr

    obs = paper_radius_design

    sc = obs.scenario
    traj = simulate(sc, obs, duration=0.3, runs=2)
    ds = trajectory_to_dataset(traj)
    assert ds["xhat"].dims == ("run", "time", "agent", "state")
    assert ds["x"].dims == ("run", "time", "state")
    assert list(ds["agent"].values) == ["1", "2", "3", "4"]
    assert ds.attrs["seed"] == 0
    assert ds.attrs["scenario"] == "paper"
    path = save_trajectory(traj, tmp_path / "t.nc")
    with xr.open_dataset(path, engine="h5netcdf") as back:
        assert back.sizes["run"] == 2


def test_file_errors(tmp_path, paper_radius_design):
    obs = paper_radius_design
    sc = obs.scenario
    traj = simulate(sc, obs, duration=0.2)
    with pytest.raises(ValueError, match=r"\.npz"):
        save_trajectory(traj, tmp_path / "t.csv")
    with pytest.raises(ValueError, match="does not exist"):
        save_trajectory(traj, tmp_path / "missing" / "t.npz")
    with pytest.raises(ValueError, match="no such"):
        load_trajectory(tmp_path / "nothing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(2))
    with pytest.raises(ValueError, match="not a multihop trajectory"):
        load_trajectory(tmp_path / "other.npz")


def test_netcdf_is_self_describing_and_selectable(tmp_path, paper_radius_design):
    """CF attributes, states x1..xn, and time selection / interpolation on the file."""
    import xarray as xr

    obs = paper_radius_design

    sc = obs.scenario
    traj = simulate(sc, obs, duration=1.0, runs=2)
    path = save_trajectory(traj, tmp_path / "t.nc")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds.attrs["Conventions"].startswith("CF-")
        for name in ("x", "xhat", "j", "time", "x_before_jump", "jump_times", "d_sup"):
            assert ds[name].attrs.get("units"), name
            assert ds[name].attrs.get("long_name"), name
        assert ds["time"].attrs["units"] == "s"
        assert list(ds["state"].values) == ["x1", "x2", "x3", "x4"]
        t = ds["time"].values
        assert np.all(np.diff(t) > 0)          # a proper index: distinct, increasing
        near = ds.sel(time=0.5, method="nearest")
        assert float(near["time"]) == pytest.approx(0.5)
        assert int(near["j"]) == 5              # after the jump at t = 0.5
        k = int(np.searchsorted(t, 0.55))
        mid = ds.interp(time=[(t[k] + t[k + 1]) / 2])
        halfway = (ds["x"].isel(time=k) + ds["x"].isel(time=k + 1)) / 2
        np.testing.assert_allclose(mid["x"].isel(time=0), halfway)
        # the values just before each jump are kept aside, with their hybrid time
        assert ds.sizes["before_jump"] == traj.jump_index.size
        np.testing.assert_array_equal(ds["j_before_jump"].values + 1,
                                      traj.j[traj.jump_index + 1])
    back = load_trajectory(path)
    np.testing.assert_array_equal(back.t, traj.t)
    np.testing.assert_array_equal(back.j, traj.j)
    np.testing.assert_array_equal(back.xhat, traj.xhat)
