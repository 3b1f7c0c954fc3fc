"""Imports run downwards (docs/architecture.md): key rules, checked on the source with ``ast``.

Every ``import`` counts, also those inside functions (the lazy ones): a rule
is about which module may know which, not about start-up time.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path
from typing import Any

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
    for node in _nodes(path):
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
    f = PKG / "simulation" / "settings.py"
    third = {a.name.split(".")[0] for n in _nodes(f) if isinstance(n, ast.Import)
             for a in n.names}
    third |= {(n.module or "").split(".")[0] for n in _nodes(f)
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
        names = {a.name for n in _nodes(f) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in _nodes(f) if isinstance(n, ast.ImportFrom)}
        if any(m.split(".")[0] == "matplotlib" for m in names):
            users.add(f)
    assert users <= drawing, sorted(str(f.relative_to(PKG)) for f in users - drawing)


def test_one_code_path_for_flow_and_jump() -> None:
    """The simulator, the robust worst-case search and the runtime agents share the engine."""
    engine = "multihop.simulation.engine"
    for rel in ("simulation/runner.py", "simulation/kernels.py", "robust/search.py",
                "robust/gainsearch.py", "runtime/observer.py", "runtime/replay.py",
                "agent_observer.py"):
        assert engine in _imports(PKG / rel), rel
    assert "multihop.simulation" in _imports(PKG / "baselines" / "hybrid.py")  # simulate()


def test_no_import_cycles() -> None:
    """No module reaches itself through imports (lazy and type-only ones included)."""
    import networkx as nx

    graph = nx.DiGraph()
    for f in PKG.rglob("*.py"):
        graph.add_edges_from((_module(f), t) for t in _imports(f))
    assert _cycles(graph) == []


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


# -- private names, cycles over the package and the benchmarks, one rule per question ----

ROOT = SRC.parent
BENCH = ROOT / "benchmarks"

#: private names imported across modules that are known and owned elsewhere: to retire
#: (robust/, issue 25's certificate/robust part); nothing may be added here
KNOWN_PRIVATE = {
    ("multihop.robust.margins", "multihop.robust.search._periodic"),
    ("multihop.robust.multirate", "multihop.robust.comparison._schur"),
}


def _dotted(path: Path) -> str:
    base = SRC if path.is_relative_to(SRC) else ROOT
    parts = list(path.relative_to(base).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


@cache
def _nodes(path: Path) -> tuple[ast.AST, ...]:
    """Every node of ``path``, walked once for all the checks below."""
    return tuple(ast.walk(_tree(path)))


def _cycles(graph: Any) -> list[list[str]]:
    """One cycle of each strongly connected group of modules (none when the graph is a DAG).

    Linear in the graph (Tarjan), where enumerating every simple cycle is not.
    """
    import networkx as nx

    out = []
    for group in nx.strongly_connected_components(graph):
        if len(group) > 1:
            out.append([a for a, _ in nx.find_cycle(graph.subgraph(group))])
    return out


@cache
def _is_module(dotted: str) -> bool:
    for base in (SRC, ROOT):
        sub = base.joinpath(*dotted.split("."))
        if sub.is_dir() or sub.with_suffix(".py").exists():
            return True
    return False


def _project_files() -> list[Path]:
    return sorted([*PKG.rglob("*.py"), *BENCH.rglob("*.py")])


@cache
def _scan(path: Path) -> tuple[tuple[tuple[str, int], ...], tuple[tuple[str, str, int], ...]]:
    """One walk of ``path``: its imports (:func:`_targets`) and its ``name._attr`` reads."""
    me = _dotted(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    reads = []
    for node in _nodes(path):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            out += [(f"{target}.{a.name}", node.lineno) for a in node.names]
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.attr.startswith("_") and not node.attr.startswith("__")):
            reads.append((node.value.id, node.attr, node.lineno))
    return (tuple((t, line) for t, line in out if t.split(".")[0] in ("multihop", "benchmarks")),
            tuple(reads))


def _targets(path: Path) -> tuple[tuple[str, int], ...]:
    """``(dotted name, line)`` of every multihop / benchmarks name ``path`` imports.

    ``from m import x`` gives ``m.x`` (a module or a name in ``m``); lazy and
    ``TYPE_CHECKING`` imports count.
    """
    return _scan(path)[0]


def _module_of(dotted: str) -> str:
    """The module a dotted import name lives in (the name itself when it is a module)."""
    return dotted if _is_module(dotted) else dotted.rpartition(".")[0]


def _private_imports(path: Path) -> list[str]:
    """Private names ``path`` takes from another module (a sibling ``_module`` excepted)."""
    me = _dotted(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    bad = []
    for target, line in _targets(path):
        parts = target.split(".")
        hidden = [k for k, w in enumerate(parts) if w.startswith("_") and not w.startswith("__")]
        if not hidden:
            continue
        k = hidden[0]
        sibling = (".".join(parts[:k]) == package and _is_module(".".join(parts[:k + 1]))
                   and len(hidden) == 1)
        if not sibling and (me, target) not in KNOWN_PRIVATE:
            bad.append(f"{path.relative_to(ROOT)}:{line}: {target}")
    # module._name through a module bound by an import
    bound = {target.rpartition(".")[2]: target for target, _ in _targets(path)
             if _is_module(target)}
    for name, attr, line in _scan(path)[1]:
        if name in bound:
            bad.append(f"{path.relative_to(ROOT)}:{line}: {bound[name]}.{attr}")
    return bad


def test_the_private_name_check_sees_what_it_must() -> None:
    assert _private_imports(PKG / "robust" / "margins.py") == []       # known, listed
    assert "multihop.baselines._common.Problem" in {t for t, _ in _targets(
        PKG / "baselines" / "kcf.py")}
    assert _private_imports(PKG / "baselines" / "kcf.py") == []        # a sibling _module
    assert _module_of("multihop.plotting.style.styled") == "multihop.plotting.style"
    probe = PKG / "plotting" / "_probe_private.py"
    assert not probe.exists()
    _scan.cache_clear()
    _tree.cache_clear()
    try:
        probe.write_text("from .style import styled as _s\nfrom ..errordyn import _build\n"
                         "from ..baselines._common import Problem\n"
                         "from . import style\nstyle._hidden\n", encoding="utf-8")
        got = _private_imports(probe)
    finally:
        probe.unlink()
        _scan.cache_clear()
        _tree.cache_clear()
    assert [g.rpartition(": ")[2] for g in got] == [
        "multihop.errordyn._build", "multihop.baselines._common.Problem",
        "multihop.plotting.style._hidden"]


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_no_private_names_across_modules() -> None:
    """What modules share has a public name; a package's own ``_module`` serves its siblings."""
    bad = [b for f in _project_files() for b in _private_imports(f)]
    assert bad == [], "\n".join(bad)


def test_the_private_modules_are_documented() -> None:
    """Each ``_module.py`` shared within its package is named in docs/architecture.md."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    private = [f for f in _project_files()
               if f.name.startswith("_") and not f.name.startswith("__")]
    assert private
    missing = [str(f.relative_to(ROOT)) for f in private
               if f"`{f.relative_to(PKG if f.is_relative_to(PKG) else ROOT).as_posix()}`"
               not in text]
    assert missing == []


def test_no_import_cycles_in_the_package_and_the_benchmarks() -> None:
    """No module reaches itself (lazy and ``TYPE_CHECKING`` imports included)."""
    import networkx as nx

    graph = nx.DiGraph()
    files = _project_files()
    for f in files:
        me = _dotted(f)
        graph.add_edges_from((me, m) for m in {_module_of(t) for t, _ in _targets(f)}
                             if m != me and _is_module(m))
    assert {"benchmarks.report", "benchmarks.__main__"} <= set(graph)
    assert _cycles(graph) == []


def test_the_loops_share_a_frozen_plan() -> None:
    """The fused loop and the event queue read one RunPlan, never each other's state."""
    import dataclasses

    from multihop.simulation.plan import RunPlan

    assert dataclasses.fields(RunPlan)
    assert RunPlan.__dataclass_params__.frozen  # type: ignore[attr-defined]
    fused = {_module_of(t) for t, _ in _targets(PKG / "simulation" / "fused.py")}
    assert "multihop.simulation.plan" in fused
    assert "multihop.simulation.runner" not in fused
    assert "multihop.simulation.plan" in _imports(PKG / "simulation" / "runner.py")


def test_the_version_is_read_in_one_place() -> None:
    """Written once (pyproject.toml), read by ``io.files.package_version`` only."""
    readers = []
    for f in _files("**/*.py"):
        text = f.read_text(encoding="utf-8")
        if f != PKG / "__init__.py" and "__version__" in text:
            readers.append(str(f.relative_to(PKG)))
        assert 'version = "' not in text, f
    assert readers == []
    uses = [f for f in _files("**/*.py")
            if 'version("multihop")' in f.read_text(encoding="utf-8")]
    assert uses == [PKG / "io" / "files.py"]


def test_one_caching_policy() -> None:
    """Derived values are kept on their owner (multihop.caching), never in id()-keyed globals."""
    allowed = {"simulation/links.py",      # a sampler's per-run chain state, not a cache
               "runtime/launcher.py"}      # de-duplication of live workers
    users = sorted(str(f.relative_to(PKG)) for f in _files("**/*.py")
                   if any(isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
                          and n.func.id == "id"
                          for n in _nodes(f)))
    assert set(users) <= allowed, users
    weak = [str(f.relative_to(PKG)) for f in _files("**/*.py")
            if "weakref" in {a.name for n in _nodes(f)
                             if isinstance(n, ast.Import) for a in n.names}]
    assert weak == []
    # no cache disguised as a field of a frozen dataclass (a dict excluded from ==)
    hidden = []
    for f in _files("**/*.py"):
        for n in _nodes(f):
            if (isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "field"
                    and any(k.arg == "compare" for k in n.keywords)
                    and any(k.arg == "default_factory" and isinstance(k.value, ast.Name)
                            and k.value.id == "dict" for k in n.keywords)):
                hidden.append(f"{f.relative_to(PKG)}:{n.lineno}")
    assert hidden == []


def test_the_cycle_check_sees_a_planted_cycle() -> None:
    import networkx as nx

    graph = nx.DiGraph([("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e")])
    found = _cycles(graph)
    assert len(found) == 1
    assert set(found[0]) == {"a", "b", "c"}
    assert _cycles(nx.DiGraph([("a", "b"), ("b", "c")])) == []


def _literal_text(node: ast.AST) -> str | None:
    """The text of a string literal or f-string as written (placeholders as ``{...}``)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        text = ast.unparse(node)            # f'...' or f"..."
        return text[2:-1]
    return None


def _sliceable_messages(path: Path) -> list[int]:
    """Lines of ``InvalidInputError(f"`field` ...", field)`` calls: the message names its
    field in front, so a file reader would have to slice ``detail`` off the text."""
    out = []
    for n in _nodes(path):
        if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Name | ast.Attribute)):
            continue
        if (n.func.id if isinstance(n.func, ast.Name) else n.func.attr) != "InvalidInputError":
            continue
        kws = {k.arg: k.value for k in n.keywords}
        fld = n.args[1] if len(n.args) > 1 else kws.get("field")
        if not n.args or fld is None:
            continue
        msg = _literal_text(n.args[0])
        name = _literal_text(fld)
        if name is None:
            name = "{" + ast.unparse(fld) + "}"
        if msg is not None and msg.startswith(f"`{name}` "):
            out.append(n.lineno)
    return out


def test_messages_about_a_field_are_built_from_their_two_parts() -> None:
    """``InvalidInputError.at_field(detail, field)``, never a message sliced afterwards."""
    bad = {str(f.relative_to(PKG)): lines for f in _files("**/*.py")
           if (lines := _sliceable_messages(f))}
    assert bad == {}


def test_the_field_message_check_sees_what_it_must(tmp_path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text('def f(x, k):\n'
                     '    raise InvalidInputError(f"`plant.A` has NaN", "plant.A")\n'
                     '    raise InvalidInputError(f"`{x}` is wrong", x)\n'
                     '    raise InvalidInputError(f"`e[{k}]` is wrong", field=f"e[{k}]")\n'
                     '    raise InvalidInputError.at_field("is wrong", x)\n'
                     '    raise InvalidInputError("`other` is wrong", x)\n', encoding="utf-8")
    assert _sliceable_messages(probe) == [2, 3, 4]
