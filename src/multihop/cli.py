"""The ``multihop`` command line (typer). Thin: parsing, printing, exit codes.

Exit status: 0 on success; 2 for invalid input or an infeasible request (one
line on stderr, no traceback); 1 for an internal error (traceback only with
``--debug``).
"""

from __future__ import annotations

import json
import sys
import traceback
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ._report import certificate_report, decomposition_report, design_report, fmt_eigs
from .certificate import certify as make_certificate
from .decomposition import decompose
from .design import design as make_design
from .exceptions import MultihopError
from .io import load_design, save_design
from .model import Scenario
from .scenario import example_text, list_examples, load_scenario

try:  # typer >= 0.2x vendors click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer depends on click
    import click.exceptions as _click_exc

__all__ = ["app", "main"]

app = typer.Typer(
    name="multihop",
    help="Design, certify and simulate distributed hybrid observers (multi-hop decomposition).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_state = {"debug": False}

ScenarioArg = Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a scenario value: dotted.path=value (repeatable)."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def _out() -> Console:
    return Console(soft_wrap=True)


def _load(path: Path, sets: list[str] | None) -> Scenario:
    return load_scenario(path, overrides=sets or [])


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of internal errors.")]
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
    if list_all:
        typer.echo("\n".join(list_examples()))
        return
    typer.echo(example_text(name), nl=False)


@app.command()
def analyze(scenario: ScenarioArg, json_out: JsonOpt = False, sets: SetOpt = None) -> None:
    """Multi-hop decomposition: l_i, dimensions of W_{i,r}, leftover modes, best rate."""
    sc = _load(scenario, sets)
    report = decomposition_report(decompose(sc))
    if json_out:
        typer.echo(json.dumps(report, indent=1))
        return
    con = _out()
    table = Table(title=f"multi-hop decomposition of {sc.name!r} (rate alpha = {sc.design.rate:g},"
                  f" n = {sc.n}, p = {sc.p})")
    for col in ("agent", "l_i", "dim W_i,r (r = 0..l_i+1)", "unobservable eigenvalues",
                "margin", "rank gap"):
        table.add_column(col)
    for ag in report["agents"]:
        eig = [complex(a, b) for a, b in ag["unobservable_eigenvalues"]]
        table.add_row(ag["name"], str(ag["hops"]), " ".join(map(str, ag["dims"])),
                      fmt_eigs(eig), _fmt(ag["margin"]), _fmt(ag["min_gap"]))
    con.print(table)
    con.print(f"best achievable rate: {_fmt(report['best_rate'])}"
              " (every rate below it can be certified)")


def _fmt(x: object) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


@app.command("design")
def design_cmd(
    scenario: ScenarioArg,
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="Design JSON to write.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
    sets: SetOpt = None,
) -> None:
    """Compute the observer gains L_i, N_{i,j,r} and write them as JSON."""
    sc = _load(scenario, sets)
    obs = make_design(sc)
    rep = design_report(obs)
    if output is None:
        from .io import design_to_dict

        typer.echo(json.dumps(design_to_dict(obs), indent=1))
        return
    save_design(obs, output, force=force)
    p1 = rep["property1"]
    typer.echo(f"wrote {output}: {sc.p} agents, hops {list(obs.decomposition.hops)},"
               f" Property 1 {'met' if obs.meets_property1 else 'NOT met'}"
               f" (local {p1['local']}, consensus {p1['consensus']})", err=True)


@app.command()
def certify(
    scenario: ScenarioArg,
    design_file: Annotated[Path | None, typer.Option("--design",
                                                     help="Use this design JSON.")] = None,
    method: Annotated[str, typer.Option(
        help="direct (default, tightest) | lyapunov | paper | all (the ladder, with the"
             " certified/worst-case-found ratios).")] = "direct",
    json_out: JsonOpt = False,
    sets: SetOpt = None,
) -> None:
    """ISS certificate (Theorem 1): certified rate, kappa, gamma_C, gamma_D."""
    sc = _load(scenario, sets)
    obs = load_design(design_file, sc) if design_file is not None else make_design(sc)
    if method == "all":
        _certify_all(sc, obs, json_out)
        return
    cert = make_certificate(obs, method=method)
    report = certificate_report(cert)
    if json_out:
        report["property1"] = obs.property1()
        typer.echo(json.dumps(report, indent=1))
        return
    con = _out()
    table = Table(title=f"ISS certificate of {sc.name!r} ({cert.method} method)")
    table.add_column("quantity")
    table.add_column("value")
    rows = [("requested rate", cert.requested_rate), ("certified rate", cert.rate),
            ("eta (spectral radius)", cert.eta), ("eta' used", cert.eta_used),
            ("kappa", cert.kappa), ("gamma_C", cert.gamma_c), ("gamma_D", cert.gamma_d)]
    for k, v in rows:
        table.add_row(k, f"{v:.6g}")
    con.print(table)
    con.print("|e(t)| <= kappa exp(-rate t) |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf")
    for note in cert.notes:
        con.print(f"note: {note}")


def _certify_all(sc: Scenario, obs: object, json_out: bool) -> None:
    from .certificate import certify_all
    from .errordyn import error_dynamics
    from .tightness import worst_case

    ladder = certify_all(obs)  # type: ignore[arg-type]
    if not ladder:
        raise ValueError("no certificate method succeeded")
    rate = next(iter(ladder.values())).rate
    wc = worst_case(error_dynamics(obs), rate)  # type: ignore[arg-type]
    parts = ("kappa", "gamma_c", "gamma_d")
    rows = {}
    for m, cert in ladder.items():
        rep = certificate_report(cert)
        rep["ratio_to_worst_found"] = {p: getattr(cert, p) / getattr(wc, p)
                                       if getattr(wc, p) > 0 else None for p in parts}
        rows[m] = rep
    worst = {p: getattr(wc, p) for p in parts}
    if json_out:
        typer.echo(json.dumps({"methods": rows, "worst_found": worst}, indent=1))
        return
    con = _out()
    table = Table(title=f"certificate ladder of {sc.name!r} (certified rate {rate:.6g};"
                  " ratio = certified / worst case found)")
    for col in ("method", "kappa", "gamma_C", "gamma_D", "ratio kappa", "ratio gamma_C",
                "ratio gamma_D"):
        table.add_column(col)
    for m, rep in rows.items():
        r = rep["ratio_to_worst_found"]
        table.add_row(m, *(f"{rep[p]:.4g}" for p in parts),
                      *(f"{r[p]:.3g}" if r[p] is not None else "-" for p in parts))
    table.add_row("worst found", *(f"{worst[p]:.4g}" for p in parts), "1", "1", "1")
    con.print(table)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (used by the console script and the tests)."""
    args = sys.argv[1:] if argv is None else list(argv)
    _state["debug"] = "--debug" in args
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            app(args=args, prog_name="multihop", standalone_mode=False)
            code = 0
        except typer.Exit as err:
            code = int(err.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            code = 1
        except _click_exc.ClickException as err:
            err.show()
            code = 2 if err.exit_code else 0
        except (MultihopError, ValueError, KeyError, OSError) as err:
            msg = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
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
        seen = set()
        for w in caught:
            text = str(w.message)
            if text not in seen:
                seen.add(text)
                typer.echo(f"warning: {text}", err=True)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
