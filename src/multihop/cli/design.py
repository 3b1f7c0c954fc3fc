"""The ``multihop analyze``, ``design`` and ``certify`` commands (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError` /
``ValueError`` subclasses, which ``multihop.cli.main`` prints as one line on
stderr with exit status 2. ``certify`` with a declared imperfection is
:func:`multihop.cli.robust.certify_robust_cmd`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ..exceptions import InvalidInputError, MultihopError
from . import common as common
from .common import JsonOpt, ScenarioArg, SetOpt
from .output import not_detectable_report
from .progress import phase, progress_shown

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..model import Scenario

__all__ = ["BOUND", "MEANING", "analyze_cmd", "certificate_table", "certify_cmd", "design_cmd",
           "register", "timing"]


def analyze_cmd(scenario: ScenarioArg, json_out: JsonOpt = False, sets: SetOpt = None) -> None:
    """Multi-hop decomposition: l_i, dimensions of W_{i,r}, leftover modes, best rate."""
    from ..decomposition import decompose
    from ..exceptions import NotDetectableError
    from ..io.summaries import decomposition_report, fmt_eigs

    sc = common.load(scenario, sets)
    try:
        report = decomposition_report(decompose(sc))
    except NotDetectableError as err:
        not_detectable_report(sc, err, json_out, common.table, common.out())
        return
    if json_out:
        common.echo_json(report)
        return
    table = common.table(f"multi-hop decomposition of {sc.name!r} (rate alpha = {sc.design.rate:g},"
                         f" n = {sc.n}, p = {sc.p})",
                         ("agent", "l_i", "dim W_i,r (r = 0..l_i+1)", "unobservable eigenvalues",
                          "margin", "rank gap"))
    for ag in report["agents"]:
        eig = [complex(a, b) for a, b in ag["unobservable_eigenvalues"]]
        table.add_row(ag["name"], str(ag["hops"]), " ".join(map(str, ag["dims"])),
                      fmt_eigs(eig), common.fmt(ag["margin"]), common.fmt(ag["min_gap"]))
    common.out().print(table)
    common.out().print(f"best achievable rate: {common.fmt(report['best_rate'])}"
                             " (every rate below it can be certified)")


def design_cmd(
    scenario: ScenarioArg,
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="Design JSON to write.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print a JSON summary (achieved abscissae and radii, Property 1) on"
                       " stdout instead of the design.")] = False,
    sets: SetOpt = None,
    objective: Annotated[str | None, typer.Option(
        help="rate (the paper's gains) | noise (gains minimising the stationary RMS error for"
             " the scenario's [simulation.disturbances], Property 1 kept); replaces"
             " design.objective.")] = None,
) -> None:
    """Compute the observer gains L_i, N_{i,j,r} and write them as JSON."""
    from ..gains import design as make_design
    from ..io import design_to_dict, save_design
    from ..io.summaries import design_report
    from ..precision import conditioning

    if output is not None and output.suffix.lower() != ".json":
        raise InvalidInputError(f"cannot write a design as {str(output)!r}: the design is JSON;"
                                " use a '.json' file name", "output")
    if objective is not None:
        sets = [*(sets or []), f"design.objective={objective}"]
    sc = common.load(scenario, sets)
    with phase(f"designing the gains of {sc.name!r}", progress_shown(json_out)):
        obs = make_design(sc)
    rep = design_report(obs)
    for note in obs.notes:
        common.say("note", note)
    cond = conditioning(obs)
    if not cond.safe:
        common.say("warning", cond.message)
    rms = _stationary_rms(sc, obs) if sc.design.objective == "noise" else None
    if rms is not None:
        common.say("note", f"designed for the declared noise: stationary RMS error"
                           f" {rms['rms']:.4g} ({rms['method']})")
    if json_out:
        common.echo_json({"scenario": sc.name, "hops": list(obs.decomposition.hops), **rep,
                          **({"rms": rms} if rms is not None else {}),
                          "meets_property1": obs.meets_property1,
                          "conditioning": {"safe": cond.safe, "gain": cond.gain,
                                           "rounding": cond.rounding,
                                           "transient": cond.transient, "risk": cond.risk,
                                           "safe_period": cond.safe_period,
                                           "lower_rate_safe": cond.lower_rate_safe},
                          "output": None if output is None else str(output)})
    if output is None:
        if not json_out:
            common.echo_json(design_to_dict(obs))
        return
    save_design(obs, output, force=force)
    p1 = rep["property1"]
    typer.echo(f"wrote {output}: {sc.p} agents, hops {list(obs.decomposition.hops)},"
               f" Property 1 {'met' if obs.meets_property1 else 'NOT met'}"
               f" (local {p1['local']}, consensus {p1['consensus']})", err=True)


def certify_cmd(
    scenario: ScenarioArg,
    design_file: Annotated[Path | None, typer.Option("--design",
                                                     help="Use this design JSON.")] = None,
    method: Annotated[str, typer.Option(
        help="auto (default: the tightest rung that fits --budget) | direct (exact, small"
             " networks) | cascade (structured, any size) | lyapunov | paper | all (the"
             " ladder, with the certified/worst-case-found ratios).")] = "auto",
    budget: Annotated[float, typer.Option(
        help="Seconds allowed to --method auto / all: a rung estimated to exceed it is not"
             " started, one that runs past it is stopped (auto then runs cascade; all"
             " skips it, by name). Time is the smaller of CPU and wall-clock seconds.")]
    = 10.0,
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
    clock_offset: Annotated[float | None, typer.Option(
        help="Constant clock offsets up to this many seconds (covered within --jitter).")]
    = None,
    start_window: Annotated[float | None, typer.Option(
        help="Agents start their timers within this many seconds (covered within"
             " --jitter).")] = None,
    noise: Annotated[bool, typer.Option(
        "--noise", help="Add the exact stationary RMS error under the scenario's"
                        " [simulation.disturbances] (an `rms` block in the JSON).")] = False,
) -> None:
    """ISS certificate (Theorem 1): certified rate, kappa, gamma_C, gamma_D."""
    from ..io.summaries import certificate_report
    from ..robust import certify as make_certificate
    from . import robust as cli_robust

    common.check_timing_sources(sets, timing_from_scenario,
                                {"jitter": jitter, "delay": delay, "loss": loss})
    sc = common.load(scenario, sets)
    with phase(f"designing the gains of {sc.name!r}" if design_file is None else
               f"reading {str(design_file)!r}", progress_shown(json_out)):
        obs = common.design_for(sc, design_file)
    if cli_robust.requested(jitter, max_consecutive_losses, delay, loss,
                            timing_from_scenario, clock_offset, start_window):
        return cli_robust.certify_robust_cmd(
            sc, obs, jitter=jitter, max_losses=max_consecutive_losses, delay=delay, loss=loss,
            compensated=compensated, from_scenario=timing_from_scenario, json_out=json_out,
            clock_offset=clock_offset, start_window=start_window)
    if method == "all":
        _certify_all(sc, obs, json_out, budget)
        return
    cert = make_certificate(obs, method=method, budget=budget,
                            progress=progress_shown(json_out))
    report = certificate_report(cert)
    rms = _stationary_rms(sc, obs) if noise else None
    if json_out:
        report["property1"] = obs.property1()
        if rms is not None:
            report["rms"] = rms
        common.echo_json(report)
        return
    con = common.out()
    con.print(certificate_table(sc.name, cert))
    con.print(BOUND + (" + gamma_u ||u||inf" if cert.gamma_u is not None else ""),
              markup=False)
    if rms is not None:
        con.print(f"stationary RMS error ({rms['method']}): {rms['rms']:.4g} (peak over the"
                  f" period {rms['peak']:.4g})")
    for note in cert.notes:
        common.say("note", note)


#: the bound of Theorem 1 that the nominal certificate's constants enter
BOUND = "|e(t)| <= kappa exp(-rate t) |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf"

#: what each row of the certificate table means
MEANING = {
    "requested rate": "alpha asked for (design.rate)",
    "certified rate": "decay rate of the bound below",
    "eta (spectral radius)": "spectral radius of the error's monodromy (one period T)",
    "eta' used": "contraction per period the certificate uses, exp(-rate T) (>= eta)",
    "kappa": "overshoot factor on the initial error e(0)",
    "gamma_C": "gain of the process and measurement noise d",
    "gamma_D": "gain of the communication noise w",
    "gamma_u": "gain of the inputs u some agents do not know",
}


def timing(cert: Any) -> str:
    """``"took 0.3 s, estimated 0.2 s"``: the certificate's actual against estimated time."""
    est = cert.estimated_seconds
    return f"took {cert.seconds:.2g} s" + ("" if est is None else f", estimated {est:.2g} s")


def certificate_table(name: str, cert: Any) -> Any:
    """The nominal certificate as a table: quantity, value, and what it is."""
    table = common.table(f"ISS certificate of {name!r} ({cert.method} method, {timing(cert)})",
                         ("quantity", "value", "meaning"))
    rows = [("requested rate", cert.requested_rate), ("certified rate", cert.rate),
            ("eta (spectral radius)", cert.eta), ("eta' used", cert.eta_used),
            ("kappa", cert.kappa), ("gamma_C", cert.gamma_c), ("gamma_D", cert.gamma_d)]
    if cert.gamma_u is not None:
        rows.append(("gamma_u", cert.gamma_u))
    for k, v in rows:
        table.add_row(k, f"{v:.6g}", MEANING[k])
    return table


def _stationary_rms(sc: Scenario, obs: object) -> dict[str, object]:
    """The ``rms`` block: exact stationary RMS, or a Monte Carlo estimate above the limit."""
    from ..stationary_covariance import (
        NoiseCovariance,
        StationaryLimitError,
        stationary,
        stationary_monte_carlo,
    )

    nz = NoiseCovariance.from_scenario(sc)
    if not (nz.process.any() or any(S.any() for S in nz.measurement)
            or any(S.any() for S in nz.communication)):
        raise InvalidInputError("--noise needs declared noise, and every bound of"
                                " [simulation.disturbances] is zero: set process / measurement"
                                " / communication (e.g. --set simulation.disturbances.process"
                                "=0.01)", "simulation.disturbances")
    try:
        st = stationary(obs, nz)  # type: ignore[arg-type]
    except StationaryLimitError as err:
        common.say("note", f"{err}; estimating by Monte Carlo instead")
        st = stationary_monte_carlo(obs, nz)  # type: ignore[arg-type]
    return st.to_dict(sc.names)


def _certify_all(sc: Scenario, obs: object, json_out: bool, budget: float) -> None:
    from ..certificate import certify_all, combine, worst_case
    from ..errordyn import error_dynamics
    from ..io.summaries import certificate_report

    ed = error_dynamics(obs)  # type: ignore[arg-type]
    ladder, skipped = certify_all(obs, budget=budget, dynamics=ed,  # type: ignore[arg-type]
                                  progress=progress_shown(json_out))
    if not ladder:
        raise MultihopError("no certificate method succeeded: "
                            + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    ladder["best"] = combine(ladder)
    rate = next(iter(ladder.values())).rate
    grid, horizon, how = search_plan(ed, ladder, budget)
    with phase("worst-case search (the lower bounds the ratios compare with)",
               progress_shown(json_out)):
        wc = worst_case(ed, rate, grid=grid, horizon=horizon)
    if how:
        common.say("note", how)
    parts = ("kappa", "gamma_c", "gamma_d")
    rows = {}
    for m, cert in ladder.items():
        rep = certificate_report(cert)
        rep["ratio_to_worst_found"] = {p: getattr(cert, p) / getattr(wc, p)
                                       if getattr(wc, p) > 0 else None for p in parts}
        rows[m] = rep
    worst = {p: getattr(wc, p) for p in parts}
    if json_out:
        common.echo_json({"methods": rows, "worst_found": worst, "skipped": skipped,
                          "search": {"grid": grid, "horizon": wc.horizon, "note": how}})
        return
    con = common.out()
    table = common.table(f"certificate ladder of {sc.name!r} (certified rate {rate:.6g};"
                         " ratio = certified / worst case found)",
                         ("method", "kappa", "gamma_C", "gamma_D", "ratio kappa", "ratio gamma_C",
                          "ratio gamma_D", "seconds (estimated)"))
    for m, rep in rows.items():
        r = rep["ratio_to_worst_found"]
        table.add_row(m, *(f"{rep[p]:.4g}" for p in parts),
                      *(f"{r[p]:.3g}" if r[p] is not None else "-" for p in parts),
                      f"{ladder[m].seconds:.2g}" + (
                          "" if ladder[m].estimated_seconds is None
                          else f" ({ladder[m].estimated_seconds:.2g})"))
    table.add_row("worst found", *(f"{worst[p]:.4g}" for p in parts), "1", "1", "1", "")
    con.print(table)
    con.print(f"seconds: wall-clock time of each rung, its estimate in brackets; --budget"
              f" {budget:g} s counts the smaller of CPU and wall-clock time (a loaded machine"
              " stretches the wall-clock time, not the work)", markup=False)
    for m, why in skipped.items():
        con.print(f"skipped {m}: {why}", markup=False)


#: CPU seconds per (period, grid point, error state cubed) of the dense worst-case search,
#: measured on ring20 (n p = 160; 2-core machine, one BLAS thread)
SEARCH_COST = 1e-8


def search_plan(ed: Any, ladder: dict[str, Any], budget: float
                ) -> tuple[int, int | None, str | None]:
    """Grid, horizon and a note for the worst-case search of ``--method all`` within ``budget``.

    The search gives lower bounds whatever its grid and horizon, so it is made
    coarser (grid 64, then 16, then 8 points per period) and then shorter
    until its estimated cost fits the budget; the note says so. The periods
    it needs are taken from the ``direct`` rung's details when it ran (300,
    the search's own cap, otherwise). Above the dense limit the matrix-free
    search runs as it is.
    """
    from ..certificate.tightness import DENSE_SEARCH_LIMIT

    ne = ed.size
    if ne > DENSE_SEARCH_LIMIT:
        return 64, None, None
    det = getattr(ladder.get("direct"), "details", None)
    periods = 300 if det is None else min(300, 1 + max(det.periods_kappa, det.periods_d,
                                                       det.periods_w))

    def cost(grid: int, horizon: int) -> float:
        return SEARCH_COST * horizon * (grid + 1) * ne**3

    for grid in (64, 16, 8):
        if cost(grid, periods) <= budget:
            if grid == 64:
                return grid, None, None
            return grid, None, (f"worst-case search on {grid} points per period (not 64), to"
                                f" fit the budget of {budget:g} s (estimated"
                                f" {cost(grid, periods):.2g} s): its values are lower bounds"
                                " still; raise --budget for a finer search")
    horizon = max(4, int(budget / cost(8, 1)))
    return 8, horizon, (f"worst-case search on 8 points per period over {horizon} periods"
                        f" (not {periods}), to fit the budget of {budget:g} s: its values are"
                        " lower bounds still; raise --budget for a longer search")


def register(app: typer.Typer) -> None:
    """Add ``analyze``, ``design`` and ``certify`` to ``app`` (once; again changes nothing)."""
    have = {i.name or getattr(i.callback, "__name__", "") for i in app.registered_commands}
    for name, cmd in (("analyze", analyze_cmd), ("design", design_cmd),
                      ("certify", certify_cmd)):
        if name not in have:
            app.command(name)(cmd)
