"""The data model: specs kept as the user gave them, targets resolved at design time.

Bertollo et al., "Distributed hybrid observer with prescribed convergence rate
for a linear plant using multi-hop decomposition" (arXiv 2203.10817), Section V
gives the paper example used here.
"""

from __future__ import annotations

import ast
import dataclasses
import math
import typing
import warnings
from pathlib import Path

import numpy as np
import pytest

import multihop
from multihop import model
from multihop.exceptions import InvalidInputError
from multihop.gains import DesignTargets, design, resolve_targets
from multihop.io import design_fingerprint, design_to_dict, load_design, save_design
from multihop.io.scenario import example_scenario, example_text, load_scenario
from multihop.model import DesignSpec, Network, Scenario, SimulationSpec

SRC = Path(multihop.__file__).parent


def test_every_spec_is_in_the_model_and_exported() -> None:
    import multihop.simulation.settings as settings_mod

    for name in ("Plant", "Agent", "Network", "DesignSpec", "Scenario", "SimulationSpec",
                 "TimingSpec", "DisturbanceSpec", "Dropout"):
        cls = getattr(model, name)
        assert name in model.__all__
        assert name in multihop.__all__
        assert getattr(multihop, name) is cls
    for name in ("SimulationSpec", "TimingSpec", "DisturbanceSpec", "Dropout"):
        # the old import paths keep working
        assert getattr(settings_mod, name) is getattr(model, name)


def test_scenario_simulation_is_typed() -> None:
    hints = typing.get_type_hints(Scenario)
    assert hints["simulation"] == SimulationSpec | None
    assert hints["design"] is DesignSpec


def _imports(path: Path) -> set[str]:
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            mods.add("." * node.level + (node.module or ""))
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    return mods


@pytest.mark.parametrize("rel", ["model.py", "model_simulation.py", "simulation/settings.py"])
def test_data_model_does_not_import_the_file_layer(rel: str) -> None:
    mods = _imports(SRC / rel)
    bad = {m for m in mods if m.split(".")[0] in ("pydantic", "tomllib", "tomli_w")
           or m.lstrip(".") in ("scenario", "io", "_scenario_schema")
           or m.lstrip(".").startswith(("io.", "scenario"))}
    assert not bad, f"{rel} imports the file layer: {bad}"


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_object_setattr_only_while_constructing() -> None:
    """``object.__setattr__`` normalises fields in ``__post_init__``; no copy is mutated."""
    offenders = []
    for path in SRC.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef) or fn.name == "__post_init__":
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Attribute) and node.attr == "__setattr__" \
                        and isinstance(node.value, ast.Name) and node.value.id == "object":
                    offenders.append(f"{path.relative_to(SRC)}:{node.lineno} in {fn.name}")
    assert not offenders


def test_design_spec_is_kept_as_given() -> None:
    sc = example_scenario("paper")
    assert sc.design == DesignSpec(1.0, -5.0, None, "graded")
    moved = sc.replace(network=Network(sc.network.edges, 0.2))
    assert moved.design == sc.design


def test_constructors_raise_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sc = example_scenario("paper", ["design.consensus=paper"])
        Scenario(sc.plant, sc.agents, sc.network, DesignSpec(1.0, consensus="radius",
                                                             consensus_radius=math.exp(-0.1)))
        obs = design(sc)  # the note is recorded, not warned
    assert obs.targets.defective
    assert len(obs.notes) == 1
    assert "defective" in obs.notes[0]
    assert design(example_scenario("paper")).notes == ()


def test_explicit_radius_is_checked_against_the_period() -> None:
    sc = example_scenario("paper", ["design.consensus_radius=0.8"])
    with pytest.raises(InvalidInputError, match=r"`design.consensus_radius` = 0.8 must lie in"):
        sc.replace(network=Network(sc.network.edges, 0.5))


def test_targets_are_recorded_on_the_design() -> None:
    obs = design(example_scenario("paper"))
    assert obs.targets == DesignTargets(1.0, -5.0, math.exp(-0.2), "graded", 0.1)
    assert obs.targets.bound == pytest.approx(math.exp(-0.1))
    deadbeat = design(example_scenario("paper"), consensus="deadbeat")
    assert deadbeat.targets.consensus == "deadbeat"
    assert all(r == pytest.approx(0.0, abs=1e-9) for row in deadbeat.consensus_radius
               for r in row)
    with pytest.raises(InvalidInputError, match="unknown consensus target 'nope'"):
        resolve_targets(DesignSpec(1.0), 0.1, "nope")


def _same_design(a, b) -> None:
    assert a.targets == b.targets
    for La, Lb in zip(a.L, b.L, strict=True):
        np.testing.assert_allclose(La, Lb, atol=1e-12)
    for ra, rb in zip(a.N, b.N, strict=True):
        for ga, gb in zip(ra, rb, strict=True):
            assert (ga.agent, ga.sender, ga.hop) == (gb.agent, gb.sender, gb.hop)
            np.testing.assert_allclose(ga.gain, gb.gain, atol=1e-12)


@pytest.mark.parametrize("period", [0.05, 0.2])
def test_period_sweep_same_from_file_and_from_python(tmp_path, period: float) -> None:
    """A changed period re-derives the default targets both ways (issue 11)."""
    path = tmp_path / "paper.toml"
    path.write_text(example_text("paper"))
    from_file = load_scenario(path, overrides=[f"network.period={period}"])
    base = load_scenario(path)
    from_python = base.replace(network=Network(base.network.edges, period))
    a, b = design(from_file), design(from_python)
    _same_design(a, b)
    assert a.targets.consensus_radius == pytest.approx(math.exp(-2 * period))
    assert a.targets.period == period
    assert design_fingerprint(from_file) == design_fingerprint(from_python)


def test_fingerprint_hashes_resolved_targets(tmp_path) -> None:
    sc = example_scenario("paper")
    written = sc.replace(design=DesignSpec(1.0, -5.0, math.exp(-0.2), "graded"))
    assert design_fingerprint(sc) == design_fingerprint(written)  # default == written out
    fp = design_fingerprint(sc)["targets"]
    assert fp == {"rate": 1.0, "local_abscissa": -5.0, "consensus_radius": math.exp(-0.2),
                  "consensus": "graded"}
    path = save_design(design(sc), tmp_path / "d.json")
    assert load_design(path, written).targets == design(sc).targets
    other = sc.replace(network=Network(sc.network.edges, 0.05))
    with pytest.raises(InvalidInputError, match=r"the period differs.*design\.consensus_radius"
                                                r" differs"):
        load_design(path, other)
    # a design aimed at another family says so in its file
    dead = design_to_dict(design(sc, consensus="deadbeat"))
    assert dead["fingerprint"]["targets"]["consensus"] == "deadbeat"


def test_dataclasses_replace_revalidates() -> None:
    sc = example_scenario("paper")
    with pytest.raises(InvalidInputError, match=r"`network\.edges\[4\]` names unknown sender"):
        dataclasses.replace(sc, network=Network((*sc.network.edges, ("9", "1")), 0.1))


def test_sweep_definition_from_file_and_from_python_agree(tmp_path) -> None:
    from multihop.io.scenario import parse_scenario
    from multihop.sweeps.definition import SweepDefinition

    path = tmp_path / "paper.toml"
    path.write_text(example_text("paper"))
    vary = {"network.period": "0.05,0.2"}
    defs = [SweepDefinition.build(src, vary, runs=1, samples=2)
            for src in (path, load_scenario(path))]
    for k in range(2):
        scs = [parse_scenario(d.scenario, overrides=d.assignments(k)) for d in defs]
        assert scs[0].design == scs[1].design == DesignSpec(1.0, -5.0, None, "graded")
        assert design(scs[0]).targets == design(scs[1]).targets


def _without_hold_step(tmp_path: Path) -> Path:
    text = "\n".join(ln for ln in example_text("paper").splitlines()
                     if not ln.lstrip().startswith(("hold_step", "xhat0")))
    path = tmp_path / "paper.toml"
    path.write_text(text + "\n")
    return path


def test_simulation_spec_is_kept_as_given(tmp_path) -> None:
    """``hold_step``/``xhat0`` absent from the file stay ``None`` until the run (issue 11)."""
    from multihop.simulation.settings import resolve_settings

    sc = load_scenario(_without_hold_step(tmp_path))
    assert sc.simulation.hold_step is None
    assert sc.simulation.xhat0 is None
    spec = resolve_settings(sc).spec
    assert spec.hold_step == pytest.approx(0.001)
    np.testing.assert_array_equal(spec.xhat0, np.zeros((4, 4)))
    assert example_scenario("paper").simulation.hold_step == 0.001  # written: kept


@pytest.mark.parametrize("period", [0.05, 0.2])
def test_period_change_rederives_the_hold_step(tmp_path, period: float) -> None:
    """A period changed from Python gives ``period / 100``, as from the file or a sweep."""
    from multihop.io.scenario import parse_scenario
    from multihop.simulation import simulate
    from multihop.simulation.settings import resolve_settings
    from multihop.sweeps.definition import SweepDefinition, point_seed

    path = _without_hold_step(tmp_path)
    base = load_scenario(path)
    from_python = base.replace(network=Network(base.network.edges, period))
    from_file = load_scenario(path, overrides=[f"network.period={period}"])
    sweep = SweepDefinition.build(path, {"network.period": f"{period}"}, runs=1, samples=2)
    from_sweep = parse_scenario(sweep.scenario, overrides=sweep.assignments(0))
    for sc in (from_python, from_file, from_sweep):
        assert resolve_settings(sc).spec.hold_step == pytest.approx(period / 100)
    assert point_seed(from_python) == point_seed(from_file) == point_seed(from_sweep)
    short = {"duration": 1.0}
    a = simulate(from_python, design(from_python), **short)
    b = simulate(from_file, design(from_file), **short)
    assert a.scenario.simulation.hold_step == pytest.approx(period / 100)
    np.testing.assert_allclose(a.xhat, b.xhat, rtol=0, atol=1e-12)
