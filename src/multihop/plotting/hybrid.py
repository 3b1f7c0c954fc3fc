"""The hybrid-time view of a trajectory, as HyEQ users draw hybrid arcs.

A hybrid arc lives on a hybrid time domain ``(t, j)``: it flows in ``t``
between jumps and jumps (``j -> j + 1``) at the exchanges. This view draws the
error norm of each agent with the flows solid and every jump dashed (a
vertical segment from the value just before to the value just after it), and
a second axis along the top counts the jumps ``j``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..exceptions import InvalidInputError
from ..simulation import Trajectory

if TYPE_CHECKING:  # pragma: no cover - typing only (matplotlib is imported lazily)
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_hybrid_time"]


def plot_hybrid_time(traj: Trajectory, ax: Axes | None = None, *,
                     agents: Sequence[str] | None = None, run: int = 0) -> Figure:
    """Error norms ``|x - xhat_i|`` on the hybrid time domain: flows solid, jumps dashed.

    Parameters
    ----------
    traj : Trajectory
        A single run, or a batch (``run`` picks one).
    ax : Axes, optional
    agents : sequence of str, optional
        Agents to draw (default all).
    run : int
        Run of a batch.

    Returns
    -------
    Figure
        One axes with time ``t`` below and the jump counter ``j`` along the top.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> fig = plot_hybrid_time(simulate(sc, duration=0.3, x0=[1.0, 0.0]))
    >>> fig.axes[1].get_xlabel()
    'jumps j'
    >>> plt.close(fig)
    """
    from .style import (
        SIZE_ONE,
        agent_colour,
        agent_indices,
        error_norm_axes,
        figure_axes,
        styled,
    )

    if not isinstance(traj, Trajectory):
        raise InvalidInputError(f"expected a Trajectory; got {type(traj).__name__}",
                                "trajectory")
    try:
        tr = traj.run(run)
    except IndexError as err:
        raise InvalidInputError.at_field(f"= {run}: {err}", "run") from err
    idx = agent_indices(tr, agents)
    norms = tr.error_norm
    k = tr.jump_index                       # records just before a jump; k + 1 just after
    cuts = np.r_[0, k + 1, tr.t.size]       # flows: records cuts[m] .. cuts[m + 1] - 1
    with styled():
        fig, a = figure_axes(ax, SIZE_ONE)
        for i in idx:
            colour = agent_colour(i)
            for m in range(cuts.size - 1):
                span = slice(cuts[m], cuts[m + 1])
                a.plot(tr.t[span], norms[span, i], color=colour,
                       label=f"agent {tr.names[i]}" if m == 0 else "_nolegend_")
            for kk in k:
                a.plot([tr.t[kk]] * 2, norms[kk:kk + 2, i], color=colour, linestyle="--",
                       linewidth=0.8, label="_nolegend_")
        a.plot([], [], color="0.3", linestyle="--", linewidth=0.8, label="jump (j -> j + 1)")
        error_norm_axes(a, tr.t)
        top = a.twiny()
        top.set_xlim(a.get_xlim())
        shown = k if k.size <= 12 else k[:: int(np.ceil(k.size / 12))]
        top.set_xticks(tr.t[shown], [str(int(tr.j[kk + 1])) for kk in shown], fontsize=7)
        top.set_xlabel("jumps j")
        a.legend(loc="upper right", fontsize=7, ncols=2 if len(idx) > 3 else 1)
    return fig
