"""The documentation: a strict mkdocs build, its generated pages, and its examples.

``mkdocs build --strict`` turns every warning (a broken link, a missing
snippet, a docstring mkdocstrings cannot read) into a failure; the hooks of
``docs/_hooks/multihop_docs.py`` run the commands shown in the pages and fail
the build when one exits with another status than the page says. The
``>>>`` examples of the pages run here as doctests, without mkdocs.
"""

from __future__ import annotations

import doctest
import html
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

import multihop
from multihop.io.scenario import example_text, list_examples

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HOOKS = DOCS / "_hooks" / "multihop_docs.py"

#: pages whose ``>>>`` examples are doctests (run from a folder holding ``paper.toml``)
DOCTEST_PAGES = ("getting-started.md", "own-network.md", "consensus.md", "inputs.md")


def _load_hooks():
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    spec = importlib.util.spec_from_file_location("multihop_docs", HOOKS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _text(page: Path) -> str:
    """Visible text of a built page (tags stripped, entities decoded)."""
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text(encoding="utf-8")))


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", OPENBLAS_NUM_THREADS="1",
               MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
         "-f", str(ROOT / "mkdocs.yml"), "-d", str(out)],
        cwd=out, env=env, capture_output=True, text=True, timeout=600, check=False)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{log}"
    assert "WARNING" not in log, log
    return out


@pytest.mark.integration
@pytest.mark.slow
def test_build_is_strict_and_complete(site: Path) -> None:
    assert (site / "index.html").is_file()
    for page in ("getting-started", "own-network", "tutorial", "notation", "conventions",
                 "consensus", "theory", "cli", "api"):
        assert (site / page / "index.html").is_file(), page
    for fig in ("getting-started-errors.png", "no-spanning-tree-network.png"):
        data = (site / "figures" / fig).read_bytes()
        assert data.startswith(b"\x89PNG"), fig


@pytest.mark.integration
@pytest.mark.slow
def test_cli_reference_has_every_command(site: Path) -> None:
    import typer.main

    from multihop.cli.entry import app

    root = typer.main.get_command(app)
    ctx = root.context_class(root, info_name="multihop")
    text = _text(site / "cli" / "index.html")
    for name in root.list_commands(ctx):
        cmd = root.get_command(ctx, name)
        assert f"multihop {name}" in text, name
        sub = cmd.context_class(cmd, info_name=name, parent=ctx)
        for param in cmd.get_params(sub):
            for opt in param.opts:
                if opt.startswith("-"):
                    assert opt in text, f"{name} {opt}"


@pytest.mark.integration
@pytest.mark.slow
def test_pages_show_what_the_commands_print(site: Path) -> None:
    """The outputs in the pages are the program's own (the error text, the table)."""
    page = _text(site / "own-network" / "index.html")
    scenario = multihop.example_scenario("not-detectable")
    with pytest.raises(multihop.NotDetectableError) as info:
        multihop.decompose(scenario)
    # the page wraps long lines as an 80-column terminal does
    assert f"error: {info.value}" in " ".join(page.split())
    assert "$ multihop analyze no-spanning-tree.toml" in page
    assert "best achievable rate: 6 (every rate below it can be certified)" in page
    start = _text(site / "getting-started" / "index.html")
    assert re.search(r"certified rate\s*│\s*0\.900497", start)
    tutorial = _text(site / "tutorial" / "index.html")
    assert "multihop.Scenario.from_statespace" in tutorial


def test_cli_reference_is_generated_from_the_app() -> None:
    """Without building: the generated Markdown lists what ``--help`` lists."""
    from multihop.cli.entry import main

    hooks = _load_hooks()
    md = hooks.cli_reference()
    assert md.startswith("# Command-line reference")
    for cmd in ("example", "analyze", "design", "certify"):
        assert f"`multihop {cmd}`" in md
        assert main([cmd, "--help"]) == 0
    assert "`--set <list[str]>`" in md


def test_run_markers_are_replaced_and_checked() -> None:
    hooks = _load_hooks()
    from mkdocs.exceptions import PluginError

    page = SimpleNamespace(file=SimpleNamespace(src_uri="x.md"))
    try:
        md = hooks.on_page_markdown("a\n<!-- run: multihop example --list -->\nb", page, {}, None)
        assert md.splitlines()[1:3] == ["```console", "$ multihop example --list"]
        assert all(name in md for name in list_examples())
        with pytest.raises(PluginError, match="exited with 2, the page expects 0"):
            hooks.on_page_markdown("<!-- run: multihop analyze not-detectable.toml -->",
                                   page, {}, None)
        md = hooks.on_page_markdown(
            "<!-- run (exit 2): multihop analyze not-detectable.toml -->", page, {}, None)
        assert "error: the plant is not collectively alpha-detectable" in md
    finally:
        hooks.on_post_build({})


def test_optional_pages_join_the_nav_when_present(tmp_path) -> None:
    hooks = _load_hooks()
    nav = [{"Home": "index.md"}, {"Your own network": "own-network.md"}, {"API": "api.md"}]
    config = {"nav": [dict(e) for e in nav], "docs_dir": str(tmp_path), "mdx_configs": {}}
    assert hooks.on_config(config)["nav"] == nav                 # no sweeps.md: unchanged
    (tmp_path / "sweeps.md").write_text("# Sweeps\n")
    config = {"nav": [dict(e) for e in nav], "docs_dir": str(tmp_path),
              "mdx_configs": {"pymdownx.snippets": {"base_path": ["."]}}}
    out = hooks.on_config(config)
    assert out["nav"][2] == {"Parameter sweeps": "sweeps.md"}   # after "Your own network"
    assert out["mdx_configs"]["pymdownx.snippets"]["base_path"] == [str(ROOT)]
    assert hooks.on_config(out)["nav"] == out["nav"]             # not added twice


def test_sphinx_roles_become_code() -> None:
    spec = importlib.util.spec_from_file_location("griffe_roles",
                                                  DOCS / "_hooks" / "griffe_roles.py")
    pytest.importorskip("griffe", reason="griffe (mkdocstrings[python]) is not installed")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.plain_roles(":class:`~multihop.model.Scenario`, :func:`simulate`,"
                              " :mod:`the engine <.engine>`") == \
        "`Scenario`, `simulate`, `the engine`"
    assert doctest.testmod(module).failed == 0


def _page_doctest(path: Path) -> doctest.DocTest:
    """The ``>>>`` examples of a Markdown page; a code fence ends an expected output."""
    text = re.sub(r"^[ \t]*```.*$", "", path.read_text(encoding="utf-8"), flags=re.MULTILINE)
    return doctest.DocTestParser().get_doctest(text, {}, path.name, str(path), 0)


@pytest.mark.parametrize("page", DOCTEST_PAGES)
def test_page_examples_run(page: str, tmp_path, monkeypatch) -> None:
    (tmp_path / "paper.toml").write_text(example_text("paper"), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    test = _page_doctest(DOCS / page)
    assert test.examples, f"docs/{page} has no >>> examples"
    report: list[str] = []
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    result = runner.run(test, out=report.append)
    assert result.failed == 0, "".join(report)
