"""The ``multihop`` command line (typer). Thin: parsing, printing, exit codes.

Exit status: 0 on success; 2 for invalid input or an infeasible request (one
line on stderr, no traceback); 130 when interrupted (Ctrl-C, one line); 1 for
an internal error (traceback only with ``--debug``). ``--json`` on every
command that computes something prints strict JSON on stdout (the string ``"inf"``
for an infinite value, ``null`` for a missing one). The computing modules are
imported inside the commands, so ``multihop --help`` and a mistyped command
answer without loading them.

The commands live in modules by job, each registered here by its
``register(app)``: :mod:`multihop.cli.design` (``analyze``, ``design``,
``certify``), :mod:`multihop.cli.simulate` (``simulate``, ``plot``,
``reproduce paper``), :mod:`multihop.cli.sweep`, :mod:`multihop.cli.runtime`,
:mod:`multihop.cli.compare`, :mod:`multihop.cli.robust` and :mod:`multihop.cli.files`
(``check``, ``export``); what they share
(options, console, loading, messages) is :mod:`multihop.cli.common`.
"""

from __future__ import annotations

import sys
import traceback
import warnings
from typing import Annotated

import typer

from ..exceptions import Interrupted, MultihopError
from .common import say as _say
from .common import state as _state
from .output import hide_flag_types

try:  # typer >= 0.2x vendors click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer depends on click
    import click.exceptions as _click_exc  # type: ignore[no-redef]  # one of two imports

__all__ = ["app", "main"]

app = typer.Typer(
    name="multihop",
    help="Design, certify and simulate distributed hybrid observers (multi-hop decomposition).",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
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


def _flag(option: str) -> str:
    """The command-line spelling of a library argument named in an error (``--force``)."""
    return "--" + option.replace("_", "-")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (used by the console script and the tests)."""
    args = sys.argv[1:] if argv is None else list(argv)
    _state["debug"] = "--debug" in args
    told = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rv = app(args=args, prog_name="multihop", standalone_mode=False)
            code = rv if isinstance(rv, int) else 0  # typer.Exit(code) is returned here
        except typer.Exit as err:
            code = int(err.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            code = 1
        except (Interrupted, KeyboardInterrupt) as err:
            said = err.render(_flag) if isinstance(err, Interrupted) else str(err)
            typer.echo(said or "interrupted", err=True)
            code, told = 130, True
        except _click_exc.ClickException as err:
            err.show()
            code = 2 if err.exit_code else 0
        except (MultihopError, ValueError, KeyError, OSError) as err:
            msg = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
            if isinstance(err, MultihopError):  # the library's force=True is our --force
                msg = err.render(_flag)
            typer.echo(f"error: {msg}", err=True)
            if _state["debug"]:
                traceback.print_exc()
            code = 2
        except Exception:
            if _state["debug"]:
                traceback.print_exc()
            else:
                typer.echo("internal error (a bug in multihop); rerun with --debug for the"
                           " traceback and report it", err=True)
            code = 1
        if code == 130 and not told:  # Ctrl-C inside a command (typer returns 130)
            typer.echo("interrupted", err=True)
        for w in caught:
            _say("warning", str(w.message))
    _state["said"] = set()
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
