"""The ``multihop simulate``, ``plot`` and ``reproduce paper`` commands (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError` /
``ValueError`` subclasses, which ``multihop.cli.main`` prints as one line on
stderr with exit status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ..exceptions import InvalidInputError
from . import common as common
from .common import BoundOpt, ForceOpt, OutputOpt, ScenarioArg, SetOpt
from .progress import phase, progress_shown

__all__ = ["PLOT_KINDS", "plot_cmd", "register", "reproduce_paper_cmd", "simulate_cmd"]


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
    initial_states: Annotated[Path | None, typer.Option(
        "--initial-states", help="Per-run initial states: .npz with x0 (runs, n) and/or xhat0"
                                 " (runs, p, n), or .csv with x0 (one run per line); the runs"
                                 " are the file's rows (--runs left out or equal).",
        show_default=False)] = None,
) -> None:
    """Simulate plant and observers (the scenario's [simulation] section); write .npz or .nc."""
    import numpy as np

    from ..io.trajectory import check_trajectory_suffix, save_trajectory
    from ..simulation import simulate as run_simulation

    out = common.required(output, "trajectory file (.npz or .nc)")
    check_trajectory_suffix(out)
    common.check_new(out, force)
    if plot is not None:
        from ..plotting import figure_format

        figure_format(plot)
        common.check_new(plot, force)
        if plot.resolve() == out.resolve():
            raise InvalidInputError("`--plot` and `-o` name the same file", "plot")
    sc = common.load(scenario, sets)
    if sc.simulation is None:
        raise InvalidInputError(
            f"{scenario}: no [simulation] section; add one with duration and x0 (see"
            " `multihop example paper`), or pass --set simulation.duration=10"
            " --set 'simulation.x0=[...]'", "simulation")
    if isinstance(runs, bool) or runs < 1:
        raise InvalidInputError(f"`--runs` must be an integer >= 1; got {runs}", "runs")
    per_run: dict[str, Any] = {}
    if initial_states is not None:
        from ..io.initial_states import load_initial_states

        states = load_initial_states(initial_states, n=sc.n, p=sc.p)
        if runs not in (1, states.runs):
            raise InvalidInputError(
                f"`--runs` {runs} and --initial-states {str(initial_states)!r} ({states.runs}"
                " rows) differ: leave --runs out (the runs are the file's rows) or give one row"
                " per run", "runs")
        runs = states.runs
        per_run = {k: getattr(states, k) for k in ("x0", "xhat0")
                   if getattr(states, k) is not None}
    if runs > 1 and sc.simulation.timing.jitter > 0:
        raise InvalidInputError(
            f"`--runs` {runs} needs simulation.timing.jitter = 0 (with jitter every run has its"
            " own jump times): simulate one seed at a time with --set simulation.seed=K",
            "runs")
    if bound and plot is None:
        raise InvalidInputError("`--bound` draws on the figure of `--plot`; give --plot too",
                                "bound")
    with phase(f"designing the gains of {sc.name!r}" if design_file is None else
               f"reading {str(design_file)!r}", progress_shown(json_out)):
        obs = common.design_for(sc, design_file)
    traj = run_simulation(sc, obs, runs=runs, progress=progress_shown(json_out), **per_run)
    save_trajectory(traj, out, force=force)
    final = float(np.max(traj.stacked_error_norm[..., -1]))
    msg = (f"wrote {out}: {traj.runs} run(s), {traj.t.size} records, {traj.jump_times.size}"
           f" jumps, t = 0..{traj.t[-1]:g} s, final stacked error {final:.3g}")
    if plot is not None:
        cert = _bound_for(traj) if bound else None
        _save_plot(lambda p: p.plot_error_norms(traj, certificate=cert), plot, force)
        msg += f"; figure {plot}"
    if json_out:
        from ..scope import uncertified

        common.echo_json({"output": str(out), "runs": traj.runs, "records": int(traj.t.size),
                          "jumps": int(traj.jump_times.size), "duration": float(traj.t[-1]),
                          "final_stacked_error": final, "d_sup": traj.d_sup.tolist(),
                          "w_sup": traj.w_sup.tolist(), "messages_sent": traj.messages_sent,
                          "messages_delivered": traj.messages_delivered.tolist(),
                          "certified_case": uncertified(sc.simulation) is None,
                          "plot": None if plot is None else str(plot)})
    typer.echo(msg, err=True)


def _bound_for(traj: Any) -> Any:
    """The certificate of the trajectory's design, for ``--bound``."""
    from ..certificate import certify as make_certificate

    if traj.design is None:
        raise InvalidInputError("`--bound` needs the design: this trajectory file holds none",
                                "bound")
    return make_certificate(traj.design)


def _save_plot(draw: Any, path: Path, force: bool) -> None:
    import matplotlib.pyplot as plt

    from .. import plotting

    fig = draw(plotting)
    try:
        plotting.save_figure(fig, path, force=force)
    finally:
        plt.close(fig)


PLOT_KINDS = ("errors", "estimates", "graph", "hybrid")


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
    out = common.required(output, "figure (.png, .pdf, .svg ...)")
    if bound and kind != "errors":
        raise InvalidInputError(f"`--bound` applies to --kind errors only (got --kind {kind})",
                                "bound")
    if kind not in PLOT_KINDS:
        raise InvalidInputError(f"`--kind` = {kind!r} is unknown; use one of"
                                f" {', '.join(PLOT_KINDS)}", "kind")
    if agent is not None and kind != "estimates":
        raise InvalidInputError(f"`--agent` applies to --kind estimates only (got --kind"
                                f" {kind})", "agent")
    from ..io.trajectory import TRAJECTORY_SUFFIXES, load_trajectory
    from ..plotting import figure_format

    figure_format(out)
    common.check_new(out, force)
    is_traj = source.suffix.lower() in TRAJECTORY_SUFFIXES
    if sets and is_traj:
        raise InvalidInputError("`--set` changes a scenario file; a trajectory file is plotted"
                                " as it was simulated", "set")
    if kind == "graph":
        if is_traj:
            traj = load_trajectory(source)
            what: Any = traj.design.decomposition if traj.design is not None else traj.scenario
        else:
            what = common.load(source, sets)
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
            from ..plotting.hybrid import plot_hybrid_time

            _save_plot(lambda p: plot_hybrid_time(traj), out, force)
        else:
            name = traj.names[0] if agent is None else agent
            _save_plot(lambda p: p.plot_estimates(traj, name), out, force)
    typer.echo(f"wrote {out} ({kind})", err=True)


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
    from ..experiments import reproduce_paper
    from ..experiments.cases import DURATION

    out = common.required(output, "output folder")
    with phase(f"reproducing Section V: design, certificates, the four cases ({DURATION:g} s"
               " each), Figs. 2-5", progress_shown(json_out)):
        result = reproduce_paper(out, force=force, quick=quick)
    if json_out:
        common.echo_json(result.summary())
        typer.echo(f"wrote {len(result.files)} files to {out}", err=True)
        return
    cert = result.certificate
    table = common.table(f"Section V reproduced (certified rate {cert.rate:.4g}, kappa"
                         f" {cert.kappa:.4g}, gamma_C {cert.gamma_c:.4g}, gamma_D"
                         f" {cert.gamma_d:.4g})",
                         ("case", "final stacked |e|", "fitted rate", "fit window [s]",
                          "ISS margin"))
    for name, c in result.cases.items():
        table.add_row(name, f"{c.final_stacked:.3g}", f"{c.fit.rate:.3f}",
                      f"{c.fit.window[0]:.2f}-{c.fit.window[1]:.2f}",
                      f"{c.iss_margin:.3g}" + ("" if c.case.within_theorem
                                               else " (outside Thm 1)"))
    common.out().print(table)
    typer.echo(f"wrote {len(result.files)} files to {out}", err=True)


def register(app: typer.Typer) -> None:
    """Add ``simulate``, ``plot`` and ``reproduce paper`` to ``app`` (once)."""
    have = {i.name or getattr(i.callback, "__name__", "") for i in app.registered_commands}
    for name, cmd in (("simulate", simulate_cmd), ("plot", plot_cmd)):
        if name not in have:
            app.command(name)(cmd)
    if not any(g.name == "reproduce" for g in app.registered_groups):
        reproduce_app = typer.Typer(name="reproduce", help="Reproduce published results.",
                                    no_args_is_help=True)
        reproduce_app.command("paper")(reproduce_paper_cmd)
        app.add_typer(reproduce_app)
