"""Issue 25: inputs a new user tried, each refused in one clear line (or computed).

Every case runs the command line through ``main([...])``: exit status 2 and one
``error:`` line naming the field and the fix, no warning lines, no traceback;
the legitimate inputs (a long period with fast modes, nearly collinear sensors)
are computed instead.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from multihop.cli.entry import main
from multihop.exceptions import InvalidInputError
from multihop.io.scenario import example_text

PAPER = example_text("paper")


def _edit(old: str, new: str, text: str = PAPER) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.fixture
def paper_file(tmp_path: Path) -> Path:
    f = tmp_path / "s.toml"
    f.write_text(PAPER)
    return f


def _one_error(capsys, code: int, pattern: str) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert code == 2, err
    assert len(errors) == 1, err
    assert not [ln for ln in lines if ln.startswith(("warning:", "internal error"))], err
    assert "Traceback" not in err
    assert re.search(pattern, errors[0]), errors[0]
    return errors[0]


# -- scenario values that double precision cannot carry ------------------------------------
def test_plant_entries_around_1e200(tmp_path, capsys):
    f = tmp_path / "big.toml"
    f.write_text(_edit("[ 0.0, 1.0,  0.0, 0.0]", "[ 0.0, 1e200,  0.0, 0.0]"))
    line = _one_error(capsys, main(["design", str(f), "-o", str(tmp_path / "d.json")]),
                      r"s?big\.toml: `plant\.A` has an entry of magnitude 1e\+200")
    assert "rescale" in line
    assert not (tmp_path / "d.json").exists()


def test_large_but_representable_entries_pass_validation():
    from multihop._validation import LARGEST_ENTRY, as_matrix

    assert as_matrix([[LARGEST_ENTRY, 0.0]], "plant.B").shape == (1, 2)
    with pytest.raises(InvalidInputError, match=r"`agents\[0\]\.C` has an entry of magnitude"):
        as_matrix([[2 * LARGEST_ENTRY]], "agents[0].C")


def test_period_1e6_names_the_period_and_the_longest_one(paper_file, capsys):
    line = _one_error(capsys, main(["certify", str(paper_file), "--set",
                                    "network.period=1e6"]),
                      r"s\.toml: `network\.period` = 1e\+06 s is too long for `design\.rate`")
    assert "use a period of at most 300 s" in line


def test_rate_times_period_limit_in_the_library():
    from multihop.model import MAX_RATE_PERIOD, DesignSpec

    spec = DesignSpec(2.0)
    spec.check_period(MAX_RATE_PERIOD / 2.0)          # the limit itself is accepted
    with pytest.raises(InvalidInputError, match=r"at most 150 s \(or a lower rate\)"):
        spec.check_period(MAX_RATE_PERIOD)


# -- legitimate inputs that used to fail: now computed ---------------------------------------
FAST = _edit("[ 0.0, 0.0, -2.0, 0.0]", "[ 0.0, 0.0, -20.0, 0.0]",
             _edit("[ 0.0, 0.0,  0.0, 2.0]", "[ 0.0, 0.0,  0.0, 20.0]"))


@pytest.mark.slow
def test_long_period_with_fast_modes_is_certified_under_jitter(tmp_path, capsys):
    """T = 10 s against modes at 20 rad/s: the flow over a window underflows to 0."""
    f = tmp_path / "fast.toml"
    f.write_text(FAST)
    code = main(["certify", str(f), "--set", "network.period=10", "--jitter", "0.5", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "math domain error" not in err
    assert "warning:" not in err
    import json

    report = json.loads(out)
    assert report["rate"] == pytest.approx(1.0, rel=1e-6)


def test_flow_bound_of_a_block_that_decays_below_double_precision():
    """The bound of a flow-only block whose norm underflows: an infinite rate limit."""
    import numpy as np

    from multihop.robust.contraction import _flow_only
    from multihop.robust.spec import Imperfections

    class Blk:
        dim = 1
        Abar = np.array([[-80.0]])
        senders = ()

    model = _flow_only(Blk(), Imperfections(jitter=0.5), 10.0, 1.0, 1.0)  # type: ignore[arg-type]
    assert model.limit == np.inf
    assert np.isfinite(model.rho)
    assert model.rho < 1


def test_nearly_collinear_sensors_are_designed():
    """Two rows of one agent's C 1e-8 apart: the gains are found (Property 1 met)."""
    import warnings

    import multihop
    from multihop.exceptions import NumericalWarning

    sc = multihop.parse_scenario(_edit("C = [[1.0, 0.0, 0.0, 0.0]]",
                                       "C = [[1.0, 0.0, 0.0, 0.0], [1.0, 1e-8, 0.0, 0.0]]"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)  # the rank call is close: said so
        obs = multihop.design(sc)
    assert all(obs.property1().values()), obs.property1()


# -- command-line options that contradict each other ---------------------------------------
def test_run_duration_zero_is_refused_before_any_work(paper_file, tmp_path, capsys):
    out = tmp_path / "live.npz"
    _one_error(capsys, main(["run", str(paper_file), "--duration", "0", "-o", str(out)]),
               r"--duration must be a number of seconds > 0; got 0")
    assert not out.exists()
    _one_error(capsys, main(["agent", str(paper_file), "--name", "1", "--duration", "-1",
                             "-o", str(out), "--insecure"]), r"--duration .* got -1")


def test_set_and_vary_of_the_same_key(paper_file, tmp_path, capsys):
    line = _one_error(capsys, main(["sweep", str(paper_file), "--set", "network.period=0.3",
                                    "--vary", "network.period=0.1,0.2", "--dry-run"]),
                      r"--set network\.period=0\.3 and --vary network\.period=0\.1,0\.2 both"
                      r" give `network\.period`")
    assert "drop --set network.period" in line


def test_set_and_vary_of_different_keys_still_run(paper_file, capsys):
    assert main(["sweep", str(paper_file), "--set", "simulation.duration=1", "--vary",
                 "network.period=0.1,0.2", "--runs", "2", "--dry-run"]) == 0
    assert "2 points" in capsys.readouterr().out


@pytest.mark.parametrize(("extra", "pattern"), [
    (["--timing-from-scenario", "--jitter", "0.01"],
     r"--timing-from-scenario reads jitter from the scenario's \[simulation\.timing\], and"
     r" --jitter gives another value"),
    (["--timing-from-scenario", "--delay", "0.001", "--set", "simulation.timing.delay=0.002"],
     r"--timing-from-scenario reads delay"),
    (["--set", "simulation.timing.jitter=0.01", "--jitter", "0.02"],
     r"--set simulation\.timing\.jitter=0\.01 and --jitter 0\.02 both give the jitter"),
], ids=["from-scenario+jitter", "from-scenario+delay", "set+jitter"])
def test_two_sources_for_one_imperfection(paper_file, capsys, extra, pattern):
    _one_error(capsys, main(["certify", str(paper_file), *extra]), pattern)


# -- files ----------------------------------------------------------------------------------
def test_replay_onto_its_own_input_is_refused(tmp_path, capsys):
    src = tmp_path / "in.npz"
    src.write_bytes(b"the live trace")
    _one_error(capsys, main(["replay", str(src), "-o", str(src), "--force"]),
               r"-o '.*in\.npz' is the live trace being replayed")
    _one_error(capsys, main(["replay", str(src), "-o", str(tmp_path / "r.npz"), "--plot",
                             str(src), "--force"]), r"--plot '.*in\.npz' is the live trace")
    assert src.read_bytes() == b"the live trace"


@pytest.fixture(scope="module")
def trajectory_bytes(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("traj")
    f, out = d / "s.toml", d / "t.npz"
    f.write_text(PAPER)
    assert main(["simulate", str(f), "-o", str(out), "--set", "simulation.duration=0.3"]) == 0
    return out.read_bytes()


@pytest.mark.parametrize("cut", [0, 100, 0.5], ids=["empty", "100 bytes", "half"])
@pytest.mark.parametrize("command", ["plot", "replay"])
def test_truncated_npz(tmp_path, capsys, trajectory_bytes, cut, command):
    f = tmp_path / "t.npz"
    f.write_bytes(trajectory_bytes[: int(cut * len(trajectory_bytes)) if cut < 1 else cut])
    capsys.readouterr()
    args = ["plot", str(f), "-o", str(tmp_path / "x.png")] if command == "plot" else \
        ["replay", str(f), "-o", str(tmp_path / "r.npz")]
    _one_error(capsys, main(args), r"t\.npz: cannot read this trajectory file .*truncated or"
                                   r" damaged")


def test_truncated_file_in_the_library(tmp_path, trajectory_bytes):
    from multihop.io.trajectory import load_trajectory

    f = tmp_path / "t.npz"
    f.write_bytes(trajectory_bytes[:-40])
    with pytest.raises(InvalidInputError, match="truncated or damaged") as err:
        load_trajectory(f)
    assert err.value.field == "trajectory"
    assert load_trajectory_ok(tmp_path, trajectory_bytes)


def load_trajectory_ok(tmp_path: Path, data: bytes) -> bool:
    from multihop.io.trajectory import load_trajectory

    good = tmp_path / "good.npz"
    good.write_bytes(data)
    return load_trajectory(good).t.size > 0


def test_badly_scaled_plant_is_named_not_blamed_on_the_sensors():
    """Entries around 1e50 (representable): the design fails and says to rescale."""
    import numpy as np

    import multihop
    from multihop.exceptions import DesignError
    from multihop.model import Plant

    sc = multihop.examples.paper()
    sc = sc.replace(plant=Plant(np.asarray(sc.plant.A) * 1e50))
    with pytest.raises(DesignError, match=r"badly scaled against the abscissa -5: rescale") \
            as err:
        multihop.design(sc)
    assert "collinear" not in str(err.value)
