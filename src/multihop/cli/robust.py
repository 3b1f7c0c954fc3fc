"""``multihop certify --jitter/--max-consecutive-losses/--delay/--loss`` and ``multihop margins``.

Wired by :func:`register` (``margins``) and called from ``multihop certify``
(:func:`certify_robust_cmd`) when an imperfection is declared. A declared
imperfection that cannot be certified exits with status 3 and one line giving
the largest value that can be (no certificate is printed).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ..exceptions import CertificateError
from . import common as common
from .progress import bar, phase, progress_shown

if TYPE_CHECKING:  # pragma: no cover - typing only (start-up: `multihop --help` loads no maths)
    from ..certificate import Certificate

__all__ = ["END_OF_SET", "SCAN_CAPPED", "bound_formula", "certify_robust_cmd", "covered",
           "margins_cmd", "register", "requested"]

#: exit status when the declared imperfection cannot be certified
NOT_CERTIFIED = 3


def requested(jitter: float | None, max_losses: int | None, delay: float | None,
              loss: float | None, from_scenario: bool, clock_offset: float | None = None,
              start_window: float | None = None) -> bool:
    """Did the user declare any imperfection?"""
    return from_scenario or any(v is not None for v in (jitter, max_losses, delay, loss,
                                                        clock_offset, start_window))


def _declared(sc: Any, jitter: float | None, max_losses: int | None, delay: float | None,
              loss: float | None, compensated: bool, from_scenario: bool,
              clock_offset: float | None = None, start_window: float | None = None
              ) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if from_scenario and sc.simulation is not None:
        tm = sc.simulation.timing
        kw.update(jitter=tm.jitter, delay=tm.delay, loss=tm.loss)
    for k, v in (("jitter", jitter), ("delay", delay), ("loss", loss),
                 ("max_consecutive_losses", max_losses), ("clock_offset", clock_offset),
                 ("start_window", start_window)):
        if v is not None:
            kw[k] = v
    kw["compensated"] = compensated
    return kw


def certify_robust_cmd(sc: Any, obs: Any, *, jitter: float | None, max_losses: int | None,
                       delay: float | None, loss: float | None, compensated: bool,
                       from_scenario: bool, json_out: bool, clock_offset: float | None = None,
                       start_window: float | None = None) -> None:
    """Print the robust certificate, or exit 3 with the largest certifiable value."""
    from ..io.summaries import certificate_report
    from ..robust import Imperfections, certify_robust, margin

    kw = _declared(sc, jitter, max_losses, delay, loss, compensated, from_scenario,
                   clock_offset, start_window)
    shifts = Imperfections(jitter=kw.get("jitter", 0.0),
                           clock_offset=kw.get("clock_offset", 0.0),
                           start_window=kw.get("start_window", 0.0)).uncovered
    if shifts is not None:
        typer.echo(f"error: {shifts}", err=True)
        raise typer.Exit(NOT_CERTIFIED)
    try:
        with phase("robust certificate", progress_shown(json_out)):
            cert = certify_robust(obs, **kw)
    except CertificateError as err:
        typer.echo(f"error: {_largest_line(obs, kw, margin)} ({err})", err=True)
        raise typer.Exit(NOT_CERTIFIED) from err
    report = certificate_report(cert)
    if json_out:
        common.echo_json(report)
        return
    _print(sc, cert)


def _largest_line(obs: Any, kw: dict[str, Any], margin: Any) -> str:
    names = [k for k in ("jitter", "max_consecutive_losses", "delay", "loss")
             if kw.get(k) not in (None, 0, 0.0)]
    parts = []
    for k in names:
        which = "delay_compensated" if k == "delay" and kw.get("compensated") else k
        m = margin(obs, which, evidence=False)
        v = m.any_rate
        parts.append(f"{k} = {kw[k]:g} cannot be certified; the largest certifiable {k} is"
                     f" {'none' if v is None else f'{v:.6g}'}")
    return "; ".join(parts) or "the declared imperfections cannot be certified"


def covered(covers: dict[str, Any]) -> str:
    """The declared set in words: ``"jitter = 0.02, delay = 0.005"``."""
    if not covers:
        return "the nominal network"
    return ", ".join(k.replace("_", " ") if isinstance(v, bool) else f"{k} = {v:g}"
                     for k, v in covers.items() if v is not False)


def bound_formula(cert: Certificate) -> str:
    """The bound the certificate's constants enter, by its kind (and with a delay)."""
    rhs = "kappa exp(-rate t) |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf"
    if cert.covers.get("delay"):
        rhs += " + gamma_motion sup_s |x(s + delay) - x(s)|"
    if cert.kind == "mean-square":
        return (f"sqrt(E |e(t)|^2) <= {rhs}   (mean square over the random losses;"
                " not a bound on each run)")
    return f"|e(t)| <= {rhs}   (every schedule of the declared set)"


def _print(sc: Any, cert: Certificate) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    table = Table(title=f"{cert.kind} certificate of {sc.name!r} covering"
                        f" {covered(cert.covers)}")
    table.add_column("quantity")
    table.add_column("value")
    rows = [("certified rate", cert.rate), ("kappa", cert.kappa), ("gamma_C", cert.gamma_c),
            ("gamma_D", cert.gamma_d)]
    mot = getattr(cert.details, "gamma_motion", 0.0)
    if cert.covers.get("delay"):
        rows.append(("gamma_motion", mot))
    for k, v in rows:
        table.add_row(k, f"{v:.6g}")
    con.print(table)
    con.print(bound_formula(cert), markup=False)
    for note in cert.notes:
        con.print(f"note: {note}", markup=False)


#: the footnotes of the margins table
END_OF_SET = ("end of set: the value reached the end of the declared set (jitter < T/2,"
              " delay < T, loss < 1): every smaller value is certified, and no larger one"
              " is an admissible imperfection")
SCAN_CAPPED = ("scan capped: the scan over M consecutive losses stopped at its largest M"
               " tried (or the enumeration limit): a larger M may also be certified")


def margins_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)],
    design_file: Annotated[Path | None, typer.Option("--design",
                                                     help="Use this design JSON.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    evidence: Annotated[bool, typer.Option(
        help="Also search for the smallest values that break the rate (worst-case search).")]
    = True,
    sets: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a scenario value: dotted.path=value (repeatable).")] = None,
) -> None:
    """Largest certifiable jitter, delay, consecutive losses and Bernoulli loss."""
    from ..gains import design as make_design
    from ..io import load_design
    from ..io.scenario import load_scenario
    from ..robust import margins

    sc = load_scenario(scenario, overrides=sets or [])
    with phase(f"designing the gains of {sc.name!r}" if design_file is None else
               f"reading {str(design_file)!r}", progress_shown(json_out)):
        obs = load_design(design_file, sc) if design_file is not None else make_design(sc)
    if design_file is not None:
        common.warn_if_not_triangular(obs)
    with bar("margins", progress_shown(json_out)) as update:
        res = margins(obs, evidence=evidence, progress=update).as_dict()
    if json_out:
        common.echo_json(res)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"margins of {sc.name!r} (requested rate {res['target_rate']:.4g})")
    for col in ("imperfection", "at requested rate", "at any positive rate",
                "search: rate violated at", "search: diverges at", "ratio"):
        table.add_column(col)

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.4g}"

    marks = {"supremum": END_OF_SET, "capped": SCAN_CAPPED}
    used = set()
    for k in ("jitter", "delay", "delay_compensated", "max_consecutive_losses", "loss"):
        m = res[k]
        flags = [key for key in marks if m[key]]
        used.update(flags)
        tag = "".join(f" ({marks[key].split(':')[0]})" for key in flags)
        table.add_row(k, f(m["requested_rate"]), f(m["any_rate"]) + tag,
                      f(m["rate_violated_at"]), f(m["diverges_at"]), f(m["conservatism"]))
    con = Console()
    con.print(table)
    con.print("ratio = search: rate violated at / at requested rate (>= 1: how conservative"
              " the margin is); - : none found", markup=False)
    for key in marks:
        if key in used:
            con.print(marks[key], markup=False)


def register(app: typer.Typer) -> None:
    """Add ``margins`` to ``app`` (once)."""
    have = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    if "margins" not in have:
        app.command("margins")(margins_cmd)
