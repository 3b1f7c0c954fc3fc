"""Figures from result objects: estimates, error norms with their certificate, the network.

Every function takes result objects (:class:`~multihop.simulation.Trajectory`,
:class:`~multihop.certificate.Certificate`, :class:`~multihop.model.Scenario`
or :class:`~multihop.decomposition.Decomposition`) and an optional ``ax=``,
draws, and returns the :class:`~matplotlib.figure.Figure`; nothing is shown
or saved (use :func:`save_figure`, which writes atomically). This is the only
module of :mod:`multihop` that imports matplotlib.

Conventions shared by all figures
---------------------------------
* agent ``i`` (scenario order) always has colour ``C{i}`` of matplotlib's
  default cycle (:func:`agent_colour`);
* time in seconds on the x axis; error norms on a log y axis;
* jumps (exchanges, ``t = kT`` without jitter) are faint ticks along the
  bottom edge of the axes (hybrid-time markers); at a recorded jump the arc
  has two points at the same ``t`` (before and after), so the jump itself is
  drawn as a vertical segment;
* the certified decay ``kappa e^{-rate t} |e(0)|`` is dashed black, the ISS
  bound ``... + gamma_C |d|inf + gamma_D |w|inf`` dash-dotted; both use the
  *stacked* ``|e(0)| = |col_i e_i(0)|`` (the norm of Theorem 1), which also
  bounds every single agent's error;
* :data:`STYLE` sizes the text for a figure about 5 inches wide that is still
  readable printed at one column (3.5 inches).

References
----------
Bertollo, Millán, Orihuela, Seuret, Zaccarian, "Distributed hybrid observer
with prescribed convergence rate for a linear plant using multi-hop
decomposition", Sec. V, Figs. 2-5.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from .certificate import Certificate
from .decomposition import Decomposition, decompose
from .exceptions import InvalidInputError, NotDetectableError
from .io import atomic_write
from .model import Scenario
from .simulation import Trajectory, TrajectoryRun

__all__ = [
    "STYLE",
    "agent_colour",
    "figure_format",
    "plot_error_comparison",
    "plot_error_norms",
    "plot_estimates",
    "plot_network",
    "save_figure",
]

Array = NDArray[np.float64]

#: rc parameters applied while a figure is drawn (matplotlib.rc_context)
STYLE: dict[str, Any] = {
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "lines.linewidth": 1.2,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "grid.linewidth": 0.5,
    "legend.framealpha": 0.85,
    "legend.handlelength": 2.2,
    "figure.constrained_layout.use": True,
    "savefig.dpi": 200,
}

#: default figure sizes in inches (error norms, comparison, 2 x 2 panels, network)
SIZE_ONE = (5.0, 3.7)
SIZE_COMPARE = (5.0, 4.5)
SIZE_GRID = (5.6, 4.0)
SIZE_GRAPH = (4.0, 3.6)

#: fills of the agents in plot_network, one per distinct l_i
_LEVEL_COLOURS = ("#c6dbef", "#fdd0a2", "#c7e9c0", "#dadaeb", "#fcbba1", "#d9d9d9")

#: opacity of the compared (non-ideal) case in :func:`plot_error_comparison`
COMPARE_ALPHA = 0.35


@contextmanager
def _styled() -> Iterator[None]:
    with mpl.rc_context(STYLE):
        yield


def agent_colour(index: int) -> str:
    """Colour of agent ``index`` (scenario order), the same in every figure.

    Examples
    --------
    >>> agent_colour(0), agent_colour(10)
    ('C0', 'C0')
    """
    return f"C{index % 10}"


def _figure(ax: Axes | None, size: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.get_figure(), ax  # type: ignore[return-value]
    import matplotlib.pyplot as plt

    fig, new = plt.subplots(figsize=size)
    return fig, new


def _single(traj: Trajectory, run: int) -> TrajectoryRun:
    if not isinstance(traj, Trajectory):
        raise InvalidInputError(
            f"expected a Trajectory (from multihop.simulate or load_trajectory); got"
            f" {type(traj).__name__}", "trajectory")
    try:
        return traj.run(run)
    except IndexError as err:
        raise InvalidInputError(f"`run` = {run}: {err}", "run") from err


def _agent_index(traj: Trajectory | TrajectoryRun, agent: str) -> int:
    names = traj.names
    if agent not in names:
        raise InvalidInputError(
            f"unknown agent {agent!r}; known agents: {', '.join(map(repr, names))}", "agent")
    return names.index(agent)


def _jump_ticks(ax: Axes, times: Array, *, colour: str = "0.35", alpha: float = 0.6,
                top: bool = False) -> None:
    """Hybrid-time markers: a short tick at each jump along the bottom (or top) edge."""
    if times.size == 0:
        return
    lo, hi = (0.975, 1.0) if top else (0.0, 0.025)
    ax.vlines(times, lo, hi, transform=ax.get_xaxis_transform(), colors=colour,
              alpha=alpha, linewidth=0.5, zorder=1)


def _hop_of_state(traj: Trajectory | TrajectoryRun, agent: int, state: int) -> int | None:
    """Hop ``r`` whose ``W_{i,r}`` contains the coordinate axis ``e_state`` (None if mixed)."""
    if traj.design is None:
        return None
    W = traj.design.decomposition.agents[agent].W
    e = np.zeros(traj.scenario.n)
    e[state] = 1.0
    for r, w in enumerate(W):
        if w.shape[1] and float(np.linalg.norm(w.T @ e)) > 1 - 1e-9:
            return r
    return None


def plot_estimates(traj: Trajectory, agent: str, ax: Axes | Sequence[Axes] | None = None, *,
                   states: Sequence[int] | None = None, run: int = 0,
                   title: str | None = None) -> Figure:
    """Estimates of one agent against the plant states (paper Fig. 2).

    Parameters
    ----------
    traj : Trajectory
        Recorded with jumps (``record="all"``, the default) to see the jumps.
    agent : str
        Agent name.
    ax : Axes or sequence of Axes, optional
        One Axes: every state on it. A sequence: one state per Axes. Default:
        a new figure with a grid of panels, one per state.
    states : sequence of int, optional
        Indices (0-based) of the states to draw; default all.
    run : int
        Run of a batch (ignored for a single run).
    title : str, optional
        Figure title (a new figure) or title of the first Axes.

    Returns
    -------
    Figure

    Notes
    -----
    Plant state ``x_k`` is a thin black line, the estimate ``xhat_{i,k}`` a
    dashed line in the agent's colour. A panel title says through which hop
    the agent learns ``x_k`` when the coordinate axis lies in one ``W_{i,r}``:
    hop 0 is its own sensor (smooth convergence of the flow), hops ``r >= 1``
    come through the exchanges (convergence by jumps).

    Raises
    ------
    InvalidInputError
        Unknown agent, a state index out of range, or a wrong number of Axes.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> from multihop.simulation import simulate
    >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
    ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
    ...               Network((("a", "b"),), 0.1), DesignSpec(1.0))
    >>> fig = plot_estimates(simulate(sc, duration=1.0, x0=[1.0, 0.0]), "b")
    >>> len(fig.axes)
    2
    >>> plt.close(fig)
    """
    tr = _single(traj, run)
    i = _agent_index(tr, agent)
    n = tr.scenario.n
    idx = list(range(n)) if states is None else [int(k) for k in states]
    bad = [k for k in idx if not 0 <= k < n]
    if bad or not idx:
        raise InvalidInputError(
            f"`states` must be indices in 0..{n - 1} (0-based); got {list(states or [])}",
            "states")
    with _styled():
        own = ax is None
        if ax is None:
            import matplotlib.pyplot as plt

            cols = 1 if len(idx) == 1 else 2
            rows = math.ceil(len(idx) / cols)
            fig, grid = plt.subplots(rows, cols, sharex=True, squeeze=False,
                                     figsize=SIZE_GRID if len(idx) > 1 else SIZE_ONE)
            axes = list(grid.ravel())
            for extra in axes[len(idx):]:
                extra.set_visible(False)
            axes = axes[:len(idx)]
        elif isinstance(ax, Axes):
            fig, axes = ax.get_figure(), [ax] * len(idx)  # type: ignore[assignment]
        else:
            axes = list(ax)
            if len(axes) != len(idx):
                raise InvalidInputError(
                    f"`ax` has {len(axes)} Axes for {len(idx)} states; pass one Axes per"
                    " state, a single Axes, or none", "ax")
            fig = axes[0].get_figure()
        one = len(set(map(id, axes))) == 1
        colour = agent_colour(i)
        for c, (k, a) in enumerate(zip(idx, axes, strict=True)):
            plant_colour = f"C{c % 10}" if one else "black"
            est_colour = plant_colour if one else colour
            a.plot(tr.t, tr.x[:, k], color=plant_colour, linewidth=0.9,
                   label=f"$x_{{{k + 1}}}$")
            a.plot(tr.t, tr.xhat[:, i, k], color=est_colour, linestyle="--",
                   label=rf"$\hat x_{{{agent},{k + 1}}}$")
            if not one:
                hop = _hop_of_state(tr, i, k)
                how = ("" if hop is None else ", own sensor (hop 0)" if hop == 0
                       else f", through jumps (hop {hop})")
                a.set_title(f"state $x_{{{k + 1}}}${how}", loc="left")
                if not own:
                    a.legend(loc="upper right", ncols=2)
            _jump_ticks(a, tr.jump_times)
        if one:
            axes[0].legend(loc="upper right", ncols=2)
            axes[0].set_title(title or f"estimates of agent {agent} (dashed) and plant states"
                              " (solid)", loc="left")
        elif own:
            fig.legend(handles=[
                Line2D([], [], color="black", linewidth=0.9, label="plant state $x_k$"),
                Line2D([], [], color=colour, linestyle="--",
                       label=rf"estimate $\hat x_{{{agent},k}}$ of agent {agent}"),
                Line2D([], [], color="0.35", linestyle="none", marker="|", markersize=6,
                       label="jumps (exchanges)")],
                loc="outside lower center", ncols=3)
            if title:
                fig.suptitle(title, x=0.02, ha="left", fontsize=STYLE["axes.titlesize"])
        elif title:
            axes[0].set_title(title, loc="left")
        for a in axes:
            if one or a.get_subplotspec() is None or a.get_subplotspec().is_last_row():
                a.set_xlabel("time t [s]")
            a.set_xlim(float(tr.t[0]), float(tr.t[-1]))
        axes[0].set_ylabel("state")
        if not one and len(axes) > 2:
            axes[2].set_ylabel("state")
    return fig  # type: ignore[return-value]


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
                  d_inf: float, w_inf: float,
                  traj: Trajectory | TrajectoryRun | None = None) -> list[Line2D]:
    """Dashed certified decay and, with disturbances, the dash-dotted ISS bound.

    Where the certificate does not cover the case simulated by ``traj``
    (:func:`multihop.scope.uncertified`: jitter, delay, loss, dropout), no
    bound is drawn; the legend says "not certified for this case" instead.
    """
    from .scope import uncertified

    reason = uncertified(traj.scenario.simulation) if traj is not None else None
    if traj is not None and certificate.covers:  # a robust certificate: its declared set
        from .robust.applies import not_covered

        why = not_covered(certificate, traj)
        reason = None if why is None else f"not certified for this case ({why})"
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


def _error_lines(ax: Axes, tr: Trajectory | TrajectoryRun, agents: Sequence[int], alpha: float,
                 labelled: bool, stacked: bool) -> list[Array]:
    data = []
    norms = tr.error_norm  # (runs, K, p), or (K, p) for one run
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


def _agent_indices(traj: Trajectory | TrajectoryRun,
                   agents: Sequence[str] | None) -> list[int]:
    return list(range(traj.scenario.p)) if agents is None else [
        _agent_index(traj, a) for a in agents]


def _sup(value: float | Array) -> float:
    return float(np.max(np.asarray(value)))


def _e0(traj: Trajectory | TrajectoryRun) -> float:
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

    Returns
    -------
    Figure

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> from multihop.simulation import simulate
    >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
    ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
    ...               Network((("a", "b"),), 0.1), DesignSpec(1.0))
    >>> fig = plot_error_norms(simulate(sc, duration=1.0, x0=[1.0, 0.0]))
    >>> fig.axes[0].get_yscale(), fig.axes[0].get_legend() is not None
    ('log', True)
    >>> plt.close(fig)
    """
    tr = _single(traj, 0) if not isinstance(traj, Trajectory) else traj
    idx = _agent_indices(tr, agents)
    with _styled():
        fig, a = _figure(ax, SIZE_ONE)
        data = _error_lines(a, tr, idx, 1.0, True, stacked)
        if certificate is not None:
            d = _sup(tr.d_sup) if d_inf is None else float(d_inf)
            w = _sup(tr.w_sup) if w_inf is None else float(w_inf)
            _bound_curves(a, tr.t, _e0(tr), certificate, d, w, tr)
        if jumps:
            _jump_ticks(a, tr.jump_times)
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


def _decorate_errors(a: Axes, tr: Trajectory | TrajectoryRun, data: Sequence[Array],
                     title: str | None, bounds: bool) -> None:
    a.set_yscale("log")
    a.set_xlabel("time t [s]")
    a.set_ylabel(r"error norm $|x - \hat x_i|$ [state units]")
    a.set_xlim(float(tr.t[0]), float(tr.t[-1]))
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
    certificate : Certificate, optional
        Adds the certified decay from the nominal ``|e(0)|`` and, when
        ``d_inf`` or ``w_inf`` is positive, the ISS bound.
    label : str
        Legend text of the compared case, e.g. ``"jitter ε = 0.01 s"``.
    d_inf, w_inf : float, optional
        ``|d|inf``, ``|w|inf`` of the ISS bound; default the realised sup
        norms of ``other``.
    title : str, optional

    Returns
    -------
    Figure

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> from multihop.simulation import simulate
    >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
    ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
    ...               Network((("a", "b"),), 0.1), DesignSpec(1.0))
    >>> a, b = (simulate(sc, duration=1.0, x0=[1.0, 0.0], delay=d) for d in (0.0, 0.01))
    >>> fig = plot_error_comparison(a, b, label="delay 0.01 s")
    >>> len(fig.axes[0].get_lines())
    4
    >>> plt.close(fig)
    """
    nom, oth = _single(nominal, 0), _single(other, 0)
    if nom.names != oth.names:
        raise InvalidInputError(
            f"the trajectories have different agents ({list(nom.names)} and"
            f" {list(oth.names)}); compare runs of the same scenario", "other")
    idx = list(range(nom.scenario.p))
    with _styled():
        fig, a = _figure(ax, SIZE_COMPARE)
        data = _error_lines(a, oth, idx, COMPARE_ALPHA, False, False)
        data += _error_lines(a, nom, idx, 1.0, True, False)
        if certificate is not None:
            d = _sup(oth.d_sup) if d_inf is None else float(d_inf)
            w = _sup(oth.w_sup) if w_inf is None else float(w_inf)
            _bound_curves(a, nom.t, _e0(nom), certificate, d, w, oth)
        _jump_ticks(a, nom.jump_times)
        ticks = "jumps: ticks along the bottom"
        if not np.array_equal(nom.jump_times, oth.jump_times):
            _jump_ticks(a, oth.jump_times, alpha=0.2, top=True)
            ticks = f"jumps: nominal along the bottom, {label} along the top"
        _decorate_errors(a, nom, data, title, certificate is not None)
        _legends(a, [Line2D([], [], color="0.3", label="nominal (opaque)"),
                     Line2D([], [], color="0.3", alpha=COMPARE_ALPHA,
                            label=f"{label} (transparent)"),
                     Line2D([], [], color="0.35", linestyle="none", marker="|", markersize=6,
                            label=ticks)])
    return fig


def _decomposition(obj: Scenario | Decomposition) -> tuple[Scenario, Decomposition | None,
                                                           dict[str, Any]]:
    if isinstance(obj, Decomposition):
        return obj.scenario, obj, {}
    if isinstance(obj, Scenario):
        try:
            return obj, decompose(obj), {}
        except NotDetectableError as err:
            warnings.warn(f"drawing the network without l_i: {err}", stacklevel=3)
            return obj, None, dict(err.failing) if isinstance(err.failing, dict) else {}
    raise InvalidInputError(
        f"plot_network needs a Scenario or a Decomposition; got {type(obj).__name__}",
        "scenario")


def _path_order(sc: Scenario) -> list[str] | None:
    """The agents in order along the graph if it is a path (a chain, edges either way)."""
    import networkx as nx

    U = nx.Graph(sc.network.to_digraph(sc.names))
    if sc.p < 2 or not nx.is_connected(U) or U.number_of_edges() != sc.p - 1 \
            or max(d for _, d in U.degree()) > 2:
        return None
    start = next(v for v, d in U.degree() if d == 1)
    return list(nx.dfs_preorder_nodes(U, start))


def _layout(sc: Scenario) -> dict[str, Any]:
    import networkx as nx

    G = sc.network.to_digraph(sc.names)
    chain = _path_order(sc)
    if chain is not None:  # a path is drawn as a path, left to right
        return {v: np.array([float(k), 0.0]) for k, v in enumerate(chain)}
    if sc.p <= 12:
        return nx.circular_layout(G)
    return nx.spring_layout(G, seed=0)


def plot_network(scenario: Scenario | Decomposition, ax: Axes | None = None) -> Figure:
    """The communication graph, with each agent's hop depth ``l_i`` and ``dim W_{i,r}``.

    Parameters
    ----------
    scenario : Scenario or Decomposition
        A scenario is decomposed at its design rate. If it is not
        collectively detectable, the graph is drawn without ``l_i``, the
        failing agents in red, with a warning.
    ax : Axes, optional

    Returns
    -------
    Figure

    Notes
    -----
    An arrow ``j -> i`` means ``j`` sends its estimate to ``i`` (``j in N_i``).
    Next to each node: ``l_i`` and the dimensions ``n_{i,0} n_{i,1} ...
    n_{i,l_i+1}`` of the multi-hop decomposition (the last one unobservable);
    node colours group agents by ``l_i``; a white dashed node has no sensor.

    Examples
    --------
    >>> import matplotlib.pyplot as plt, warnings
    >>> from multihop.scenario import example_scenario
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     fig = plot_network(example_scenario("paper"))
    >>> fig.axes[0].get_title(loc="left")
    "network of 'paper-example'"
    >>> plt.close(fig)
    """
    import networkx as nx

    sc, dec, failing = _decomposition(scenario)
    G = sc.network.to_digraph(sc.names)
    pos = _layout(sc)
    hops = dec.hops if dec is not None else None
    levels = sorted(set(hops)) if hops is not None else []

    def colour(i: int) -> str:
        if sc.names[i] in failing:
            return "#f4a6a6"
        if hops is None:
            return "#d9d9d9"
        return _LEVEL_COLOURS[levels.index(hops[i]) % len(_LEVEL_COLOURS)]

    chain = _path_order(sc)
    with _styled():
        fig, a = _figure(ax, SIZE_GRAPH if chain is None else (max(4.0, 1.1 * sc.p), 2.6))
        a.grid(False)
        size = 650
        nodes = list(sc.names)
        nx.draw_networkx_nodes(G, pos, ax=a, nodelist=nodes, node_size=size,
                               node_color=[colour(i) for i in range(sc.p)],
                               edgecolors="0.2", linewidths=0.9)
        hollow = [v for i, v in enumerate(nodes) if sc.agents[i].m == 0]
        if hollow:  # no sensor: dashed outline
            nx.draw_networkx_nodes(G, pos, ax=a, nodelist=hollow, node_size=size,
                                   node_color="white", edgecolors="0.2", linewidths=0.9,
                                   node_shape="o").set_linestyle("--")
        nx.draw_networkx_labels(G, pos, ax=a, font_size=9)
        nx.draw_networkx_edges(G, pos, ax=a, arrows=True, arrowstyle="-|>", arrowsize=12,
                               node_size=size, connectionstyle="arc3,rad=0.12",
                               edge_color="0.35", width=1.0)
        centre = np.array([pos[v] for v in nodes]).mean(axis=0)
        for i, name in enumerate(nodes):
            if dec is not None:
                ag = dec.agents[i]
                text = f"$\\ell$ = {ag.hops}\n" + "·".join(map(str, ag.dims))
            else:
                text = "not detectable" if name in failing else "?"
            if sc.agents[i].m == 0:
                text += "\n(no sensor)"
            out = np.asarray(pos[name]) - centre
            norm = float(np.linalg.norm(out))
            dx, dy = out / norm if norm > 1e-9 else (0.0, -1.0)
            if chain is not None:  # along a path: above and below in turn, never overlapping
                dx, dy = 0.0, (1.0 if chain.index(name) % 2 == 0 else -1.0) * 1.1
            a.annotate(text, xy=pos[name], xytext=(30 * dx, 30 * dy),
                       textcoords="offset points", ha="center", va="center", fontsize=7.5,
                       color="0.15", linespacing=1.1)
        if hops is not None and len(levels) > 1:
            from matplotlib.patches import Patch

            a.legend(handles=[Patch(facecolor=_LEVEL_COLOURS[k % len(_LEVEL_COLOURS)],
                                    edgecolor="0.2", label=f"$\\ell_i$ = {lv}")
                              for k, lv in enumerate(levels)],
                     loc="upper right", fontsize=7)
        a.set_title(f"network of {sc.name!r}", loc="left")
        a.text(0.0, 0.0, f"T = {sc.network.period:g} s, rate α = {sc.design.rate:g}; next to"
               " each agent: $\\ell_i$ and dim $W_{i,r}$, r = 0..$\\ell_i$+1",
               transform=a.transAxes, fontsize=7, color="0.3", va="top")
        if chain is not None:  # one row: room above and below for the labels
            a.set_xlim(-0.6, sc.p - 0.4)
            a.set_ylim(-1.0, 1.0)
        else:
            a.set_aspect("equal")
            a.margins(0.3)
        a.set_axis_off()
    return fig


def figure_format(path: str | os.PathLike[str]) -> str:
    """The matplotlib format named by the suffix of ``path`` (``"png"``, ``"pdf"`` ...).

    Raises
    ------
    InvalidInputError
        A suffix matplotlib cannot write.

    Examples
    --------
    >>> figure_format("fig.PNG"), figure_format("out/fig.pdf")
    ('png', 'pdf')
    """
    from matplotlib.backend_bases import FigureCanvasBase

    fmt = Path(path).suffix.lower().lstrip(".")
    supported = FigureCanvasBase.get_supported_filetypes()
    if fmt not in supported:
        raise InvalidInputError(
            f"cannot write a figure as {str(path)!r}: use one of the suffixes"
            f" {', '.join('.' + s for s in sorted(supported))}", "output")
    return fmt


def save_figure(fig: Figure, path: str | os.PathLike[str], *, force: bool = True,
                dpi: float | None = None) -> Path:
    """Write ``fig`` to ``path`` atomically; the format comes from the suffix.

    Parameters
    ----------
    fig : Figure
    path : path-like
        ``.png``, ``.pdf``, ``.svg`` ... (any format matplotlib writes).
    force : bool
        Replace an existing file.
    dpi : float, optional
        Resolution of raster formats (default :data:`STYLE`'s 200).

    Raises
    ------
    InvalidInputError
        Unknown suffix, missing folder, or an existing file without ``force``.
    """
    path = Path(path)
    fmt = figure_format(path)
    resolution = STYLE["savefig.dpi"] if dpi is None else dpi

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format=fmt, dpi=resolution)

    return atomic_write(path, write, force=force)
