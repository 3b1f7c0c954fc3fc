"""The ``multihop`` command line (typer). Thin: parsing, printing, exit codes.

Exit status: 0 on success; 2 for invalid input or an infeasible request (one
line on stderr, no traceback); 130 when interrupted (Ctrl-C, one line); 1 for
an internal error (a bug: one line with the path of the saved traceback,
which ``--debug`` also prints). ``--json`` on every command that computes
something prints strict JSON on stdout (the string ``"inf"`` for an infinite
value, ``null`` for a missing one). The computing modules are imported inside
the commands, so ``multihop --help`` and a mistyped command answer without
loading them.

The commands live in modules by job, each registered here by its
``register(app)``: :mod:`multihop.cli.design` (``analyze``, ``design``,
``certify``), :mod:`multihop.cli.simulate` (``simulate``, ``plot``,
``reproduce paper``), :mod:`multihop.cli.sweep`, :mod:`multihop.cli.runtime`,
:mod:`multihop.cli.compare`, :mod:`multihop.cli.robust` and :mod:`multihop.cli.files`
(``check``, ``export``); what they share
(options, console, loading, messages) is :mod:`multihop.cli.common`.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path
from typing import Annotated

import typer

from ..exceptions import Interrupted, MultihopError, OutputExistsError
from .common import say as _say
from .common import state as _state
from .output import hide_flag_types

try:  # typer >= 0.2x vendors click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer depends on click
    import click.exceptions as _click_exc  # type: ignore[no-redef]  # one of two imports

__all__ = ["app", "crash_folder", "main", "save_traceback"]

app = typer.Typer(
    name="multihop",
    help="Design, certify and simulate distributed hybrid observers (multi-hop decomposition).",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help as written: Rich markup would eat every [word]
)

hide_flag_types()


def _version(value: bool) -> None:
    if value:
        from ..io.files import package_version

        typer.echo(f"multihop {package_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of internal errors.")]
    = False,
    version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True, help="Print the version and exit.")]
    = False,
) -> None:
    """Distributed hybrid observers with prescribed convergence rate."""
    _state["debug"] = debug


@app.command()
def example(
    name: Annotated[str, typer.Argument(help="Example name (e.g. 'paper').")] = "paper",
    list_all: Annotated[bool, typer.Option("--list", help="List the examples.")] = False,
) -> None:
    """Print a built-in scenario file (start from it: multihop example paper > my.toml)."""
    from ..io.scenario import example_text, list_examples

    if list_all:
        typer.echo("\n".join(list_examples()))
        return
    typer.echo(example_text(name), nl=False)


from .design import register as _register_design  # noqa: E402 - needs `app`

_register_design(app)

from .simulate import register as _register_simulate  # noqa: E402 - needs `app`

_register_simulate(app)

from .sweep import register as _register_sweep  # noqa: E402 - needs `app`

_register_sweep(app)

from .runtime import register as _register_runtime  # noqa: E402 - needs `app`

_register_runtime(app)

from .compare import register as _register_compare  # noqa: E402 - needs `app`

_register_compare(app)

from . import robust as _robust  # noqa: E402 - needs `app`

_robust.register(app)

from .files import register as _register_files  # noqa: E402 - needs `app`

_register_files(app)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (used by the console script and the tests).

    A :class:`~multihop.exceptions.MultihopError` (bad input, an infeasible
    request) is one line ``error: ...`` and status 2; an :class:`OSError` (a
    file that cannot be read or written) is one line and status 2 as well.
    Ctrl-C is one line and status 130. Anything else is a bug: one line with
    the path of the saved traceback (:func:`save_traceback`) and status 1.
    """
    args = sys.argv[1:] if argv is None else list(argv)
    _state["debug"] = "--debug" in args
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rv = app(args=args, prog_name="multihop", standalone_mode=False)
            code = rv if isinstance(rv, int) else 0  # typer.Exit(code) is returned here
            if code == 130:  # Ctrl-C inside a command: typer turns it into Exit(130)
                typer.echo("interrupted", err=True)
        except typer.Exit as err:
            code = int(err.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            code = 1
        except Interrupted as err:  # the command says what was kept and how to go on
            typer.echo(str(err), err=True)
            code = 130
        except KeyboardInterrupt:  # pragma: no cover - typer turns it into Exit(130)
            typer.echo("interrupted", err=True)
            code = 130
        except _click_exc.ClickException as err:
            err.show()
            code = 2 if err.exit_code else 0
        except OutputExistsError as err:  # the library says force=True; here it is --force
            typer.echo(f"error: {str(err.path)!r} exists; pass --force to overwrite it, or"
                       " choose another path", err=True)
            code = 2
        except (MultihopError, OSError) as err:
            typer.echo(f"error: {err}", err=True)
            if _state["debug"]:
                traceback.print_exc()
            code = 2
        except Exception as err:
            if _state["debug"]:
                traceback.print_exc()
            where = save_traceback(err, args)
            typer.echo(f"internal error: {type(err).__name__}: {_first_line(err)}; the"
                       f" traceback is saved in {where}; please report it", err=True)
            code = 1
        for w in caught:
            if code != 0 and w.category is RuntimeWarning:
                continue  # numpy's overflow / invalid-value notes on the way to the error line
            _say("warning", str(w.message))
    _state["said"] = set()
    return code


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else "(no message)"


def crash_folder() -> Path:
    """Where tracebacks of internal errors go: ``$XDG_CACHE_HOME/multihop/crashes``.

    ``~/.cache/multihop/crashes`` when ``XDG_CACHE_HOME`` is unset; never the
    working folder.
    """
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "multihop" / "crashes"


def save_traceback(err: BaseException, args: list[str]) -> Path:
    """Write the traceback of ``err`` (and the command line) to a new file; return its path.

    The file is in :func:`crash_folder`, or in the system's temporary folder
    when that cannot be created.
    """
    from ..io.files import package_version

    text = (f"multihop {package_version()}, python {sys.version.split()[0]}\n"
            f"command: multihop {' '.join(args)}\n\n"
            + "".join(traceback.format_exception(type(err), err, err.__traceback__)))
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for folder in (crash_folder(), Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f"multihop-crash-{stamp}-", suffix=".txt",
                                        dir=folder)
        except OSError:
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        return Path(name)
    raise RuntimeError("cannot save the traceback anywhere") from err  # pragma: no cover


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
