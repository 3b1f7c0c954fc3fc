"""Figures of a comparison (matplotlib is imported inside each function).

* :func:`plot_envelopes`: per method, the median and the 10-90 % band over
  the runs of the worst agent's error ``max_i |x - xhat_i|``, with the
  noise-free run;
* :func:`plot_error_vs_period`: RMSE and noise-free decay rate against the
  exchange period ``T`` for every method (data of
  :func:`multihop.baselines.comparison.compare_periods`); unstable or infeasible points
  are drawn as crosses at the top of the panel;
* :func:`plot_pareto`: RMSE against bits per second, with the Pareto front
  (continuous ``kalman`` drawn at the right edge).

Each returns the figure; :func:`save_figures` writes them as PNG.
"""

from __future__ import annotations

import math
import os
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_envelopes", "plot_error_vs_period", "plot_pareto", "save_figures"]


def _colours(names: list[str]) -> dict[str, Any]:
    import matplotlib.pyplot as plt

    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {n: cycle[k % len(cycle)] for k, n in enumerate(names)}


def plot_envelopes(ds: Any, *, band: tuple[float, float] = (10.0, 90.0)) -> Any:
    """One panel per method: error envelope over the runs (log scale).

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.baselines.comparison import compare
    >>> from multihop.simulation import Overrides
    >>> ds = compare(example_scenario("paper"), "hybrid,kalman", runs=2,
    ...              overrides=Overrides(duration=1.0))
    >>> len(plot_envelopes(ds).axes)
    2
    """
    import matplotlib.pyplot as plt

    names = [str(m) for m in ds["estimator"].values]
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), sharex=True,
                             sharey=True, squeeze=False)
    t = ds["time"].values
    colour = _colours(names)
    for k, name in enumerate(names):
        ax = axes[k // cols][k % cols]
        worst = ds["error"].values[k].max(axis=-1)                   # (runs, time)
        nominal = ds["error_nominal"].values[k].max(axis=-1)
        if np.all(np.isnan(worst)):
            ax.text(0.5, 0.5, "not run:\n" + str(ds["reason"].values[k])[:60], ha="center",
                    va="center", transform=ax.transAxes, fontsize=7, wrap=True)
        else:
            with np.errstate(all="ignore"):
                lo, mid, hi = np.nanpercentile(worst, [band[0], 50.0, band[1]], axis=0)
            c = colour[name]
            ax.fill_between(t, np.maximum(lo, 1e-16), np.maximum(hi, 1e-16), color=c,
                            alpha=0.25, lw=0, label=f"{band[0]:g}-{band[1]:g} %")
            ax.plot(t, np.maximum(mid, 1e-16), color=c, lw=1.2, label="median")
            ax.plot(t, np.maximum(nominal, 1e-16), color="k", lw=0.8, ls=":",
                    label="no noise")
            ax.set_yscale("log")
        title = name + ("" if ds["stable"].values[k] else " (unstable)")
        ax.set_title(title, fontsize=9)
        if k % cols == 0:
            ax.set_ylabel(r"$\max_i |x - \hat x_i|$")
        if k // cols == rows - 1:
            ax.set_xlabel("t [s]")
    for k in range(len(names), rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    axes[0][0].legend(fontsize=7, loc="lower left")
    runs = ds["error"].shape[1]
    fig.suptitle(f"{ds.attrs.get('scenario', '')}: error envelopes over {runs} runs"
                 f" (T = {ds.attrs.get('period', float('nan')):g} s)", fontsize=10)
    fig.tight_layout()
    return fig


def plot_error_vs_period(sweep: Any, *, marks: dict[str, float] | None = None) -> Any:
    """RMSE (top) and noise-free decay rate (bottom) against the exchange period.

    Unstable or infeasible points are marked with a cross on the upper edge of
    the RMSE panel (their value, if any, is not shown). ``marks`` draws
    labelled vertical lines, e.g. ``{"π": math.pi}`` for a pathological period.
    """
    import matplotlib.pyplot as plt

    names = [str(m) for m in sweep["estimator"].values]
    T = sweep["period"].values
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    colour = _colours(names)
    rm = sweep["rmse"].values
    finite = rm[np.isfinite(rm) & (sweep["stable"].values > 0)]
    top = float(finite.max()) * 3 if finite.size else 1.0
    for k, name in enumerate(names):
        ok = sweep["stable"].values[:, k] > 0
        y = np.where(ok, rm[:, k], np.nan)
        ax.plot(T, y, "o-", color=colour[name], ms=3.5, lw=1.0, label=name)
        if (~ok).any():
            ax.plot(T[~ok], np.full((~ok).sum(), top * (1.2 ** (k % 4))), "x",
                    color=colour[name], ms=7, mew=1.5)
        r = np.where(ok, sweep["decay_rate"].values[:, k], np.nan)
        bx.plot(T, r, "o-", color=colour[name], ms=3.5, lw=1.0)
    for label, x in (marks or {}).items():
        for a in (ax, bx):
            a.axvline(x, color="0.5", lw=0.7, ls=":")
        ax.annotate(f"T = {label}", (x, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -10), textcoords="offset points", fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylabel("RMSE (window)")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("error vs exchange period (x: unstable / infeasible)", fontsize=10)
    bx.set_ylabel("decay rate (no noise) [1/s]")
    bx.set_xlabel("exchange period T [s]")
    bx.axhline(0.0, color="0.6", lw=0.6)
    fig.tight_layout()
    return fig


def _front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points (smaller x and y are better), by increasing x."""
    order = np.argsort(x)
    out, best = [], math.inf
    for k in order:
        if y[k] < best:
            out.append(k)
            best = y[k]
    return np.array(out, dtype=np.int64)


def plot_pareto(ds: Any) -> Any:
    """RMSE against bits per second, stable methods only, with the Pareto front."""
    import matplotlib.pyplot as plt

    names = [str(m) for m in ds["estimator"].values]
    colour = _colours(names)
    bits = ds["bits_per_second"].values.astype(float)
    rm = ds["rmse"].values.astype(float)
    ok = (ds["stable"].values > 0) & np.isfinite(rm)
    finite_bits = bits[ok & np.isfinite(bits)]
    right = float(finite_bits.max()) * 4 if finite_bits.size else 1e6
    x = np.where(np.isfinite(bits), bits, right)
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for k, name in enumerate(names):
        if not ok[k]:
            continue
        label = name + (" (continuous)" if not np.isfinite(bits[k]) else "")
        ax.plot(x[k], rm[k], "o", color=colour[name], ms=7, label=label)
        ax.annotate(name, (x[k], rm[k]), textcoords="offset points", xytext=(5, 4),
                    fontsize=7)
    idx = np.flatnonzero(ok)
    if idx.size:
        f = idx[_front(x[idx], rm[idx])]
        ax.step(x[f], rm[f], where="post", color="0.4", lw=0.8, ls="--", label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("bits per second (float64 payload + 28-byte UDP/IP header)")
    ax.set_ylabel("RMSE (window)")
    ax.set_title(f"{ds.attrs.get('scenario', '')}: accuracy vs traffic", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def save_figures(ds: Any, folder: str | os.PathLike[str], *, sweep: Any | None = None,
                 dpi: int = 120) -> list[Path]:
    """Write ``compare_envelopes.png``, ``compare_pareto.png`` and, given a period sweep,
    ``compare_periods.png`` into ``folder`` (created if absent)."""
    import matplotlib.pyplot as plt

    from ..io import atomic_write

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    figs = [("compare_envelopes.png", plot_envelopes(ds)), ("compare_pareto.png",
                                                           plot_pareto(ds))]
    if sweep is not None:
        figs.append(("compare_periods.png", plot_error_vs_period(sweep)))
    out = []
    for name, fig in figs:
        out.append(atomic_write(folder / name, partial(fig.savefig, format="png", dpi=dpi)))
        plt.close(fig)
    return out
