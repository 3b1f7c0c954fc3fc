"""Running a sweep: tasks on Dask, finished parts on disk, resuming.

Flow of :func:`sweep`
---------------------
1. Read and check the definition (:class:`SweepDefinition`) and the memory
   budget, and validate every point on the client (a few tenths of a
   millisecond each): nothing is computed for a bad request.
2. Open the store: with an output file ``out.nc`` the folder ``out.nc.parts/``
   holds ``manifest.json`` (the definition) and one ``.npz`` per finished task,
   each written atomically (:func:`multihop.io.atomic_write`) by the client as
   the result arrives. ``resume=True`` checks the manifest against the
   definition and skips the tasks whose part exists.
3. Submit the missing tasks (:mod:`multihop.sweeps.tasks`): one certificate
   per point, one simulation per chunk of runs. Dask retries a task whose
   exception escapes (``retries``; only ``MemoryError`` and ``OSError`` do) and
   reschedules a task whose worker died (up to
   ``distributed.scheduler.allowed-failures`` times, default 3). A task that
   still fails is not stored: the sweep stops with a :class:`SweepError`
   after the others and a resume computes it again.
4. Assemble the dataset from the parts (the same code path whether or not the
   sweep was interrupted, so a resumed sweep gives an identical dataset),
   write it atomically and remove the parts folder.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError, MultihopError
from ..io.files import check_output_path
from ..io.sweep_store import check_sweep_path, save_sweep
from ..model import Scenario
from .definition import SweepDefinition, grid_for
from .results import (
    assemble,
    certificate_owners,
    certify_name,
    chunk_name,
)
from .tasks import certify_point, simulate_chunk

__all__ = ["PARTS_FORMAT", "FolderStore", "MemoryStore", "SweepError", "UnfinishedSweepError",
           "check_scheduler", "local_cluster", "open_client", "progress_bar", "sweep"]

PARTS_FORMAT = "multihop-sweep-parts-1"


class SweepError(MultihopError, RuntimeError):
    """Tasks of a sweep could not be run (lost workers, an unreachable scheduler).

    Parameters
    ----------
    message : str
        What failed and what to do.
    """


class UnfinishedSweepError(InvalidInputError):
    """The parts folder holds an unfinished sweep and neither ``resume`` nor ``force`` was given.

    Parameters
    ----------
    folder : path-like
        The parts folder; kept as the attribute ``folder`` (the command line
        names its own flags from it).
    """

    def __init__(self, folder: Any) -> None:
        super().__init__(f"{str(folder)!r} holds an unfinished sweep: pass resume=True to"
                         " finish it, or force=True to discard it and start again", "resume")
        self.folder = folder

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.folder,)


@dataclass(frozen=True)
class Task:
    """One unit of work: its part name, the function and its arguments."""

    name: str
    fn: Callable[..., dict[str, Any]]
    args: tuple[Any, ...]


class MemoryStore:
    """Parts kept in memory (a sweep without an output file)."""

    def __init__(self) -> None:
        self._parts: dict[str, dict[str, NDArray[Any]]] = {}

    def has(self, name: str) -> bool:
        """Whether part ``name`` is stored."""
        return name in self._parts

    def put(self, name: str, arrays: Mapping[str, Any]) -> None:
        """Store part ``name``."""
        self._parts[name] = {k: np.asarray(v) for k, v in arrays.items()}

    def get(self, name: str) -> dict[str, NDArray[Any]]:
        """Part ``name``."""
        return self._parts[name]

    def remove(self) -> None:
        """Forget every part."""
        self._parts.clear()


class FolderStore:
    """Parts in a folder: ``manifest.json`` and one ``NAME.npz`` per finished task."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    @classmethod
    def open(cls, folder: Path, defn: SweepDefinition, *, resume: bool,
             force: bool) -> FolderStore:
        """Start a new parts folder, or reopen one to resume after checking its manifest.

        Raises
        ------
        InvalidInputError
            An unfinished sweep in the folder without ``resume`` or ``force``,
            or a manifest that differs from ``defn``.
        """
        store = cls(folder)
        manifest = folder / "manifest.json"
        if folder.exists() and not resume:
            if not force:
                raise UnfinishedSweepError(folder)
            store.remove()
        if folder.exists() and not manifest.exists() and not any(folder.glob("*.npz")):
            store.remove()  # stopped before its manifest was written: nothing to keep
        if folder.exists():
            try:
                stored = json.loads(manifest.read_text())
            except (OSError, json.JSONDecodeError) as err:
                raise InvalidInputError(
                    f"cannot resume from {str(folder)!r}: unreadable manifest ({err}); start"
                    " again with force=True", "resume") from err
            if stored.get("format") != PARTS_FORMAT:
                raise InvalidInputError(f"cannot resume from {str(folder)!r}: not a sweep"
                                        " parts folder", "resume")
            diff = defn.differences(stored.get("definition", {}))
            if diff:
                raise InvalidInputError(
                    f"cannot resume from {str(folder)!r}: it was started with another"
                    f" definition (different {', '.join(diff)}); rerun with the same scenario,"
                    " `vary`, `overrides`, `runs`, `samples` and `chunk_runs`, or start again"
                    " with force=True", "resume")
            return store
        folder.mkdir()
        from ..io import atomic_write

        text = json.dumps({"format": PARTS_FORMAT, "definition": defn.to_dict()}, indent=1)
        def write(p: Path) -> None:
            p.write_text(text + "\n")

        atomic_write(manifest, write)
        return store

    def _path(self, name: str) -> Path:
        return self.folder / f"{name}.npz"

    def has(self, name: str) -> bool:
        """Whether part ``name`` is stored."""
        return self._path(name).is_file()

    def put(self, name: str, arrays: Mapping[str, Any]) -> None:
        """Write part ``name`` atomically."""
        from ..io import atomic_write

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

        atomic_write(self._path(name), write)

    def get(self, name: str) -> dict[str, NDArray[Any]]:
        """Read part ``name``.

        Raises
        ------
        SweepError
            If the part is missing or unreadable.
        """
        try:
            with np.load(self._path(name), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise SweepError(f"part {str(self._path(name))!r} is missing or unreadable ({err});"
                             " delete it and resume to compute it again") from err

    def remove(self) -> None:
        """Delete the manifest, the parts and stray temporary files, then the folder."""
        if not self.folder.is_dir():
            return
        for f in self.folder.iterdir():
            if f.is_file() and (f.name == "manifest.json" or f.suffix in (".npz", ".json")
                                or f.name.startswith(".")):
                f.unlink()
        with contextlib.suppress(OSError):  # files of someone else: leave them
            self.folder.rmdir()


Store = MemoryStore | FolderStore


def _tasks(defn: SweepDefinition, plans: Sequence[Any], grid: NDArray[np.float64],
           ) -> list[Task]:
    base, src = defn.scenario, defn.source
    certs, sims = [], []
    owners = certificate_owners(plans)
    for p in plans:
        if p.status != "ok":
            continue
        if owners[p.index] == p.index:  # one certificate per distinct design
            certs.append(Task(certify_name(p.index), certify_point, (base, p.assignments, src)))
        for c, a, b in defn.chunks():
            starts = None if defn.initial is None else defn.initial.rows(a, b)
            sims.append(Task(chunk_name(p.index, c), simulate_chunk,
                             (base, p.assignments, src, p.seed + a, b - a, grid, defn.window,
                              defn.tolerance, starts)))
    return certs + sims  # the long certificates first


@contextmanager
def progress_bar(enabled: bool, total: int, label: str = "sweep", unit: str = "tasks",
                 ) -> Iterator[Callable[..., None]]:
    """A :mod:`rich` progress bar on stderr; yields ``advance(k=1)`` (a no-op when off)."""
    if not enabled or total == 0:
        yield lambda k=1: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=Console(stderr=True),
                  transient=True) as bar:
        task = bar.add_task(label, total=total)
        yield lambda k=1: bar.advance(task, k)


def local_cluster(workers: int) -> Any:
    """A local Dask cluster of ``workers`` single-threaded processes, quiet, without a
    dashboard, and with the scheduler's HTTP server on a free port.

    Dask's scheduler serves HTTP on port 8787 even without a dashboard; a second cluster on
    the same machine (another sweep, a Jupyter session, a parallel test) would find it taken
    and warn. Here the port is the operating system's choice.

    Parameters
    ----------
    workers : int
        Number of worker processes.

    Returns
    -------
    distributed.LocalCluster
        A started cluster; close it (or use it as a context manager) when done.
    """
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"},
                        silence_logs=logging.ERROR)


@contextmanager
def open_client(scheduler: Any, workers: int | None) -> Iterator[Any]:
    """A Dask client: ``scheduler`` itself (a ``Client``), one connected to an address, or
    a local cluster of ``workers`` single-threaded processes (``scheduler=None``), started
    with Ctrl-C held back from the workers and closed on exit.

    Raises
    ------
    SweepError
        An unreachable scheduler.
    """
    from distributed import Client

    if isinstance(scheduler, Client):
        yield scheduler
        return
    if isinstance(scheduler, str):
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as err:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler!r} ({err}); start"
                             " one (see docs/sweeps.md) or leave `scheduler` out for a local"
                             " cluster") from err
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with _ctrl_c_held() as release, local_cluster(n) as cluster:
        release()  # a Ctrl-C pressed while the workers started arrives here
        with Client(cluster) as client:
            yield client




@contextmanager
def _ctrl_c_held() -> Iterator[Callable[[], None]]:
    """Hold Ctrl-C (SIGINT) back while the local workers start; yield the release.

    Ctrl-C reaches every process of the terminal's group. Left alone, each
    worker dies of it with a traceback (60 to 90 lines for a few workers)
    before this process says one line and closes the cluster, which stops the
    workers anyway. Blocking SIGINT in this thread while the cluster starts
    makes its event-loop thread, and so every worker process it spawns, keep
    SIGINT blocked for good (a signal mask survives ``fork`` and ``exec``):
    the workers never see it. Here it is only held: a Ctrl-C pressed meanwhile
    arrives as ``KeyboardInterrupt`` at ``release()``.
    """
    import signal
    import threading

    if not hasattr(signal, "pthread_sigmask") or \
            threading.current_thread() is not threading.main_thread():
        yield lambda: None               # Windows, or not the thread that gets Ctrl-C
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # its first start unblocks SIGINT again: start it first
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    held = [True]

    def release() -> None:
        if held[0]:
            held[0] = False
            signal.pthread_sigmask(signal.SIG_SETMASK, before)

    try:
        yield release
    finally:
        release()


def _run_dask(tasks: Sequence[Task], store: Store, scheduler: Any, workers: int | None,
              retries: int, tick: Callable[..., None]) -> list[tuple[str, str]]:
    from distributed import as_completed

    lost: list[tuple[str, str]] = []
    with open_client(scheduler, workers) as client:
        token = uuid.uuid4().hex[:8]
        futures = [client.submit(t.fn, *t.args, key=f"multihop-{t.name}-{token}",
                                 retries=retries, pure=False) for t in tasks]
        names = {f.key: t.name for f, t in zip(futures, tasks, strict=True)}
        try:
            for fut in as_completed(futures):
                # result() waits again if the value was lost with its worker and is being
                # recomputed; it raises the task's error once Dask has given up on it
                try:
                    result = fut.result()
                except Exception as err:
                    lost.append((names[fut.key], f"{type(err).__name__}: {err}"))
                else:
                    store.put(names[fut.key], result)
                fut.release()
                tick()
        finally:
            client.cancel([f for f in futures if not f.done()])
    return lost


def _run_inline(tasks: Sequence[Task], store: Store, tick: Callable[..., None]) -> None:
    for t in tasks:
        store.put(t.name, t.fn(*t.args))
        tick()


def check_scheduler(scheduler: Any) -> None:
    """Refuse a ``scheduler`` that is not ``None``, ``"inline"``, an address or a ``Client``."""
    if scheduler is None or scheduler == "inline":
        return
    if isinstance(scheduler, str):
        if "://" not in scheduler and ":" not in scheduler:
            raise InvalidInputError.at_field(
                f"= {scheduler!r} is not an address; give tcp://host:8786, a"
                " dask.distributed.Client, 'inline' or nothing (a local cluster)", "scheduler")
        return
    from distributed import Client

    if not isinstance(scheduler, Client):
        raise InvalidInputError.at_field(f"must be an address, a dask.distributed.Client or"
                                f" 'inline'; got {type(scheduler).__name__}", "scheduler")


def _parts_folder(output: Path) -> Path:
    return output.with_name(output.name + ".parts")


def sweep(
    scenario: Scenario | str | os.PathLike[str] | Mapping[str, Any],
    vary: Mapping[str, Any] | Sequence[str],
    *,
    runs: int = 100,
    samples: int = 200,
    output: str | os.PathLike[str] | None = None,
    resume: bool = False,
    force: bool = False,
    scheduler: Any = None,
    workers: int | None = None,
    chunk_runs: int | None = None,
    overrides: Sequence[str] = (),
    window: float = 0.2,
    tolerance: float = 0.01,
    seeds: str = "independent",
    max_memory: int | str | None = None,
    retries: int = 2,
    keep_parts: bool = False,
    progress: bool = False,
    initial_states: Any = None,
    initial_spread: Sequence[str] | Mapping[str, str] | None = None,
) -> Any:
    """Monte Carlo sweep of scenario parameters on Dask, resumable.

    Parameters
    ----------
    scenario : Scenario, path or mapping
        See :meth:`SweepDefinition.build` (a file keeps the design defaults
        following a varied period or rate; a ``Scenario`` has them resolved).
    vary : mapping or sequence of str
        Path -> values, e.g. ``{"network.period": "0.05:0.5:10",
        "simulation.timing.loss": [0, 0.1, 0.3]}``; values as in
        :func:`multihop.sweeps.definition.parse_values` (``start:stop:count``,
        ``log:start:stop:count``, ``a,b,c`` or a sequence).
    runs : int
        Monte Carlo runs per point.
    samples : int
        Length of the common time grid of ``error_norm``.
    output : path, optional
        ``.nc`` (NetCDF, h5netcdf) or ``.zarr``; finished tasks are kept in
        ``<output>.parts/`` until the file is written. ``None``: only return
        the dataset (nothing is kept if the sweep stops).
    resume : bool
        Finish the sweep in ``<output>.parts/`` (same definition required);
        without parts it starts afresh.
    force : bool
        Overwrite ``output`` and discard an unfinished sweep.
    scheduler : None, str or dask.distributed.Client
        ``None``: a local cluster of ``workers`` processes (default: one per
        core), started and closed here; ``"tcp://host:8786"`` or a ``Client``:
        an existing cluster; ``"inline"``: no Dask, one task after another in
        this process (debugging).
    workers : int, optional
        Processes of the local cluster.
    chunk_runs : int, optional
        Runs per task (default: at most 64, balanced).
    overrides : sequence of str
        ``path=value`` settings of the base scenario (``--set``).
    window : float
        Late window of the steady-state statistics, fraction of the duration.
    tolerance : float
        Settling threshold relative to ``|e(0)|``.
    seeds : {"independent", "common"}
        Seeds per point (:func:`multihop.sweeps.definition.point_seed`).
    max_memory : int or str, optional
        Refuse a sweep whose results would exceed this (``"2GB"``).
    retries : int
        Dask retries of a task whose exception escapes (``MemoryError``,
        ``OSError``).
    keep_parts : bool
        Keep ``<output>.parts/`` after writing ``output``.
    progress : bool
        Show a progress bar (:mod:`rich`) on stderr.
    initial_states : path or InitialStates, optional
        Per-run initial states: run ``r`` of every point starts from row ``r``
        (``.npz`` with ``x0`` ``(runs, n)`` and/or ``xhat0`` ``(runs, p, n)``,
        or ``.csv`` with ``x0``; :mod:`multihop.io.initial_states`).
    initial_spread : sequence of str, optional
        Per-run spreads of the initial states, ``name=law:scale`` (``x0``,
        ``xhat0`` or ``error``; ``normal`` or ``uniform``), drawn from each
        run's seed (:mod:`multihop.sweeps.initial`).

    Returns
    -------
    xarray.Dataset
        See :mod:`multihop.sweeps.results`.

    Raises
    ------
    InvalidInputError
        A bad request, found before any work: unknown path, malformed or
        empty range, value of the wrong type, memory budget exceeded, an
        existing output or unfinished sweep, a resume with another definition.
    SweepError
        Tasks lost on the cluster (the finished ones are kept; resume), or an
        unreachable scheduler.

    Notes
    -----
    Points where the scenario is invalid, the network is not detectable at
    the rate or a computation fails are recorded with their ``status`` and
    ``reason``; they do not stop the sweep.

    Examples
    --------
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> from multihop import SimulationSpec
    >>> sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
    ...               (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
    ...               Network((("a", "b"), ("b", "a")), 0.1), DesignSpec(1.0),
    ...               simulation=SimulationSpec(2.0, [1.0, 0.0]))
    >>> ds = sweep(sc, {"simulation.timing.loss": [0.0, 0.5]}, runs=3, samples=5,
    ...            scheduler="inline")
    >>> dict(ds.sizes)
    {'loss': 2, 'run': 3, 'time': 5}
    >>> ds["status"].values.tolist()
    ['ok', 'ok']
    """
    defn = SweepDefinition.build(scenario, vary, runs=runs, samples=samples,
                                 chunk_runs=chunk_runs, overrides=overrides, window=window,
                                 tolerance=tolerance, seeds=seeds,
                                 initial_states=initial_states, initial_spread=initial_spread)
    defn.check_memory(max_memory)
    check_scheduler(scheduler)
    for name, value, low in (("retries", retries, 0), ("workers", workers, 1)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < low):
            raise InvalidInputError.at_field(f"must be an integer >= {low}; got {value!r}",
                                    name)
    out = check_sweep_path(output) if output is not None else None
    store: Store
    if out is None:
        if resume:
            raise InvalidInputError.at_field("needs an output file (its parts folder holds the"
                                    " finished tasks)", "resume")
        store = MemoryStore()
    else:
        parts = _parts_folder(out)
        if out.exists() and not force and not (resume and parts.exists()):
            if not resume:
                check_output_path(out, force=False, folder_output=out.suffix == ".zarr")
            raise InvalidInputError(
                f"{str(out)!r} exists and there is no unfinished sweep ({parts.name}) to"
                " resume: it is complete; pass force=True to compute it again", "force")
    plans = defn.plans()
    grid = grid_for(plans, defn.samples)
    fresh = out is not None and not _parts_folder(out).exists()
    if out is not None:
        store = FolderStore.open(_parts_folder(out), defn, resume=resume, force=force)
    tasks = _tasks(defn, plans, grid)
    todo = [t for t in tasks if not store.has(t.name)]
    lost: list[tuple[str, str]] = []
    try:
        with progress_bar(progress, len(todo)) as tick:
            if scheduler == "inline":
                _run_inline(todo, store, tick)
            elif todo:
                lost = _run_dask(todo, store, scheduler, workers, retries, tick)
    except BaseException:
        if fresh and isinstance(store, FolderStore) and not any(store.folder.glob("*.npz")):
            store.remove()  # nothing was finished: leave no folder to resume from
        raise
    if lost:
        where = (f"the {len(todo) - len(lost)} finished ones are saved in"
                 f" {str(_parts_folder(out))!r}: run the same sweep with resume=True to"
                 " compute the rest" if out is not None else "run the sweep again")
        raise SweepError(f"{len(lost)} of {len(todo)} tasks failed on the cluster (first:"
                         f" {lost[0][0]}: {lost[0][1]}); {where}")
    ds = assemble(defn, plans, grid, store)
    if out is not None:
        save_sweep(ds, out)
        if not keep_parts:
            store.remove()
    return ds
