"""What the pages show about the program, regenerated from the program.

The pages (``README.md`` and ``docs/*.md``) are plain Markdown that reads the
same on the forge and in the built site. What they show about the program
is committed in them and produced by it, never typed:

* **command outputs**: a ``console`` block preceded by ``<!-- output -->``
  (or ``<!-- output (exit 2) -->`` for a command that must fail) holds one
  ``$ multihop ARGS`` line and what the command prints; :func:`refresh_outputs`
  runs it and rewrites the output;
* **numbers in the prose**: a number followed by ``<!--=KEY-->`` (invisible
  on the forge and in the site) is the value :func:`values` computes for
  ``KEY``; :func:`refresh_values` rewrites it;
* **copies**: a table of another generated file (``<!-- include FILE#HEADING -->``,
  the benchmarks' targets) or a generated text (``<!-- generated cli -->``, the
  command-line reference from the typer app), up to ``<!-- /include -->`` or
  ``<!-- /generated -->``: :func:`refresh_includes`;
* **figures**: the few PNG files the pages show, in ``docs/figures/``.

What the pages quote (the value groups, the generated texts, the figures) is
computed in the sibling module ``multihop_sources.py``.

``tests/test_docs.py`` runs the same functions, and fails
when a page differs from what the program prints now. After a change
of the program, regenerate and commit (from the repository root)::

    python docs/_hooks/regen.py              # outputs and numbers of every page
    python docs/_hooks/regen.py --figures    # ... and the figures (a few minutes)
    python docs/_hooks/regen.py --check      # only report the pages that are stale

The commands run in process (:func:`multihop.cli.entry.main`), in one scratch
folder that holds the packaged examples as ``NAME.toml`` and the repository's
``examples/`` folder, in the order of the page, so ``design paper.toml -o
design.json`` followed by ``certify paper.toml --design design.json`` works as
in a shell. Pages are 80 columns wide (the README 100); longer lines, such as
the one-line error messages, are wrapped at spaces as a terminal shows them.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import re
import shlex
import shutil
import sys
import tempfile
import textwrap
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

# the sibling module, also when this file is loaded by path (the tests) rather than run
if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from multihop_sources import FIGURES, GENERATED, VALUE_GROUPS

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"

#: terminal width of the outputs of a page (default 80)
WIDTH = {"README.md": 100}

#: ``<!-- output -->`` (options in parentheses) + a console block: ``$ multihop ARGS``, output
OUTPUT = re.compile(
    r"^<!-- output(?: \((?P<options>[^)]*)\))? -->\n```console\n\$ multihop (?P<args>[^\n]*)\n"
    r"(?P<out>.*?)^```$", re.MULTILINE | re.DOTALL)
#: a number in the prose, followed by the key of its value
VALUE = re.compile(r"(?P<num>[^\s`<>()\[\]]+)<!--=(?P<key>[\w.-]+)-->")
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
#: characters compared of a ``varies`` output (numbers masked, spaces collapsed)
VARIES_PREFIX = 60
#: what changes from run to run in an output (besides the ``seconds`` columns)
_VOLATILE = (
    (re.compile(r"\b\d+(?:\.\d+)?(?:e[-+]?\d+)?\s?(?:s|ms|seconds)\b"), "<t> s"),  # \s: a wrap
    (re.compile(r"/tmp/multihop-docs-[^/\s]+"), "<work>"),
)


def pages() -> list[Path]:
    """Every page: ``README.md`` and ``docs/*.md``."""
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


# ---------------------------------------------------------------------------
# Command outputs
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Block:
    """One ``<!-- output (OPTIONS) -->`` block of a page.

    OPTIONS, comma-separated: ``exit N`` (the exit status the command must
    give; default 0), ``width N`` (terminal columns; default the page's),
    ``varies`` (the output changes from run to run, as in a live run over
    UDP on a loaded machine: the check compares the first
    :data:`VARIES_PREFIX` characters, every number masked).
    """

    page: str
    args: str
    output: str
    options: str = ""

    def _option(self, name: str) -> str | None:
        for part in filter(None, (p.strip() for p in self.options.split(","))):
            key, _, value = part.partition(" ")
            if key not in ("exit", "width", "varies"):
                raise ValueError(f"{self.page}: unknown output option {part!r} of"
                                 f" `multihop {self.args}` (exit N, width N, varies)")
            if key == name:
                return value
        return None

    @property
    def expected_exit(self) -> int:
        """The exit status the command must give."""
        return int(self._option("exit") or 0)

    @property
    def width(self) -> int:
        """Terminal columns of the output."""
        return int(self._option("width") or WIDTH.get(self.page, 80))

    @property
    def varies(self) -> bool:
        """Whether the numbers of the output change from run to run."""
        return self._option("varies") is not None

    def matches(self, fresh: str) -> bool:
        """Whether a fresh output is the committed one (up to what varies).

        Compared word by word: a measured time of another width ("took 1 s" for
        "took 0.28 s") moves where Rich wraps a line, not what it says.
        """
        old, new = normalise(self.output), normalise(fresh)
        if self.varies:   # the numbers and what follows the first line change
            old, new = (" ".join(_NUMBER.sub("#", t).split())[:VARIES_PREFIX] for t in (old, new))
        return old.split() == new.split()

    def markdown(self, output: str) -> str:
        """The block with another output."""
        head = f"<!-- output ({self.options}) -->" if self.options else "<!-- output -->"
        return f"{head}\n```console\n$ multihop {self.args}\n" + \
            (output + "\n" if output else "") + "```"


def blocks(text: str, page: str = "") -> list[Block]:
    """The output blocks of a Markdown text, in order.

    Examples
    --------
    >>> md = "<!-- output (exit 2) -->\\n```console\\n$ multihop analyze x.toml\\nerror\\n```\\n"
    >>> [(b.args, b.expected_exit, b.output) for b in blocks(md)]
    [('analyze x.toml', 2, 'error')]
    """
    return [_block(m, page) for m in OUTPUT.finditer(text)]


def _block(m: re.Match[str], page: str) -> Block:
    return Block(page, m["args"].strip(), m["out"].rstrip("\n"), (m["options"] or "").strip())


def _mask_columns(lines: list[str], header: str = "seconds") -> list[str]:
    """Mask the cells of the table columns titled ``header`` (a Rich table's box lines)."""
    out, masked = [], None
    for line in lines:
        cells = re.split(r"[│┃]", line)
        if line.startswith("┏"):
            masked = None
        elif len(cells) > 2 and masked is None and any(
                c.strip().startswith(header) for c in cells):
            # ``seconds`` or ``seconds (estimated)``: the time taken, and its estimate
            masked = next(k for k, c in enumerate(cells) if c.strip().startswith(header))
        elif masked is not None and len(cells) > masked and line.startswith("│"):
            cells[masked] = " <t> "
            line = "│".join(cells)
        out.append(line)
    return out


def normalise(text: str) -> str:
    """Text with the volatile parts masked, for comparing outputs of two runs.

    Measured durations (``0.12 s``; the ``seconds`` column of a table) and the
    scratch folder's name change from run to run.

    Examples
    --------
    >>> normalise("design: 0.12 s, estimated 1.3 s")
    'design: <t> s, estimated <t> s'
    >>> normalise("┏━┳━┓\\n┃ m ┃ seconds ┃\\n│ a │ 0.12    │").splitlines()[-1]
    '│ a │ <t> │'
    >>> normalise("┏━┳━┓\\n┃ m ┃ seconds (estimated) ┃\\n│ a │ 0.1 (0.2) │").splitlines()[-1]
    '│ a │ <t> │'
    """
    for pattern, repl in _VOLATILE:
        text = pattern.sub(repl, text)
    return "\n".join(line.rstrip() for line in _mask_columns(text.splitlines()))


@contextlib.contextmanager
def _environment(**values: str) -> Iterator[None]:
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


@contextlib.contextmanager
def workdir() -> Iterator[Path]:
    """A scratch folder with the packaged examples as ``NAME.toml`` and ``examples/``."""
    from multihop.io.scenario import example_text, list_examples

    work = Path(tempfile.mkdtemp(prefix="multihop-docs-"))
    try:
        for name in list_examples():
            (work / f"{name}.toml").write_text(example_text(name), encoding="utf-8")
        shutil.copytree(ROOT / "examples", work / "examples")
        yield work
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run_cli(args: str, work: Path, width: int = 80) -> tuple[int, str]:
    """Run ``multihop ARGS`` in ``work``; the exit status and what it printed.

    stdout, then stderr (the CLI prints its warnings last); lines longer than
    ``width`` wrapped at spaces.
    """
    from multihop.cli.entry import main

    out, err = io.StringIO(), io.StringIO()
    with _environment(COLUMNS=str(width), NO_COLOR="1"), contextlib.chdir(work), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(shlex.split(args))
    text = out.getvalue().rstrip("\n")
    if err.getvalue().strip():
        text = (text + "\n" if text else "") + err.getvalue().rstrip("\n")
    lines = [part for line in _ANSI.sub("", text).splitlines()
             for part in (textwrap.wrap(line, width, break_long_words=False,
                                        break_on_hyphens=False) if len(line) > width else [line])]
    return code, "\n".join(line.rstrip() for line in lines)


class StaleOutputError(AssertionError):
    """A command exited with another status than its page says."""


def refresh_outputs(text: str, page: str, work: Path,
                    on_block: Callable[[Block, str], None] | None = None) -> str:
    """The text with every output block holding what its command prints now.

    A block whose output differs only in what varies (durations, or every
    number for ``varies``) is kept as it is.

    ``on_block(block, fresh)`` sees each block with its fresh output (the tests
    compare them). Raises :class:`StaleOutputError` when a command's exit status
    is not the one the page says.
    """

    def replace(m: re.Match[str]) -> str:
        block = _block(m, page)
        code, fresh = run_cli(block.args, work, block.width)
        if code != block.expected_exit:
            raise StaleOutputError(
                f"{page}: `multihop {block.args}` exited with {code}, the page expects"
                f" {block.expected_exit}; it printed:\n{fresh}")
        if on_block is not None:
            on_block(block, fresh)
        # unchanged up to what varies (durations...): keep the page as it is, no churn
        return m[0] if block.matches(fresh) else block.markdown(fresh)

    return OUTPUT.sub(replace, text)


# ---------------------------------------------------------------------------
# Copies and generated texts
# ---------------------------------------------------------------------------

#: ``<!-- include FILE#HEADING [rows=FIRST] -->`` ... ``<!-- /include -->``: a copy of
#: that section's table (only the rows whose first cell is FIRST, with ``rows=``)
INCLUDE = re.compile(r"^<!-- include (?P<file>[^#\s]+)#(?P<heading>[^>]+?)"
                     r"(?: rows=(?P<rows>\S+))? -->\n(?P<body>.*?)^<!-- /include -->$",
                     re.MULTILINE | re.DOTALL)


def section_table(path: Path, heading: str, rows: str | None = None) -> str:
    """The first Markdown table under the heading ``heading`` of a file.

    With ``rows``, only the header and the rows whose first cell is ``rows``.
    """
    text = path.read_text(encoding="utf-8")
    m = re.search(rf"^#+ {re.escape(heading)}\n(.*?)(?=^#|\Z)", text, re.MULTILINE | re.DOTALL)
    if m is None:
        raise KeyError(f"{path.name} has no heading {heading!r}")
    lines = [line for line in m[1].splitlines() if line.startswith("|")]
    if rows is not None:
        lines = lines[:2] + [line for line in lines[2:]
                             if line.strip("|").split("|")[0].strip() == rows]
    return "\n".join(lines) + "\n"


#: ``<!-- generated NAME -->`` ... ``<!-- /generated -->``: the text of GENERATED[NAME]()
_GENERATED = re.compile(r"^<!-- generated (?P<name>[\w-]+) -->\n(?P<body>.*?)"
                        r"^<!-- /generated -->$", re.MULTILINE | re.DOTALL)


def refresh_includes(text: str) -> str:
    """The text with every include and generated region holding its current text."""

    def include(m: re.Match[str]) -> str:
        rows = f" rows={m['rows']}" if m["rows"] else ""
        table = section_table(ROOT / m["file"], m["heading"], m["rows"])
        return f"<!-- include {m['file']}#{m['heading']}{rows} -->\n{table}<!-- /include -->"

    text = INCLUDE.sub(include, text)
    return _GENERATED.sub(lambda m: f"<!-- generated {m['name']} -->\n"
                          f"{GENERATED[m['name']]()}<!-- /generated -->", text)


# ---------------------------------------------------------------------------
# Numbers in the prose
# ---------------------------------------------------------------------------


@functools.cache
def _group(prefix: str) -> dict[str, str]:
    return VALUE_GROUPS[prefix]()


def values(keys: set[str]) -> dict[str, str]:
    """The formatted values of ``keys``; each group computed once per process."""
    out: dict[str, str] = {}
    for prefix in sorted({k.split(".")[0] for k in keys}):
        if prefix not in VALUE_GROUPS:
            raise KeyError(f"no value group {prefix!r} (keys {sorted(keys)})")
        out.update(_group(prefix))
    missing = keys - set(out)
    if missing:
        raise KeyError(f"no values for {sorted(missing)}")
    return out


def value_keys(text: str) -> set[str]:
    """The keys of the tagged numbers of a text.

    Examples
    --------
    >>> sorted(value_keys("rate 0.9005<!--=paper.rate--> and kappa 20.6<!--=paper.kappa-->"))
    ['paper.kappa', 'paper.rate']
    """
    return {m["key"] for m in VALUE.finditer(text)}


def stale_values(text: str, known: dict[str, str]) -> list[tuple[str, str, str]]:
    """``(key, in the page, now)`` for each tagged number that differs."""
    return [(m["key"], m["num"], known[m["key"]]) for m in VALUE.finditer(text)
            if m["num"] != known[m["key"]]]


def refresh_values(text: str, known: dict[str, str]) -> str:
    """The text with every tagged number replaced by its value."""
    return VALUE.sub(lambda m: f"{known[m['key']]}<!--={m['key']}-->", text)


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------


def regenerate(paths: list[Path], *, check: bool) -> list[str]:
    """Refresh (or with ``check`` only compare) the pages; the list of what was stale."""
    stale: list[str] = []
    texts = {p: p.read_text(encoding="utf-8") for p in paths}
    known = values(set().union(*(value_keys(t) for t in texts.values())))
    for path, text in texts.items():
        page = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name

        def note(block: Block, fresh: str, page: str = page) -> None:
            if not block.matches(fresh):
                stale.append(f"{page}: output of `multihop {block.args}`")

        stale.extend(f"{page}: {k} is {old}, now {new}"
                     for k, old, new in stale_values(text, known))
        with workdir() as work:
            new = refresh_outputs(text, page, work, note)
        new = refresh_values(refresh_includes(new), known)
        if refresh_includes(text) != text:
            stale.append(f"{page}: a copied table or generated text")
        if not check and new != text:
            path.write_text(new, encoding="utf-8")
    return stale


def main(argv: list[str] | None = None) -> int:
    """``python docs/_hooks/regen.py [--check] [--figures [GROUP ...]] [PAGE ...]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="*", type=Path, help="pages (default: all)")
    parser.add_argument("--check", action="store_true", help="report, change nothing")
    parser.add_argument("--figures", nargs="*", choices=sorted(FIGURES), default=None,
                        help="also draw these figure groups (no name: all)")
    args = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    paths = [p.resolve() for p in args.pages] or pages()
    stale = regenerate(paths, check=args.check)
    for line in stale:
        print(("stale: " if args.check else "updated: ") + line)
    if args.figures is not None:
        for group in args.figures or sorted(FIGURES):
            for path in FIGURES[group]():
                if path.is_file():
                    print(f"drew {path.relative_to(ROOT)} ({path.stat().st_size // 1024} kB)")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
