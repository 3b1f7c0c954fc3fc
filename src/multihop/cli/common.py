"""What the ``multihop`` commands share: options, the console, loading, messages.

Used by :mod:`multihop.cli` and its command modules (:mod:`multihop.cli.design`,
:mod:`multihop.cli.simulate` ...); nothing else imports it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ..exceptions import InvalidInputError

if TYPE_CHECKING:  # pragma: no cover - typing only; imported lazily where used
    from rich.console import Console

    from ..model import Scenario

__all__ = ["BoundOpt", "ForceOpt", "JsonOpt", "OutputOpt", "ScenarioArg", "SetOpt",
           "check_new", "check_timing_sources", "design_for", "echo_json", "fmt", "load", "out",
           "required", "say", "set_keys", "state", "table"]

#: ``--debug`` and the messages already printed in this run (reset by ``main``)
state: dict[str, Any] = {"debug": False, "said": set()}


def say(prefix: str, text: str) -> None:
    """Print ``prefix: text`` on stderr, once per run (a warning repeating a note is dropped)."""
    if text not in state["said"]:
        state["said"].add(text)
        typer.echo(f"{prefix}: {text}", err=True)


def echo_json(obj: Any) -> None:
    from ..io.summaries import dumps_json

    typer.echo(dumps_json(obj))

ScenarioArg = Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a scenario value: dotted.path=value (repeatable)."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def out() -> Console:
    from rich.console import Console

    return Console(soft_wrap=True)


def table(title: str, columns: tuple[str, ...]) -> Any:
    from rich.table import Table

    tab = Table(title=title)
    for col in columns:
        tab.add_column(col)
    return tab


def load(path: Path, sets: list[str] | None) -> Scenario:
    from ..io.scenario import load_scenario

    return load_scenario(path, overrides=sets or [])


def fmt(x: object) -> str:
    if x is None:
        return "inf"
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def design_for(sc: Scenario, design_file: Path | None) -> Any:
    """The design read from ``design_file`` (checked against ``sc``), or computed."""
    if design_file is not None:
        from ..io import load_design

        obs = load_design(design_file, sc)
        warn_if_not_triangular(obs)
        return obs
    from ..gains import design as make_design

    return make_design(sc)


def warn_if_not_triangular(obs: Any) -> None:
    """Say (once, on stderr) when a design read from a file is not hop-triangular."""
    from ..certificate.perturbation import structure_problem
    from ..errordyn import error_dynamics

    problem = structure_problem(error_dynamics(obs))
    if problem is not None:
        say("warning", f"{problem}; it is run as stored, and certificates refuse it")


OutputOpt = Annotated[Path | None, typer.Option("-o", "--output", show_default=False,
                                                help="File to write.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")]
BoundOpt = Annotated[bool, typer.Option(
    "--bound", help="Draw the certified bound (Theorem 1) on the error norms; where the"
                    " certificate does not cover the case (jitter, delay, loss, dropout) the"
                    " legend says so instead.")]


def required(path: Path | None, what: str) -> Path:
    if path is None:
        raise InvalidInputError(f"missing `-o/--output`: give the {what} to write", "output")
    return path


def check_new(path: Path, force: bool) -> None:
    """Fail before any work if ``path`` cannot be written (folder missing, exists)."""
    from ..io.files import check_output_path

    check_output_path(path, force=force)


def set_keys(items: list[str] | None) -> dict[str, str]:
    """The dotted paths of ``--set``/``--vary`` items (``path=value``) -> the item as given."""
    keys: dict[str, str] = {}
    for item in items or []:
        key, eq, _ = item.partition("=")
        if eq:
            keys.setdefault(key.strip(), item)
    return keys


def check_timing_sources(sets: list[str] | None, from_scenario: bool,
                         flags: dict[str, float | None]) -> None:
    """Refuse two sources for one imperfection of ``certify``.

    ``flags`` maps ``jitter``, ``delay``, ``loss`` to the value of the option
    of that name (``None`` when not given). ``--timing-from-scenario`` reads
    them from ``[simulation.timing]``, so an option beside it would silently
    win; ``--set simulation.timing.X`` beside ``--X`` gives two values.
    """
    given = [k for k, v in flags.items() if v is not None]
    if from_scenario and given:
        raise InvalidInputError(
            f"--timing-from-scenario reads {', '.join(given)} from the scenario's"
            f" [simulation.timing], and --{given[0]} gives another value: drop one of them"
            f" (e.g. --set simulation.timing.{given[0]}=... with --timing-from-scenario)",
            "timing_from_scenario")
    keys = set_keys(sets)
    for k in given:
        item = keys.get(f"simulation.timing.{k}")
        if item is not None:
            raise InvalidInputError(
                f"--set {item} and --{k} {flags[k]:g} both give the {k}: the certificate"
                f" uses --{k} and ignores [simulation.timing]; drop one of them", k)
