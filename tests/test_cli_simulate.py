"""``multihop simulate``, ``plot`` and ``reproduce paper`` through ``multihop.cli.main``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import run_cli as run
from multihop.experiments import OUTPUTS
from multihop.io.scenario import example_text

SHORT = ["--set", "simulation.duration=1"]


def one_error(err):
    """The single ``error:`` line (warnings may come with it), never a traceback."""
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning: ")]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_simulate_writes_npz_and_plot(capsys, paper_file, tmp_path):
    out, fig = tmp_path / "run.npz", tmp_path / "fig.png"
    code, _, err = run(capsys, "simulate", paper_file, "-o", out, "--plot", fig, *SHORT)
    assert code == 0, err
    assert f"wrote {out}: 1 run(s)" in err
    assert "10 jumps" in err
    with np.load(out) as z:
        for key in ("t", "j", "x", "xhat", "agents"):
            assert key in z.files
        assert z["agents"].tolist() == ["1", "2", "3", "4"]
        assert z["x"].shape == (1, z["t"].size, 4)        # the run axis, also for one run
        assert z["xhat"].shape == (1, z["t"].size, 4, 4)
        assert z["t"][-1] == 1.0
        assert z["j"][-1] == 10
    assert fig.read_bytes()[:4] == b"\x89PNG"
    # existing outputs are kept unless --force
    code, _, err = run(capsys, "simulate", paper_file, "-o", out, *SHORT)
    assert code == 2
    assert "exists; pass --force" in one_error(err)
    code, _, err = run(capsys, "simulate", paper_file, "-o", out, "--force", *SHORT,
                       "--set", "simulation.seed=3")
    assert code == 0, err
    with np.load(out) as z:
        assert int(z["seed"]) == 3


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_simulate_overrides_runs_design_and_netcdf(capsys, paper_file, tmp_path):
    design = tmp_path / "design.json"
    assert run(capsys, "design", paper_file, "-o", design)[0] == 0
    out = tmp_path / "run.nc"
    code, _, err = run(capsys, "simulate", paper_file, "--design", design, "-o", out,
                       "--runs", "2", "--set", "simulation.disturbances.process=0.01", *SHORT)
    assert code == 0, err
    assert "2 run(s)" in err
    from multihop import load_trajectory

    tr = load_trajectory(out)
    assert tr.runs == 2
    assert tr.scenario.simulation.disturbances.process == 0.01
    out2 = tmp_path / "jitter.npz"
    code, _, err = run(capsys, "simulate", paper_file, "-o", out2, *SHORT,
                       "--set", "simulation.timing.jitter=0.01")
    assert code == 0, err
    assert load_trajectory(out2).scenario.simulation.timing.jitter == 0.01


@pytest.mark.parametrize(("args", "message"), [
    (["-o", "{tmp}/r.npz", "--set", "simulation.timing.jitter=0.5"],
     "`simulation.timing.jitter` = 0.5 must be < period/2"),
    (["-o", "{tmp}/r.npz", "--set", "simulation.duration=-1"], "simulation.duration"),
    (["-o", "{tmp}/r.txt"], "use a '.npz' or '.nc' file name"),
    ([], "missing `-o/--output`"),
    (["-o", "{tmp}/r.npz", "--runs", "0"], "`--runs` must be an integer >= 1; got 0"),
    (["-o", "{tmp}/r.npz", "--runs", "2", "--set", "simulation.timing.jitter=0.01"],
     "needs simulation.timing.jitter = 0"),
    (["-o", "{tmp}/nodir/r.npz"], "folder '{tmp}/nodir' does not exist"),
    (["-o", "{tmp}/r.npz", "--plot", "{tmp}/f.xyz"], "cannot write a figure as"),
    (["-o", "{tmp}/r.npz", "--design", "{tmp}/none.json"], "cannot read design file"),
    (["-o", "{tmp}/r.npz", "--set", "simulation.nope=1"], "unknown key `nope`"),
])
def test_simulate_errors_exit_2_with_one_line(capsys, paper_file, tmp_path, args, message):
    args = [a.format(tmp=tmp_path) for a in args]
    code, _, err = run(capsys, "simulate", paper_file, *args)
    assert code == 2
    assert message.format(tmp=tmp_path) in one_error(err)
    assert not (tmp_path / "r.npz").exists()


def test_simulate_needs_a_simulation_section(capsys, tmp_path):
    text = example_text("paper")
    path = tmp_path / "nosim.toml"
    path.write_text(text[:text.index("[simulation]")])
    code, _, err = run(capsys, "simulate", path, "-o", tmp_path / "r.npz")
    assert code == 2
    assert "no [simulation] section; add one with duration and x0" in one_error(err)
    code, _, err = run(capsys, "simulate", path, "-o", tmp_path / "r.npz", *SHORT,
                       "--set", "simulation.x0=[1, 0, 0, 0]")
    assert code == 0, err


@pytest.fixture
def traj_file(capsys, paper_file, tmp_path):
    out = tmp_path / "run.npz"
    assert run(capsys, "simulate", paper_file, "-o", out, *SHORT)[0] == 0
    return out


@pytest.mark.parametrize("kind", ["errors", pytest.param("estimates", marks=pytest.mark.slow),
                                  "graph"])
def test_plot_kinds_from_a_trajectory(capsys, traj_file, tmp_path, kind):
    fig = tmp_path / f"{kind}.png"
    extra = ["--agent", "3"] if kind == "estimates" else []
    code, _, err = run(capsys, "plot", traj_file, "-o", fig, "--kind", kind, *extra)
    assert code == 0, err
    assert f"wrote {fig} ({kind})" in err
    assert fig.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_plot_graph_from_a_scenario_and_pdf(capsys, paper_file, tmp_path):
    fig = tmp_path / "g.pdf"
    code, _, err = run(capsys, "plot", paper_file, "--kind", "graph", "-o", fig,
                       "--set", "design.rate=0.5")
    assert code == 0, err
    assert fig.read_bytes()[:5] == b"%PDF-"


@pytest.mark.parametrize(("args", "message"), [
    (["{traj}", "--kind", "nope", "-o", "{tmp}/f.png"], "`--kind` = 'nope' is unknown"),
    (["{traj}", "--agent", "3", "-o", "{tmp}/f.png"], "`--agent` applies to --kind estimates"),
    (["{traj}", "--kind", "estimates", "--agent", "9", "-o", "{tmp}/f.png"],
     "unknown agent '9'"),
    (["{toml}", "-o", "{tmp}/f.png"], "--kind errors needs a trajectory file"),
    (["{tmp}/none.npz", "-o", "{tmp}/f.png"], "no such trajectory file"),
    (["{traj}", "-o", "{tmp}/f.unknown"], "cannot write a figure as"),
    (["{traj}"], "missing `-o/--output`"),
    (["{traj}", "-o", "{tmp}/old.png"], "exists; pass --force"),
    (["{traj}", "--set", "design.rate=2", "-o", "{tmp}/f.png"], "`--set` changes a scenario"),
])
def test_plot_errors_exit_2_with_one_line(capsys, traj_file, paper_file, tmp_path, args,
                                          message):
    (tmp_path / "old.png").write_bytes(b"keep")
    args = [a.format(tmp=tmp_path, traj=traj_file, toml=paper_file) for a in args]
    code, _, err = run(capsys, "plot", *args)
    assert code == 2
    assert message in one_error(err)
    assert not (tmp_path / "f.png").exists()
    assert (tmp_path / "old.png").read_bytes() == b"keep"


@pytest.mark.integration
@pytest.mark.slow
def test_reproduce_paper_command(capsys, tmp_path):
    out = tmp_path / "results"
    code, stdout, err = run(capsys, "reproduce", "paper", "-o", out, "--quick")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUTS)
    assert "Section V reproduced" in stdout
    assert "nominal" in stdout
    assert f"wrote {len(OUTPUTS)} files to {out}" in err
    assert json.loads((out / "summary.json").read_text())["quick"] is True
    code, _, err = run(capsys, "reproduce", "paper", "-o", out)
    assert code == 2
    assert "exists; pass --force" in one_error(err)
    code, stdout, err = run(capsys, "reproduce", "paper", "-o", out, "--quick", "--force",
                            "--json")
    assert code == 0, err
    summary = json.loads(stdout, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert summary["settings"]["consensus"] == "paper"  # the paper's setting, not the template's
    code, _, err = run(capsys, "reproduce", "paper", "-o", tmp_path / "a" / "b")
    assert code == 2
    assert "parent" in one_error(err)
    code, _, err = run(capsys, "reproduce", "paper")
    assert code == 2
    assert "missing `-o/--output`" in one_error(err)
