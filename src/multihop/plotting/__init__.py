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

from .errors import plot_error_comparison, plot_error_norms
from .estimates import plot_estimates
from .files import figure_format, save_figure
from .graph import plot_network
from .style import (
    COMPARE_ALPHA,
    SIZE_COMPARE,
    SIZE_GRAPH,
    SIZE_GRID,
    SIZE_ONE,
    STYLE,
    agent_colour,
)

__all__ = [
    "COMPARE_ALPHA",
    "SIZE_COMPARE",
    "SIZE_GRAPH",
    "SIZE_GRID",
    "SIZE_ONE",
    "STYLE",
    "agent_colour",
    "figure_format",
    "plot_error_comparison",
    "plot_error_norms",
    "plot_estimates",
    "plot_network",
    "save_figure",
]
