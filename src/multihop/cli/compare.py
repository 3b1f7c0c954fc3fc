"""The ``multihop compare`` command (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError` /
``ValueError`` subclasses, which ``multihop.cli.main`` prints as one line on
stderr with exit status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Annotated, Any

import typer

from ..exceptions import InvalidInputError
from .progress import bar, progress_shown

__all__ = ["compare_cmd", "register"]

SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Override a scenario value: dotted.path=value (repeatable).")]


_PI = re.compile(r"^([0-9.eE+-]*)\*?pi(?:/([0-9.eE+-]+))?$")


def _period(item: str) -> float:
    m = _PI.match(item)
    if m is None:
        return float(item)
    k = float(m.group(1)) if m.group(1) not in ("", "+") else 1.0
    return k * math.pi / (float(m.group(2)) if m.group(2) else 1.0)


def _periods(text: str) -> list[float]:
    out = []
    for item in text.split(","):
        item = item.strip().lower().replace(" ", "")
        if not item:
            continue
        try:
            out.append(_period(item))
        except (ValueError, ZeroDivisionError) as err:
            raise InvalidInputError(f"cannot read period {item!r} of --periods: write numbers"
                                    " or multiples of pi, e.g. 0.1,1,pi/2,2pi", "periods") from err
    if not out:
        raise InvalidInputError("--periods is empty; e.g. --periods 0.1,0.5,1,pi", "periods")
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def compare_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)],
    methods: Annotated[str, typer.Option(
        help="Comma-separated methods: hybrid, hybrid-noise (the gains designed for the"
             " noise), kalman, kalman-sampled, dt-multihop, kcf, kim-shim,"
             " kim-shim-predictive.")] =
        "hybrid,hybrid-noise,kalman,kalman-sampled,dt-multihop,kcf,kim-shim",
    runs: Annotated[int, typer.Option(help="Monte Carlo runs (seeds seed .. seed+runs-1).")]
        = 20,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Write the comparison (error series and table) as NetCDF.",
        show_default=False)] = None,
    plot: Annotated[Path | None, typer.Option(
        "--plot", help="Write the figures (envelopes, Pareto front, error vs period) into this"
                       " folder.", show_default=False)] = None,
    periods: Annotated[str | None, typer.Option(
        help="Periods of the error-vs-period figure (with --plot), e.g. 0.1,0.5,1,pi/2,pi;"
             " default: the scenario's period times 0.5, 1, 2, 5, 10, 20, 30.",
        show_default=False)] = None,
    period_runs: Annotated[int, typer.Option(help="Runs per period of that figure.")] = 4,
    window: Annotated[float, typer.Option(
        help="Late window of rmse / ultimate bound / disagreement, fraction of the run.")]
        = 0.5,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]
        = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output file.")] = False,
    sets: SetOpt = None,
) -> None:
    """Compare the hybrid observer with baselines on the same noise, seeds and network."""
    from ..baselines.comparison import (
        compare,
        compare_periods,
        parse_methods,
        save_comparison,
        summary,
    )
    from ..io.scenario import load_scenario

    names = parse_methods(methods)
    grid = _periods(periods) if periods is not None else None
    if output is not None:
        from ..io.files import check_output_path

        check_output_path(output, force=force)
    sc = load_scenario(scenario, overrides=sets or [])
    if plot is not None:
        T = sc.network.period
        grid = grid or [T * f for f in (0.5, 1, 2, 5, 10, 20, 30)]
    # the bar's shares: the main comparison and the periods, by the runs each simulates
    main = runs / (runs + (period_runs * len(grid) if plot is not None and grid else 0))
    try:
        with bar(f"compare ({len(names)} methods, {runs} runs)",
                 progress_shown(json_out)) as update:
            ds = compare(sc, names, runs=runs, window=window,
                         progress=lambda f, what: update(main * f, what))
            sweep = None
            if plot is not None and grid:
                sweep = compare_periods(
                    sc, grid, names, runs=period_runs, window=window,
                    progress=lambda f, what: update(main + (1 - main) * f, what))
    except KeyboardInterrupt:
        raise typer.Exit(130) from None  # main prints the one line "interrupted"
    if output is not None:
        save_comparison(ds, output, force=True)
        typer.echo(f"wrote {output}", err=True)
    if plot is not None:
        from ..baselines.figures import save_figures

        for path in save_figures(ds, plot, sweep=sweep):
            typer.echo(f"wrote {path}", err=True)
    table = summary(ds)
    if json_out:
        typer.echo(json.dumps(table, indent=2, allow_nan=False))
        return
    _print_table(table, ds)


def _print_table(table: dict[str, Any], ds: Any) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    cols = {"rmse_transient": "transient", "rmse_steady": "steady",
            "rmse_normalised": "x kalman", "rate": "rate", "reaches_rate": "rate met",
            "time_to_1_percent": "t 1%", "bits_per_second": "bit/s", "stable": "stable"}
    settle = ds.attrs.get("settling_time")
    t = Table(title=f"{ds.attrs['scenario']}: {ds.sizes['run']} runs, T ="
                    f" {ds.attrs['period']:g} s, steady state after"
                    f" {_fmt(settle)} s (certified settling time); RMSE transient / steady")
    t.add_column("method")
    for head in cols.values():
        t.add_column(head, justify="right")
    for name, row in table["methods"].items():
        t.add_row(name, *[_fmt(row.get(c)) for c in cols])
    con = Console(soft_wrap=True)
    con.print(t)
    for name, row in table["methods"].items():
        if row.get("reason"):
            con.print(escape(f"{name}: {row['reason']}"))
    if ds.attrs.get("notes"):
        con.print(escape(f"note: {ds.attrs['notes']}"))


def register(app: typer.Typer) -> None:
    """Add ``compare`` to ``app`` (once; calling again changes nothing)."""
    have = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    if "compare" not in have:
        app.command("compare")(compare_cmd)
