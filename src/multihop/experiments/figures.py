"""Figs. 2-5 of the paper drawn from a computed :class:`PaperResult`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .cases import FIGURES
from .computation import PaperResult

if TYPE_CHECKING:  # pragma: no cover - typing only (matplotlib is imported lazily)
    from matplotlib.figure import Figure

__all__ = ["FIG2_AGENT", "FIG2_SPAN", "paper_figures"]

#: agent whose estimates Fig. 2 shows, and the time span shown (s)
FIG2_AGENT = "3"
FIG2_SPAN = 6.0


def paper_figures(result: PaperResult) -> dict[str, Figure]:
    """Figs. 2-5 of the paper from a :class:`PaperResult` (matplotlib figures, not saved).

    Fig. 2: estimates of agent 3 against the plant states in the noise case
    (the paper simulated Fig. 2 with the disturbances of Fig. 5). Figs. 3-5:
    error norms of every agent, nominal (opaque) against jitter, delay and
    noise (transparent), with the certified decay and, in Fig. 5, the ISS
    bound with the paper's ``|d|inf = 0.04``, ``|w|inf = 0.02``.

    Parameters
    ----------
    result : PaperResult
        From :func:`~multihop.experiments.computation.compute_paper` or
        :func:`~multihop.experiments.reports.reproduce_paper`.

    Returns
    -------
    dict of str to Figure
        ``"fig2"`` ... ``"fig5"``; the caller closes them.
    """
    from .. import plotting

    cert = result.certificate
    nominal = result["nominal"].trajectory
    figs: dict[str, Figure] = {}
    noise = result["noise"]
    figs["fig2"] = plotting.plot_estimates(
        noise.trajectory, FIG2_AGENT,
        title=f"agent {FIG2_AGENT}, with disturbances ‖d‖∞ = {noise.case.d_bound:g},"
              f" ‖w‖∞ = {noise.case.w_bound:g} (first {FIG2_SPAN:g} s)")
    for a in figs["fig2"].axes:
        a.set_xlim(0.0, FIG2_SPAN)   # converged by then; the jumps stay visible
    for name, (_, other) in FIGURES.items():
        if other is None:
            continue
        c = result[other]
        iss = c.case.d_bound > 0 or c.case.w_bound > 0
        figs[name] = plotting.plot_error_comparison(
            nominal, c.trajectory, certificate=cert, label=c.case.label,
            d_inf=c.case.d_bound if iss else 0.0, w_inf=c.case.w_bound if iss else 0.0)
    return figs
