"""Pieces of the command line's output kept out of :mod:`multihop.cli` (which stays thin).

* :func:`hide_flag_types`: no ``<bool>`` type next to flags in ``--help``;
* :func:`not_detectable_report`: what ``multihop analyze`` prints for a network
  that is not detectable (the table with the failing agents marked, or JSON).
"""

from __future__ import annotations

from typing import Any

import typer

from ..exceptions import InvalidInputError

__all__ = ["hide_flag_types", "not_detectable_report"]


def hide_flag_types() -> None:
    """Show no ``<bool>`` type next to flags in ``--help`` (typer >= 0.2x shows one).

    A flag takes no value, so the type column stays empty for it, as in click.
    """
    from typer.core import TyperOption

    shown = TyperOption.display_type_rich
    if getattr(shown, "_multihop", False):
        return

    def display_type_rich(self: Any, ctx: Any) -> str | None:
        return None if self.is_flag and self.metavar is None else shown(self, ctx)

    display_type_rich._multihop = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


def not_detectable_report(sc: Any, err: Any, json_out: bool, table: Any, out: Any) -> None:
    """Print why ``sc`` is not detectable, then raise the one-line error (exit status 2).

    With ``json_out`` a JSON report on stdout; otherwise the per-agent table
    (``table(title, columns)`` builds it, ``out`` prints it) with the failing
    agents marked, and the best achievable rate.
    """
    from ..diagnosis import fmt_modes
    from ..io.summaries import dumps_json

    def pairs(eigs: Any) -> list[list[float]]:
        return [[z.real, z.imag] for z in eigs]

    if json_out:
        typer.echo(dumps_json({
            "scenario": sc.name, "n": sc.n, "p": sc.p, "rate": err.rate, "detectable": False,
            "best_rate": err.best_rate,  # <= 0: no positive rate can be certified
            "agents": [{"name": a.name, "detectable": a.detectable, "hops": a.hops,
                        "observable_dims": list(a.observable_dims),
                        "slow_eigenvalues": pairs(a.slow_eigenvalues)} for a in err.agents],
            "modes": [{"eigenvalues": pairs(m.eigenvalues), "sensed_by": list(m.sensed_by),
                       "missing": list(m.missing), "remedy": m.remedy} for m in err.modes],
            "message": str(err)}))
        raise InvalidInputError(str(err), "design.rate")
    rows = table(f"{sc.name!r} is not detectable at rate alpha = {err.rate:g} (n = {sc.n},"
                 f" p = {sc.p}; x: never sees a mode not faster than -alpha)",
                 ("agent", "detectable", "l_i", "dim O_i,r (r = 0, 1, ...)",
                  "modes never seen"))
    for a in err.agents:
        rows.add_row(a.name, "yes" if a.detectable else "x NO",
                     "-" if a.hops is None else str(a.hops),
                     " ".join(map(str, a.observable_dims)), fmt_modes(a.slow_eigenvalues))
    out.print(rows)
    best = err.best_rate
    out.print("best achievable rate: " + (
        f"{best:.4g} (every rate below it can be certified)" if best > 0
        else "none (no positive rate can be certified)"))
    raise InvalidInputError(str(err), "design.rate")
