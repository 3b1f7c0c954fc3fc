"""The look shared by every figure: rc parameters, sizes, agent colours, axes helpers.

See :mod:`multihop.plotting` for the conventions.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..simulation import Trajectory, TrajectoryRun

__all__ = [
    "COMPARE_ALPHA",
    "LEVEL_COLOURS",
    "SIZE_COMPARE",
    "SIZE_GRAPH",
    "SIZE_GRID",
    "SIZE_ONE",
    "STYLE",
    "agent_colour",
    "agent_index",
    "agent_indices",
    "figure_axes",
    "jump_ticks",
    "single_run",
    "styled",
]

Array = NDArray[np.float64]
#: a batch of runs or one run (the helpers below take either)
Arc = Trajectory | TrajectoryRun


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
LEVEL_COLOURS = ("#c6dbef", "#fdd0a2", "#c7e9c0", "#dadaeb", "#fcbba1", "#d9d9d9")

#: opacity of the compared (non-ideal) case in :func:`plot_error_comparison`
COMPARE_ALPHA = 0.35


@contextmanager
def styled() -> Iterator[None]:
    """Draw inside ``with styled():`` to get :data:`STYLE` (the rc parameters of every figure)."""
    with mpl.rc_context(STYLE):  # type: ignore[arg-type]  # stubs want literal rc keys
        yield


def agent_colour(index: int) -> str:
    """Colour of agent ``index`` (scenario order), the same in every figure.

    Parameters
    ----------
    index : int
        Position of the agent in the scenario (0-based).

    Returns
    -------
    str
        A colour of matplotlib's default cycle, ``"C0"`` to ``"C9"``.

    Examples
    --------
    >>> agent_colour(0), agent_colour(10)
    ('C0', 'C0')
    """
    return f"C{index % 10}"


def figure_axes(ax: Axes | None, size: tuple[float, float]) -> tuple[Figure, Axes]:
    """``ax`` and its figure, or a new figure of ``size`` inches with one axes."""
    if ax is not None:
        return ax.get_figure(), ax  # type: ignore[return-value]
    import matplotlib.pyplot as plt

    fig, new = plt.subplots(figsize=size)
    return fig, new


def single_run(traj: Trajectory, run: int) -> TrajectoryRun:
    """Run ``run`` of ``traj``; an :class:`InvalidInputError` naming ``run`` or ``trajectory``."""
    if not isinstance(traj, Trajectory):
        raise InvalidInputError(
            f"expected a Trajectory (from multihop.simulate or load_trajectory); got"
            f" {type(traj).__name__}", "trajectory")
    try:
        return traj.run(run)
    except IndexError as err:
        raise InvalidInputError.at_field(f"= {run}: {err}", "run") from err


def agent_index(traj: Arc, agent: str) -> int:
    """Position of agent ``agent`` in the scenario of ``traj``; the known names if unknown."""
    names = traj.names
    if agent not in names:
        raise InvalidInputError(
            f"unknown agent {agent!r}; known agents: {', '.join(map(repr, names))}", "agent")
    return names.index(agent)


def error_norm_axes(ax: Axes, t: Array) -> None:
    """The error-norm axes of every figure: log ``y``, time in seconds over ``t``'s span."""
    ax.set_yscale("log")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"error norm $|x - \hat x_i|$ [state units]")
    ax.set_xlim(float(t[0]), float(t[-1]))


def jump_ticks(ax: Axes, times: Array, *, colour: str = "0.35", alpha: float = 0.6,
                top: bool = False) -> None:
    """Hybrid-time markers: a short tick at each jump along the bottom (or top) edge."""
    if times.size == 0:
        return
    lo, hi = (0.975, 1.0) if top else (0.0, 0.025)
    ax.vlines(times, lo, hi, transform=ax.get_xaxis_transform(), colors=colour,
              alpha=alpha, linewidth=0.5, zorder=1)


def agent_indices(traj: Arc, agents: Sequence[str] | None) -> list[int]:
    """Positions of ``agents`` (every agent when ``None``), as :func:`agent_index`."""
    return list(range(traj.scenario.p)) if agents is None else [
        agent_index(traj, a) for a in agents]
