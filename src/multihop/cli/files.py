"""The ``multihop check`` and ``multihop export`` commands (wired by :func:`register`).

``check`` only validates (:func:`multihop.io.check.check_files`): it prints
``ok`` and a summary, or one line per problem on stderr and exits 2.
``export`` writes one agent's observer for a target outside Python
(:mod:`multihop.io.agent_export`, whose notes document the layout).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import common as common
from .common import ForceOpt, OutputOpt, ScenarioArg, SetOpt

__all__ = ["check_cmd", "export_cmd", "register"]


def check_cmd(
    scenario: ScenarioArg,
    design_file: Annotated[Path | None, typer.Option(
        "--design", help="Also check this design JSON against the scenario.")] = None,
    sets: SetOpt = None,
) -> None:
    """Validate a scenario file (and a design): "ok" and a summary, or one line per problem."""
    from ..io.check import check_files

    report = check_files(scenario, design_file, sets or [])
    if not report.ok:
        for line in report.problems:
            typer.echo(f"error: {line}", err=True)
        raise typer.Exit(2)
    typer.echo("ok")
    for line in report.summary:
        typer.echo(f"  {line}")


def export_cmd(
    scenario: ScenarioArg,
    agent: Annotated[str, typer.Option("--agent", help="The agent to export.")],
    design_file: Annotated[Path | None, typer.Option(
        "--design", help="Design JSON (default: design the scenario).")] = None,
    fmt: Annotated[str, typer.Option("--format", help="json | npz")] = "json",
    output: OutputOpt = None,
    dt: Annotated[float | None, typer.Option(
        "--dt", help="Step of the discrete maps (default: the hold step).")] = None,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Write one agent's observer matrices and message schedule (JSON or NPZ; default file
    SCENARIO-AGENT.FORMAT). The layout is documented in multihop.io.agent_export."""
    from ..exceptions import InvalidInputError
    from ..io.agent_export import EXPORT_FORMATS, save_agent

    if fmt not in EXPORT_FORMATS:
        raise InvalidInputError(f"unknown --format {fmt!r}; use one of"
                                f" {', '.join(EXPORT_FORMATS)}", "format")
    sc = common.load(scenario, sets)
    obs = common.design_for(sc, design_file)
    path = output if output is not None else Path(f"{sc.name}-{agent}.{fmt}")
    save_agent(obs, agent, path, fmt=fmt, dt=dt, force=force)
    typer.echo(f"wrote {path}: agent {agent!r} of {sc.name!r} ({fmt})", err=True)


def register(app: typer.Typer) -> None:
    """Add ``check`` and ``export`` to ``app`` (once; again changes nothing)."""
    have = {i.name or getattr(i.callback, "__name__", "") for i in app.registered_commands}
    for name, cmd in (("check", check_cmd), ("export", export_cmd)):
        if name not in have:
            app.command(name)(cmd)
