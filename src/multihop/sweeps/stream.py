"""Huge Monte Carlo studies streamed to disk: per-run summaries, chunk by chunk, resumable.

:func:`stream_runs` simulates ``runs`` seeded runs (run ``r`` uses the seed
``seed + r``, as in :func:`multihop.simulate`) a chunk of runs at a time, each
chunk with ``record="final"``, and writes the chunk's per-run summaries to its
own NetCDF file ``chunk-<first run>.nc`` in a store folder, atomically
(:func:`multihop.io.atomic_write`: a killed write leaves no file). A
``manifest.json`` written first records what the store holds (runs, chunk size
and the settings); a second call with the same arguments skips the chunks
already on disk, so a study killed at any point resumes where it stopped, and
its summaries are bitwise those of an uninterrupted study (every chunk is a
fresh, seeded :func:`~multihop.simulate` call). Memory stays bounded by one
chunk: the simulation's working memory (:data:`multihop.simulation.runner.
CHUNK_BYTES`) plus the chunk's summaries.

Summaries per run (variables of the dataset, dimension ``run``): ``error``
(the stacked error norm ``|col_i(x - xhat_i)|`` at ``duration``),
``error_per_agent`` (``run, agent``), ``d_sup`` and ``w_sup`` (the largest
disturbances drawn) and ``delivered`` (messages delivered). :func:`load_runs`
joins the chunks into one :class:`xarray.Dataset`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..io.files import atomic_write
from ..model import Scenario

__all__ = ["RUNS_FORMAT", "StreamedRuns", "load_runs", "stream_runs"]

#: the ``format`` of a streamed-runs manifest
RUNS_FORMAT = "multihop-runs-1"

#: default runs per chunk (each chunk is one batched simulate call and one file)
DEFAULT_CHUNK = 10_000


@dataclass(frozen=True)
class StreamedRuns:
    """What :func:`stream_runs` did.

    Attributes
    ----------
    path : Path
        The store folder.
    runs, chunk : int
        Runs in the study and per chunk.
    computed, skipped : int
        Chunks simulated by this call, and chunks found on disk (resumed).
    """

    path: Path
    runs: int
    chunk: int
    computed: int
    skipped: int

    def load(self) -> Any:
        """The summaries as one :class:`xarray.Dataset` (:func:`load_runs`)."""
        return load_runs(self.path)


def _settings_key(scenario: Scenario, seed: int, options: dict[str, Any]) -> dict[str, Any]:
    """What must match for a store to be resumed (JSON: numbers, strings, lists)."""
    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray | list | tuple):
            return np.asarray(v, dtype=float).tolist()
        if isinstance(v, bool | int | float | str) or v is None:
            return v
        return repr(v)
    return {"scenario": scenario.name, "seed": int(seed),
            "options": {k: plain(v) for k, v in sorted(options.items())}}


def _chunk_name(first: int) -> str:
    return f"chunk-{first:012d}.nc"


def stream_runs(scenario: Scenario, design: Any = None, *, runs: int,
                path: str | os.PathLike[str], chunk: int = DEFAULT_CHUNK, seed: int = 0,
                on_chunk: Callable[[int, int], None] | None = None,
                **options: Any) -> StreamedRuns:
    """Simulate ``runs`` seeded runs in chunks, each chunk's summaries to its own file.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its ``simulation`` section gives the defaults of ``options``).
    design : ObserverDesign, optional
        Default: :func:`multihop.design` of ``scenario``.
    runs : int
        Runs in the study (``10**6`` and more: memory is bounded by one chunk).
    path : path-like
        The store folder (created; its parent must exist).
    chunk : int
        Runs per chunk.
    seed : int
        Run ``r`` uses the seed ``seed + r``.
    on_chunk : callable, optional
        ``on_chunk(first, count)`` after each chunk is written (progress).
    **options
        Keyword arguments of :func:`multihop.simulate` (``duration``,
        ``process``, ``hold_step`` ...; not ``runs``, ``seed`` or ``record``).

    Returns
    -------
    StreamedRuns

    Raises
    ------
    InvalidInputError
        ``runs`` or ``chunk`` not a positive integer, a missing parent folder, an
        option that the store decides (``runs``, ``seed``, ``record``,
        ``sample_times``, ``chunk``), or a store written with other settings
        (give another ``path`` or remove it).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from multihop.examples import oscillators
    >>> folder = pathlib.Path(tempfile.mkdtemp()) / "study"
    >>> done = stream_runs(oscillators(), runs=6, chunk=4, path=folder, duration=0.3,
    ...                    x0=[1.0, 0.0], process=0.01)
    >>> done.computed, done.skipped, load_runs(folder)["error"].shape
    (2, 0, (6,))
    >>> stream_runs(oscillators(), runs=6, chunk=4, path=folder, duration=0.3,
    ...             x0=[1.0, 0.0], process=0.01).skipped
    2
    """
    from ..gains import design as make_design
    from ..simulation import simulate

    for name, v in (("runs", runs), ("chunk", chunk)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise InvalidInputError(f"`{name}` must be an integer >= 1; got {v!r}", name)
    fixed = sorted(set(options) & {"runs", "seed", "record", "sample_times", "chunk"})
    if fixed:
        raise InvalidInputError(
            f"`{fixed[0]}` is decided by the store (every chunk is simulate(runs=chunk,"
            " seed=seed + first, record='final')): leave it out", fixed[0])
    folder = Path(path)
    if not folder.parent.is_dir():
        raise InvalidInputError(f"cannot create the store {str(folder)!r}: its folder"
                                f" {str(folder.parent)!r} does not exist", "path")
    manifest = {"format": RUNS_FORMAT, "runs": int(runs), "chunk": int(chunk),
                **_settings_key(scenario, seed, options)}
    mfile = folder / "manifest.json"
    if mfile.is_file():
        old = json.loads(mfile.read_text(encoding="utf-8"))
        diff = [k for k in manifest if old.get(k) != manifest[k]]
        if diff:
            raise InvalidInputError(
                f"the store {str(folder)!r} holds a study with another `{diff[0]}`"
                f" ({old.get(diff[0])!r}, asked {manifest[diff[0]]!r}): give another path or"
                " remove it", "path")
    else:
        folder.mkdir(exist_ok=True)
        text = json.dumps(manifest, indent=1)
        atomic_write(mfile, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    obs = make_design(scenario) if design is None else design
    computed = skipped = 0
    for first in range(0, int(runs), int(chunk)):
        count = min(int(chunk), int(runs) - first)
        target = folder / _chunk_name(first)
        if target.is_file():
            skipped += 1
            continue
        traj = simulate(scenario, obs, runs=count, seed=int(seed) + first, record="final",
                        **options)
        ds = _summaries(traj, first)

        def write(tmp: Path, ds: Any = ds) -> None:
            ds.to_netcdf(tmp, engine="h5netcdf")

        atomic_write(target, write)
        computed += 1
        if on_chunk is not None:
            on_chunk(first, count)
    return StreamedRuns(folder, int(runs), int(chunk), computed, skipped)


def _summaries(traj: Any, first: int) -> Any:
    import xarray as xr

    err = traj.error_norm[:, -1]                       # (runs, p) at duration
    run = np.arange(first, first + err.shape[0], dtype=np.int64)
    total: NDArray[np.float64] = np.sqrt(np.sum(err * err, axis=1))
    return xr.Dataset(
        {"error": ("run", total), "error_per_agent": (("run", "agent"), err),
         "d_sup": ("run", np.asarray(traj.d_sup, dtype=float)),
         "w_sup": ("run", np.asarray(traj.w_sup, dtype=float)),
         "delivered": ("run", np.asarray(traj.messages_delivered, dtype=np.int64))},
        coords={"run": run, "agent": list(traj.names)},
        attrs={"format": RUNS_FORMAT, "seed": int(traj.seed)})


def load_runs(path: str | os.PathLike[str]) -> Any:
    """The summaries of a store as one :class:`xarray.Dataset` (runs in order).

    Parameters
    ----------
    path : path-like
        The store folder written by :func:`stream_runs`.

    Returns
    -------
    xarray.Dataset
        ``error``, ``error_per_agent``, ``d_sup``, ``w_sup``, ``delivered`` over ``run``.

    Raises
    ------
    InvalidInputError
        Not a store (no manifest of format :data:`RUNS_FORMAT`), or an unfinished
        study (the message gives the chunks still missing: call :func:`stream_runs`
        again with the same arguments to finish it).
    """
    import xarray as xr

    folder = Path(path)
    mfile = folder / "manifest.json"
    if not mfile.is_file():
        raise InvalidInputError(f"{str(folder)!r} is not a store of streamed runs (no"
                                " manifest.json)", "path")
    man = json.loads(mfile.read_text(encoding="utf-8"))
    if man.get("format") != RUNS_FORMAT:
        raise InvalidInputError(f"{str(folder)!r} has format {man.get('format')!r}; expected"
                                f" {RUNS_FORMAT!r}", "path")
    firsts = range(0, int(man["runs"]), int(man["chunk"]))
    missing = [f for f in firsts if not (folder / _chunk_name(f)).is_file()]
    if missing:
        raise InvalidInputError(
            f"the study in {str(folder)!r} is unfinished: {len(missing)} of {len(firsts)}"
            " chunks missing; call stream_runs again with the same arguments to finish it",
            "path")
    parts = []
    for f in firsts:
        with xr.open_dataset(folder / _chunk_name(f), engine="h5netcdf") as ds:
            parts.append(ds.load())
    out = xr.concat(parts, dim="run")
    out.attrs = {"format": RUNS_FORMAT, "seed": int(man["seed"]), "runs": int(man["runs"])}
    return out
