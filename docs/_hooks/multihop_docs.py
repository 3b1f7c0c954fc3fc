"""MkDocs hooks of the multihop documentation (``hooks:`` in ``mkdocs.yml``).

Everything a page shows about the program is produced by the program, at build
time, so that the documentation cannot go stale:

* ``cli.md`` (generated): the command-line reference, read from the typer app
  itself (usage, help text and every argument and option of every command,
  sub-commands included), so commands added later appear without editing
  anything here;
* ``tutorial.md`` (generated): the text and code of ``examples/tutorial.ipynb``;
* ``figures/*.png`` (generated, :func:`figures`): figures drawn by
  :mod:`multihop.plotting` from the packaged examples;
* ``<!-- run: multihop ARGS -->`` in a page is replaced by a ``console`` block
  with the command and what it prints (stdout, then stderr: the CLI prints its
  warnings last). ``<!-- run (exit 2): multihop ARGS -->`` expects that exit
  status; any other status fails the build, with the output. The commands run
  in process (:func:`multihop.cli.main`), 80 columns wide (longer lines, such
  as the one-line error messages, are wrapped at spaces, as an 80-column
  terminal shows them), in one scratch folder per build that holds the
  packaged examples as ``NAME.toml`` and the repository's ``examples/``
  folder, so ``design paper.toml -o design.json`` followed by
  ``certify paper.toml --design design.json`` works as in a shell;
* optional pages written elsewhere in the project (:data:`OPTIONAL_PAGES`)
  join the navigation when their file exists.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shlex
import shutil
import tempfile
import textwrap
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

#: page file -> (title, the nav title it follows); added to the nav only if the file exists
OPTIONAL_PAGES = {"sweeps.md": ("Parameter sweeps", "Your own network")}

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "examples" / "tutorial.ipynb"
COLUMNS = "80"

_RUN = re.compile(r"<!--\s*run(?:\s*\(exit\s+(\d+)\))?:\s*multihop\s+(.*?)\s*-->", re.DOTALL)
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_state: dict[str, Any] = {"workdir": None}


# ---------------------------------------------------------------------------
# Navigation
# ---------------------------------------------------------------------------


def on_config(config: Any) -> Any:
    """Insert the optional pages that exist into the nav; anchor the snippets at the root.

    ``pymdownx.snippets`` reads its ``base_path`` relative to the working
    folder; making it absolute lets ``mkdocs build -f PATH/mkdocs.yml`` work
    from anywhere.
    """
    snippets = config["mdx_configs"].get("pymdownx.snippets")
    if snippets is not None:
        snippets["base_path"] = [str(ROOT)]
    nav = config["nav"]
    docs = Path(config["docs_dir"])
    for page, (title, after) in OPTIONAL_PAGES.items():
        if not (docs / page).is_file() or any(page in str(entry) for entry in nav):
            continue
        at = next((k + 1 for k, e in enumerate(nav) if isinstance(e, dict) and after in e),
                  len(nav))
        nav.insert(at, {title: page})
    return config


# ---------------------------------------------------------------------------
# Generated pages
# ---------------------------------------------------------------------------


def _md_escape(text: str) -> str:
    """Plain help text as Markdown: no HTML tags, emphasis or table breaks by accident."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return re.sub(r"([\\`*_|\[\]])", r"\\\1", text)


def _command_section(cmd: Any, ctx: Any, path: str, level: int, out: list[str]) -> None:
    import typer.core

    out += [f"{'#' * level} `{path}`", ""]
    if cmd.help:
        out += [_md_escape(cmd.help.strip()), ""]
    out += ["```text", cmd.get_usage(ctx).strip(), "```", ""]
    records = [(p, p.get_help_record(ctx)) for p in cmd.get_params(ctx)]
    records = [(p, r) for p, r in records if r is not None]
    if records:
        out += ["| argument / option | description |", "|---|---|"]
        for p, (names, text) in records:
            kind = "option" if p.param_type_name == "option" else "argument"
            names = names.replace("|", "\\|")
            out.append(f"| `{names}` ({kind}) | {_md_escape(text or '')} |")
        out.append("")
    if isinstance(cmd, typer.core.TyperGroup):
        for name in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, name)
            if sub is None or sub.hidden:
                continue
            sub_ctx = sub.context_class(sub, info_name=name, parent=ctx)
            _command_section(sub, sub_ctx, f"{path} {name}", min(level + 1, 4), out)


def cli_reference() -> str:
    """Markdown reference of every ``multihop`` command, from the typer app itself."""
    import typer.main

    from multihop.cli.entry import app

    root = typer.main.get_command(app)
    ctx = root.context_class(root, info_name="multihop")
    out = [
        "# Command-line reference",
        "",
        "Generated from the commands themselves when the documentation is built"
        " (`multihop COMMAND --help` shows the same). Exit status: 0 on success;"
        " 2 for invalid input or an infeasible request, with one line on stderr;"
        " 1 for an internal error (the traceback with `--debug`).",
        "",
    ]
    _command_section(root, ctx, "multihop", 2, out)
    return "\n".join(out)


def notebook_page(path: Path = NOTEBOOK) -> str:
    """The tutorial notebook as a page: its Markdown cells, and its code cells as code."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    rel = path.relative_to(ROOT).as_posix()
    note = [
        "!!! note \"A notebook\"",
        f"    This page is the text and code of `{rel}`, without outputs. Run it with",
        f"    `jupyter lab {rel}` (or any notebook client) to see the tables and figures.",
        "",
    ]
    out: list[str] = []
    for k, cell in enumerate(nb["cells"]):
        src = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        if cell["cell_type"] == "markdown":
            out += [src, ""]
        elif cell["cell_type"] == "code" and src.strip():
            out += ["```python", src.rstrip(), "```", ""]
        if k == 0:  # after the title cell
            out += note
    return "\n".join(out)


def figures() -> dict[str, bytes]:
    """PNG figures of the pages, drawn from the packaged examples (file name -> bytes)."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import multihop
    from multihop.plotting import plot_error_norms, plot_network

    out: dict[str, bytes] = {}

    def png(name: str, fig: Any) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        out[name] = buf.getvalue()

    paper = multihop.example_scenario("paper")
    obs = multihop.design(paper)
    traj = multihop.simulate(paper, obs, duration=10.0)
    png("getting-started-errors.png",
        plot_error_norms(traj, certificate=multihop.certify(obs), stacked=True))
    png("no-spanning-tree-network.png",
        plot_network(multihop.decompose(multihop.example_scenario("no-spanning-tree"))))
    from multihop.plotting import plot_estimates

    robots = multihop.example_scenario("robots")   # docs/inputs.md: commanded trajectory
    png("robots-tracking.png", plot_estimates(multihop.simulate(robots), "r2"))
    return out


def on_files(files: Files, config: Any) -> Files:
    """Add the generated pages ``cli.md`` and ``tutorial.md`` and the figures."""
    files.append(File.generated(config, "cli.md", content=cli_reference()))
    if NOTEBOOK.is_file():
        files.append(File.generated(config, "tutorial.md", content=notebook_page()))
    for name, data in figures().items():
        files.append(File.generated(config, f"figures/{name}", content=data))
    for name, data in compare_figures().items():
        files.append(File.generated(config, f"figures/{name}", content=data))
    return files


def compare_figures() -> dict[str, bytes]:
    """Figures of ``compare.md``: the paper example, seed 0 (see that page for the settings)."""
    import math
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import multihop
    from multihop.baselines.comparison import compare, compare_periods
    from multihop.baselines.figures import plot_envelopes, plot_error_vs_period, plot_pareto
    from multihop.simulation import Overrides

    methods = "hybrid,kalman,kalman-sampled,dt-multihop,kcf,kim-shim,kim-shim-predictive"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # baselines near the pathological periods (T = pi)
        paper = multihop.example_scenario("paper")
        ds = compare(paper, methods, runs=8)
        sweep = compare_periods(paper, [0.1, 0.3, 1.0, math.pi / 2, 3.0, math.pi, 3.3],
                                methods, runs=2, min_periods=20,
                                overrides=Overrides(hold_step=0.01))
    out = {}
    for name, fig in (("compare-envelopes.png", plot_envelopes(ds)),
                      ("compare-pareto.png", plot_pareto(ds)),
                      ("compare-periods.png",
                       plot_error_vs_period(sweep, marks={"π": math.pi}))):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        matplotlib.pyplot.close(fig)
        out[name] = buf.getvalue()
    return out


# ---------------------------------------------------------------------------
# Commands run into the pages
# ---------------------------------------------------------------------------


def _workdir() -> Path:
    if _state["workdir"] is None:
        from multihop.io.scenario import example_text, list_examples

        work = Path(tempfile.mkdtemp(prefix="multihop-docs-"))
        for name in list_examples():
            (work / f"{name}.toml").write_text(example_text(name), encoding="utf-8")
        shutil.copytree(ROOT / "examples", work / "examples")
        _state["workdir"] = work
    return Path(_state["workdir"])


@contextlib.contextmanager
def _environment(**values: str) -> Any:
    old = {k: os.environ.get(k) for k in (*values, "FORCE_COLOR")}
    os.environ.pop("FORCE_COLOR", None)
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_cli(args: list[str]) -> tuple[int, str]:
    """Run ``multihop ARGS`` in the scratch folder; return the exit status and the text."""
    from multihop.cli.entry import main

    out, err = io.StringIO(), io.StringIO()
    with _environment(COLUMNS=COLUMNS, NO_COLOR="1"), contextlib.chdir(_workdir()), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    text = out.getvalue().rstrip("\n")
    if err.getvalue().strip():
        text = (text + "\n" if text else "") + err.getvalue().rstrip("\n")
    width = int(COLUMNS)
    lines = [part for line in _ANSI.sub("", text).splitlines()
             for part in (textwrap.wrap(line, width, break_long_words=False,
                                        break_on_hyphens=False) if len(line) > width else [line])]
    return code, "\n".join(lines)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """Replace every ``<!-- run: multihop ARGS -->`` by the command and its output."""

    def replace(m: re.Match[str]) -> str:
        expected = int(m.group(1) or 0)
        line = " ".join(m.group(2).split())
        code, text = run_cli(shlex.split(line))
        if code != expected:
            raise PluginError(
                f"{page.file.src_uri}: `multihop {line}` exited with {code}, the page expects"
                f" {expected}; it printed:\n{text}")
        return "\n".join(["```console", f"$ multihop {line}", text, "```"])

    return _RUN.sub(replace, markdown)


def on_post_build(config: Any) -> None:
    """Remove the scratch folder of the commands."""
    work = _state["workdir"]
    _state["workdir"] = None
    if work is not None:
        shutil.rmtree(work, ignore_errors=True)
