"""Trajectory files: ``.npz`` and CF NetCDF ``.nc`` (format ``multihop-trajectory-1``).

``.npz`` holds the arrays ``t`` (K,), ``j`` (K,), ``x`` (runs, K, n), ``xhat``
(runs, K, p, n), ``agents`` (p,) names, ``jump_times``, ``seed``, ``d_sup``,
``w_sup``, ``messages_delivered`` (runs,), ``messages_sent``,
``discretisations``, ``record``, ``notes``, ``scenario_toml``
(:func:`multihop.io.scenario.dumps_scenario`) and ``design_json``
(:func:`multihop.io.design_to_dict`). ``.nc`` holds the same as an
:class:`xarray.Dataset` (:func:`trajectory_to_dataset`), following the CF
conventions (``units``, ``long_name``, ``standard_name`` on every variable;
states named by ``plant.states``, default ``x1 .. xn``, with their
``plant.units`` as the coordinate ``state_units``). Files are written atomically
(:func:`multihop.io.atomic_write`). Files written before the run axis was kept
for a single run (``x`` (K, n)) are read as one run.

NetCDF layout: one value per time, the jumps kept aside
---------------------------------------------------------
A hybrid arc repeats ``t`` at every recorded jump, which no time index can
hold. The dataset's dimension ``time`` is therefore the *distinct* record
times, strictly increasing, and ``x``, ``xhat`` hold the last record at each
time (after any jump there: the right-continuous value). Coordinates on
``time`` keep the hybrid time: ``j`` (jumps so far) and ``sample`` (the
record's index in the arc). The records dropped from that axis, the values
just before each jump, are the variables ``x_before_jump``,
``xhat_before_jump`` on the dimension ``before_jump``, with coordinates
``t_before_jump``, ``j_before_jump`` and ``sample_before_jump``; reading the
file puts them back by ``sample``, so the arc round-trips exactly. Hence
``ds.sel(time=5.0, method="nearest")`` and ``ds.interp(time=[0.5])`` work on
the file as read by :func:`xarray.open_dataset`.

Examples
--------
>>> import pathlib, tempfile
>>> from multihop.examples import oscillators
>>> from multihop.simulation import simulate
>>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
>>> traj = simulate(sc, duration=0.2, x0=[1.0, 0.0], record="jumps")
>>> with tempfile.TemporaryDirectory() as tmp:
...     back = load_trajectory(save_trajectory(traj, pathlib.Path(tmp) / "run.npz"))
>>> bool(np.array_equal(back.xhat, traj.xhat)), back.x.shape
(True, (1, 5, 2))
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario
from ..simulation.trajectory import TRAJECTORY_FORMAT, Trajectory
from .files import atomic_write

__all__ = ["TRAJECTORY_FORMAT", "TRAJECTORY_SUFFIXES", "check_trajectory_suffix",
           "load_trajectory", "save_trajectory", "trajectory_arrays", "trajectory_to_dataset",
           "write_npz"]

#: file name suffixes of trajectory files (the suffix chooses the format)
TRAJECTORY_SUFFIXES = (".npz", ".nc")


def _texts(traj: Trajectory) -> tuple[str, str]:
    from .design import design_to_dict
    from .scenario import dumps_scenario

    try:
        toml = dumps_scenario(traj.scenario)
    except (InvalidInputError, TypeError, ValueError):  # pragma: no cover - defensive
        toml = ""
    design = json.dumps(design_to_dict(traj.design)) if traj.design is not None else ""
    return toml, design


def check_trajectory_suffix(path: str | os.PathLike[str]) -> str:
    """The lower-case suffix of ``path`` if it names a trajectory file, else raise.

    Raises
    ------
    InvalidInputError
        The suffix is neither ``.npz`` nor ``.nc``.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in TRAJECTORY_SUFFIXES:
        raise InvalidInputError(
            f"cannot write a trajectory as {os.fspath(path)!r}: use a '.npz' or '.nc' file"
            " name", "output")
    return suffix


def save_trajectory(traj: Trajectory, path: str | os.PathLike[str], *,
                    force: bool = True) -> Path:
    """Write ``traj`` as ``.npz`` or ``.nc`` (chosen by the suffix), atomically.

    Parameters
    ----------
    traj : Trajectory
        What :func:`multihop.simulate` returned.
    path : path-like
        ``*.npz`` or ``*.nc``; its folder must exist.
    force : bool
        Replace an existing file (default); with False an existing file is refused.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InvalidInputError
        Unknown suffix, missing folder, or an existing file without ``force``
        (:class:`~multihop.exceptions.OutputExistsError`).
    """
    if check_trajectory_suffix(path) == ".npz":
        return atomic_write(path, lambda tmp: write_npz(traj, tmp), force=force)
    return atomic_write(path, lambda tmp: trajectory_to_dataset(traj).to_netcdf(
        tmp, engine="h5netcdf"), force=force)


def trajectory_arrays(traj: Trajectory) -> dict[str, Any]:
    """The arrays of the ``.npz`` file of ``traj`` (keys as in the module notes)."""
    toml, design = _texts(traj)
    return dict(format=TRAJECTORY_FORMAT, t=traj.t, j=traj.j, x=traj.x, xhat=traj.xhat,
                agents=np.array(traj.names, dtype=str), jump_times=traj.jump_times,
                seed=traj.seed, d_sup=traj.d_sup, w_sup=traj.w_sup,
                messages_sent=traj.messages_sent, messages_delivered=traj.messages_delivered,
                discretisations=traj.discretisations, record=traj.record,
                notes=np.array(traj.notes, dtype=str), scenario_toml=toml, design_json=design)


def write_npz(traj: Trajectory, tmp: Path, extra: dict[str, Any] | None = None) -> None:
    """Write the ``.npz`` of ``traj`` (plus ``extra`` arrays) to ``tmp`` (compressed)."""
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **trajectory_arrays(traj), **(extra or {}))


def trajectory_to_dataset(traj: Trajectory) -> Any:
    """The trajectory as a CF-described :class:`xarray.Dataset`.

    Dimensions ``run, time, agent, state`` with ``time`` the distinct record
    times and the values just before each jump on ``before_jump`` (see the
    module notes); ``run`` is named by the seed.

    Parameters
    ----------
    traj : Trajectory
        The simulated batch (every run).

    Returns
    -------
    xarray.Dataset

    Examples
    --------
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> ds = trajectory_to_dataset(simulate(sc, duration=0.2, x0=[1.0, 0.0], record="jumps"))
    >>> ds["time"].values.tolist(), ds["j"].values.tolist(), ds["state"].values.tolist()
    ([0.0, 0.1, 0.2], [0, 1, 2], ['x1', 'x2'])
    >>> ds["x"].dims, ds["x"].attrs["long_name"], ds["time"].attrs["units"]
    (('run', 'time', 'state'), 'plant state x', 's')
    >>> x1 = ds["x"].sel(run=0, state="x1")
    >>> float(x1.sel(time=0.09, method="nearest")) == float(x1.isel(time=1))
    True
    """
    import xarray as xr

    from .files import package_version

    toml, design = _texts(traj)
    lead = ("run",)
    t = traj.t
    last = np.ones(t.size, dtype=bool)
    last[:-1] = t[1:] != t[:-1]          # the last record at each distinct time
    keep, before = np.flatnonzero(last), np.flatnonzero(~last)
    one = {"units": "1"}
    coords: dict[str, Any] = {
        "time": ("time", t[keep], {"standard_name": "time", "long_name": "time t",
                                   "units": "s", "axis": "T"}),
        "j": ("time", traj.j[keep], {**one, "long_name": "jumps so far j (hybrid time"
                                      " (t, j)), after any jump at this time"}),
        "sample": ("time", keep, {**one, "long_name": "index of the record in the hybrid"
                                          " arc"}),
        "t_before_jump": ("before_jump", t[before], {
            "standard_name": "time", "long_name": "time t of a record just before a jump",
            "units": "s"}),
        "j_before_jump": ("before_jump", traj.j[before], {
            **one, "long_name": "jumps so far j, just before the jump"}),
        "sample_before_jump": ("before_jump", before, {
            **one, "long_name": "index of the record in the hybrid arc"}),
        "agent": ("agent", np.array(traj.names, dtype=str), {"long_name": "agent name"}),
        "state": ("state", np.array(traj.scenario.plant.state_names, dtype=str),
                  {"long_name": "plant state component"}),
        "run": ("run", traj.seed + np.arange(traj.runs),
                {**one, "long_name": "run, named by its random seed"}),
    }
    if traj.scenario.plant.units is not None:
        coords["state_units"] = ("state", np.array(traj.scenario.plant.units, dtype=str),
                                 {"long_name": "unit of each plant state component"})
    dec = traj.design.decomposition if traj.design is not None else None
    attrs: dict[str, Any] = {
        "Conventions": "CF-1.10",
        "title": f"multihop simulation of {traj.scenario.name!r}: plant and distributed"
                 " hybrid observers",
        "source": f"multihop {package_version()}",
        "references": "R. Bertollo, P. Millán, L. Orihuela, A. Seuret, L. Zaccarian,"
                      " Distributed hybrid observer with prescribed convergence rate for a"
                      " linear plant using multi-hop decomposition, arXiv:2203.10817",
        "comment": "time holds the distinct record times, x and xhat the value after any"
                   " jump there; the values just before each jump are the *_before_jump"
                   " variables (hybrid time (t, j))",
        "format": TRAJECTORY_FORMAT, "scenario": traj.scenario.name, "seed": traj.seed,
        "period": traj.scenario.network.period, "rate": traj.scenario.design.rate,
        "record": traj.record, "messages_sent": traj.messages_sent,
        "discretisations": traj.discretisations,
        "hops": np.array(dec.hops if dec is not None else [], dtype=np.int64),
        "notes": "\n".join(traj.notes),
    }
    units = {"units": "1", "comment": "in the plant's own units"}
    x_attrs = {**units, "long_name": "plant state x"}
    xhat_attrs = {**units, "long_name": "estimate xhat_i of the plant state by agent i"}
    data = {
        "x": ((*lead, "time", "state"), traj.x[:, keep, :], x_attrs),
        "xhat": ((*lead, "time", "agent", "state"), traj.xhat[:, keep, :, :], xhat_attrs),
        "x_before_jump": ((*lead, "before_jump", "state"), traj.x[:, before, :],
                          {**x_attrs, "long_name": "plant state x just before a jump"}),
        "xhat_before_jump": ((*lead, "before_jump", "agent", "state"),
                             traj.xhat[:, before, :, :],
                             {**xhat_attrs, "long_name": "estimates xhat_i just before a"
                                                         " jump"}),
        "jump_times": (("jump",), traj.jump_times, {
            "units": "s", "long_name": "every jump (exchange) instant, recorded or not"}),
        "d_sup": (lead, np.asarray(traj.d_sup), {
            **units, "long_name": "realised sup norm of the stacked process and"
                                  " measurement disturbances d"}),
        "w_sup": (lead, np.asarray(traj.w_sup), {
            **units, "long_name": "realised sup norm of the stacked communication"
                                  " disturbances w"}),
        "messages_delivered": (lead, np.asarray(traj.messages_delivered), {
            **one, "long_name": "messages applied, neither lost nor dropped"}),
        "scenario_toml": ((), toml, {"long_name": "the scenario simulated, as TOML"}),
        "design_json": ((), design, {"long_name": "the observer design, as JSON"}),
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _arc_from_dataset(ds: Any) -> dict[str, Any]:
    """The arrays of a trajectory from :func:`trajectory_to_dataset` (records put back in order)."""
    a = {k: ds[k].values for k in ("jump_times", "d_sup", "w_sup", "messages_delivered",
                                   "scenario_toml", "design_json")}
    if "sample" not in ds.coords:  # written before the layout with distinct times
        a.update(x=ds["x"].values, xhat=ds["xhat"].values, j=ds["j"].values,
                 t=ds["time"].values)
        return a
    order = np.concatenate([ds["sample"].values, ds["sample_before_jump"].values])
    at = np.argsort(order, kind="stable")
    a["t"] = np.concatenate([ds["time"].values, ds["t_before_jump"].values])[at]
    a["j"] = np.concatenate([ds["j"].values, ds["j_before_jump"].values])[at]
    for name, dim in (("x", "time"), ("xhat", "time")):
        axis = ds[name].dims.index(dim)
        both = np.concatenate([ds[name].values, ds[f"{name}_before_jump"].values], axis=axis)
        a[name] = np.take(both, at, axis=axis)
    return a


def _rebuild(toml: str, design_json: str, scenario: Scenario | None,
             source: str) -> tuple[Scenario, ObserverDesign | None]:
    from .design import design_from_dict
    from .scenario import parse_scenario

    if scenario is None:
        if not toml:
            raise InvalidInputError(f"{source}: the file holds no scenario; pass scenario=",
                                    "scenario")
        scenario = parse_scenario(toml, source)
    design = design_from_dict(json.loads(design_json), scenario, source) if design_json \
        else None
    return scenario, design


def _read_arrays(path: Path, suffix: str) -> tuple[dict[str, Any], tuple[str, ...]]:
    """The arrays and notes of a trajectory file (numpy / h5py errors pass through)."""
    if suffix == ".npz":  # our own handle: closed even when numpy cannot read the file
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != TRAJECTORY_FORMAT:
                raise InvalidInputError(f"{path}: not a multihop trajectory file", "trajectory")
            a = {k: z[k] for k in z.files}
        return a, tuple(str(s) for s in a["notes"])
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds = ds.load()
    if ds.attrs.get("format") != TRAJECTORY_FORMAT:
        raise InvalidInputError(f"{path}: not a multihop trajectory file", "trajectory")
    a = _arc_from_dataset(ds)
    for k in ("seed", "messages_sent", "discretisations", "record"):
        a[k] = ds.attrs[k]
    return a, tuple(s for s in str(ds.attrs.get("notes", "")).split("\n") if s)


def load_trajectory(path: str | os.PathLike[str], scenario: Scenario | None = None) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory` (``.npz`` or ``.nc``).

    Parameters
    ----------
    path : path-like
        The ``.npz`` or ``.nc`` file.
    scenario : Scenario, optional
        Use this scenario instead of the one stored in the file.

    Returns
    -------
    Trajectory
        With the run axis (a file of one run written without it gets it back).

    Raises
    ------
    InvalidInputError
        Missing file, unknown suffix or format, or a design that does not match.
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"no such trajectory file: {str(path)!r}", "trajectory")
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".nc"):
        raise InvalidInputError(f"{path}: use a '.npz' or '.nc' trajectory file", "trajectory")
    try:
        a, notes = _read_arrays(path, suffix)
    except InvalidInputError:
        raise
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        raise InvalidInputError(
            f"{path}: cannot read this trajectory file ({type(err).__name__}: {err}); it is"
            " truncated or damaged (an interrupted copy or write?): write it again", "trajectory"
        ) from err
    x, xhat = np.asarray(a["x"]), np.asarray(a["xhat"])
    if x.ndim == 2:                      # one run, written without the run axis
        x, xhat = x[None], xhat[None]
    sc, design = _rebuild(str(a["scenario_toml"]), str(a["design_json"]), scenario, str(path))
    return Trajectory(a["t"], a["j"], x, xhat, a["jump_times"], sc, design,
                      int(a["seed"]), a["d_sup"], a["w_sup"], int(a["messages_sent"]),
                      a["messages_delivered"], int(a["discretisations"]), str(a["record"]),
                      notes)
