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
chunk per process: the simulation's working memory
(:data:`multihop.simulation.CHUNK_BYTES`; :func:`multihop.simulation.chunk_runs`
cuts a chunk into batches under it), the chunk's final records and summaries,
and its per-run initial states (about ``chunk (p + 5 + 2 n + 2 p n) 8`` bytes
in all beside the working memory), whatever ``runs`` is. An initial-states file
is read whole once (its size is the file's).

Where the chunks run: in this process (``scheduler=None`` or ``"inline"``,
the default), or on Dask (an address ``tcp://host:8786`` or a
``dask.distributed.Client``; or ``workers=N``: a local cluster of ``N``
processes), the cluster of :func:`multihop.sweeps.sweep`
(:func:`multihop.sweeps.engine.open_client`). The workers compute the
summaries of a chunk and return them; only this process writes files, at most
two chunks per worker in flight (bounded memory here too).

Per-run initial states (``initial_states=`` a file, ``initial_spread=``
distributions): :mod:`multihop.sweeps.initial`; run ``r`` starts from row ``r``
of the file, its spreads drawn from its seed.

Summaries per run (variables of the dataset, dimension ``run``): ``error``
(the stacked error norm ``|col_i(x - xhat_i)|`` at ``duration``),
``error_per_agent`` (``run, agent``), ``initial_error`` (the stacked error
norm at ``t = 0``), ``d_sup`` and ``w_sup`` (the largest disturbances drawn)
and ``delivered`` (messages delivered). :func:`load_runs` joins the chunks into
one :class:`xarray.Dataset`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..io.files import atomic_write
from ..model import Scenario
from .initial import RunStarts

__all__ = ["RUNS_FORMAT", "SUMMARIES", "StreamedRuns", "check_study", "chunk_summaries",
           "load_runs", "remove_store", "store_progress", "stream_runs"]

#: the ``format`` of a streamed-runs manifest
RUNS_FORMAT = "multihop-runs-1"

#: default runs per chunk (each chunk is one batched simulate call and one file)
DEFAULT_CHUNK = 10_000

#: the variables of a chunk (recorded in the manifest)
SUMMARIES = ("error", "error_per_agent", "initial_error", "d_sup", "w_sup", "delivered")

#: chunks in flight per Dask worker
IN_FLIGHT_PER_WORKER = 2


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


def _sha256(data: Any) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()


def _settings_key(scenario: Scenario, design: Any, seed: int, options: dict[str, Any],
                  ) -> dict[str, Any]:
    """What must match for a store to be resumed (JSON: numbers, strings, lists).

    The scenario by its name and the SHA-256 of its data (a store is not resumed
    with another scenario of the same name), a design given by the caller by
    the SHA-256 of its gains (``None``: designed from the scenario).
    """
    from ..io.design import design_to_dict
    from ..io.scenario import scenario_to_dict

    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray | list | tuple):
            return np.asarray(v, dtype=float).tolist()
        if isinstance(v, bool | int | float | str) or v is None:
            return v
        return repr(v)
    return {"scenario": scenario.name, "scenario_sha256": _sha256(scenario_to_dict(scenario)),
            "design_sha256": None if design is None else _sha256(design_to_dict(design)),
            "seed": int(seed), "options": {k: plain(v) for k, v in sorted(options.items())}}


def _chunk_name(first: int) -> str:
    return f"chunk-{first:012d}.nc"


def stream_runs(scenario: Scenario, design: Any = None, *, runs: int,
                path: str | os.PathLike[str], chunk: int = DEFAULT_CHUNK, seed: int = 0,
                on_chunk: Callable[[int, int], None] | None = None,
                scheduler: Any = None, workers: int | None = None, progress: bool = False,
                initial_states: Any = None,
                initial_spread: Sequence[str] | Mapping[str, str] | None = None,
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
    scheduler : None, str or dask.distributed.Client
        ``None`` or ``"inline"``: the chunks run in this process (or, with
        ``workers``, on a local cluster of that many processes); an address
        ``tcp://host:8786`` or a ``Client``: on that Dask cluster.
    workers : int, optional
        Processes of a local Dask cluster (with ``scheduler=None``).
    progress : bool
        Show a progress bar (:mod:`rich`, runs done) on stderr.
    initial_states : path or InitialStates, optional
        Per-run initial states, ``runs`` rows (:mod:`multihop.io.initial_states`).
    initial_spread : sequence of str, optional
        Per-run spreads ``name=law:scale`` (:mod:`multihop.sweeps.initial`).
    **options
        Keyword arguments of :func:`multihop.simulate` (``duration``,
        ``process``, ``hold_step`` ...; not ``runs``, ``seed`` or ``record``;
        ``x0`` of shape ``(n,)`` and ``xhat0`` ``(p, n)``: per-run states go
        through ``initial_states``).

    Returns
    -------
    StreamedRuns

    Raises
    ------
    InvalidInputError
        ``runs`` or ``chunk`` not a positive integer, a missing parent folder, an
        option that the store decides (``runs``, ``seed``, ``record``,
        ``sample_times``, ``chunk``), per-run ``x0`` or ``xhat0`` in
        ``options``, a bad initial-states file or spread, a bad ``scheduler``,
        or a store written with other settings (give another ``path`` or
        remove it).
    SweepError
        An unreachable scheduler, or a chunk lost on the cluster (the others
        are kept: call again to finish).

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
    from .engine import progress_bar

    _, starts = check_study(scenario, runs=runs, chunk=chunk, scheduler=scheduler,
                            workers=workers, initial_states=initial_states,
                            initial_spread=initial_spread, **options)
    folder = Path(path)
    if not folder.parent.is_dir():
        raise InvalidInputError(f"cannot create the store {str(folder)!r}: its folder"
                                f" {str(folder.parent)!r} does not exist", "path")
    manifest = {"format": RUNS_FORMAT, "runs": int(runs), "chunk": int(chunk),
                **_settings_key(scenario, design, seed, options),
                "initial": None if starts is None else starts.to_dict(),
                "summaries": list(SUMMARIES)}
    _open_store(folder, manifest)
    obs = make_design(scenario) if design is None else design
    todo = []
    skipped = 0
    for first in range(0, int(runs), int(chunk)):
        count = min(int(chunk), int(runs) - first)
        if (folder / _chunk_name(first)).is_file():
            skipped += 1
        else:
            part = None if starts is None else starts.rows(first, first + count)
            todo.append((first, count, part))

    with progress_bar(progress, int(runs), "runs", "runs") as tick:
        tick(int(runs) - sum(c for _, c, _ in todo))

        def store(first: int, count: int, ds: Any) -> None:
            def write(tmp: Path) -> None:
                ds.to_netcdf(tmp, engine="h5netcdf")

            atomic_write(folder / _chunk_name(first), write)
            tick(count)
            if on_chunk is not None:
                on_chunk(first, count)

        if scheduler in (None, "inline") and workers is None:
            for first, count, part in todo:
                store(first, count, chunk_summaries(scenario, obs, count, int(seed) + first,
                                                    first, part, options))
        elif todo:
            _stream_dask(todo, scenario, obs, int(seed), options, store,
                         None if scheduler == "inline" else scheduler, workers)
    return StreamedRuns(folder, int(runs), int(chunk), len(todo), skipped)


def check_study(scenario: Scenario, *, runs: int, chunk: int = DEFAULT_CHUNK,
                scheduler: Any = None, workers: int | None = None, initial_states: Any = None,
                initial_spread: Sequence[str] | Mapping[str, str] | None = None,
                **options: Any) -> tuple[Any, RunStarts | None]:
    """Check a streamed study's request before any work: :func:`stream_runs` calls it first.

    The checks need no store and no design, so a caller (``multihop sweep
    --store ... --dry-run``) can refuse a bad request before it touches the
    folder. Parameters as :func:`stream_runs`.

    Returns
    -------
    spec : SimulationSettings
        The resolved simulation settings.
    starts : RunStarts or None
        The per-run initial states, checked against ``runs`` and the scenario.

    Raises
    ------
    InvalidInputError
        As :func:`stream_runs`, for everything but the store itself.

    Examples
    --------
    >>> from multihop.examples import oscillators
    >>> from multihop.exceptions import InvalidInputError
    >>> try:
    ...     check_study(oscillators(), runs=6, duration=0.3, x0=[1.0, 0.0], jitter=0.01)
    ... except InvalidInputError as err:
    ...     print(err.field)
    jitter
    >>> check_study(oscillators(), runs=6, duration=0.3, x0=[1.0, 0.0])[1] is None
    True
    """
    from .engine import check_scheduler

    for name, v in (("runs", runs), ("chunk", chunk)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise InvalidInputError.at_field(f"must be an integer >= 1; got {v!r}", name)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InvalidInputError.at_field(f"must be an integer >= 1; got {workers!r}",
                                "workers")
    check_scheduler(scheduler)
    fixed = sorted(set(options) & {"runs", "seed", "record", "sample_times", "chunk"})
    if fixed:
        raise InvalidInputError.at_field(
            "is decided by the store (every chunk is simulate(runs=chunk,"
            " seed=seed + first, record='final')): leave it out", fixed[0])
    for name, ndim in (("x0", 1), ("xhat0", 2)):
        if name in options and np.ndim(options[name]) > ndim:
            raise InvalidInputError.at_field(
                f"of shape {np.shape(options[name])} gives one per run: pass per-run"
                " initial states as initial_states= (a file or InitialStates), each chunk"
                " takes its rows", name)
    spec = _resolved(scenario, options)  # bad settings are refused before the store exists
    if spec.timing.jitter > 0:
        raise InvalidInputError(
            f"a streamed study needs jitter = 0 (simulation.timing.jitter: every chunk is one"
            f" batch of runs sharing their jump times; got {spec.timing.jitter:g}): set it to 0,"
            " or sweep jittered runs one at a time (multihop.sweep, `multihop sweep -o`)",
            "jitter")
    starts = RunStarts.maybe(initial_states, initial_spread)
    if starts is not None:
        starts.check(scenario.n, scenario.p, int(runs))
    return spec, starts


def _open_store(folder: Path, manifest: dict[str, Any]) -> None:
    """Create the store with its manifest, or check an existing one against it."""
    mfile = folder / "manifest.json"
    if mfile.is_file():
        old = json.loads(mfile.read_text(encoding="utf-8"))
        diff = [k for k in manifest if old.get(k) != manifest[k]]
        if diff:
            raise InvalidInputError(
                f"the store {str(folder)!r} holds a study with another `{diff[0]}`"
                f" ({old.get(diff[0])!r}, asked {manifest[diff[0]]!r}): give another path or"
                " remove it", "path")
        return
    folder.mkdir(exist_ok=True)
    text = json.dumps(manifest, indent=1)
    atomic_write(mfile, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _stream_dask(todo: Sequence[tuple[int, int, RunStarts | None]], scenario: Scenario,
                 obs: Any, seed: int, options: dict[str, Any],
                 store: Callable[[int, int, Any], None], scheduler: Any,
                 workers: int | None) -> None:
    """Chunks on Dask, at most :data:`IN_FLIGHT_PER_WORKER` per worker at a time."""
    import uuid

    from distributed import as_completed

    from .engine import SweepError, open_client

    with open_client(scheduler, workers) as client:
        token = uuid.uuid4().hex[:8]
        window = max(2, IN_FLIGHT_PER_WORKER * max(1, len(client.scheduler_info().get(
            "workers", {}))))
        pending = iter(todo)
        firsts: dict[str, tuple[int, int]] = {}

        def submit() -> Any:
            item = next(pending, None)
            if item is None:
                return None
            first, count, part = item
            fut = client.submit(chunk_summaries, scenario, obs, count, seed + first, first,
                                part, options, key=f"multihop-runs-{first}-{token}",
                                pure=False)
            firsts[fut.key] = (first, count)
            return fut

        started = [f for f in (submit() for _ in range(window)) if f is not None]
        queue = as_completed(started)
        lost: list[str] = []
        try:
            for fut in queue:
                first, count = firsts[fut.key]
                try:
                    ds = fut.result()
                except Exception as err:
                    lost.append(f"chunk {first}: {type(err).__name__}: {err}")
                else:
                    store(first, count, ds)
                fut.release()
                nxt = submit()
                if nxt is not None:
                    queue.add(nxt)
        finally:
            client.cancel([f for f in started if not f.done()])
        if lost:
            raise SweepError(f"{len(lost)} chunks failed on the cluster (first: {lost[0]});"
                             " the others are saved: call again with the same arguments to"
                             " compute the rest")


def _resolved(scenario: Scenario, options: dict[str, Any]) -> Any:
    """The simulation settings of the study (``SimulationSpec``), checked."""
    from ..simulation.settings import Overrides, resolve_settings

    names = {f.name for f in fields(Overrides)}
    return resolve_settings(scenario, Overrides(**{k: v for k, v in options.items()
                                                   if k in names})).spec


def chunk_summaries(scenario: Scenario, obs: Any, count: int, seed0: int, first: int,
                    starts: RunStarts | None, options: dict[str, Any]) -> Any:
    """Simulate runs ``first .. first + count - 1`` (seeds ``seed0 ...``) and summarise them.

    A pure function of its arguments (what a Dask worker runs).

    Parameters
    ----------
    scenario, obs
        The scenario and its design.
    count : int
        Runs in the chunk.
    seed0 : int
        Seed of its first run.
    first : int
        Index of its first run in the study (the ``run`` coordinate).
    starts : RunStarts or None
        The chunk's per-run initial states (:meth:`RunStarts.rows`).
    options : dict
        Keyword arguments of :func:`multihop.simulate`.

    Returns
    -------
    xarray.Dataset
        The :data:`SUMMARIES` over ``run``.
    """
    from ..simulation import simulate

    spec = _resolved(scenario, options)
    xhat0 = np.zeros((scenario.p, scenario.n)) if spec.xhat0 is None else spec.xhat0
    seeds = seed0 + np.arange(count, dtype=np.int64)
    if starts is None:
        X0 = np.broadcast_to(spec.x0, (count, scenario.n))
        XH0 = np.broadcast_to(xhat0, (count, scenario.p, scenario.n))
        per_run: dict[str, Any] = {}
    else:
        X0, XH0 = starts.starts(spec.x0, xhat0, seeds)
        per_run = {"x0": X0, "xhat0": XH0}
    traj = simulate(scenario, obs, runs=count, seed=seed0, record="final",
                    **{**options, **per_run})
    e0 = X0[:, None, :] - XH0                             # (runs, p, n)
    return _summaries(traj, first, np.sqrt(np.einsum("rpn,rpn->r", e0, e0)))


def _summaries(traj: Any, first: int, initial: NDArray[np.float64]) -> Any:
    import xarray as xr

    err = traj.error_norm[:, -1]                       # (runs, p) at duration
    run = np.arange(first, first + err.shape[0], dtype=np.int64)
    total: NDArray[np.float64] = np.sqrt(np.sum(err * err, axis=1))
    return xr.Dataset(
        {"error": ("run", total), "error_per_agent": (("run", "agent"), err),
         "initial_error": ("run", np.asarray(initial, dtype=float)),
         "d_sup": ("run", np.asarray(traj.d_sup, dtype=float)),
         "w_sup": ("run", np.asarray(traj.w_sup, dtype=float)),
         "delivered": ("run", np.asarray(traj.messages_delivered, dtype=np.int64))},
        coords={"run": run, "agent": list(traj.names)},
        attrs={"format": RUNS_FORMAT, "seed": int(traj.seed)})


def store_progress(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """``(chunks on disk, chunks in all)`` of a store, or ``None`` where there is none.

    Examples
    --------
    >>> store_progress("no-such-folder") is None
    True
    """
    folder = Path(path)
    mfile = folder / "manifest.json"
    if not mfile.is_file():
        return None
    man = json.loads(mfile.read_text(encoding="utf-8"))
    firsts = range(0, int(man.get("runs", 0)), max(1, int(man.get("chunk", 1))))
    return sum((folder / _chunk_name(f)).is_file() for f in firsts), len(firsts)


def remove_store(path: str | os.PathLike[str]) -> None:
    """Delete a store: its manifest, chunks and stray temporary files, then the folder.

    Files the store did not write are left (and so is the folder then).

    Raises
    ------
    InvalidInputError
        ``path`` exists and is not a store (no ``manifest.json``).
    """
    import contextlib

    folder = Path(path)
    if not folder.exists():
        return
    if not (folder / "manifest.json").is_file():
        raise InvalidInputError(f"{str(folder)!r} is not a store of streamed runs (no"
                                " manifest.json): remove it yourself or give another path",
                                "path")
    for f in folder.iterdir():
        if f.is_file() and (f.name == "manifest.json" or f.name.startswith((".chunk-",
                            ".manifest.json.", "chunk-"))):
            f.unlink()
    with contextlib.suppress(OSError):
        folder.rmdir()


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
