"""Figures of a sweep dataset (matplotlib is imported inside each function).

* :func:`plot_envelopes`: for each parameter point, the median and the 5-95 %
  band over the runs of ``|e(t)|`` against the certified ISS bound;
* :func:`plot_steady_heatmap`: the median steady-state error over two swept
  parameters;
* :func:`plot_decay_rate`: the fitted decay rate against one parameter (e.g.
  the period ``T``), with the certified and the requested rate.

Each takes the dataset of :func:`multihop.sweep` (or :func:`load_sweep`) and
returns the figure or the axes; parameters not shown are fixed at their first
value (say which with ``select={"loss": 0.1}``).
"""

from __future__ import annotations

import itertools
import math
import os
import textwrap
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError
from ..io.sweep_store import parameter_dims

__all__ = ["plot_decay_rate", "plot_envelopes", "plot_steady_heatmap", "save_figures"]


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float | np.floating) else str(v)


def _fix(ds: Any, keep: Sequence[str], select: Mapping[str, Any] | None) -> tuple[Any, str]:
    """Select ``select``, then fix every other swept dimension at its first value."""
    dims = parameter_dims(ds)
    for d in keep:
        if d not in dims:
            raise InvalidInputError(f"`{d}` is not a swept parameter of this sweep; swept:"
                                    f" {', '.join(dims)}", "sweep")
    if select:
        unknown = [k for k in select if k not in dims]
        if unknown:
            raise InvalidInputError(f"cannot select {unknown[0]!r}: swept parameters are"
                                    f" {', '.join(dims)}", "select")
        ds = ds.sel(dict(select))
    fixed = []
    for d in dims:
        if d not in keep and d in ds.dims:
            fixed.append(f"{d} = {_fmt(ds[d].values[0])}")
            ds = ds.isel({d: 0})
        elif d not in keep:
            fixed.append(f"{d} = {_fmt(ds[d].values)}")
    return ds, ", ".join(fixed)


_TIMING = ("jitter", "delay", "loss")


def _uncertified(ds: Any, point: Any) -> str | None:
    """Why the certificate does not cover this parameter point (jitter, delay, loss,
    dropout: :mod:`multihop.scope`), or ``None`` where it does."""
    import tomllib

    try:
        base = tomllib.loads(str(ds.attrs.get("scenario_toml", ""))).get("simulation", {})
    except tomllib.TOMLDecodeError:  # pragma: no cover - written by multihop itself
        base = {}
    timing = {k: float(base.get("timing", {}).get(k, 0.0)) for k in _TIMING}
    for d in parameter_dims(ds):
        path = str(ds[d].attrs.get("parameter", d))
        key = path.rsplit(".", 1)[-1]
        if path.startswith("simulation.timing.") and key in timing and d in point.coords \
                and point[d].size == 1:
            timing[key] = float(point[d].values)
    from types import SimpleNamespace

    from ..scope import uncertified

    return uncertified(SimpleNamespace(timing=SimpleNamespace(**timing),
                                       dropout=tuple(base.get("dropout", ()))))


def _bound(point: Any) -> np.ndarray | None:
    k, r = float(point["kappa"]), float(point["certified_rate"])
    if not (math.isfinite(k) and math.isfinite(r)):
        return None
    t = point["time"].values
    e0, d, w = (point[v].values for v in ("initial_error", "d_sup", "w_sup"))
    per_run = (k * np.exp(-r * t)[None, :] * e0[:, None]
               + float(point["gamma_c"]) * d[:, None] + float(point["gamma_d"]) * w[:, None])
    return np.nanmax(per_run, axis=0) if np.isfinite(per_run).any() else None


def _envelope_panel(ax: Any, point: Any, title: str, band: tuple[float, float],
                    uncertified: str | None = None) -> None:
    t = point["time"].values
    e = point["error_norm"].values
    status = str(point["status"].values)
    if np.isfinite(e).any():
        lo, hi = (np.nanquantile(e, q, axis=0) for q in band)
        ax.fill_between(t, lo, hi, alpha=0.3, lw=0,
                        label=f"{band[0]:.0%}–{band[1]:.0%} of runs")
        ax.plot(t, np.nanmedian(e, axis=0), lw=1.2, label="median |e(t)|")
        b = _bound(point) if uncertified is None else None
        if b is not None:
            ax.plot(t, b, "k--", lw=1, label="certified bound")
        elif uncertified is not None:  # the certificate does not cover this case: say so
            ax.text(0.97, 0.95, textwrap.fill(uncertified, 28), ha="right", va="top",
                    fontsize=6.5, color="0.25", transform=ax.transAxes)
        ax.set_yscale("log")
    if status != "ok":
        reason = textwrap.shorten(str(point["reason"].values), 90)
        ax.text(0.5, 0.5, f"{status}\n" + textwrap.fill(reason, 30), ha="center",
                va="center", fontsize=7, transform=ax.transAxes, color="0.3")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=7)


def plot_envelopes(ds: Any, *, select: Mapping[str, Any] | None = None,
                   band: tuple[float, float] = (0.05, 0.95), fig: Any = None) -> Any:
    """Error envelopes against the certified bound, one panel per parameter point.

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep (:func:`multihop.sweep`).
    select : mapping, optional
        Values (or lists of values) of swept parameters to show; the first two
        swept parameters give the rows and columns of the panels, others are
        fixed at their first value.
    band : (float, float)
        Quantiles of the shaded band over the runs.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (cleared); default a new one sized to the panels.

    Returns
    -------
    matplotlib.figure.Figure

    Notes
    -----
    The bound is ``max_r (kappa e^{-rate t} |e_r(0)| + gamma_C |d_r|_inf +
    gamma_D |w_r|_inf)`` over the runs ``r`` (Theorem 1, realised
    disturbances): every run lies below it.
    """
    from matplotlib.figure import Figure

    dims = parameter_dims(ds)
    keep = list(dims[:2])
    sub, fixed = _fix(ds, keep, select)
    shown = [d for d in keep if d in sub.dims]
    if len(shown) == 2:
        nr, nc = sub.sizes[shown[0]], sub.sizes[shown[1]]
        cells = [{shown[0]: i, shown[1]: j} for i in range(nr) for j in range(nc)]
    else:
        n = sub.sizes[shown[0]] if shown else 1
        nc = min(n, 4)
        nr = math.ceil(n / nc)
        cells = [{shown[0]: i} for i in range(n)] if shown else [{}]
    if fig is None:
        fig = Figure(figsize=(2.6 * nc + 0.6, 1.9 * nr + 1.0), layout="constrained")
    else:
        fig.clear()
    axes = fig.subplots(nr, nc, sharex=True, sharey=True, squeeze=False)
    for k, cell in enumerate(cells):
        ax = axes.flat[k]
        point = sub.isel(cell)
        title = ", ".join(f"{d} = {_fmt(point[d].values)}" for d in cell)
        _envelope_panel(ax, point, title, band, _uncertified(ds, point))
    for ax in axes.flat[len(cells):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("|e(t)|", fontsize=8)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", fontsize=8, ncols=3)
    fig.suptitle(f"error envelopes over {ds.sizes['run']} runs"
                 + (f" ({fixed})" if fixed else ""), fontsize=10)
    return fig


def _positions(values: np.ndarray) -> tuple[np.ndarray, list[str]]:
    return np.arange(values.size), [_fmt(v) for v in values]


def plot_steady_heatmap(ds: Any, x: str | None = None, y: str | None = None, *,
                        stat: str = "steady_mean", select: Mapping[str, Any] | None = None,
                        ax: Any = None) -> Any:
    """Heat map of the median over runs of a per-run summary over two swept parameters.

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep result (:func:`multihop.sweep` or :func:`multihop.sweeps.load_sweep`).
    x, y : str, optional
        Swept parameters on the axes (default the first two).
    stat : str
        Per-run variable, default ``"steady_mean"`` (``"steady_max"``,
        ``"settling_time"``, ``"decay_rate"`` ...).
    select : mapping, optional
        Values of the other swept parameters (default their first value).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; default a new figure.

    Returns
    -------
    matplotlib.axes.Axes

    Raises
    ------
    InvalidInputError
        A sweep of fewer than two parameters, or an unknown name.
    """
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    dims = parameter_dims(ds)
    if len(dims) < 2:
        raise InvalidInputError(f"a heat map needs two swept parameters; this sweep varies only"
                                f" {', '.join(dims)}", "sweep")
    x = x or dims[0]
    y = y or next(d for d in dims if d != x)
    if stat not in ds or "run" not in ds[stat].dims:
        raise InvalidInputError(f"`{stat}` is not a per-run summary of the sweep", "stat")
    sub, fixed = _fix(ds, [x, y], select)
    z = sub[stat].median("run", skipna=True).transpose(y, x).values
    status = sub["status"].transpose(y, x).values
    if ax is None:  # room for the title and the colour bar's label even on a tiny grid
        ax = Figure(figsize=(max(4.2, 1.6 + 0.75 * sub.sizes[x]),
                             max(3.2, 1.6 + 0.5 * sub.sizes[y])),
                    layout="constrained").subplots()
    px, lx = _positions(sub[x].values)
    py, ly = _positions(sub[y].values)
    finite = z[np.isfinite(z)]
    norm = LogNorm(finite.min(), finite.max()) if finite.size and finite.min() > 0 \
        and finite.max() > finite.min() else None
    mesh = ax.pcolormesh(np.r_[px - 0.5, px[-1] + 0.5], np.r_[py - 0.5, py[-1] + 0.5],
                         np.ma.masked_invalid(z), norm=norm, cmap="viridis", shading="flat")
    if z.size <= 200:
        for (i, j), v in np.ndenumerate(z):
            label = f"{v:.2g}" if np.isfinite(v) else str(status[i, j])
            ax.text(j, i, label, ha="center", va="center", fontsize=7,
                    color="w" if np.isfinite(v) else "0.3")
    ax.set_xticks(px, lx, fontsize=7, rotation=45 if len(lx) > 6 else 0)
    ax.set_yticks(py, ly, fontsize=7)
    ax.set_xlabel(f"{x} ({ds[x].attrs.get('parameter', x)})", fontsize=8)
    ax.set_ylabel(f"{y} ({ds[y].attrs.get('parameter', y)})", fontsize=8)
    bar = ax.figure.colorbar(mesh, ax=ax)
    bar.set_label(f"median over runs of {stat}", fontsize=8)
    bar.ax.tick_params(which="both", labelsize=7)
    width = max(30, int(11 * ax.figure.get_figwidth()))  # characters that fit the figure
    title = f"{stat} ({ds[stat].attrs.get('long_name', stat)})" + (f"; {fixed}" if fixed else "")
    ax.set_title(textwrap.fill(title, width), fontsize=8)
    return ax


def plot_decay_rate(ds: Any, x: str | None = None, *, select: Mapping[str, Any] | None = None,
                    band: tuple[float, float] = (0.05, 0.95), ax: Any = None) -> Any:
    """Fitted decay rate against a swept parameter, with the certified and requested rates.

    One line (median over runs, with the ``band`` quantiles) per value of the
    other swept parameters (up to 8 combinations; select the rest).

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep result (:func:`multihop.sweep` or :func:`multihop.sweeps.load_sweep`).
    x : str, optional
        Swept parameter on the axis (default ``period`` if swept, else the first).
    select : mapping, optional
        Values of the other swept parameters.
    band : (float, float)
        Quantiles of the runs' fitted rates drawn as a band.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; default a new figure.

    Returns
    -------
    matplotlib.axes.Axes
    """
    from matplotlib.figure import Figure

    dims = parameter_dims(ds)
    x = x or ("period" if "period" in dims else dims[0])
    others = [d for d in dims if d != x]
    sub = ds.sel(dict(select)) if select else ds
    shown = [d for d in others if d in sub.dims]
    combos = list(itertools.product(*(range(sub.sizes[d]) for d in shown)))[:8]
    if ax is None:
        ax = Figure(figsize=(5.5, 3.6), layout="constrained").subplots()
    xv = sub[x].values
    numeric = np.issubdtype(xv.dtype, np.number)
    pos = xv if numeric else np.arange(xv.size)
    cert = None
    for combo in combos:
        part = sub.isel(dict(zip(shown, combo, strict=True)))
        rate = part["decay_rate"].transpose(x, "run").values
        label = ", ".join(f"{d} = {_fmt(part[d].values)}" for d in shown) or "fitted"
        ok = np.isfinite(rate).any(axis=1)
        med = np.full(xv.size, math.nan)
        lo, hi = med.copy(), med.copy()
        med[ok] = np.nanmedian(rate[ok], axis=1)
        lo[ok], hi[ok] = (np.nanquantile(rate[ok], q, axis=1) for q in band)
        (line,) = ax.plot(pos, med, "o-", ms=3, lw=1.2, label=f"fitted, {label}"
                          if shown else "fitted (median over runs)")
        ax.fill_between(pos, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        c = np.array(part["certified_rate"].values, dtype=float)
        why = [_uncertified(ds, part.isel({x: k})) for k in range(xv.size)]
        if any(why):  # the certificate does not cover these points: no certified rate there
            c[[w is not None for w in why]] = math.nan
            note = next(w for w in why if w is not None)
            ax.plot([], [], ls="none", label=f"certified rate: {note.split(' (')[0]}"
                    f" ({label if shown else x})")
        if np.isfinite(c).any() and (cert is None or not np.allclose(c, cert, equal_nan=True)):
            ax.plot(pos, c, "--", color="k" if cert is None else line.get_color(), lw=1,
                    label="certified rate" if cert is None else f"certified, {label}")
            cert = c if cert is None else cert
    req = sub["requested_rate"].values
    finite = req[np.isfinite(req)]
    if finite.size and np.allclose(finite, finite.flat[0]):
        ax.axhline(float(finite.flat[0]), color="C3", ls=":", lw=1.5,
                   label=f"requested rate α = {_fmt(float(finite.flat[0]))}")
    elif finite.size:
        r = sub["requested_rate"].transpose(x, ...).values.reshape(xv.size, -1)[:, 0]
        ax.plot(pos, r, ":", color="C3", lw=1.5, label="requested rate α")
    if not numeric:
        ax.set_xticks(pos, [_fmt(v) for v in xv])
    ax.set_xlabel(f"{x} ({ds[x].attrs.get('parameter', x)})")
    ax.set_ylabel("decay rate [1/s]")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"decay rate of the envelope of |e| ({band[0]:.0%}–{band[1]:.0%} band"
                 " over runs)", fontsize=9)
    return ax


def save_figures(ds: Any, folder: str | os.PathLike[str], *, x: str | None = None,
                 y: str | None = None, select: Mapping[str, Any] | None = None,
                 dpi: int = 120) -> list[Path]:
    """Write ``sweep_envelopes.png``, ``sweep_heatmap.png`` (two or more swept parameters)
    and ``sweep_decay.png`` into ``folder`` (created if absent).

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep result (:func:`multihop.sweep`, :func:`multihop.sweeps.load_sweep`).
    folder : path-like
        Output folder.
    x, y : str, optional
        Swept parameters on the x axis and on the heat map's y axis (the
        defaults of :func:`plot_steady_heatmap` and :func:`plot_decay_rate`).
    select : mapping, optional
        Values of the other swept parameters to hold fixed.
    dpi : int
        Resolution of the PNG files.

    Returns
    -------
    list of Path
        The files written.
    """
    from ..io import atomic_write

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dims = parameter_dims(ds)
    figs = [("sweep_envelopes.png", plot_envelopes(ds, select=select))]
    if len(dims) >= 2:
        figs.append(("sweep_heatmap.png", plot_steady_heatmap(ds, x, y, select=select).figure))
    figs.append(("sweep_decay.png", plot_decay_rate(ds, x, select=select).figure))
    out = []
    for name, fig in figs:
        out.append(atomic_write(folder / name, partial(
            fig.savefig, format="png", dpi=dpi, bbox_inches="tight", pad_inches=0.05)))
    return out
