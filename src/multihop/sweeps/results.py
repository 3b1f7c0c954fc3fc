"""Sweep results: the :class:`xarray.Dataset` built from the finished tasks.

Its files (NetCDF, Zarr) are written and read by :mod:`multihop.io.sweep_store`.

Layout (``P...`` stands for one dimension per varied parameter, in the order
given, named by :attr:`Parameter.name`, e.g. ``period``, ``loss``)

============================  ====================  ==========================================
variable                      dimensions            meaning
============================  ====================  ==========================================
``error_norm``                ``P..., run, time``   ``|col_i e_i(t)|`` on the common grid (NaN
                                                    past a point's duration or on failure)
``seed``                      ``P..., run``         seed of the run
``steady_mean/_max``          ``P..., run``         mean / max of ``|e|`` over the late window
``decay_rate``                ``P..., run``         fitted rate of the upper envelope
``settling_time``             ``P..., run``         first time the envelope is below the
                                                    tolerance
``d_sup``, ``w_sup``          ``P..., run``         realised ``||d||_inf``, ``||w||_inf``
``initial_error``             ``P..., run``         ``|e(0)|``
``certified_rate``, ...       ``P...``              certificate (Theorem 1): rate, requested
                                                    rate, ``kappa``, ``gamma_c``, ``gamma_d``
``duration``                  ``P...``              simulated time of the point
``status``, ``reason``        ``P...``              ``"ok"`` or why the point failed
``notes``                     ``P...``              warnings met (one per line)
============================  ====================  ==========================================

The definitions of the summaries are in :mod:`multihop.sweeps.tasks`. The
attributes hold the format name, the scenario (TOML) and the sweep definition
(JSON), so a file says how to recompute it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..io.sweep_store import SWEEP_FORMAT
from .definition import PointPlan, SweepDefinition
from .tasks import POINT_FIELDS, RUN_FIELDS

__all__ = ["assemble", "certificate_owners", "certify_name", "chunk_name"]

_LONG = {
    "error_norm": "stacked estimation error |e(t)|",
    "seed": "seed of the run",
    "steady_mean": "mean of |e| over the late window",
    "steady_max": "max of |e| over the late window",
    "decay_rate": "decay rate fitted to the upper envelope of |e|",
    "settling_time": "first time the envelope of |e| is below tolerance * |e(0)|",
    "d_sup": "realised sup |d(t)| (stacked process and measurement disturbances)",
    "w_sup": "realised sup |w| (stacked communication disturbances)",
    "initial_error": "|e(0)|",
    "certified_rate": "certified exponential rate (Theorem 1, direct method)",
    "requested_rate": "requested rate alpha",
    "kappa": "ISS constant kappa",
    "gamma_c": "ISS gain gamma_C of the disturbances d",
    "gamma_d": "ISS gain gamma_D of the communication disturbances w",
    "duration": "simulated time of the point",
    "status": "ok, invalid, not-detectable, design-error or error",
    "reason": "why the point failed (empty when ok)",
    "notes": "warnings met at the point, one per line",
}


class PartStore(Protocol):
    """Where finished task results are kept (memory or a ``.parts`` folder)."""

    def get(self, name: str) -> dict[str, NDArray[Any]]: ...


def certificate_owners(plans: Any) -> dict[int, int]:
    """Point index -> the point whose certificate it reuses.

    A certificate depends on the design only, i.e. on everything but the
    ``simulation.*`` settings: points that differ only there share one.
    """
    first: dict[tuple[str, ...], int] = {}
    out: dict[int, int] = {}
    for p in plans:
        if p.status != "ok":
            continue
        key = tuple(sorted(a for a in p.assignments if not a.startswith("simulation.")))
        out[p.index] = first.setdefault(key, p.index)
    return out


def certify_name(index: int) -> str:
    """Part name of the certificate task of point ``index``."""
    return f"certify-{index:06d}"


def chunk_name(index: int, chunk: int) -> str:
    """Part name of simulation chunk ``chunk`` of point ``index``."""
    return f"simulate-{index:06d}-{chunk:04d}"


def _merge(plan: PointPlan, cert: dict[str, Any] | None,
           chunks: Sequence[tuple[int, int, dict[str, Any]]]) -> tuple[str, str]:
    if plan.status != "ok":
        return plan.status, plan.reason
    assert cert is not None
    status, reason = str(cert["status"]), str(cert["reason"])
    if status not in ("ok", "error"):
        return status, reason
    if status == "error":
        return status, f"certificate: {reason}"
    for a, b, part in chunks:
        if str(part["status"]) != "ok":
            s = str(part["status"])
            return s, f"simulation of runs {a}..{b - 1}: {part['reason']}" if s == "error" \
                else str(part["reason"])
    return "ok", ""


def assemble(defn: SweepDefinition, plans: Sequence[PointPlan], grid: NDArray[np.float64],
             store: PartStore) -> Any:
    """Build the results :class:`xarray.Dataset` from the stored parts.

    Parameters
    ----------
    defn : SweepDefinition
    plans : sequence of PointPlan
        One per point, in flat order.
    grid : ndarray, shape (samples,)
        The common time grid.
    store : PartStore
        Holds every part of every valid point.
    """
    import xarray as xr

    from ..io.files import package_version

    P, R, S = defn.shape, defn.runs, grid.size
    err = np.full((*P, R, S), math.nan)
    seed = np.full((*P, R), -1, dtype=np.int64)
    runs = {k: np.full((*P, R), math.nan) for k in RUN_FIELDS}
    point = {k: np.full(P, math.nan) for k in (*POINT_FIELDS, "duration")}
    texts = {k: np.full(P, "", dtype=object) for k in ("status", "reason", "notes")}
    owners = certificate_owners(plans)
    for plan in plans:
        at = tuple(int(i) for i in np.unravel_index(plan.index, P))
        cert = store.get(certify_name(owners[plan.index])) if plan.status == "ok" else None
        chunks = [(a, b, store.get(chunk_name(plan.index, c))) for c, a, b in defn.chunks()] \
            if plan.status == "ok" else []
        status, reason = _merge(plan, cert, chunks)
        notes = list(plan.notes)
        point["duration"][at] = plan.duration
        if cert is not None:
            for k in POINT_FIELDS:
                point[k][at] = float(cert[k])
            notes.append(str(cert["notes"]))
        for a, b, part in chunks:
            cell: tuple[int | slice, ...] = (*at, slice(a, b))  # runs a..b-1 of the point
            err[cell] = part["error_norm"]
            seed[cell] = part["seed"]
            for k in RUN_FIELDS:
                runs[k][cell] = part[k]
            notes.append(str(part["notes"]))
        lines = [s for n in notes for s in n.split("\n") if s]
        texts["status"][at], texts["reason"][at] = status, reason
        texts["notes"][at] = "\n".join(dict.fromkeys(lines))
    names = defn.names
    coords: dict[str, Any] = {
        p.name: (p.name, p.coordinate(), {"parameter": p.path, "long_name": p.path})
        for p in defn.parameters}
    coords["run"] = ("run", np.arange(R), {"long_name": "run (its seed is in `seed`)"})
    coords["time"] = ("time", grid, {"units": "s", "long_name": "time"})
    data: dict[str, Any] = {"error_norm": ((*names, "run", "time"), err),
                            "seed": ((*names, "run"), seed)}
    data.update({k: ((*names, "run"), v) for k, v in runs.items()})
    data.update({k: (names, v) for k, v in point.items()})
    data.update({k: (names, v.astype(str)) for k, v in texts.items()})
    ds = xr.Dataset(data, coords=coords)
    for var in ds.data_vars:
        ds[var].attrs["long_name"] = _LONG[str(var)]
    for k in ("settling_time", "duration"):
        ds[k].attrs["units"] = "s"
    ds["decay_rate"].attrs["units"] = "1/s"
    ds.attrs = {
        "format": SWEEP_FORMAT, "scenario": defn.source,
        "scenario_toml": _toml(defn.scenario),
        "definition": json.dumps(defn.to_dict()),
        "parameters": " ".join(p.path for p in defn.parameters),
        "runs": R, "samples": S, "window": defn.window, "tolerance": defn.tolerance,
        "seeds": defn.seeds, "multihop_version": package_version(),
    }
    return ds


def _toml(data: dict[str, Any]) -> str:
    import tomli_w

    try:
        return tomli_w.dumps(data)
    except (TypeError, ValueError):  # pragma: no cover - validated data always writes
        return ""
