"""Error norms with their certified bound (Figs. 3-5), and a case against the nominal one."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from ..certificate import Certificate
from ..exceptions import InvalidInputError
from ..simulation import Trajectory
from .style import (
    COMPARE_ALPHA,
    SIZE_COMPARE,
    SIZE_ONE,
    Arc,
    agent_colour,
    agent_indices,
    error_norm_axes,
    figure_axes,
    jump_ticks,
    single_run,
    styled,
)

__all__ = ["plot_error_comparison", "plot_error_norms"]

Array = NDArray[np.float64]


def _positive(a: Array) -> Array:
    a = np.asarray(a, dtype=float).ravel()
    return a[np.isfinite(a) & (a > 0)]


def _log_limits(ax: Axes, data: Sequence[Array], *, headroom: float = 10.0) -> None:
    """Clip the log y axis to the data: the curves stay readable, bounds may leave the top."""
    vals = np.concatenate([_positive(d) for d in data]) if data else np.zeros(0)
    if vals.size == 0:
        return
    lo = float(np.percentile(vals, 0.2)) / 2
    hi = float(vals.max()) * headroom
    ax.set_ylim(max(lo, hi * 1e-14), hi)


def _bound_curves(ax: Axes, t: Array, e0: float, certificate: Certificate,
                  d_inf: float, w_inf: float, traj: Arc | None = None) -> list[Line2D]:
    """Dashed certified decay and, with disturbances, the dash-dotted ISS bound.

    Where the certificate does not cover the case simulated by ``traj``
    (:meth:`multihop.Certificate.coverage_gaps`: jitter, delay, loss, dropout), no
    bound is drawn; the legend says "not certified for this case" instead.
    """
    from ..scope import NOT_CERTIFIED

    why = certificate.coverage_gaps(traj.scenario.simulation) if traj is not None else ()
    reason = f"{NOT_CERTIFIED} ({', '.join(why)})" if why else None
    if reason is not None:
        return ax.plot([], [], linestyle="none", label=f"certified bound: {reason}")
    tt = np.linspace(float(t[0]), float(t[-1]), 400)
    decay = certificate.bound(tt, e0)
    lines = ax.plot(tt, decay, color="black", linestyle="--", linewidth=1.0,
                    label=(rf"certified $\kappa e^{{-{certificate.rate:.4g}t}}|e(0)|$,"
                           f" stacked $|e(0)|$ = {e0:.3g}"))
    if d_inf > 0 or w_inf > 0:
        iss = certificate.bound(tt, e0, d_inf, w_inf)
        lines += ax.plot(tt, iss, color="black", linestyle="-.", linewidth=1.0,
                         label=(r"ISS bound $+\,\gamma_C\|d\|_\infty+\gamma_D\|w\|_\infty$,"
                                f" $\\|d\\|_\\infty$ = {d_inf:.3g},"
                                f" $\\|w\\|_\\infty$ = {w_inf:.3g}"))
    return lines


def _error_lines(ax: Axes, tr: Arc, agents: Sequence[int], alpha: float,
                 labelled: bool, stacked: bool) -> list[Array]:
    data = []
    norms = tr.error_norm  # (..., K, p)
    runs = norms.reshape(-1, *norms.shape[-2:])
    lw = mpl.rcParams["lines.linewidth"] * (1.0 if runs.shape[0] == 1 else 0.7)
    if runs.shape[0] > 1:  # a batch: one envelope (min..max over the runs) and median per agent
        for i in agents:
            lo, hi = runs[:, :, i].min(axis=0), runs[:, :, i].max(axis=0)
            ax.fill_between(tr.t, lo, hi, color=agent_colour(i), alpha=0.25 * alpha,
                            linewidth=0)
            ax.plot(tr.t, np.median(runs[:, :, i], axis=0), color=agent_colour(i),
                    alpha=alpha, label=f"agent {tr.names[i]}" if labelled else "_nolegend_")
            data += [lo, hi]
        if labelled:
            ax.plot([], [], color="0.3", label=f"median (line) and min-max (band) of"
                    f" {runs.shape[0]} runs")
        runs = runs[:0]
    for r, nr in enumerate(runs):
        for i in agents:
            ax.plot(tr.t, nr[:, i], color=agent_colour(i), alpha=alpha, linewidth=lw,
                    label=f"agent {tr.names[i]}" if labelled and r == 0 else "_nolegend_")
            data.append(nr[:, i])
    if stacked:
        st = tr.stacked_error_norm
        for r, s in enumerate(st.reshape(-1, st.shape[-1])):
            ax.plot(tr.t, s, color="0.2", alpha=alpha, linewidth=lw,
                    label=r"stacked $|e|$" if labelled and r == 0 else "_nolegend_")
            data.append(s)
    return data




def _sup(value: float | Array) -> float:
    return float(np.max(np.asarray(value)))


def _e0(traj: Arc) -> float:
    return _sup(traj.stacked_error_norm[..., 0])


def plot_error_norms(traj: Trajectory, ax: Axes | None = None,
                     certificate: Certificate | None = None, *,
                     agents: Sequence[str] | None = None, stacked: bool = False,
                     d_inf: float | None = None, w_inf: float | None = None,
                     jumps: bool = True, title: str | None = None) -> Figure:
    """Estimation error norms ``|x - xhat_i|`` of every agent, log scale (paper Figs. 3-5).

    Parameters
    ----------
    traj : Trajectory
        A single run, or a batch (each run drawn thinner).
    ax : Axes, optional
        Axes to draw on; default a new figure.
    certificate : Certificate, optional
        Adds the certified decay ``kappa e^{-rate t} |e(0)|`` (dashed; stacked
        ``|e(0)|`` of the trajectory) and, when ``d_inf`` or ``w_inf`` is
        positive, the ISS bound (dash-dotted).
    agents : sequence of str, optional
        Agents to draw (default all).
    stacked : bool
        Also draw the stacked norm ``|col_i e_i|`` (the norm of Theorem 1).
    d_inf, w_inf : float, optional
        ``|d|inf`` and ``|w|inf`` of the ISS bound (stacked vectors). Default:
        the realised sup norms of the trajectory (``traj.d_sup``, ``w_sup``).
    jumps : bool
        Mark the jump times along the bottom edge.
    title : str, optional
        Title of the axes; none by default.

    Returns
    -------
    Figure

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> fig = plot_error_norms(simulate(sc, duration=1.0, x0=[1.0, 0.0]))
    >>> fig.axes[0].get_yscale(), fig.axes[0].get_legend() is not None
    ('log', True)
    >>> plt.close(fig)
    """
    tr = single_run(traj, 0) if not isinstance(traj, Trajectory) else traj
    idx = agent_indices(tr, agents)
    with styled():
        fig, a = figure_axes(ax, SIZE_ONE)
        data = _error_lines(a, tr, idx, 1.0, True, stacked)
        if certificate is not None:
            d = _sup(tr.d_sup) if d_inf is None else float(d_inf)
            w = _sup(tr.w_sup) if w_inf is None else float(w_inf)
            _bound_curves(a, tr.t, _e0(tr), certificate, d, w, tr)
        if jumps:
            jump_ticks(a, tr.jump_times)
        _decorate_errors(a, tr, data, title, certificate is not None)
        _legends(a, [])
    return fig


def _legends(a: Axes, style: Sequence[Line2D]) -> None:
    """Agents (colours) inside, top right; line styles and bounds below the axes."""
    lines = a.get_lines()
    below_labels = ("certified", "ISS", "median")
    agents = [h for h in lines if not str(h.get_label()).startswith(("_", *below_labels))]
    bounds = [h for h in lines if str(h.get_label()).startswith(below_labels)]
    first = a.legend(handles=agents, loc="upper right", ncols=2 if len(agents) > 3 else 1)
    below = [*style, *bounds]
    if below:
        a.add_artist(first)
        a.legend(handles=below, loc="upper left", bbox_to_anchor=(0.0, -0.15), ncols=1,
                 frameon=False, borderaxespad=0.0)


def _decorate_errors(a: Axes, tr: Arc, data: Sequence[Array], title: str | None,
                     bounds: bool) -> None:
    error_norm_axes(a, tr.t)
    _log_limits(a, data, headroom=10.0 if bounds else 2.0)
    if title:
        a.set_title(title, loc="left")


def plot_error_comparison(nominal: Trajectory, other: Trajectory, ax: Axes | None = None,
                          certificate: Certificate | None = None, *, label: str = "non-ideal",
                          d_inf: float | None = None, w_inf: float | None = None,
                          title: str | None = None) -> Figure:
    """Error norms of a nominal run (opaque) against a non-ideal one (transparent).

    The layout of the paper's Figs. 3-5: one colour per agent, the nominal
    case opaque and the compared case (jitter, delay, noise) transparent.

    Parameters
    ----------
    nominal, other : Trajectory
        Single runs of the same scenario.
    ax : Axes, optional
        Axes to draw on; default a new figure.
    certificate : Certificate, optional
        Adds the certified decay from the nominal ``|e(0)|`` and, when
        ``d_inf`` or ``w_inf`` is positive, the ISS bound.
    label : str
        Legend text of the compared case, e.g. ``"jitter ε = 0.01 s"``.
    d_inf, w_inf : float, optional
        ``|d|inf``, ``|w|inf`` of the ISS bound; default the realised sup
        norms of ``other``.
    title : str, optional
        Title of the axes; none by default.

    Returns
    -------
    Figure

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> a, b = (simulate(sc, duration=1.0, x0=[1.0, 0.0], delay=d) for d in (0.0, 0.01))
    >>> fig = plot_error_comparison(a, b, label="delay 0.01 s")
    >>> len(fig.axes[0].get_lines())
    4
    >>> plt.close(fig)
    """
    nom, oth = single_run(nominal, 0), single_run(other, 0)
    if nom.names != oth.names:
        raise InvalidInputError(
            f"the trajectories have different agents ({list(nom.names)} and"
            f" {list(oth.names)}); compare runs of the same scenario", "other")
    idx = list(range(nom.scenario.p))
    with styled():
        fig, a = figure_axes(ax, SIZE_COMPARE)
        data = _error_lines(a, oth, idx, COMPARE_ALPHA, False, False)
        data += _error_lines(a, nom, idx, 1.0, True, False)
        if certificate is not None:
            d = _sup(oth.d_sup) if d_inf is None else float(d_inf)
            w = _sup(oth.w_sup) if w_inf is None else float(w_inf)
            _bound_curves(a, nom.t, _e0(nom), certificate, d, w, oth)
        jump_ticks(a, nom.jump_times)
        ticks = "jumps: ticks along the bottom"
        if not np.array_equal(nom.jump_times, oth.jump_times):
            jump_ticks(a, oth.jump_times, alpha=0.2, top=True)
            ticks = f"jumps: nominal along the bottom, {label} along the top"
        _decorate_errors(a, nom, data, title, certificate is not None)
        _legends(a, [Line2D([], [], color="0.3", label="nominal (opaque)"),
                     Line2D([], [], color="0.3", alpha=COMPARE_ALPHA,
                            label=f"{label} (transparent)"),
                     Line2D([], [], color="0.35", linestyle="none", marker="|", markersize=6,
                            label=ticks)])
    return fig
