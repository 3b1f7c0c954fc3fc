"""Imports run downwards (docs/architecture.md): key rules, checked on the source with ``ast``.

Every ``import`` counts, also those inside functions (the lazy ones): a rule
is about which module may know which, not about start-up time.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "multihop"


def _module(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _imports(path: Path) -> frozenset[str]:
    """Every ``multihop.*`` name imported by ``path`` (relative imports resolved).

    ``from .pkg import name`` gives ``multihop.pkg.name`` when that is a module,
    else ``multihop.pkg``.
    """
    package = _module(path) if path.name == "__init__.py" else _module(path).rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "multihop")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            if target.split(".")[0] != "multihop":
                continue
            for alias in node.names:
                sub = SRC.joinpath(*f"{target}.{alias.name}".split("."))
                out.add(f"{target}.{alias.name}" if sub.is_dir() or sub.with_suffix(".py").exists()
                        else target)
    return frozenset(out)


def _files(*patterns: str) -> list[Path]:
    files = sorted({p for pat in patterns for p in PKG.glob(pat)})
    assert files, patterns
    return files


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _offenders(files: list[Path], forbidden: tuple[str, ...]) -> dict[str, list[str]]:
    bad = {}
    for f in files:
        hit = sorted(m for m in _imports(f) if _under(m, forbidden))
        if hit:
            bad[str(f.relative_to(PKG))] = hit
    return bad


def test_the_helper_resolves_relative_imports() -> None:
    got = _imports(PKG / "simulation" / "settings.py")
    assert "multihop.model" in got
    assert "multihop.simulation.disturbances" in got
    assert "multihop.exceptions" in got
    assert "multihop.cli.sweep" in _imports(PKG / "cli" / "entry.py")   # a module-level import
    assert "multihop.errordyn" in _imports(PKG / "cli" / "common.py")   # a lazy one


def test_the_data_model_imports_only_exceptions_and_validation() -> None:
    allowed = {"multihop.exceptions", "multihop._validation", "multihop.model_simulation",
               "multihop.model_plant"}
    for f in _files("model.py", "model_simulation.py", "model_plant.py"):
        assert _imports(f) <= allowed, (f.name, sorted(_imports(f) - allowed))


#: the layers of the computation: the file layer, the drivers and the CLI sit above them
CORE = ("subspaces.py", "diagnosis.py", "decomposition.py", "gains.py", "blockflow.py",
        "errordyn.py", "certificate/*.py", "simulation/*.py", "robust/*.py")
ABOVE_CORE = ("multihop.io", "multihop.sweeps", "multihop.experiments",
              "multihop.plotting", "multihop.runtime", "multihop.baselines",
              "multihop.examples", "multihop.cli")


def test_the_computation_never_imports_files_drivers_or_figures() -> None:
    assert _offenders(_files(*CORE), ABOVE_CORE) == {}


@pytest.mark.parametrize(("layer", "above"), [
    ("decomposition.py", ("multihop.gains", "multihop.errordyn", "multihop.certificate",
                          "multihop.simulation")),
    ("gains.py", ("multihop.errordyn", "multihop.certificate", "multihop.simulation")),
    ("errordyn.py", ("multihop.certificate", "multihop.simulation")),
    ("simulation/*.py", ("multihop.certificate", "multihop.robust", "multihop.errordyn")),
    ("certificate/*.py", ("multihop.simulation",)),
])
def test_each_stage_imports_only_the_ones_below(layer: str, above: tuple[str, ...]) -> None:
    assert _offenders(_files(layer), above) == {}


def test_simulation_settings_do_not_import_the_file_layer() -> None:
    got = _imports(PKG / "simulation" / "settings.py")
    assert not [m for m in got if _under(m, ("multihop.io",))]
    tree = ast.parse((PKG / "simulation" / "settings.py").read_text(encoding="utf-8"))
    third = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    third |= {(n.module or "").split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and not n.level}
    assert not third & {"pydantic", "tomllib", "tomli_w"}


def test_nothing_imports_the_command_line() -> None:
    cli = _files("cli/*.py")
    others = [f for f in _files("**/*.py") if f not in cli]
    bad = {str(f.relative_to(PKG)): sorted(m for m in _imports(f) if _under(m, ("multihop.cli",)))
           for f in others}
    assert {k: v for k, v in bad.items() if v} == {}


#: the modules that draw (matplotlib is imported inside them, nowhere else)
DRAWING = ("plotting/*.py", "baselines/figures.py", "sweeps/plotting.py", "runtime/plots.py",
           "experiments/figures.py", "experiments/reports.py",
           "cli/simulate.py", "cli/runtime.py")


def test_only_the_figure_modules_import_matplotlib() -> None:
    drawing = set(_files(*DRAWING))
    users = set()
    for f in _files("**/*.py"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        if any(m.split(".")[0] == "matplotlib" for m in names):
            users.add(f)
    assert users <= drawing, sorted(str(f.relative_to(PKG)) for f in users - drawing)


def test_one_code_path_for_flow_and_jump() -> None:
    """The simulator, the robust worst-case search and the runtime agents share the engine."""
    engine = "multihop.simulation.engine"
    for rel in ("simulation/runner.py", "simulation/kernels.py", "robust/search.py",
                "runtime/observer.py", "runtime/replay.py", "agent_observer.py"):
        assert engine in _imports(PKG / rel), rel
    assert "multihop.simulation" in _imports(PKG / "baselines" / "hybrid.py")  # simulate()


def test_no_import_cycles() -> None:
    """No module reaches itself through imports (lazy and type-only ones included)."""
    import networkx as nx

    graph = nx.DiGraph()
    for f in PKG.rglob("*.py"):
        graph.add_edges_from((_module(f), t) for t in _imports(f))
    cycles = [c for c in nx.simple_cycles(graph, length_bound=10) if len(c) > 1]
    assert cycles == [], cycles


def test_robust_builds_on_the_ladder_never_the_reverse() -> None:
    assert _offenders(_files("certificate/*.py"), ("multihop.robust",)) == {}
    assert "multihop.certificate" in _imports(PKG / "robust" / "certify.py")


def _documented_root() -> set[str]:
    text = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text(
        encoding="utf-8")
    block = text.split("<!-- root-modules -->")[1].split("<!-- /root-modules -->")[0]
    return {name.strip(" `\n") for name in block.replace("\n", " ").split(",")}


def test_the_root_holds_only_the_documented_pipeline_modules() -> None:
    """Nothing lands at the package root unless docs/architecture.md lists it there."""
    root = {p.stem for p in PKG.glob("*.py")}
    assert root == _documented_root(), (sorted(root - _documented_root()),
                                        sorted(_documented_root() - root))
    packages = {p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}
    assert packages == {"certificate", "robust", "simulation", "io", "plotting", "baselines",
                        "sweeps", "experiments", "runtime", "examples", "cli"}
