"""The command line as a new user meets it: --version, completion, help, --json, stale
designs, Ctrl-C, warnings printed once.

Every command that computes something takes ``--json`` and prints strict JSON
on stdout: parsed here with ``Infinity``/``NaN`` refused (the string ``"inf"`` stands
for an infinite value, ``null`` for a missing one).
"""

from __future__ import annotations

import re

import pytest

from helpers import run_cli as run
from helpers import strict_json as strict
from multihop import __version__
from multihop.io.scenario import example_text


def test_version(capsys):
    code, out, _ = run(capsys, "--version")
    assert (code, out.strip()) == (0, f"multihop {__version__}")


def test_completion_is_enabled(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    assert "--install-completion" in out
    assert "--show-completion" in out


@pytest.mark.parametrize("command", ["analyze", "design", "certify", "simulate", "plot",
                                     "sweep", "sweep-plot", "example"])
def test_help_shows_no_bool_metavar(capsys, command):
    code, out, _ = run(capsys, command, "--help")
    assert code == 0
    assert "<bool>" not in out
    assert "--help" in out


def test_typo_exits_2_with_a_hint(capsys):
    code, _, err = run(capsys, "anlyze")
    assert code == 2
    assert "analyze" in err


@pytest.mark.slow
def test_json_of_every_computing_command(capsys, paper_file, tmp_path):
    code, out, err = run(capsys, "analyze", paper_file, "--json")
    assert code == 0, err
    assert strict(out)["best_rate"] == "inf"  # unbounded: the string "inf"; null is missing
    code, out, err = run(capsys, "design", paper_file, "--json", "-o", tmp_path / "d.json")
    assert code == 0, err
    rep = strict(out)
    assert rep["meets_property1"] is True
    assert rep["hops"] == [1, 2, 1, 2]
    code, out, err = run(capsys, "design", paper_file)  # the design itself, also strict JSON
    assert code == 0, err
    assert strict(out)["format"] == "multihop-design-1"
    code, out, err = run(capsys, "certify", paper_file, "--design", tmp_path / "d.json", "--json")
    assert code == 0, err
    assert strict(out)["rate"] == pytest.approx(1.0)
    code, out, err = run(capsys, "simulate", paper_file, "-o", tmp_path / "r.npz", "--json",
                         "--set", "simulation.duration=0.5")
    assert code == 0, err
    rep = strict(out)
    assert (rep["runs"], rep["jumps"], rep["certified_case"]) == (1, 5, True)
    code, out, err = run(capsys, "sweep", paper_file, "--vary", "network.period=0.1,0.2",
                         "--runs", 3, "--dry-run", "--json")
    assert code == 0, err
    rep = strict(out)
    assert (rep["points"], rep["runs"], rep["valid"]) == (2, 3, 2)
    assert rep["parameters"] == {"network.period": [0.1, 0.2]} or \
        list(rep["parameters"].values()) == [[0.1, 0.2]]


@pytest.mark.slow
def test_sweep_json_summary(capsys, paper_file, tmp_path):
    code, out, err = run(capsys, "sweep", paper_file, "--vary", "network.period=0.1,0.2",
                         "--runs", 2, "--samples", 5, "--scheduler", "inline",
                         "--set", "simulation.duration=0.5", "-o", tmp_path / "s.nc", "--json")
    assert code == 0, err
    rep = strict(out)
    assert rep["points"] == 2
    assert rep["status"] == {"ok": 2}


def test_not_detectable_json_and_table(capsys, tmp_path):
    path = tmp_path / "nd.toml"
    path.write_text(example_text("not-detectable"))
    code, out, err = run(capsys, "analyze", path, "--json")
    assert code == 2
    rep = strict(out)
    assert rep["detectable"] is False
    assert {m["remedy"] for m in rep["modes"]} == {"sensor", "edge"}
    assert [a["detectable"] for a in rep["agents"]] == [False, False, False]
    assert err.count("error:") == 1
    code, out, err = run(capsys, "analyze", path)
    assert code == 2
    assert out.count("x NO") == 3  # the table, failing agents marked
    assert "best achievable rate: none" in out
    line = err.strip()
    assert "no edge can help" in line
    assert "add an edge (a path) from agent 'c'" in line
    assert line.count("0±2j") == 1  # each mode named once, not once per agent


def test_stale_design_is_refused(capsys, paper_file, tmp_path):
    design = tmp_path / "design.json"
    assert run(capsys, "design", paper_file, "-o", design)[0] == 0
    cases = [
        (("--set", "plant.A[0][1]=2"), "the plant A differs"),
        (("--set", "agents[1].C=[[0, 0, 1, 0]]"), "the sensors C of agent '2' differ"),
        (("--set", "design.consensus=deadbeat"), "design.consensus differs ('graded' in the"
                                                 " design, 'deadbeat' here)"),
        (("--set", "network.period=0.2"), "the period differs (0.1 in the design, 0.2 here)"),
    ]
    for sets, why in cases:
        for command in ("certify", "simulate"):
            extra = ("-o", tmp_path / "r.npz") if command == "simulate" else ()
            code, _, err = run(capsys, command, paper_file, "--design", design, *sets, *extra)
            assert code == 2, (command, sets)
            assert len(err.strip().splitlines()) == 1, err
            assert "made for another scenario" in err, err
            assert why in err, err
    assert not (tmp_path / "r.npz").exists()


def test_design_output_must_be_json(capsys, paper_file, tmp_path):
    code, _, err = run(capsys, "design", paper_file, "-o", tmp_path / "design.txt")
    assert code == 2
    assert "use a '.json' file name" in err
    assert not (tmp_path / "design.txt").exists()


@pytest.mark.parametrize("target", ["multihop.robust.certify",
                                    "multihop.sweeps.sweep"])
def test_ctrl_c_exits_130_with_one_line(capsys, paper_file, tmp_path, monkeypatch, target):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(target, interrupted)
    if target.endswith("certify"):
        args = ("certify", paper_file)
    else:
        args = ("sweep", paper_file, "--vary", "network.period=0.1", "-o", tmp_path / "s.nc")
    code, _, err = run(capsys, *args)
    assert code == 130
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("interrupted")


@pytest.mark.slow
def test_a_warning_is_printed_once(capsys, paper_file):
    code, _, err = run(capsys, "certify", paper_file, "--set", "design.consensus=paper")
    assert code == 0
    lines = [ln for ln in err.splitlines() if "is below the requested" in ln]
    assert len(lines) == 1, err  # a note, not also a warning
    assert re.match(r"^(note|warning): ", lines[0])


@pytest.mark.integration
@pytest.mark.slow
def test_sweep_on_a_local_cluster_prints_only_its_summary(tmp_path):
    """No Dask chatter (sockets, ports, closing workers) around the one summary line."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "paper.toml").write_text(example_text("paper"))
    src = Path(__file__).resolve().parents[1] / "src"
    env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "multihop.cli", "sweep", "paper.toml", "--vary",
         "network.period=0.1,0.2", "--runs", "2", "--samples", "5", "--workers", "1",
         "--set", "simulation.duration=0.5", "-o", "s.nc"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("wrote s.nc: 2 points")
