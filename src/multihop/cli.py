"""The ``multihop`` command line (typer). Thin: parsing, printing, exit codes.

Exit status: 0 on success; 2 for invalid input or an infeasible request (one
line on stderr, no traceback); 130 when interrupted (Ctrl-C, one line); 1 for
an internal error (traceback only with ``--debug``). ``--json`` on every
command that computes something prints strict JSON on stdout (``null`` for an
infinite value). The computing modules are imported inside the commands, so
``multihop --help`` and a mistyped command answer without loading them.
"""

from __future__ import annotations

import sys
import traceback
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ._cli_output import hide_flag_types, not_detectable_report
from .exceptions import Interrupted, InvalidInputError, MultihopError

if TYPE_CHECKING:  # pragma: no cover - typing only; imported lazily where used
    from rich.console import Console

    from .model import Scenario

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

_state: dict[str, Any] = {"debug": False, "said": set()}


hide_flag_types()


def _say(prefix: str, text: str) -> None:
    """Print ``prefix: text`` on stderr, once per run (a warning repeating a note is dropped)."""
    if text not in _state["said"]:
        _state["said"].add(text)
        typer.echo(f"{prefix}: {text}", err=True)


def _echo_json(obj: Any) -> None:
    from ._report import dumps_json

    typer.echo(dumps_json(obj))

ScenarioArg = Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a scenario value: dotted.path=value (repeatable)."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def _out() -> Console:
    from rich.console import Console

    return Console(soft_wrap=True)


def _table(title: str, columns: tuple[str, ...]) -> Any:
    from rich.table import Table

    table = Table(title=title)
    for col in columns:
        table.add_column(col)
    return table


def _load(path: Path, sets: list[str] | None) -> Scenario:
    from .scenario import load_scenario

    return load_scenario(path, overrides=sets or [])


def _version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"multihop {__version__}")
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
    from .scenario import example_text, list_examples

    if list_all:
        typer.echo("\n".join(list_examples()))
        return
    typer.echo(example_text(name), nl=False)


@app.command()
def analyze(scenario: ScenarioArg, json_out: JsonOpt = False, sets: SetOpt = None) -> None:
    """Multi-hop decomposition: l_i, dimensions of W_{i,r}, leftover modes, best rate."""
    from ._report import decomposition_report, fmt_eigs
    from .decomposition import decompose
    from .exceptions import NotDetectableError

    sc = _load(scenario, sets)
    try:
        report = decomposition_report(decompose(sc))
    except NotDetectableError as err:
        not_detectable_report(sc, err, json_out, _table, _out())
        return
    if json_out:
        _echo_json(report)
        return
    table = _table(f"multi-hop decomposition of {sc.name!r} (rate alpha = {sc.design.rate:g},"
                   f" n = {sc.n}, p = {sc.p})",
                   ("agent", "l_i", "dim W_i,r (r = 0..l_i+1)", "unobservable eigenvalues",
                    "margin", "rank gap"))
    for ag in report["agents"]:
        eig = [complex(a, b) for a, b in ag["unobservable_eigenvalues"]]
        table.add_row(ag["name"], str(ag["hops"]), " ".join(map(str, ag["dims"])),
                      fmt_eigs(eig), _fmt(ag["margin"]), _fmt(ag["min_gap"]))
    _out().print(table)
    _out().print(f"best achievable rate: {_fmt(report['best_rate'])}"
                 " (every rate below it can be certified)")


def _fmt(x: object) -> str:
    if x is None:
        return "inf"
    return f"{x:.4g}" if isinstance(x, float) else str(x)


@app.command("design")
def design_cmd(
    scenario: ScenarioArg,
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="Design JSON to write.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print a JSON summary (achieved abscissae and radii, Property 1) on"
                       " stdout instead of the design.")] = False,
    sets: SetOpt = None,
) -> None:
    """Compute the observer gains L_i, N_{i,j,r} and write them as JSON."""
    from ._report import design_report
    from .gains import design as make_design
    from .io import design_to_dict, save_design

    if output is not None and output.suffix.lower() != ".json":
        raise InvalidInputError(f"cannot write a design as {str(output)!r}: the design is JSON;"
                                " use a '.json' file name", "output")
    sc = _load(scenario, sets)
    obs = make_design(sc)
    rep = design_report(obs)
    for note in obs.notes:
        _say("note", note)
    if json_out:
        _echo_json({"scenario": sc.name, "hops": list(obs.decomposition.hops), **rep,
                    "meets_property1": obs.meets_property1,
                    "output": None if output is None else str(output)})
    if output is None:
        if not json_out:
            _echo_json(design_to_dict(obs))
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
        help="auto (default: the tightest rung that fits --budget) | direct (exact, small"
             " networks) | cascade (structured, any size) | lyapunov | paper | all (the"
             " ladder, with the certified/worst-case-found ratios).")] = "auto",
    budget: Annotated[float, typer.Option(
        help="Seconds allowed to --method auto / all (rungs estimated to exceed it are"
             " skipped, by name).")] = 10.0,
    json_out: JsonOpt = False,
    sets: SetOpt = None,
    jitter: Annotated[float | None, typer.Option(help="Certify every timer interval in"
                                                 " [T - EPS, T + EPS].")] = None,
    max_consecutive_losses: Annotated[int | None, typer.Option(
        help="Certify every loss pattern with at most M consecutive losses per edge.")] = None,
    delay: Annotated[float | None, typer.Option(help="Certify a message delay.")] = None,
    compensated: Annotated[bool, typer.Option(help="Delay with time-stamp compensation.")]
    = False,
    loss: Annotated[float | None, typer.Option(help="Mean-square certificate under"
                                               " Bernoulli loss Q.")] = None,
    timing_from_scenario: Annotated[bool, typer.Option(
        help="Certify the scenario's [simulation.timing] (jitter, delay, loss).")] = False,
) -> None:
    """ISS certificate (Theorem 1): certified rate, kappa, gamma_C, gamma_D."""
    from ._report import certificate_report
    from .certificate import certify as make_certificate

    sc = _load(scenario, sets)
    obs = _design_for(sc, design_file)
    if _robust.requested(jitter, max_consecutive_losses, delay, loss, timing_from_scenario):
        return _robust.certify_robust_cmd(
            sc, obs, jitter=jitter, max_losses=max_consecutive_losses, delay=delay, loss=loss,
            compensated=compensated, from_scenario=timing_from_scenario, json_out=json_out)
    if method == "all":
        _certify_all(sc, obs, json_out, budget)
        return
    cert = make_certificate(obs, method=method, budget=budget, progress=True)
    report = certificate_report(cert)
    if json_out:
        report["property1"] = obs.property1()
        _echo_json(report)
        return
    con = _out()
    table = _table(f"ISS certificate of {sc.name!r} ({cert.method} method,"
                   f" {cert.seconds:.2g} s)", ("quantity", "value"))
    rows = [("requested rate", cert.requested_rate), ("certified rate", cert.rate),
            ("eta (spectral radius)", cert.eta), ("eta' used", cert.eta_used),
            ("kappa", cert.kappa), ("gamma_C", cert.gamma_c), ("gamma_D", cert.gamma_d)]
    for k, v in rows:
        table.add_row(k, f"{v:.6g}")
    con.print(table)
    con.print("|e(t)| <= kappa exp(-rate t) |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf")
    for note in cert.notes:
        _say("note", note)


def _design_for(sc: Scenario, design_file: Path | None) -> Any:
    """The design read from ``design_file`` (checked against ``sc``), or computed."""
    if design_file is not None:
        from .io import load_design

        return load_design(design_file, sc)
    from .gains import design as make_design

    return make_design(sc)


def _certify_all(sc: Scenario, obs: object, json_out: bool, budget: float) -> None:
    from ._report import certificate_report
    from .certificate import certify_all, combine, worst_case
    from .errordyn import error_dynamics

    ed = error_dynamics(obs)  # type: ignore[arg-type]
    ladder, skipped = certify_all(obs, budget=budget, dynamics=ed,  # type: ignore[arg-type]
                                  progress=True)
    if not ladder:
        raise MultihopError("no certificate method succeeded: "
                            + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    ladder["best"] = combine(ladder)
    rate = next(iter(ladder.values())).rate
    wc = worst_case(ed, rate)
    parts = ("kappa", "gamma_c", "gamma_d")
    rows = {}
    for m, cert in ladder.items():
        rep = certificate_report(cert)
        rep["ratio_to_worst_found"] = {p: getattr(cert, p) / getattr(wc, p)
                                       if getattr(wc, p) > 0 else None for p in parts}
        rows[m] = rep
    worst = {p: getattr(wc, p) for p in parts}
    if json_out:
        _echo_json({"methods": rows, "worst_found": worst, "skipped": skipped})
        return
    con = _out()
    table = _table(f"certificate ladder of {sc.name!r} (certified rate {rate:.6g};"
                   " ratio = certified / worst case found)",
                   ("method", "kappa", "gamma_C", "gamma_D", "ratio kappa", "ratio gamma_C",
                    "ratio gamma_D", "seconds"))
    for m, rep in rows.items():
        r = rep["ratio_to_worst_found"]
        table.add_row(m, *(f"{rep[p]:.4g}" for p in parts),
                      *(f"{r[p]:.3g}" if r[p] is not None else "-" for p in parts),
                      f"{ladder[m].seconds:.2g}")
    table.add_row("worst found", *(f"{worst[p]:.4g}" for p in parts), "1", "1", "1", "")
    con.print(table)
    for m, why in skipped.items():
        con.print(f"skipped {m}: {why}", markup=False)


# -- simulate / plot / reproduce ------------------------------------------------------
OutputOpt = Annotated[Path | None, typer.Option("-o", "--output", show_default=False,
                                                help="File to write.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")]
BoundOpt = Annotated[bool, typer.Option(
    "--bound", help="Draw the certified bound (Theorem 1) on the error norms; where the"
                    " certificate does not cover the case (jitter, delay, loss, dropout) the"
                    " legend says so instead.")]


def _required(path: Path | None, what: str) -> Path:
    if path is None:
        raise InvalidInputError(f"missing `-o/--output`: give the {what} to write", "output")
    return path


def _check_new(path: Path, force: bool) -> None:
    """Fail before any work if ``path`` cannot be written (folder missing, exists)."""
    from .io.files import check_output_path

    check_output_path(path, force=force)


@app.command("simulate")
def simulate_cmd(
    scenario: ScenarioArg,
    output: OutputOpt = None,
    design_file: Annotated[Path | None, typer.Option(
        "--design", help="Use this design JSON (default: design the scenario).")] = None,
    plot: Annotated[Path | None, typer.Option(
        "--plot", help="Also draw the error norms to this figure (.png, .pdf, .svg ...).")]
    = None,
    runs: Annotated[int, typer.Option("--runs", help="Monte Carlo runs (seeds seed, seed+1,"
                                                     " ...); needs jitter = 0.")] = 1,
    bound: BoundOpt = False,
    force: ForceOpt = False,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print a JSON summary of the run on stdout.")] = False,
    sets: SetOpt = None,
) -> None:
    """Simulate plant and observers (the scenario's \\[simulation] section); write .npz or .nc."""
    import numpy as np

    from .io.trajectory import check_trajectory_suffix, save_trajectory
    from .simulation import simulate as run_simulation

    out = _required(output, "trajectory file (.npz or .nc)")
    check_trajectory_suffix(out)
    _check_new(out, force)
    if plot is not None:
        from .plotting import figure_format

        figure_format(plot)
        _check_new(plot, force)
        if plot.resolve() == out.resolve():
            raise InvalidInputError("`--plot` and `-o` name the same file", "plot")
    sc = _load(scenario, sets)
    if sc.simulation is None:
        raise InvalidInputError(
            f"{scenario}: no [simulation] section; add one with duration and x0 (see"
            " `multihop example paper`), or pass --set simulation.duration=10"
            " --set 'simulation.x0=[...]'", "simulation")
    if isinstance(runs, bool) or runs < 1:
        raise InvalidInputError(f"`--runs` must be an integer >= 1; got {runs}", "runs")
    if runs > 1 and sc.simulation.timing.jitter > 0:
        raise InvalidInputError(
            f"`--runs` {runs} needs simulation.timing.jitter = 0 (with jitter every run has its"
            " own jump times): simulate one seed at a time with --set simulation.seed=K",
            "runs")
    if bound and plot is None:
        raise InvalidInputError("`--bound` draws on the figure of `--plot`; give --plot too",
                                "bound")
    obs = _design_for(sc, design_file)
    traj = run_simulation(sc, obs, runs=runs, progress=sys.stderr.isatty())
    save_trajectory(traj, out, force=force)
    final = float(np.max(traj.stacked_error_norm[..., -1]))
    msg = (f"wrote {out}: {traj.runs} run(s), {traj.t.size} records, {traj.jump_times.size}"
           f" jumps, t = 0..{traj.t[-1]:g} s, final stacked error {final:.3g}")
    if plot is not None:
        cert = _bound_for(traj) if bound else None
        _save_plot(lambda p: p.plot_error_norms(traj, certificate=cert), plot, force)
        msg += f"; figure {plot}"
    if json_out:
        from .scope import uncertified

        _echo_json({"output": str(out), "runs": traj.runs, "records": int(traj.t.size),
                    "jumps": int(traj.jump_times.size), "duration": float(traj.t[-1]),
                    "final_stacked_error": final, "d_sup": traj.d_sup.tolist(),
                    "w_sup": traj.w_sup.tolist(), "messages_sent": traj.messages_sent,
                    "messages_delivered": traj.messages_delivered.tolist(),
                    "certified_case": uncertified(sc.simulation) is None,
                    "plot": None if plot is None else str(plot)})
    typer.echo(msg, err=True)


def _bound_for(traj: Any) -> Any:
    """The certificate of the trajectory's design, for ``--bound``."""
    from .certificate import certify as make_certificate

    if traj.design is None:
        raise InvalidInputError("`--bound` needs the design: this trajectory file holds none",
                                "bound")
    return make_certificate(traj.design)


def _save_plot(draw: Any, path: Path, force: bool) -> None:
    import matplotlib.pyplot as plt

    from . import plotting

    fig = draw(plotting)
    try:
        plotting.save_figure(fig, path, force=force)
    finally:
        plt.close(fig)


PLOT_KINDS = ("errors", "estimates", "graph", "hybrid")


@app.command("plot")
def plot_cmd(
    source: Annotated[Path, typer.Argument(
        help="Trajectory (.npz / .nc) from `multihop simulate`; for --kind graph also a"
             " scenario TOML.", show_default=False)],
    output: OutputOpt = None,
    kind: Annotated[str, typer.Option(
        "--kind", help="errors: error norms (log scale) | estimates: one agent's estimates"
                       " against the plant | graph: the network with l_i and dim W_i,r |"
                       " hybrid: error norms on the hybrid time domain (t, j), jumps"
                       " dashed.")]
    = "errors",
    agent: Annotated[str | None, typer.Option(
        "--agent", help="Agent of --kind estimates (default: the first).")] = None,
    bound: BoundOpt = False,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Draw a figure from a trajectory file or (--kind graph) a scenario file."""
    out = _required(output, "figure (.png, .pdf, .svg ...)")
    if bound and kind != "errors":
        raise InvalidInputError(f"`--bound` applies to --kind errors only (got --kind {kind})",
                                "bound")
    if kind not in PLOT_KINDS:
        raise InvalidInputError(f"`--kind` = {kind!r} is unknown; use one of"
                                f" {', '.join(PLOT_KINDS)}", "kind")
    if agent is not None and kind != "estimates":
        raise InvalidInputError(f"`--agent` applies to --kind estimates only (got --kind"
                                f" {kind})", "agent")
    from .io.trajectory import TRAJECTORY_SUFFIXES, load_trajectory
    from .plotting import figure_format

    figure_format(out)
    _check_new(out, force)
    is_traj = source.suffix.lower() in TRAJECTORY_SUFFIXES
    if sets and is_traj:
        raise InvalidInputError("`--set` changes a scenario file; a trajectory file is plotted"
                                " as it was simulated", "set")
    if kind == "graph":
        if is_traj:
            traj = load_trajectory(source)
            what: Any = traj.design.decomposition if traj.design is not None else traj.scenario
        else:
            what = _load(source, sets)
        _save_plot(lambda p: p.plot_network(what), out, force)
    else:
        if not is_traj:
            raise InvalidInputError(
                f"--kind {kind} needs a trajectory file (.npz or .nc) written by `multihop"
                f" simulate`; got {str(source)!r} (for a scenario: `multihop simulate"
                f" {source} -o run.npz --plot fig.png`, or --kind graph)", "source")
        traj = load_trajectory(source)
        if kind == "errors":
            cert = _bound_for(traj) if bound else None
            _save_plot(lambda p: p.plot_error_norms(traj, certificate=cert), out, force)
        elif kind == "hybrid":
            from .hybrid_view import plot_hybrid_time

            _save_plot(lambda p: plot_hybrid_time(traj), out, force)
        else:
            name = traj.names[0] if agent is None else agent
            _save_plot(lambda p: p.plot_estimates(traj, name), out, force)
    typer.echo(f"wrote {out} ({kind})", err=True)


reproduce_app = typer.Typer(name="reproduce", help="Reproduce published results.",
                            no_args_is_help=True)
app.add_typer(reproduce_app)


@reproduce_app.command("paper")
def reproduce_paper_cmd(
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", show_default=False,
        help="Output folder (created if missing; its parent must exist).")] = None,
    force: ForceOpt = False,
    quick: Annotated[bool, typer.Option(
        "--quick", help="Coarser certificate grid and low-resolution PNGs (smoke tests).")]
    = False,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print the summary (summary.json) on stdout instead of the table.")]
    = False,
) -> None:
    """Section V of the paper: Figs. 2-5 (PNG, PDF), summary.json and summary.md."""
    from .experiments import reproduce_paper

    out = _required(output, "output folder")
    result = reproduce_paper(out, force=force, quick=quick)
    if json_out:
        _echo_json(result.summary())
        typer.echo(f"wrote {len(result.files)} files to {out}", err=True)
        return
    cert = result.certificate
    table = _table(f"Section V reproduced (certified rate {cert.rate:.4g}, kappa"
                   f" {cert.kappa:.4g}, gamma_C {cert.gamma_c:.4g}, gamma_D"
                   f" {cert.gamma_d:.4g})",
                   ("case", "final stacked |e|", "fitted rate", "fit window [s]", "ISS margin"))
    for name, c in result.cases.items():
        table.add_row(name, f"{c.final_stacked:.3g}", f"{c.fit.rate:.3f}",
                      f"{c.fit.window[0]:.2f}-{c.fit.window[1]:.2f}",
                      f"{c.iss_margin:.3g}" + ("" if c.case.within_theorem
                                               else " (outside Thm 1)"))
    _out().print(table)
    typer.echo(f"wrote {len(result.files)} files to {out}", err=True)


from .cli_sweep import register as _register_sweep  # noqa: E402 - needs `app`

_register_sweep(app)

from .cli_runtime import register as _register_runtime  # noqa: E402 - needs `app`

_register_runtime(app)

from .cli_compare import register as _register_compare  # noqa: E402 - needs `app`

_register_compare(app)

from . import cli_robust as _robust  # noqa: E402 - needs `app`

_robust.register(app)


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
