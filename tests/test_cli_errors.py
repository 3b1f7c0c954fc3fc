"""Issue 4: every bad input gets one line on stderr naming file and field, exit 2."""

from __future__ import annotations

import re

import pytest

from multihop.cli.entry import main
from multihop.io.scenario import example_text

PAPER = example_text("paper")


def edit(old: str, new: str, text: str = PAPER) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


CASES = [
    # (description, file text, extra args, regex on the error line)
    ("invalid TOML", edit("[network]", "[network"), (), r"s\.toml: invalid TOML"),
    ("unknown key", edit("period = 0.1", "period = 0.1\nperiode = 2"), (),
     r"s\.toml: unknown key `network\.periode`; allowed keys at `network`: period, edges"),
    ("wrong type", edit("period = 0.1", 'period = "fast"'), (), r"s\.toml: .*network\.period"),
    ("A not square", edit("    [ 0.0, 0.0, -2.0, 0.0],\n", ""), (),
     r"s\.toml: .*plant\.A.*square"),
    ("C wrong columns", edit("C = [[1.0, 0.0, 0.0, 0.0]]", "C = [[1.0, 0.0, 0.0]]"), (),
     r's\.toml: .*agents\[0\] \(agent "1"\)\.C.*3 columns; expected 4'),
    ("ragged", edit("[-1.0, 0.0,  0.0, 0.0]", "[-1.0, 0.0,  0.0]"), (),
     r"s\.toml: .*plant\.A"),
    ("NaN", edit("period = 0.1", "period = nan"), (), r"s\.toml: .*network\.period"),
    ("inf in A", edit("[ 0.0, 0.0, -2.0, 0.0]", "[ 0.0, 0.0, -2.0, inf]"), (),
     r"s\.toml: .*plant\.A"),
    ("duplicate names", edit('name = "2"', 'name = "1"'), (),
     r's\.toml: .*agents\[1\] \(agent "1"\)\.name'),
    ("unknown agent", edit('["4", "1"]]', '["4", "9"]]'), (),
     r"s\.toml: .*network\.edges\[3\].*'9'"),
    ("self-loop", edit('["4", "1"]]', '["4", "4"]]'), (), r"s\.toml: .*edges\[3\].*self-loop"),
    ("period <= 0", PAPER, ("--set", "network.period=0"), r"s\.toml: .*network\.period.*> 0"),
    ("rate <= 0", PAPER, ("--set", "design.rate=-1"), r"s\.toml: .*design\.rate.*> 0"),
    ("local_abscissa > -rate", PAPER, ("--set", "design.local_abscissa=-0.5"),
     r"s\.toml: .*design\.local_abscissa.*<= -rate"),
    ("consensus_radius too big", PAPER, ("--set", "design.consensus_radius=0.99"),
     r"s\.toml: .*design\.consensus_radius.*\[0, exp\(-rate\*period\)\]"),
    ("consensus_radius < 0", PAPER, ("--set", "design.consensus_radius=-0.1"),
     r"s\.toml: .*design\.consensus_radius"),
    ("unknown consensus", PAPER, ("--set", "design.consensus=fast"),
     r"s\.toml: .*design\.consensus"),
    ("hold_step", PAPER, ("--set", "simulation.hold_step=0.003"),
     r"s\.toml: .*simulation\.hold_step"),
    ("duration <= 0", PAPER, ("--set", "simulation.duration=0"),
     r"s\.toml: .*simulation\.duration"),
    ("x0 length", PAPER, ("--set", "simulation.x0=[1, 2]"), r"s\.toml: .*simulation\.x0"),
    ("xhat0 shape", PAPER, ("--set", "simulation.xhat0=[[0, 0, 0, 0]]"),
     r"s\.toml: .*simulation\.xhat0"),
    ("negative bound", PAPER, ("--set", "simulation.disturbances.process=-0.1"),
     r"s\.toml: .*simulation\.disturbances\.process"),
    ("jitter too big", PAPER, ("--set", "simulation.timing.jitter=0.05"),
     r"s\.toml: .*simulation\.timing\.jitter"),
    ("delay < 0", PAPER, ("--set", "simulation.timing.delay=-0.001"),
     r"s\.toml: .*simulation\.timing\.delay"),
    ("delay >= period", PAPER, ("--set", "simulation.timing.delay=0.1"),
     r"s\.toml: .*simulation\.timing\.delay"),
    ("loss = 1", PAPER, ("--set", "simulation.timing.loss=1"),
     r"s\.toml: .*simulation\.timing\.loss"),
    ("loss < 0", PAPER, ("--set", "simulation.timing.loss=-0.2"),
     r"s\.toml: .*simulation\.timing\.loss"),
    ("--set unknown path", PAPER, ("--set", "simulation.timing.lag=1"),
     r"simulation\.timing\.lag"),
    ("not detectable", PAPER, ("--set", 'network.edges=[["1","2"],["2","3"],["3","4"]]'),
     r"not collectively alpha-detectable.*agents '1', '2' cannot see"),
]


@pytest.mark.parametrize(("text", "extra", "pattern"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_bad_input_one_line_exit_2(tmp_path, capsys, text, extra, pattern):
    f = tmp_path / "s.toml"
    f.write_text(text)
    code = main(["analyze", str(f), *extra])
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert code == 2, err
    assert len(errors) == 1, err
    assert "Traceback" not in err
    assert re.search(pattern, errors[0]), errors[0]


def test_empty_agent_list(tmp_path, capsys):
    text = re.sub(r"\[\[agents\]\]\nname = \"\d\"\nC = .*\n", "", PAPER)
    text = text.replace('edges = [["1", "2"], ["2", "3"], ["3", "4"], ["4", "1"]]', "edges = []")
    f = tmp_path / "s.toml"
    f.write_text(text)
    assert main(["analyze", str(f)]) == 2
    assert "agents" in capsys.readouterr().err


def test_corrupted_design_file(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(PAPER)
    d = tmp_path / "d.json"
    assert main(["design", str(f), "-o", str(d)]) == 0
    text = d.read_text()
    d.write_text(text.replace('"hops": 1', '"hops": 3', 1))
    capsys.readouterr()
    assert main(["certify", str(f), "--design", str(d)]) == 2
    assert "agents[0]" in capsys.readouterr().err
    d.write_text(text[: len(text) // 2])
    assert main(["certify", str(f), "--design", str(d)]) == 2
    assert "invalid JSON" in capsys.readouterr().err
    d.write_text(text.replace('"n": 4', '"n": 5'))
    assert main(["certify", str(f), "--design", str(d)]) == 2
    assert "n = 5" in capsys.readouterr().err


def test_internal_error_exit_1_traceback_only_with_debug(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text(PAPER)

    def boom(*args, **kwargs):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr("multihop.decomposition.decompose", boom)  # the CLI imports it lazily
    assert main(["analyze", str(f)]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err
    assert "Traceback" not in err
    assert main(["--debug", "analyze", str(f)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert "simulated bug" in err
