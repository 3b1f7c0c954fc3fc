"""The documentation: the committed outputs are current, the build is strict, the examples run.

The pages (``README.md``, ``docs/*.md``) are plain Markdown with what the
program prints committed in them (``<!-- output -->`` blocks), numbers tagged
with the value they quote (``<!--=KEY-->``) and their figures in
``docs/figures/``; ``docs/_hooks/regen.py`` regenerates them. The tests here
fail when a page no longer shows what the program prints, naming the command
and the fix. ``mkdocs build --strict`` turns every warning (a broken link, a
missing figure or snippet, a docstring mkdocstrings cannot read) into a
failure. The ``>>>`` examples of the pages run here as doctests, without mkdocs.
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

import pytest

from multihop.io.scenario import example_text, list_examples

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HOOKS = DOCS / "_hooks" / "multihop_docs.py"
REGEN = DOCS / "_hooks" / "regen.py"
REGENERATE = "python docs/_hooks/regen.py"

#: pages whose ``>>>`` examples are doctests (run from a folder holding ``paper.toml``)
DOCTEST_PAGES = ("getting-started.md", "own-network.md", "consensus.md",
                 pytest.param("inputs.md", marks=pytest.mark.slow))  # ~1.2 s of CPU
#: the committed figures stay small (the repository is cloned by every reader)
FIGURES_MAX_BYTES = 1_500_000


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def regen():
    return _load(REGEN, "multihop_docs_regen")


def _hooks():
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    return _load(HOOKS, "multihop_docs")


def _text(page: Path) -> str:
    """Visible text of a built page (tags stripped, entities decoded)."""
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text(encoding="utf-8")))


def _pages_with_outputs() -> list[str]:
    regen = _load(REGEN, "multihop_docs_regen")
    return [p.relative_to(ROOT).as_posix() for p in regen.pages()
            if regen.blocks(p.read_text(encoding="utf-8"))
            or regen.value_keys(p.read_text(encoding="utf-8"))
            or regen.INCLUDE.search(p.read_text(encoding="utf-8"))]


# ---------------------------------------------------------------------------
# The committed outputs, numbers and figures
# ---------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("page", _pages_with_outputs())
def test_page_shows_what_the_program_prints_now(page: str, regen) -> None:
    """Every output block, tagged number and copied table of the page is current."""
    path = ROOT / page
    text = path.read_text(encoding="utf-8")
    stale: list[str] = []

    def compare(block, fresh: str) -> None:
        if not block.matches(fresh):
            stale.append(f"`multihop {block.args}` now prints:\n{fresh}\n--- the page has:\n"
                         f"{block.output}")

    with regen.workdir() as work:
        regen.refresh_outputs(text, page, work, compare)
    known = regen.values(regen.value_keys(text))
    stale += [f"{key} is {old} in the page, {new} now"
              for key, old, new in regen.stale_values(text, known)]
    if regen.refresh_includes(text) != text:
        stale.append("a copied table differs from its source")
    assert not stale, f"{page} is stale; run `{REGENERATE} {page}`:\n" + "\n".join(stale)


def test_every_output_block_is_well_formed(regen) -> None:
    """Each block holds one command and known options; no hidden ``run:`` markers left."""
    for path in regen.pages():
        text = path.read_text(encoding="utf-8")
        assert "<!-- run" not in text, f"{path.name}: an old hidden `<!-- run: -->` marker"
        for block in regen.blocks(text, path.name):
            assert block.args, block
            assert not block.args.startswith("multihop"), block
            assert block.expected_exit in (0, 1, 2), block
            assert block.width >= 60, block
            assert "\n$ " not in block.output, f"{path.name}: two commands in one block"
        # every marker opens a block the pattern reads (a typo would hide it)
        assert text.count("<!-- output") == len(regen.blocks(text)), path.name


def test_outputs_are_refreshed_and_exit_statuses_checked(regen) -> None:
    md = ("a\n<!-- output -->\n```console\n$ multihop example --list\nstale\n```\nb\n"
          "<!-- output (exit 2) -->\n```console\n$ multihop analyze not-detectable.toml\n```\n")
    seen = []
    with regen.workdir() as work:
        out = regen.refresh_outputs(md, "x.md", work, lambda b, fresh: seen.append(b))
        assert not seen[0].matches(regen.blocks(out)[0].output)     # "stale" was replaced
        assert all(name in out for name in list_examples())
        assert "error: the plant is not collectively alpha-detectable" in out
        assert regen.refresh_outputs(out, "x.md", work) == out       # current: unchanged
        with pytest.raises(regen.StaleOutputError, match="exited with 2, the page expects 0"):
            regen.refresh_outputs(out.replace("(exit 2) ", ""), "x.md", work)


def test_what_varies_is_masked(regen) -> None:
    block = regen.Block("p.md", "certify x", "ISS certificate (direct method, 0.16 s)")
    assert block.matches("ISS certificate (direct method, 1.2 s)")
    assert not block.matches("ISS certificate (lyapunov method, 0.16 s)")
    line = "wrote live.npz: 4 agents, 3 s in {} s wall, {} records, {} messages ({} not applied)"
    live = regen.Block("p.md", "run x", line.format(7.0, 3031, 120, 0), "varies")
    assert live.matches(line.format(21.9, 3029, 118, 16) + "\nexchanges: 4 late, 0 missed")
    assert not live.matches(line.format(7.0, 3031, 120, 0).replace("records", "lines"))
    with pytest.raises(ValueError, match="unknown output option 'colour'"):
        regen.Block("p.md", "x", "", "colour").width  # noqa: B018


def test_tagged_numbers_are_replaced(regen) -> None:
    text = "kappa = 20.6<!--=paper.kappa--> and 1<!--=paper.rate-->"
    known = {"paper.kappa": "20.6", "paper.rate": "0.9005"}
    assert regen.stale_values(text, known) == [("paper.rate", "1", "0.9005")]
    assert regen.refresh_values(text, known) == \
        "kappa = 20.6<!--=paper.kappa--> and 0.9005<!--=paper.rate-->"
    with pytest.raises(KeyError, match="no value group 'nope'"):
        regen.values({"nope.x"})


def test_figures_of_the_pages_are_committed_and_small(regen) -> None:
    """Every image a page shows is in the repository (the forge shows it), all small."""
    for path in regen.pages():
        for target in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", path.read_text(encoding="utf-8")):
            image = (path.parent / target).resolve()
            assert image.is_file(), f"{path.name} shows {target}, which is not committed"
            assert image.read_bytes().startswith(b"\x89PNG"), target
    total = sum(f.stat().st_size for f in (DOCS / "figures").iterdir())
    assert total < FIGURES_MAX_BYTES, f"docs/figures holds {total} bytes"
    assert set(regen.FIGURES) == {"paper", "pages", "compare"}
    assert set(regen.GENERATED) == {"cli", "robust"}


# ---------------------------------------------------------------------------
# The site
# ---------------------------------------------------------------------------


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
    for page in ("getting-started", "own-network", "sweeps", "tutorial", "notation",
                 "conventions", "consensus", "theory", "cli", "api"):
        assert (site / page / "index.html").is_file(), page
    for fig in ("getting-started-errors.png", "no-spanning-tree-network.png"):
        data = (site / "figures" / fig).read_bytes()
        assert data.startswith(b"\x89PNG"), fig
    start = _text(site / "getting-started" / "index.html")
    assert re.search(r"certified rate\s*│\s*0\.900497", start)   # the committed output
    assert "multihop.Scenario.from_statespace" in _text(site / "tutorial" / "index.html")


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


def test_cli_reference_lists_every_command_and_option(regen) -> None:
    """Without building: the generated reference has what ``--help`` has, help text intact."""
    import typer.main

    from multihop.cli.entry import app, main

    md = regen.GENERATED["cli"]()
    root = typer.main.get_command(app)
    ctx = root.context_class(root, info_name="multihop")
    for name in root.list_commands(ctx):
        cmd = root.get_command(ctx, name)
        assert f"## `multihop {name}`" in md, name
        sub = cmd.context_class(cmd, info_name=name, parent=ctx)
        for param in cmd.get_params(sub):
            for opt in param.opts:
                if opt.startswith("-"):
                    assert f"`{opt}" in md or f" {opt}" in md, f"{name} {opt}"
    assert "[runtime]" in md            # no word lost to Rich markup
    assert main(["certify", "--help"]) == 0
    assert "<!-- generated cli -->" in (DOCS / "cli.md").read_text(encoding="utf-8")


def test_snippets_are_anchored_at_the_root() -> None:
    hooks = _hooks()
    config = {"mdx_configs": {"pymdownx.snippets": {"base_path": ["."]}}}
    assert hooks.on_config(config)["mdx_configs"]["pymdownx.snippets"]["base_path"] == \
        [str(ROOT)]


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


def test_regen_examples_run(regen) -> None:
    assert doctest.testmod(regen).failed == 0
    assert doctest.testmod(sys.modules["multihop_sources"]).failed == 0


# ---------------------------------------------------------------------------
# The examples of the pages
# ---------------------------------------------------------------------------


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
