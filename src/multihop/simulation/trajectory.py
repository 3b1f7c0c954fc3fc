"""Simulation results as hybrid arcs, and their files (``.npz``, NetCDF ``.nc``).

Hybrid time domain (HyEQ convention)
------------------------------------
A result is a list of records ``(t_k, j_k, x_k, xhat_k)`` with ``t`` non
decreasing. ``j`` counts the jumps so far. At a recorded jump both the value
just before and just after it are kept, at the same ``t``, with ``j``
incremented on the second. Simultaneous exchanges of several agents are one
jump (the map is applied synchronously).

Shapes
------
Single run: ``x`` ``(K, n)``, ``xhat`` ``(K, p, n)``. Batch of ``R`` runs (all
runs share ``t``, ``j`` and the jump times): ``x`` ``(R, K, n)``, ``xhat``
``(R, K, p, n)``, and ``d_sup``, ``w_sup``, ``messages_delivered`` have shape
``(R,)``. Run ``r`` used the seed ``seed + r``.

Files
-----
``.npz`` (``format = "multihop-trajectory-1"``) holds the arrays ``t`` (K,),
``j`` (K,), ``x``, ``xhat``, ``agents`` (p,) names, ``jump_times``, the scalars
above, ``scenario_toml`` (:func:`multihop.scenario.dumps_scenario`) and
``design_json`` (:func:`multihop.io.design_to_dict`). ``.nc`` holds the same
as an :class:`xarray.Dataset` (:meth:`Trajectory.to_dataset`), following the
CF conventions (``units``, ``long_name``, ``standard_name`` on every variable;
states named ``x1 .. xn``). Files are written atomically
(:func:`multihop.io.atomic_write`).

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
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario

__all__ = ["TRAJECTORY_FORMAT", "Trajectory", "load_trajectory"]

TRAJECTORY_FORMAT = "multihop-trajectory-1"

Array = NDArray[np.float64]


def _ro(a: Any, dtype: Any = float) -> NDArray[Any]:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated hybrid arc of plant and observers (one run or a batch).

    Attributes
    ----------
    t : ndarray, shape (K,)
        Record times (repeated at recorded jumps).
    j : ndarray of int, shape (K,)
        Jumps so far at each record.
    x : ndarray, shape (K, n) or (runs, K, n)
        Plant state.
    xhat : ndarray, shape (K, p, n) or (runs, K, p, n)
        Estimates, agents in scenario order.
    jump_times : ndarray, shape (J,)
        Every jump instant in ``[0, duration]`` (recorded or not).
    scenario : Scenario
        The scenario simulated; its ``simulation`` holds the settings used
        (overrides included).
    design : ObserverDesign or None
    seed : int
        Seed of run 0 (run ``r`` used ``seed + r``).
    d_sup, w_sup : float or ndarray of shape (runs,)
        Realised ``sup_t |d(t)|`` and ``sup_k |w(k)|`` of the stacked vectors.
    messages_sent : int
        Messages sampled in ``[0, duration]`` (per run).
    messages_delivered : int or ndarray of shape (runs,)
        Messages applied in ``[0, duration]`` and neither lost nor dropped.
    discretisations : int
        Distinct step lengths for which exponentials were computed.
    record : str
        What was recorded: ``"all"``, ``"samples"`` or ``"jumps"``.
    notes : tuple of str
        Remarks (e.g. user-supplied disturbance signals).

    Examples
    --------
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> from multihop.simulation import simulate
    >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
    ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
    ...               Network((("a", "b"),), 0.1), DesignSpec(1.0))
    >>> traj = simulate(sc, duration=0.2, x0=[1.0, 0.0], record="jumps")
    >>> traj.t.tolist(), traj.j.tolist()
    ([0.0, 0.1, 0.1, 0.2, 0.2], [0, 0, 1, 1, 2])
    >>> traj.x.shape, traj.xhat.shape, traj.error_norm.shape, traj.jump_index.tolist()
    ((5, 2), (5, 2, 2), (5, 2), [1, 3])
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     back = load_trajectory(traj.save(pathlib.Path(tmp) / "run.npz"))
    >>> bool(np.array_equal(back.xhat, traj.xhat))
    True
    """

    t: Array
    j: NDArray[np.int64]
    x: Array
    xhat: Array
    jump_times: Array
    scenario: Scenario
    design: ObserverDesign | None
    seed: int
    d_sup: float | Array = 0.0
    w_sup: float | Array = 0.0
    messages_sent: int = 0
    messages_delivered: int | NDArray[np.int64] = 0
    discretisations: int = 0
    record: str = "all"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("t", "x", "xhat", "jump_times"):
            set_(self, name, _ro(getattr(self, name)))
        set_(self, "j", _ro(self.j, np.int64))
        K = self.t.shape[0]
        n, p = self.scenario.n, self.scenario.p
        batched = self.x.ndim == 3
        lead = (self.x.shape[0],) if batched else ()
        if self.t.ndim != 1 or self.j.shape != (K,) or self.x.shape != (*lead, K, n) \
                or self.xhat.shape != (*lead, K, p, n):
            raise InvalidInputError(
                f"inconsistent trajectory shapes: t {self.t.shape}, j {self.j.shape}, x"
                f" {self.x.shape}, xhat {self.xhat.shape} (n = {n}, p = {p})", "trajectory")
        for name in ("d_sup", "w_sup"):
            v = getattr(self, name)
            set_(self, name, _ro(v) if batched else float(np.asarray(v).reshape(-1)[0]))
        md = self.messages_delivered
        set_(self, "messages_delivered", _ro(md, np.int64) if batched
             else int(np.asarray(md).reshape(-1)[0]))
        set_(self, "notes", tuple(self.notes))

    # -- shape helpers ------------------------------------------------------------
    @property
    def batched(self) -> bool:
        """True for a batch of runs (leading ``runs`` axis)."""
        return self.x.ndim == 3

    @property
    def runs(self) -> int:
        """Number of runs (1 for a single run)."""
        return int(self.x.shape[0]) if self.batched else 1

    @property
    def names(self) -> tuple[str, ...]:
        """Agent names."""
        return self.scenario.names

    def run(self, r: int) -> Trajectory:
        """Run ``r`` of a batch as a single-run trajectory (its seed is ``seed + r``)."""
        if not self.batched:
            if r != 0:
                raise IndexError(f"a single-run trajectory has only run 0; got {r}")
            return self
        if not 0 <= r < self.runs:
            raise IndexError(f"run {r} outside 0..{self.runs - 1}")
        d, w, md = (np.asarray(v)[r] for v in (self.d_sup, self.w_sup, self.messages_delivered))
        return Trajectory(self.t, self.j, self.x[r], self.xhat[r], self.jump_times,
                          self.scenario, self.design, self.seed + r, float(d), float(w),
                          self.messages_sent, int(md), self.discretisations, self.record,
                          self.notes)

    # -- errors -------------------------------------------------------------------
    @property
    def error(self) -> Array:
        """``e_i = x - xhat_i``, shape ``(..., K, p, n)``."""
        return self.x[..., None, :] - self.xhat

    @property
    def error_norm(self) -> Array:
        """``|e_i|`` per agent, shape ``(..., K, p)``."""
        return np.linalg.norm(self.error, axis=-1)

    @property
    def stacked_error_norm(self) -> Array:
        """``|col_i e_i|``, the norm of the paper's ISS bound, shape ``(..., K)``."""
        return np.linalg.norm(self.error, axis=(-2, -1))

    @property
    def jump_index(self) -> NDArray[np.int64]:
        """Indices ``k`` of the records just before a recorded jump (``k + 1`` is just after)."""
        same = (self.t[1:] == self.t[:-1]) & (self.j[1:] == self.j[:-1] + 1)
        return np.flatnonzero(same)

    # -- files --------------------------------------------------------------------
    def _texts(self) -> tuple[str, str]:
        from ..io import design_to_dict
        from ..scenario import dumps_scenario

        try:
            toml = dumps_scenario(self.scenario)
        except (InvalidInputError, TypeError, ValueError):  # pragma: no cover - defensive
            toml = ""
        design = json.dumps(design_to_dict(self.design)) if self.design is not None else ""
        return toml, design

    def save(self, path: str | os.PathLike[str], *, force: bool = True) -> Path:
        """Write ``.npz`` or ``.nc`` (chosen by the suffix), atomically.

        Raises
        ------
        InvalidInputError
            Unknown suffix, missing folder, or an existing file without ``force``.
        """
        from ..io import atomic_write

        suffix = Path(path).suffix.lower()
        if suffix == ".npz":
            return atomic_write(path, self._write_npz, force=force)
        if suffix == ".nc":
            return atomic_write(path, self._write_nc, force=force)
        raise InvalidInputError(
            f"cannot save a trajectory as {str(path)!r}: use a '.npz' or '.nc' file name",
            "output")

    def _write_npz(self, tmp: Path) -> None:
        toml, design = self._texts()
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, format=TRAJECTORY_FORMAT, t=self.t, j=self.j, x=self.x, xhat=self.xhat,
                agents=np.array(self.names, dtype=str), jump_times=self.jump_times,
                seed=self.seed, d_sup=self.d_sup, w_sup=self.w_sup,
                messages_sent=self.messages_sent, messages_delivered=self.messages_delivered,
                discretisations=self.discretisations, record=self.record,
                notes=np.array(self.notes, dtype=str), scenario_toml=toml, design_json=design)

    def to_dataset(self) -> Any:
        """The trajectory as a CF-described :class:`xarray.Dataset`.

        Dimensions ``(run,) time, agent, state`` with ``time`` the distinct
        record times and the values just before each jump on ``before_jump``
        (see the module notes).

        Examples
        --------
        >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
        >>> from multihop.simulation import simulate
        >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
        ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
        ...               Network((("a", "b"),), 0.1), DesignSpec(1.0))
        >>> ds = simulate(sc, duration=0.2, x0=[1.0, 0.0], record="jumps").to_dataset()
        >>> ds["time"].values.tolist(), ds["j"].values.tolist(), ds["state"].values.tolist()
        ([0.0, 0.1, 0.2], [0, 1, 2], ['x1', 'x2'])
        >>> ds["x"].attrs["long_name"], ds["time"].attrs["units"], ds.sizes["before_jump"]
        ('plant state x', 's', 2)
        >>> x1 = ds["x"].sel(state="x1")
        >>> float(x1.sel(time=0.09, method="nearest")) == float(x1.isel(time=1))
        True
        """
        import xarray as xr

        from .. import __version__

        toml, design = self._texts()
        lead: tuple[str, ...] = ("run",) if self.batched else ()
        t = self.t
        last = np.ones(t.size, dtype=bool)
        last[:-1] = t[1:] != t[:-1]          # the last record at each distinct time
        keep, before = np.flatnonzero(last), np.flatnonzero(~last)
        one = {"units": "1"}
        coords: dict[str, Any] = {
            "time": ("time", t[keep], {"standard_name": "time", "long_name": "time t",
                                       "units": "s", "axis": "T"}),
            "j": ("time", self.j[keep], {**one, "long_name": "jumps so far j (hybrid time"
                                          " (t, j)), after any jump at this time"}),
            "sample": ("time", keep, {**one, "long_name": "index of the record in the hybrid"
                                              " arc"}),
            "t_before_jump": ("before_jump", t[before], {
                "standard_name": "time", "long_name": "time t of a record just before a jump",
                "units": "s"}),
            "j_before_jump": ("before_jump", self.j[before], {
                **one, "long_name": "jumps so far j, just before the jump"}),
            "sample_before_jump": ("before_jump", before, {
                **one, "long_name": "index of the record in the hybrid arc"}),
            "agent": ("agent", np.array(self.names, dtype=str), {"long_name": "agent name"}),
            "state": ("state", np.array([f"x{k + 1}" for k in range(self.scenario.n)]),
                      {"long_name": "plant state component"}),
        }
        if self.batched:
            coords["run"] = ("run", self.seed + np.arange(self.runs),
                             {**one, "long_name": "run, named by its random seed"})
        dec = self.design.decomposition if self.design is not None else None
        attrs: dict[str, Any] = {
            "Conventions": "CF-1.10",
            "title": f"multihop simulation of {self.scenario.name!r}: plant and distributed"
                     " hybrid observers",
            "source": f"multihop {__version__}",
            "references": "R. Bertollo, P. Millán, L. Orihuela, A. Seuret, L. Zaccarian,"
                          " Distributed hybrid observer with prescribed convergence rate for a"
                          " linear plant using multi-hop decomposition, arXiv:2203.10817",
            "comment": "time holds the distinct record times, x and xhat the value after any"
                       " jump there; the values just before each jump are the *_before_jump"
                       " variables (hybrid time (t, j))",
            "format": TRAJECTORY_FORMAT, "scenario": self.scenario.name, "seed": self.seed,
            "period": self.scenario.network.period, "rate": self.scenario.design.rate,
            "record": self.record, "messages_sent": self.messages_sent,
            "discretisations": self.discretisations,
            "hops": np.array(dec.hops if dec is not None else [], dtype=np.int64),
            "notes": "\n".join(self.notes),
        }
        units = {"units": "1", "comment": "in the plant's own units"}
        x_attrs = {**units, "long_name": "plant state x"}
        xhat_attrs = {**units, "long_name": "estimate xhat_i of the plant state by agent i"}
        data = {
            "x": ((*lead, "time", "state"), self.x[..., keep, :], x_attrs),
            "xhat": ((*lead, "time", "agent", "state"), self.xhat[..., keep, :, :], xhat_attrs),
            "x_before_jump": ((*lead, "before_jump", "state"), self.x[..., before, :],
                              {**x_attrs, "long_name": "plant state x just before a jump"}),
            "xhat_before_jump": ((*lead, "before_jump", "agent", "state"),
                                 self.xhat[..., before, :, :],
                                 {**xhat_attrs, "long_name": "estimates xhat_i just before a"
                                                             " jump"}),
            "jump_times": (("jump",), self.jump_times, {
                "units": "s", "long_name": "every jump (exchange) instant, recorded or not"}),
            "d_sup": (lead, np.asarray(self.d_sup), {
                **units, "long_name": "realised sup norm of the stacked process and"
                                      " measurement disturbances d"}),
            "w_sup": (lead, np.asarray(self.w_sup), {
                **units, "long_name": "realised sup norm of the stacked communication"
                                      " disturbances w"}),
            "messages_delivered": (lead, np.asarray(self.messages_delivered), {
                **one, "long_name": "messages applied, neither lost nor dropped"}),
            "scenario_toml": ((), toml, {"long_name": "the scenario simulated, as TOML"}),
            "design_json": ((), design, {"long_name": "the observer design, as JSON"}),
        }
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def _write_nc(self, tmp: Path) -> None:
        self.to_dataset().to_netcdf(tmp, engine="h5netcdf")


def _arc_from_dataset(ds: Any) -> dict[str, Any]:
    """The arrays of a trajectory from :meth:`Trajectory.to_dataset` (records put back in order)."""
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
    from ..io import design_from_dict
    from ..scenario import parse_scenario

    if scenario is None:
        if not toml:
            raise InvalidInputError(f"{source}: the file holds no scenario; pass scenario=",
                                    "scenario")
        scenario = parse_scenario(toml, source)
    design = design_from_dict(json.loads(design_json), scenario, source) if design_json \
        else None
    return scenario, design


def load_trajectory(path: str | os.PathLike[str], scenario: Scenario | None = None) -> Trajectory:
    """Read a trajectory written by :meth:`Trajectory.save` (``.npz`` or ``.nc``).

    Parameters
    ----------
    path : path-like
    scenario : Scenario, optional
        Use this scenario instead of the one stored in the file.

    Raises
    ------
    InvalidInputError
        Missing file, unknown suffix or format, or a design that does not match.
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"no such trajectory file: {str(path)!r}", "trajectory")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != TRAJECTORY_FORMAT:
                raise InvalidInputError(f"{path}: not a multihop trajectory file", "trajectory")
            a = {k: z[k] for k in z.files}
        notes = tuple(str(s) for s in a["notes"])
    elif suffix == ".nc":
        import xarray as xr

        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
        if ds.attrs.get("format") != TRAJECTORY_FORMAT:
            raise InvalidInputError(f"{path}: not a multihop trajectory file", "trajectory")
        a = _arc_from_dataset(ds)
        for k in ("seed", "messages_sent", "discretisations", "record"):
            a[k] = ds.attrs[k]
        notes = tuple(s for s in str(ds.attrs.get("notes", "")).split("\n") if s)
    else:
        raise InvalidInputError(f"{path}: use a '.npz' or '.nc' trajectory file", "trajectory")
    sc, design = _rebuild(str(a["scenario_toml"]), str(a["design_json"]), scenario, str(path))
    return Trajectory(a["t"], a["j"], a["x"], a["xhat"], a["jump_times"], sc, design,
                      int(a["seed"]), a["d_sup"], a["w_sup"], int(a["messages_sent"]),
                      a["messages_delivered"], int(a["discretisations"]), str(a["record"]),
                      notes)
