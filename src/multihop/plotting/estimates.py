"""Estimates against the true state, one panel per coordinate, hops marked (Fig. 2)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..simulation import Trajectory
from .style import (
    SIZE_GRID,
    SIZE_ONE,
    STYLE,
    Arc,
    agent_colour,
    agent_index,
    jump_ticks,
    single_run,
    styled,
)

__all__ = ["how_learnt", "plot_estimates"]

Array = NDArray[np.float64]


def _hop_of_state(traj: Arc, agent: int, state: int) -> int | None:
    """Hop ``r`` whose ``W_{i,r}`` contains the coordinate axis ``e_state`` (None if mixed).

    ``r = l_i + 1`` is the agent's unobservable block (see :func:`how_learnt`).
    """
    if traj.design is None:
        return None
    W = traj.design.decomposition.agents[agent].W
    e = np.zeros(traj.scenario.n)
    e[state] = 1.0
    for r, w in enumerate(W):
        if w.shape[1] and float(np.linalg.norm(w.T @ e)) > 1 - 1e-9:
            return r
    return None


def how_learnt(traj: Arc, agent: int, state: int) -> str:
    """How agent ``agent`` learns state ``state``, for a panel title ("" when mixed).

    ``", own sensor (hop 0)"``, ``", through jumps (hop r)"``, or, for the
    last block ``W_{i, l_i + 1}``, ``", unobservable: not reconstructed"``
    (the agent does not learn it at this rate; its error there decays only
    as the plant's own modes do).
    """
    hop = _hop_of_state(traj, agent, state)
    if hop is None or traj.design is None:
        return ""
    if hop == len(traj.design.decomposition.agents[agent].W) - 1:
        return ", unobservable: not reconstructed"
    return ", own sensor (hop 0)" if hop == 0 else f", through jumps (hop {hop})"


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
    come through the exchanges (convergence by jumps); the last block
    ``W_{i, l_i + 1}`` is unobservable and the title says "not reconstructed".

    Raises
    ------
    InvalidInputError
        Unknown agent, a state index out of range, or a wrong number of Axes.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> fig = plot_estimates(simulate(sc, duration=1.0, x0=[1.0, 0.0]), "b")
    >>> len(fig.axes)
    2
    >>> plt.close(fig)
    """
    tr = single_run(traj, run)
    i = agent_index(tr, agent)
    n = tr.scenario.n
    named = tr.scenario.plant.states is not None     # [plant] states: their names, units
    labels = tr.scenario.plant.labels if named else tuple(f"$x_{{{k + 1}}}$" for k in range(n))
    idx = list(range(n)) if states is None else [int(k) for k in states]
    bad = [k for k in idx if not 0 <= k < n]
    if bad or not idx:
        raise InvalidInputError.at_field(
            f"must be indices in 0..{n - 1} (0-based); got {list(states or [])}",
            "states")
    with styled():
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
                raise InvalidInputError.at_field(
                    f"has {len(axes)} Axes for {len(idx)} states; pass one Axes per"
                    " state, a single Axes, or none", "ax")
            fig = axes[0].get_figure()
        one = len(set(map(id, axes))) == 1
        colour = agent_colour(i)
        for c, (k, a) in enumerate(zip(idx, axes, strict=True)):
            plant_colour = f"C{c % 10}" if one else "black"
            est_colour = plant_colour if one else colour
            a.plot(tr.t, tr.x[:, k], color=plant_colour, linewidth=0.9, label=labels[k])
            a.plot(tr.t, tr.xhat[:, i, k], color=est_colour, linestyle="--",
                   label=f"{tr.scenario.plant.state_names[k]}, estimate of {agent}" if named
                   else rf"$\hat x_{{{agent},{k + 1}}}$")
            if not one:
                how = how_learnt(tr, i, k)
                a.set_title(f"{labels[k] if named else 'state ' + labels[k]}{how}", loc="left")
                if not own:
                    a.legend(loc="upper right", ncols=2)
            jump_ticks(a, tr.jump_times)
        if one:
            axes[0].legend(loc="upper right", ncols=2)
            axes[0].set_title(title or f"estimates of agent {agent} (dashed) and plant states"
                              " (solid)", loc="left")
        elif own:
            fig.legend(handles=[
                Line2D([], [], color="black", linewidth=0.9,
                       label="plant state" if named else "plant state $x_k$"),
                Line2D([], [], color=colour, linestyle="--",
                       label=f"estimate of agent {agent}" if named
                       else rf"estimate $\hat x_{{{agent},k}}$ of agent {agent}"),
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
