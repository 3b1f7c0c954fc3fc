"""The command line through ``multihop.cli.main``: outputs, exit codes, messages."""

from __future__ import annotations

import json

import pytest

from helpers import run_cli as run
from multihop import load_scenario
from multihop.cli.entry import main
from multihop.io import load_design


def test_example_prints_a_loadable_scenario(capsys, tmp_path):
    code, out, _ = run(capsys, "example", "paper")
    assert code == 0
    f = tmp_path / "s.toml"
    f.write_text(out)
    sc = load_scenario(f)  # the template uses the recommended default: no warning
    assert sc.design.consensus == "graded"
    assert sc.names == ("1", "2", "3", "4")
    code, out, _ = run(capsys, "example", "--list")
    assert "paper" in out.split()


def test_analyze_table_and_json(capsys, paper_file):
    code, out, _ = run(capsys, "analyze", str(paper_file))
    assert code == 0
    assert "best achievable rate" in out
    assert "2 0 2 0" in out
    code, out, _ = run(capsys, "analyze", str(paper_file), "--json")
    rep = json.loads(out)
    assert [a["hops"] for a in rep["agents"]] == [1, 2, 1, 2]
    assert rep["agents"][1]["dims"] == [2, 0, 2, 0]
    assert rep["best_rate"] == "inf"  # JSON has no infinity: the string "inf" (unbounded)


@pytest.mark.slow
def test_design_writes_file_and_certify_reads_it(capsys, paper_file, tmp_path):
    out_file = tmp_path / "design.json"
    code, _, err = run(capsys, "design", str(paper_file), "-o", str(out_file))
    assert code == 0, err
    data = json.loads(out_file.read_text())
    assert data["format"] == "multihop-design-1"
    assert data["n"] == 4
    assert [a["hops"] for a in data["agents"]] == [1, 2, 1, 2]
    assert data["agents"][1]["N"][0] == {"hop": 1, "from": "1", "gain": []}
    # refuse to overwrite without --force; the good file stays
    before = out_file.read_text()
    code, _, err = run(capsys, "design", str(paper_file), "-o", str(out_file))
    assert code == 2
    assert "--force" in err
    assert out_file.read_text() == before
    code, _, _ = run(capsys, "design", str(paper_file), "-o", str(out_file), "--force")
    assert code == 0
    code, out, err = run(capsys, "certify", str(paper_file), "--design", str(out_file), "--json")
    assert code == 0, err
    cert = json.loads(out)
    for key in ("rate", "eta", "kappa", "gamma_c", "gamma_d"):
        assert isinstance(cert[key], float)
    code, out2, _ = run(capsys, "certify", str(paper_file), "--json")
    assert json.loads(out2)["kappa"] == pytest.approx(cert["kappa"], rel=1e-9)
    # the design read back is the same observer
    sc = load_scenario(paper_file)
    obs = load_design(out_file, sc)
    assert obs.meets_property1


@pytest.mark.slow
def test_certify_table(capsys, paper_file):
    code, out, err = run(capsys, "certify", str(paper_file))
    assert code == 0
    assert "certified rate" in out
    assert "warning" not in err  # the template's default targets certify the requested rate
    code, out, err = run(capsys, "certify", str(paper_file), "--set", "design.consensus=paper")
    assert code == 0
    assert "below the requested" in err  # the warning about the paper's radius


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("analyze", "missing.toml"), "missing.toml: no such file"),
        (("analyze", "{paper}", "--set", "design.rate=0"), "design.rate"),
        (("analyze", "{paper}", "--set", "design.nope=1"), "nope"),
        (("analyze", "{paper}", "--set", "network.edges=[]"),
         r"agents '1', '2' cannot see the mode 0±2j, which the sensor of agents '3', '4' see"),
        (("certify", "{paper}", "--design", "{garbage}"), "invalid JSON"),
        (("certify", "{paper}", "--method", "magic"), "unknown certificate method"),
        (("example", "nothing"), "unknown example 'nothing'"),
        (("design", "{paper}", "-o", "{nodir}"), "does not exist"),
    ],
)
def test_errors_are_one_line_exit_2(capsys, tmp_path, paper_file, args, pattern):
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    args = [a.format(paper=paper_file, garbage=garbage, nodir=tmp_path / "no" / "d.json")
            for a in args]
    code, _, err = run(capsys, *args)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1
    assert "Traceback" not in err
    import re

    assert re.search(pattern, lines[0]), lines[0]


def test_design_from_another_scenario_is_rejected(capsys, paper_file, tmp_path):
    out_file = tmp_path / "design.json"
    assert main(["design", str(paper_file), "-o", str(out_file)]) == 0
    capsys.readouterr()
    code, _, err = run(capsys, "certify", str(paper_file), "--design", str(out_file),
                       "--set", "network.period=0.2", "--set", "design.consensus_radius=0.5")
    assert code == 2
    assert "period" in err
    code, _, err = run(capsys, "certify", str(paper_file), "--design", str(out_file),
                       "--set", "agents[0].name=x", "--set", 'network.edges=[["x","2"],'
                       '["2","3"],["3","4"],["4","x"]]')
    assert code == 2
    assert "another scenario" in err


def test_usage_error_exit_2(capsys):
    code, _, err = run(capsys, "analyze")
    assert code == 2
    assert "Missing argument" in err
