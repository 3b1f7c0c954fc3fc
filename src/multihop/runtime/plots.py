"""Figures of a live run: live against replayed error norms (compute and plot apart)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..simulation.trajectory import Trajectory

__all__ = ["plot_replay"]


def plot_replay(live: Trajectory, replayed: Trajectory, ax: Any = None) -> Any:
    """Overlay ``|x - xhat_i|`` of the live run (solid) and of its replay (dashed).

    Returns the figure. Gaps are the times an agent had no process.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 4))
    else:
        fig = ax.figure
    live_run, replayed_run = live.run(0), replayed.run(0)   # a live run is one run
    for i, name in enumerate(live.names):
        ax.semilogy(live.t, live_run.error_norm[:, i], lw=1.5, label=f"agent {name} live")
        ax.semilogy(replayed.t, replayed_run.error_norm[:, i], ":", lw=1.2, color="black",
                    label=f"agent {name} replay")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$|x - \hat x_i|$")
    ax.set_title("live run (solid) and its replay through the simulator (dashed)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_ylim(bottom=max(1e-6, float(np.nanmin(live.error_norm)) / 2) if np.isfinite(
        live.error_norm).any() else None)
    return fig
