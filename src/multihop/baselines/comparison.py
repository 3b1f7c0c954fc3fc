"""``multihop.compare``: the hybrid observer against a zoo of baselines, on equal terms.

Protocol
--------
Every method runs on the same :class:`~multihop.baselines.Problem`: the same
plant, sensors, network and period; the same initial state and estimates;
run ``r`` uses seed ``seed + r`` and sees exactly the disturbance values of
run ``r`` of :func:`~multihop.simulation.simulate` (the simulator's own
streams). The ``hybrid`` numbers come from ``simulate`` itself. When the
scenario has no disturbance at all, the paper's noisy case is used (the
bounds of ``multihop reproduce paper``, Gaussian) and a note says so.

Metrics (``window`` = the last ``window`` fraction of the run, default half)
--------------------------------------------------------------------------
* ``rmse``: per agent ``sqrt(mean_{t in window} |x - xhat_i|²)``, averaged
  over agents and runs; ``rmse_normalised``: divided by ``kalman``'s;
  ``rmse_noise``: the same for ``e - e_nominal``, the part of the error due
  to the disturbances (for a linear method, the error is the noise-free
  error plus that part, so this is the RMSE without the initial transient);
* ``rmse_transient`` / ``rmse_steady``: the same RMS before / after the
  *certified settling time* ``t_s = ln(kappa / 0.01) / rate`` of the hybrid
  designs compared (their certified bound has fallen to 1 % of the initial
  error; the latest of them, at most 80 % into the run), attribute ``settling_time``;
* ``rate``: the asymptotic rate of the method's own noise-free error
  dynamics (its monodromy radius or abscissa), and ``reaches_rate`` (bool):
  at least the requested rate;
* ``decay_rate``: least-squares rate of the stacked error ``|col_i e_i|`` of the
  noise-free run (:func:`multihop.experiments.fit_decay`, late half above
  ``1e-10`` of the peak);
* ``ultimate_bound``: ``max`` over runs, agents and window of ``|e_i|``;
* ``time_to_1_percent``: first time from which the noise-free stacked error
  stays below ``tolerance`` (1 %) of its initial value (``None``: never);
* ``disagreement``: mean over runs and window of ``max_{i,j} |xhat_i - xhat_j|``;
* ``messages_per_second``, ``floats_per_message``, ``bits_per_second``
  (float64 payload plus a 28-byte UDP/IP header per message), ``None`` for
  continuous communication (``kalman``) or a method that could not be built;
* ``stable`` (bool): the method's own noise-free error dynamics converge,
  including the forcing of a sample-and-hold by a moving plant
  (:func:`multihop.baselines.kim_shim.forcing_gain`); ``reason``.

Every variable carries ``units`` and ``long_name``; each method's diagnostics
are typed attributes ``diagnostics.<method>.<key>``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError, MultihopError
from ..experiments.cases import paper_cases
from ..experiments.computation import fit_decay
from ..gains import ObserverDesign
from ..io import atomic_write
from ..io.scenario import dumps_scenario
from ..model import Scenario
from ..simulation.settings import Overrides, resolve_settings
from . import DEFAULT_METHODS, METHODS, NEEDS_DESIGN, MethodRun, build_problem, runner
from ._common import Problem, Traffic, with_period

__all__ = ["COMPARE_FORMAT", "DEFAULT_METHODS", "METHODS", "compare", "compare_periods",
           "load_comparison", "parse_methods", "save_comparison", "summary", "with_period"]

Array = NDArray[np.float64]

#: ``format`` attribute of comparison files
COMPARE_FORMAT = "multihop-compare/1"

#: per-method scalars of the dataset, in the order of the JSON
METRICS = ("rmse", "rmse_transient", "rmse_steady", "rmse_normalised", "rmse_noise",
           "rate", "decay_rate", "ultimate_bound", "time_to_1_percent", "disagreement",
           "messages_per_second", "floats_per_message", "bits_per_second")

#: ``(units, long_name)`` of every variable and coordinate of the dataset
VARIABLES: dict[str, tuple[str, str]] = {
    "error": ("state units", "estimation error |x - xhat_i| of each agent"),
    "error_nominal": ("state units", "estimation error |x - xhat_i| without any disturbance"),
    "rmse": ("state units", "RMS error over the final window, mean over agents and runs"),
    "rmse_transient": ("state units", "RMS error before the certified settling time"),
    "rmse_steady": ("state units", "RMS error after the certified settling time"),
    "rmse_normalised": ("1", "rmse divided by the centralised Kalman filter's"),
    "rmse_noise": ("state units", "RMS of the error due to the disturbances (final window)"),
    "rate": ("1/s", "asymptotic rate of the method's own noise-free error dynamics"),
    "decay_rate": ("1/s", "least-squares decay rate of the noise-free stacked error"),
    "ultimate_bound": ("state units", "largest |x - xhat_i| over runs, agents, final window"),
    "time_to_1_percent": ("s", "time after which the noise-free error stays below 1 %"),
    "disagreement": ("state units", "mean of max_ij |xhat_i - xhat_j| over the final window"),
    "messages_per_second": ("1/s", "messages sent per second, all edges"),
    "floats_per_message": ("1", "float64 values per message (mean over edges)"),
    "bits_per_second": ("bit/s", "payload and UDP/IP headers per second, all edges"),
    "stable": ("1", "the method's own noise-free error dynamics converge"),
    "reaches_rate": ("1", "the method's own rate is at least the requested rate"),
    "reason": ("1", "why not stable, or what the tuning could not reach"),
    "imperfections": ("1", "how the method ran under the declared jitter, delay and loss"),
    "estimator": ("1", "estimation method"),
    "run": ("1", "seed of the Monte Carlo run"),
    "time": ("s", "time"),
    "agent": ("1", "agent name"),
    "period": ("s", "exchange period T"),
}


def parse_methods(methods: str | Sequence[str]) -> tuple[str, ...]:
    """Validate method names (``"hybrid,kalman"`` or a sequence).

    Parameters
    ----------
    methods : str or sequence of str
        Comma-separated names or a sequence of names.

    Returns
    -------
    tuple of str

    Examples
    --------
    >>> parse_methods("hybrid, kcf")
    ('hybrid', 'kcf')
    >>> parse_methods("kalmann")
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: unknown method 'kalmann'; known: hybrid, ...
    """
    items = [m.strip() for m in methods.split(",")] if isinstance(methods, str) \
        else [str(m).strip() for m in methods]
    items = [m for m in items if m]
    if not items:
        raise InvalidInputError.at_field(f"is empty; choose from {', '.join(METHODS)}",
                                "methods")
    for m in items:
        if m not in METHODS:
            raise InvalidInputError(
                f"unknown method {m!r}; known: {', '.join(METHODS)}", "methods")
    return tuple(dict.fromkeys(items))


def _default_noise(scenario: Scenario, overrides: Overrides) -> tuple[Overrides, tuple[str, ...]]:
    """``overrides`` with the paper's noise when there is no disturbance at all, and the note."""
    keys = ("process", "measurement", "communication")
    if any(getattr(overrides, k) is not None for k in keys):
        return overrides, ()
    dist = resolve_settings(scenario, overrides).spec.disturbances
    if any(getattr(dist, k) > 0 for k in keys):
        return overrides, ()
    noisy = paper_cases(scenario)[-1].overrides
    return dataclasses.replace(overrides, **noisy), (
        "the scenario has no disturbance: the paper's noisy case is used (process ="
        f" measurement = {noisy['process']:.4g}, communication ="
        f" {noisy['communication']:.4g}, gaussian)",)


def _as_overrides(overrides: Overrides | None) -> Overrides:
    if overrides is None:
        return Overrides()
    if not isinstance(overrides, Overrides):
        raise InvalidInputError.at_field(
            f"must be a multihop.simulation.Overrides (e.g. Overrides(duration=2.0));"
            f" got {type(overrides).__name__}", "overrides")
    return overrides


def compare(scenario: Scenario, methods: str | Sequence[str] = DEFAULT_METHODS, *,
            runs: int = 20, window: float = 0.5, tolerance: float = 0.01,
            design: ObserverDesign | None = None, overrides: Overrides | None = None,
            link_noise: Mapping[tuple[str, str], float] | None = None,
            noise_budget: float = 30.0,
            progress: Callable[[float, str], None] | None = None) -> Any:
    """Run every method on the same problem and return the table as an :class:`xarray.Dataset`.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request.
    methods : str or sequence of str
        Names from :data:`METHODS` (``"hybrid,kalman,..."`` also works).
    runs : int
        Monte Carlo runs (seeds ``seed .. seed + runs - 1``).
    window : float
        Fraction of the run, at its end, over which ``rmse``, ``ultimate_bound``
        and ``disagreement`` are taken (in ``(0, 1]``).
    tolerance : float
        Threshold of ``time_to_1_percent``, relative to the initial error.
    design : ObserverDesign, optional
        The hybrid design (default ``multihop.design(scenario)``).
    overrides : Overrides, optional
        Simulation settings that replace the scenario's: the keyword arguments
        ``duration`` ... ``communication`` of :func:`~multihop.simulation.simulate`,
        gathered in one typed :class:`~multihop.simulation.Overrides`
        (random disturbances only). With ``loss`` every method over the network
        loses the very messages the simulator loses (its ``"loss"`` stream);
        ``kalman`` and ``kalman-sampled`` do not use the network and lose
        nothing. With ``jitter`` or ``delay`` every method fires at the
        simulator's instants of the same run and applies each message ``delay``
        after it was sampled (:mod:`multihop.baselines.events`); ``kalman``
        has no network and is not affected; the variable ``imperfections``
        says, per method, how it ran.
    link_noise : mapping, optional
        ``(sender, receiver) -> factor`` on that edge's communication noise
        (every method sees the same scaled messages).
    noise_budget : float
        Seconds allowed to the descent of the ``hybrid-noise`` design (it
        keeps the best point found; ``diagnostics.hybrid-noise.design_out_of_budget``).
    progress : callable, optional
        ``progress(fraction, method)`` before each method runs (``fraction``
        the share of methods done, non-decreasing) and ``progress(1.0, "done")``.

    Returns
    -------
    xarray.Dataset
        Dimension ``estimator`` (the methods; not ``method``, which
        :meth:`xarray.Dataset.sel` reserves). ``error``
        ``(estimator, run, time, agent)``: ``|x - xhat_i|``; ``error_nominal``
        ``(estimator, time, agent)``: the noise-free run; one variable per
        metric over ``estimator`` (NaN for "none"); ``stable`` and
        ``reaches_rate`` (bool), ``reason`` and ``imperfections`` per method; attributes
        ``diagnostics.<method>.<key>``, ``settling_time``,
        ``scenario_toml``, ``seed``, ``runs``, ``window``, ``notes``.

    Raises
    ------
    InvalidInputError
        Unknown method, bad ``runs`` / ``window``, ``overrides`` not an
        :class:`~multihop.simulation.Overrides`, or a setting the comparison
        does not support (dropout, user signals).

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.simulation import Overrides
    >>> ds = compare(example_scenario("paper"), "hybrid,kalman,kcf", runs=2,
    ...              overrides=Overrides(duration=2.0))
    >>> ds["rmse"].sel(estimator="kalman").item() < ds["rmse"].sel(estimator="hybrid").item()
    True
    >>> summary(ds)["methods"]["hybrid"]["messages_per_second"]    # |E| / T
    40.0
    """
    names = parse_methods(methods)
    if not (isinstance(window, int | float) and 0 < window <= 1):
        raise InvalidInputError.at_field(f"must lie in (0, 1]; got {window!r}", "window")
    if not (isinstance(tolerance, int | float) and 0 < tolerance < 1):
        raise InvalidInputError.at_field(f"must lie in (0, 1); got {tolerance!r}",
                                "tolerance")
    over, notes = _default_noise(scenario, _as_overrides(overrides))
    pb = build_problem(scenario, runs, over, link_noise, noise_budget)
    q = float(pb.settings.spec.timing.loss)
    if q > 0:
        notes = (*notes, f"message loss {q:g}: every method over the network loses the same"
                 " messages (the simulator's draws); kalman and kalman-sampled do not use the"
                 " network")
    notes = (*notes, *imperfection_notes(pb))
    hyb_error: str | None = None
    if design is None and any(m in NEEDS_DESIGN for m in names):
        from ..gains import design as make_design

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                design = make_design(pb.scenario)
        except MultihopError as err:
            hyb_error = f"no hybrid design: {err}"
    results = []
    for k, name in enumerate(names):
        if progress is not None:
            progress(k / len(names), name)
        if name in NEEDS_DESIGN and design is None:
            results.append(MethodRun(name, None, None, Traffic(None, None, None), False,
                                     hyb_error))
            continue
        results.append(runner(name)(pb, design))
    if progress is not None:
        progress(1.0, "done")
    return _dataset(pb, results, window, tolerance, list(notes))


def imperfection_notes(pb: Problem) -> tuple[str, ...]:
    """The note on jitter and delay (empty for the synchronous schedule)."""
    tm = pb.settings.spec.timing
    if pb.schedule is None:
        return ()
    return (f"jitter {tm.jitter:g} s, delay {tm.delay:g} s: every method fires at the"
            " simulator's instants (run r: the jitter draws of seed + r) and applies the"
            " messages sampled at s at s + delay; rate, stable and reaches_rate are those of"
            " the nominal (synchronous, lossless) schedule"
            + ("; the noise-free run (rmse_noise, decay_rate, time_to_1_percent) is on run 0's"
               " schedule" if tm.jitter > 0 else ""),)


#: what a method does under declared jitter, delay and loss (``imperfections``)
IMPERFECTIONS = {
    "kalman": "no network (continuous sensors at a fusion centre): jitter, delay and loss do"
              " not apply",
    "kalman-sampled": "each sensor samples at its own (jittered) instants, the centre applies"
                      " it after the delay; no loss (the ideal-network fusion centre)",
}


def imperfections(pb: Problem, name: str) -> str:
    """One line: how ``name`` ran under the declared jitter, delay and loss (``""``: none)."""
    tm = pb.settings.spec.timing
    if not (tm.jitter > 0 or tm.delay > 0 or tm.loss > 0):
        return ""
    return IMPERFECTIONS.get(
        name, f"the simulator's schedule: jitter {tm.jitter:g} s, delay {tm.delay:g} s, loss"
              f" {tm.loss:g} (the same instants and lost messages as every method)")


def _stacked(err: Array) -> Array:
    return np.linalg.norm(err, axis=(-2, -1))


def _time_to(t: Array, e: Array, tol: float) -> float | None:
    if not np.all(np.isfinite(e)):
        return None
    if e[0] == 0:
        return 0.0
    above = np.flatnonzero(e > tol * e[0])
    if above.size == 0:
        return float(t[0])
    k = int(above[-1])
    return None if k == e.size - 1 else float(t[k + 1])


def _disagreement(err: Array) -> Array:
    """``max_{i,j} |xhat_i - xhat_j| = max_{i,j} |e_i - e_j|``, shape ``(runs, K)``."""
    q = err.shape[2]
    out = np.zeros(err.shape[:2])
    for i in range(q):
        out = np.maximum(out, np.linalg.norm(err[:, :, i:i + 1] - err, axis=-1).max(axis=-1))
    return out


def _rms_over(norms: Array, sel: NDArray[np.bool_]) -> float | None:
    """Mean over runs and agents of the RMS of ``norms`` (runs, K, q) over the records ``sel``."""
    if not sel.any():
        return None
    return float(np.mean(np.sqrt(np.mean(norms[:, sel] ** 2, axis=1))))


def _metrics(pb: Problem, mr: MethodRun, window: float, tol: float,
             settle: float) -> dict[str, float | None]:
    tr = mr.traffic
    out: dict[str, float | None] = {
        "messages_per_second": tr.messages_per_second, "rate": mr.rate,
        "floats_per_message": tr.floats_per_message, "bits_per_second": tr.bits_per_second}
    if mr.error is None or mr.nominal_error is None:
        return {k: out.get(k) for k in METRICS}
    t = pb.times
    w = t >= t[-1] - window * (t[-1] - t[0]) - 1e-12 * max(1.0, t[-1])
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.linalg.norm(mr.error, axis=-1)                  # (runs, K, q)
        out["rmse"] = _rms_over(norms, w)
        out["rmse_transient"] = _rms_over(norms, t < settle)
        out["rmse_steady"] = _rms_over(norms, t >= settle)
        part = np.linalg.norm(mr.error[:, w] - mr.nominal_error[:, w], axis=-1)
        out["rmse_noise"] = float(np.mean(np.sqrt(np.mean(part ** 2, axis=1))))
        out["ultimate_bound"] = float(np.max(norms[:, w]))
        out["disagreement"] = float(np.mean(_disagreement(mr.error[:, w])))
        nom = _stacked(mr.nominal_error[0])
        if np.all(np.isfinite(nom)) and nom.max() > 0:
            fit = fit_decay(t, nom, floor=1e-10 * float(nom.max()))
            out["decay_rate"] = fit.rate
        else:
            out["decay_rate"] = None
        out["time_to_1_percent"] = _time_to(t, nom, tol)
    return {k: out.get(k) for k in METRICS}


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


#: the steady-state records start at least this fraction of the run before its end
MIN_STEADY = 0.2


def settling_time(pb: Problem, results: list[MethodRun], window: float,
                  notes: list[str]) -> float:
    """Start of the steady state: the latest certified settling time of the hybrid designs.

    ``ln(kappa / 0.01) / rate`` (the certified bound has fallen to 1 % of the
    initial error), over the methods that report one; the final ``window`` of
    the run when none does; at most ``1 - MIN_STEADY`` of the run (a note says so).
    """
    t0, t1 = float(pb.times[0]), float(pb.times[-1])
    found = [float(r.diagnostics["settling_time"]) for r in results
             if isinstance(r.diagnostics.get("settling_time"), int | float)]
    if not found:
        notes.append("no certified settling time (no hybrid design certified): the steady"
                     " state is the final window")
        return t1 - window * (t1 - t0)
    settle = max(found)
    cap = t1 - MIN_STEADY * (t1 - t0)
    if settle > cap:
        notes.append(f"the certified settling time {settle:.3g} s leaves less than"
                     f" {MIN_STEADY:.0%} of the run: the steady state starts at {cap:.3g} s"
                     " (run longer for a certified steady state)")
        return cap
    return settle


def _dataset(pb: Problem, results: list[MethodRun], window: float, tol: float,
             notes: list[str]) -> Any:
    import xarray as xr

    sc = pb.scenario
    names = [r.name for r in results]
    settle = settling_time(pb, results, window, notes)
    requested = float(sc.design.rate)
    R, K, p = pb.runs, pb.record.size, sc.p
    err = np.full((len(results), R, K, p), np.nan)
    nom = np.full((len(results), K, p), np.nan)
    table = {k: np.full(len(results), np.nan) for k in METRICS}
    for m, r in enumerate(results):
        if r.error is not None and r.nominal_error is not None:
            with np.errstate(over="ignore", invalid="ignore"):
                err[m] = np.linalg.norm(r.error, axis=-1)             # q = 1 broadcasts
                nom[m] = np.linalg.norm(r.nominal_error[0], axis=-1)
        for k, v in _metrics(pb, r, window, tol, settle).items():
            table[k][m] = _nan(v)
    ref = names.index("kalman") if "kalman" in names else None
    if ref is not None and table["rmse"][ref] > 0:
        table["rmse_normalised"] = table["rmse"] / table["rmse"][ref]
    data: dict[str, Any] = {
        "error": (("estimator", "run", "time", "agent"), err),
        "error_nominal": (("estimator", "time", "agent"), nom),
        "stable": (("estimator",), np.array([bool(r.stable) for r in results], dtype=bool)),
        "reaches_rate": (("estimator",), np.array(
            [r.rate is not None and r.rate >= requested * (1 - 1e-9) for r in results],
            dtype=bool)),
        "reason": (("estimator",), np.array([r.reason or "" for r in results], dtype=object)),
        "imperfections": (("estimator",), np.array([imperfections(pb, r.name) for r in results],
                                                   dtype=object)),
    }
    for k, column in table.items():
        data[k] = (("estimator",), column)
    coords = {"estimator": np.array(names, dtype=str),
              "run": pb.settings.spec.seed + np.arange(R), "time": pb.times,
              "agent": np.array(sc.names, dtype=str)}
    attrs = {"format": COMPARE_FORMAT, "scenario": sc.name, "scenario_toml": dumps_scenario(sc),
             "seed": pb.settings.spec.seed, "runs": R, "window": float(window),
             "tolerance": float(tol), "period": pb.period, "hold_step": pb.hold_step,
             "header_bytes": 28, "settling_time": float(settle), "requested_rate": requested,
             "notes": "\n".join(notes)}
    attrs.update(_diagnostic_attrs(results))
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    return _label(ds)


def _label(ds: Any) -> Any:
    """Units and a long name on every variable and coordinate."""
    for name in [*ds.data_vars, *ds.coords]:
        units, long_name = VARIABLES.get(str(name), ("1", str(name)))
        ds[name].attrs.update(units=units, long_name=long_name)
    return ds


#: prefix of the per-method diagnostic attributes, ``diagnostics.<method>.<key>``
DIAG_PREFIX = "diagnostics."


def _diagnostic_attrs(results: list[MethodRun]) -> dict[str, Any]:
    """Each method's diagnostics as typed attributes (numbers, number lists, strings)."""
    out: dict[str, Any] = {}
    for r in results:
        for key, v in _jsonable(r.diagnostics).items():
            name = f"{DIAG_PREFIX}{r.name}.{key}"
            if v is None:
                continue
            if isinstance(v, bool):
                out[name] = np.int8(v)
            elif isinstance(v, list) and all(isinstance(x, int | float) and x is not None
                                             for x in v):
                out[name] = np.asarray(v, dtype=float)
            elif isinstance(v, int | float | str):
                out[name] = v
            else:
                out[name] = json.dumps(v)
    return out


def _diagnostics_of(ds: Any, name: str) -> dict[str, Any]:
    prefix = f"{DIAG_PREFIX}{name}."
    out: dict[str, Any] = {}
    for k, v in ds.attrs.items():
        if not str(k).startswith(prefix):
            continue
        if isinstance(v, np.ndarray):
            out[k[len(prefix):]] = [_jsonable(x) for x in v.tolist()]
        else:
            out[k[len(prefix):]] = _jsonable(v.item() if isinstance(v, np.generic) else v)
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_jsonable(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):  # JSON: "inf" / "-inf" for infinite, null for NaN
        return float(v) if math.isfinite(v) else None if math.isnan(v) else \
            ("inf" if v > 0 else "-inf")
    return v


def summary(ds: Any) -> dict[str, Any]:
    """The JSON table: ``{"methods": {name: {metric: value, ...}}}`` (``None`` for NaN, ``"inf"``).

    Every value is a plain number, a bool, a string or ``None``, so
    ``json.dumps(summary(ds), allow_nan=False)`` always works.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`compare`.

    Returns
    -------
    dict
    """
    out: dict[str, Any] = {}
    for m, name in enumerate(ds["estimator"].values.tolist()):
        row: dict[str, Any] = {k: _jsonable(float(ds[k].values[m])) for k in METRICS}
        row["stable"] = bool(ds["stable"].values[m])
        if "reaches_rate" in ds:
            row["reaches_rate"] = bool(ds["reaches_rate"].values[m])
        reason = str(ds["reason"].values[m])
        if not row["stable"] or reason:
            row["reason"] = reason or None
        if "imperfections" in ds and str(ds["imperfections"].values[m]):
            row["imperfections"] = str(ds["imperfections"].values[m])
        row["diagnostics"] = _diagnostics_of(ds, str(name))
        out[str(name)] = row
    return {"methods": out, "settling_time": _jsonable(ds.attrs.get("settling_time"))}


def save_comparison(ds: Any, path: str | Path, *, force: bool = True) -> Path:
    """Write a comparison as NetCDF (h5netcdf), atomically.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`compare` or :func:`compare_periods`.
    path : path-like
        Destination ``.nc`` file (its folder must exist).
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
    """
    return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"), force=force)


def load_comparison(path: str | Path) -> Any:
    """Read a file written by :func:`save_comparison`.

    Parameters
    ----------
    path : path-like
        A file written by :func:`save_comparison`.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    ds = xr.load_dataset(path, engine="h5netcdf")
    if ds.attrs.get("format") != COMPARE_FORMAT:
        raise InvalidInputError(f"{str(path)!r} is not a multihop comparison (format"
                                f" {ds.attrs.get('format')!r})", "path")
    return ds


def compare_periods(scenario: Scenario, periods: Sequence[float],
                    methods: str | Sequence[str] = DEFAULT_METHODS, *, runs: int = 4,
                    min_periods: int = 30, window: float = 0.5,
                    overrides: Overrides | None = None,
                    progress: Callable[[float, str], None] | None = None) -> Any:
    """The comparison at several exchange periods: ``(period, estimator)`` tables.

    At each period ``T`` the scenario is :func:`with_period` ``T``, the hold
    step is the one closest to the scenario's that divides ``T`` (so the
    disturbance statistics hardly change), and the duration is at least
    ``min_periods`` periods.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request.
    periods : sequence of float
        Exchange periods ``T`` in seconds.
    methods : str or sequence of str
        As for :func:`compare`.
    runs : int
        Monte Carlo runs per period.
    min_periods : int
        Shortest duration, in periods.
    window : float
        Fraction of the run at its end over which steady-state metrics are taken
        (as for :func:`compare`).
    overrides : Overrides, optional
        Simulation settings, as for :func:`compare` (``hold_step`` and
        ``duration`` are adapted to each period, ``timer0`` is dropped).
    progress : callable, optional
        ``progress(fraction, what)`` as the periods and their methods run
        (non-decreasing), ending with ``progress(1.0, "done")``.

    Returns
    -------
    xarray.Dataset
        Every metric, ``stable`` and ``reason`` over ``(period, estimator)``.
    """
    import xarray as xr

    names = parse_methods(methods)
    given = _as_overrides(overrides)
    base = resolve_settings(scenario, given).spec
    h0, dur = float(base.hold_step), float(base.duration)  # type: ignore[arg-type]  # resolved: never None
    rows = []
    for done, T in enumerate(periods):
        T = float(T)
        if not (math.isfinite(T) and T > 0):
            raise InvalidInputError(f"periods must be > 0; got {T!r}", "periods")
        sc = with_period(scenario, T)
        h = T / max(1, round(T / h0))
        over = dataclasses.replace(given, hold_step=h, duration=max(dur, min_periods * T),
                                   timer0=None)
        step = None if progress is None else (
            lambda f, what, i=done, T=T: progress((i + f) / len(periods), f"T = {T:g}: {what}"))
        rows.append(compare(sc, names, runs=runs, window=window, overrides=over,
                            progress=step))
    if progress is not None:
        progress(1.0, "done")
    data: dict[str, Any] = {}
    for k in (*METRICS, "stable", "reaches_rate", "reason", "imperfections"):
        data[k] = (("period", "estimator"), np.stack([r[k].values for r in rows]))
    return _label(xr.Dataset(data, coords={"period": np.asarray(periods, dtype=float),
                                           "estimator": np.array(names, dtype=str)},
                             attrs={"format": COMPARE_FORMAT + "-periods",
                                    "scenario": scenario.name, "runs": runs,
                                    "window": window}))
