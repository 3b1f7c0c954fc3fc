"""``multihop check`` and ``multihop export`` (through ``main``), the export round trip."""

from __future__ import annotations

import numpy as np
import pytest

import multihop as mh
from helpers import run_cli
from multihop.exceptions import InvalidInputError
from multihop.io.agent_export import load_agent, save_agent
from multihop.io.scenario import example_scenario, example_text


def test_check_ok_prints_a_summary(capsys, paper_file, tmp_path):
    code, out, err = run_cli(capsys, "design", paper_file, "-o", tmp_path / "d.json")
    assert code == 0
    code, out, err = run_cli(capsys, "check", paper_file, "--design", tmp_path / "d.json")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == "ok"
    assert "n = 4 states" in out
    assert "4 edges, period 0.1 s, strongly connected" in out
    assert "matches the scenario" in out


def test_check_lists_every_problem_and_exits_2(capsys, tmp_path):
    bad = (example_text("paper").replace("rate = 1.0", "rate = -1.0")
           .replace("period = 0.1", "period = 0.0"))
    f = tmp_path / "bad.toml"
    f.write_text(bad)
    code, out, err = run_cli(capsys, "check", f)
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 2
    assert all(line.startswith("error: ") for line in lines)
    assert any("`design.rate` must be > 0" in line for line in lines)
    assert any("`network.period` must be > 0" in line for line in lines)


def test_check_catches_a_design_of_another_scenario(capsys, paper_file, tmp_path):
    d = tmp_path / "d.json"
    assert run_cli(capsys, "design", paper_file, "-o", d)[0] == 0
    other = tmp_path / "other.toml"
    other.write_text(example_text("paper").replace("period = 0.1", "period = 0.2"))
    code, _out, err = run_cli(capsys, "check", other, "--design", d)
    assert code == 2
    assert "made for another scenario" in err
    assert "period differs" in err


@pytest.mark.parametrize("fmt", ["json", "npz"])
def test_export_round_trip(capsys, paper_file, tmp_path, fmt):
    out = tmp_path / f"a2.{fmt}"
    code, _, err = run_cli(capsys, "export", paper_file, "--agent", "2", "--format", fmt,
                           "-o", out)
    assert code == 0, err
    data = load_agent(out)
    obs = mh.design(example_scenario("paper")).agent("2")
    assert data["format"] == "multihop-agent-1"
    assert data["agent"] == "2"
    assert data["n"] == 4
    assert data["states"] == ["x1", "x2", "x3", "x4"]
    for k in ("A", "B", "C", "L"):
        assert np.array_equal(data["flow"][k], getattr(obs, k)), k
    assert np.allclose(data["flow"]["A_obs"], obs.A - obs.L @ obs.C)
    Ad, By, _Bu = obs.step_maps(data["discrete"]["dt"])
    assert np.array_equal(data["discrete"]["Ad"], Ad)
    assert np.array_equal(data["discrete"]["By"], By)
    assert data["discrete"]["Bu"].shape == (4, 0)
    assert [lk["from"] for lk in data["receives"]] == ["1"]
    assert [lk["to"] for lk in data["sends"]] == ["3"]
    (rx,), (mine,) = data["receives"], obs.receives
    assert np.array_equal(rx["projection"], mine.projection)
    assert np.array_equal(rx["weights"], mine.weights)
    assert np.array_equal(rx["gain"], mine.gain)
    assert list(rx["hops"]) == list(mine.hops)
    assert data["first_exchange"] == pytest.approx(0.1)


def test_an_exported_observer_steps_like_the_agent_observer(tmp_path):
    """The file's matrices are enough to run the observer: the layout is complete."""
    d = mh.design(example_scenario("paper"))
    save_agent(d, "2", tmp_path / "a.json")
    f = load_agent(tmp_path / "a.json")
    obs = d.agent("2")
    rng = np.random.default_rng(0)
    x = np.zeros(4)
    for _ in range(5):
        y, xj = rng.standard_normal(1), rng.standard_normal(4)
        x = f["discrete"]["Ad"] @ x + f["discrete"]["By"] @ y
        obs.flow(y, None, f["discrete"]["dt"])
        lk = f["receives"][0]
        x = x + lk["weights"] @ (lk["projection"] @ xj - lk["projection"] @ x)
        obs.jump({"1": xj})
    assert np.allclose(x, obs.xhat, rtol=0, atol=1e-12)


def test_export_errors(capsys, paper_file, tmp_path):
    code, _, err = run_cli(capsys, "export", paper_file, "--agent", "9", "-o", tmp_path / "x.json")
    assert code == 2
    assert "unknown agent '9'" in err
    code, _, err = run_cli(capsys, "export", paper_file, "--agent", "1", "--format", "mat")
    assert code == 2
    assert "unknown --format 'mat'" in err
    d = mh.design(example_scenario("paper"))
    with pytest.raises(InvalidInputError, match=r"use a '.npz' file name"):
        save_agent(d, "1", tmp_path / "x.json", fmt="npz")
