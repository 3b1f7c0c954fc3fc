"""The ``multihop sweep`` and ``multihop sweep-plot`` commands (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError`
subclasses, which ``multihop.cli.main`` prints as one line on stderr with exit
status 2; an interrupted sweep (Ctrl-C) prints one line saying how to resume it
and exits with status 130 (the local workers never see the Ctrl-C:
:func:`multihop.sweeps.engine.sweep` starts them with SIGINT blocked).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path
from typing import Annotated, Any

import typer

from ..exceptions import Interrupted, InvalidInputError, MultihopError

__all__ = ["register", "sweep_cmd", "sweep_plot_cmd"]

VaryOpt = Annotated[list[str] | None, typer.Option(
    "--vary", help="Parameter to sweep: dotted.path=start:stop:count (inclusive, linear),"
                   " log:start:stop:count (geometric) or a,b,c (repeatable; the points are"
                   " all combinations).", show_default=False)]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Override a scenario value: dotted.path=value (repeatable).")]
InitialStatesOpt = Annotated[Path | None, typer.Option(
    "--initial-states", help="Per-run initial states: .npz with x0 (runs, n) and/or xhat0"
                             " (runs, p, n), or .csv with x0 (one run per line); run r starts"
                             " from row r.", show_default=False)]
SpreadOpt = Annotated[list[str] | None, typer.Option(
    "--initial-spread", help="Spread the initial states per run: name=law:scale, name x0,"
                             " xhat0 or error (x0 - xhat0_i), law normal or uniform, e.g."
                             " error=normal:0.5 (repeatable; drawn from each run's seed).",
    show_default=False)]


def sweep_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)],
    vary: VaryOpt = None,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Results file: .nc (NetCDF) or .zarr.",
        show_default=False)] = None,
    runs: Annotated[int, typer.Option(help="Monte Carlo runs per point.")] = 100,
    samples: Annotated[int, typer.Option(help="Samples of |e(t)| kept per run.")] = 200,
    scheduler: Annotated[str | None, typer.Option(
        help="Dask scheduler address (tcp://host:8786); default a local cluster; 'inline'"
             " runs without Dask.", show_default=False)] = None,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes of the local cluster (default: one per core).",
        show_default=False)] = None,
    chunk_runs: Annotated[int | None, typer.Option(
        help="Runs per task (default: at most 64, balanced).", show_default=False)] = None,
    max_memory: Annotated[str | None, typer.Option(
        help="Refuse a sweep whose results would exceed this, e.g. 2GB.",
        show_default=False)] = None,
    window: Annotated[float, typer.Option(
        help="Late window of the steady-state error, fraction of the duration.")] = 0.2,
    tolerance: Annotated[float, typer.Option(
        help="Settling threshold, relative to |e(0)|.")] = 0.01,
    seeds: Annotated[str, typer.Option(
        help="independent (a seed stream per point) or common (the same seeds at every"
             " point).")] = "independent",
    resume: Annotated[bool, typer.Option(
        "--resume", help="Finish an interrupted sweep (same definition) from <output>.parts/.")
    ] = False,
    force: Annotated[bool, typer.Option(
        "--force", help="Overwrite the output and discard an unfinished sweep.")] = False,
    keep_parts: Annotated[bool, typer.Option(
        "--keep-parts", help="Keep <output>.parts/ after writing the output.")] = False,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Check the sweep and print its size; compute nothing.")] = False,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print the summary (or, with --dry-run, the size) as JSON on stdout.")]
    = False,
    sets: SetOpt = None,
    store: Annotated[Path | None, typer.Option(
        "--store", help="Stream one study of --runs runs (no --vary; 10**6 and more) to this"
                        " folder: per-run summaries, one NetCDF file per chunk of --chunk-runs"
                        " (default 10000), resumable (--resume), in bounded memory; --samples,"
                        " --window, --tolerance and --seeds do not apply.",
        show_default=False)] = None,
    initial_states: InitialStatesOpt = None,
    initial_spread: SpreadOpt = None,
) -> None:
    """Monte Carlo sweep of scenario parameters on Dask (resumable), written as NetCDF."""
    from ..sweeps import SweepDefinition, sweep
    from ..sweeps.engine import UnfinishedSweepError
    from ..sweeps.values import format_bytes

    if store is not None:
        _stream_cmd(scenario, store, vary=vary, output=output, runs=runs,
                    chunk=chunk_runs, scheduler=scheduler, workers=workers, resume=resume,
                    force=force, dry_run=dry_run, json_out=json_out, sets=sets,
                    initial_states=initial_states, initial_spread=initial_spread)
        return
    if not vary:
        raise InvalidInputError("give at least one --vary dotted.path=values, e.g."
                                " --vary network.period=0.05:0.5:10", "vary")
    _check_set_vs_vary(sets, vary)
    if dry_run:
        defn = SweepDefinition.build(scenario, vary, runs=runs, samples=samples,
                                     chunk_runs=chunk_runs, overrides=sets or [],
                                     window=window, tolerance=tolerance, seeds=seeds,
                                     initial_states=initial_states,
                                     initial_spread=initial_spread)
        defn.check_memory(max_memory)
        plans = defn.plans()
        bad = Counter(p.status for p in plans)
        shape = " x ".join(f"{p.name} {len(p.values)}" for p in defn.parameters)
        ncert, cost = _certificate_cost(defn, plans)
        if json_out:
            _echo_json({"points": defn.points, "runs": defn.runs,
                        "parameters": {p.name: list(p.values) for p in defn.parameters},
                        "valid": bad["ok"], "invalid": defn.points - bad["ok"],
                        "tasks": ncert + bad["ok"] * len(defn.chunks()),
                        "certificates": ncert, "certificate_seconds": cost,
                        "estimated_bytes": defn.estimate_bytes()})
            return
        typer.echo(f"{defn.points} points ({shape}) x {defn.runs} runs:"
                   f" {bad['ok']} valid, {defn.points - bad['ok']} invalid;"
                   f" {ncert + bad['ok'] * len(defn.chunks())} tasks ({ncert} distinct"
                   f" certificates, about {cost:.2g} s of certificate work); results about"
                   f" {format_bytes(defn.estimate_bytes())}")
        return
    if output is None:
        raise InvalidInputError("give the results file with -o, e.g. -o sweep.nc", "output")
    start = time.perf_counter()
    _quiet_dask()
    try:
        ds = sweep(scenario, vary, runs=runs, samples=samples, output=output, resume=resume,
                   force=force, scheduler=scheduler, workers=workers, chunk_runs=chunk_runs,
                   overrides=sets or [], window=window, tolerance=tolerance, seeds=seeds,
                   max_memory=max_memory, keep_parts=keep_parts,
                   progress=sys.stderr.isatty(), initial_states=initial_states,
                   initial_spread=initial_spread)
    except UnfinishedSweepError as err:
        raise InvalidInputError(f"{str(err.folder)!r} holds an unfinished sweep: pass --resume to"
                                " finish it, or --force to discard it and start again",
                                "resume") from None
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: the finished tasks are kept in {output}.parts; run the"
                          " same command with --resume to finish the sweep") from None
    _summary(ds, output, time.perf_counter() - start, json_out)


def _stream_cmd(scenario: Path, store: Path, *, vary: list[str] | None, output: Path | None,
                runs: int, chunk: int | None, scheduler: str | None, workers: int | None,
                resume: bool, force: bool, dry_run: bool, json_out: bool,
                sets: list[str] | None, initial_states: Path | None,
                initial_spread: list[str] | None) -> None:
    """``multihop sweep SCENARIO --store DIR --runs N``: one streamed study."""
    from ..sweeps.stream import (
        DEFAULT_CHUNK,
        check_study,
        remove_store,
        store_progress,
        stream_runs,
    )
    from . import common

    if vary:
        raise InvalidInputError("--store streams one study of --runs runs of the scenario:"
                                " leave out --vary (sweep the points with -o instead)", "vary")
    if output is not None:
        raise InvalidInputError("--store writes the study to its folder; leave out -o",
                                "output")
    size = DEFAULT_CHUNK if chunk is None else chunk
    for name, value in (("--runs", runs), ("--chunk-runs", size)):
        if value < 1:
            raise InvalidInputError(f"`{name}` must be an integer >= 1; got {value}",
                                    name.lstrip("-").replace("-", "_"))
    sc = common.load(scenario, sets)
    if sc.simulation is None:
        raise InvalidInputError(f"{scenario}: the scenario has no [simulation] section; a"
                                " streamed study simulates it: add one (see `multihop example"
                                " paper`)", "simulation")
    _, starts = check_study(sc, runs=runs, chunk=size, scheduler=scheduler,
                            initial_states=initial_states, initial_spread=initial_spread)
    there = store_progress(store)
    if dry_run:
        chunks = -(-runs // size)
        if json_out:
            _echo_json({"store": str(store), "runs": runs, "chunks": chunks,
                        "on_disk": None if there is None else there[0]})
        else:
            typer.echo(f"a streamed study of {runs} runs in {chunks} chunks of {size} to"
                       f" {store}" + ("" if there is None else
                                      f" ({there[0]} of {there[1]} chunks on disk)"))
        return
    if there is not None and force:
        remove_store(store)
    elif there is not None and not resume:
        have, total = there
        raise InvalidInputError(
            f"{str(store)!r} holds a streamed study ({have} of {total} chunks done): pass"
            " --resume to finish it, or --force to discard it and start again", "resume")
    elif store.exists() and there is None and any(store.iterdir()):
        raise InvalidInputError(f"{str(store)!r} exists and is not a store of streamed runs:"
                                " give a new folder", "store")
    start = time.perf_counter()
    _quiet_dask()
    local = scheduler is None
    try:
        done = stream_runs(sc, runs=runs, chunk=size, path=store, seed=sc.simulation.seed,
                           scheduler="inline" if local and workers == 1 else scheduler,
                           workers=(workers or _cores()) if local and workers != 1 else None,
                           progress=sys.stderr.isatty(), initial_states=starts)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: the finished chunks are kept in {store}; run the same"
                          " command with --resume to finish the study") from None
    seconds = time.perf_counter() - start
    if json_out:
        _echo_json({"store": str(store), "runs": done.runs, "chunk": done.chunk,
                    "computed": done.computed, "resumed": done.skipped, "seconds": seconds})
    typer.echo(f"wrote {store}: {done.runs} runs in {done.computed + done.skipped} chunks"
               f" ({done.computed} computed, {done.skipped} found on disk) in {seconds:.1f} s",
               err=True)


def _cores() -> int:
    import os

    return os.cpu_count() or 1


def _check_set_vs_vary(sets: list[str] | None, vary: list[str]) -> None:
    """Refuse ``--set P=...`` with ``--vary P=...``: the sweep would replace the value."""
    from .common import set_keys

    fixed = set_keys(sets)
    for key, item in set_keys(vary).items():
        if key in fixed:
            raise InvalidInputError(
                f"--set {fixed[key]} and --vary {item} both give `{key}`: the sweep sets it at"
                f" every point, so the --set value would be ignored; drop --set {key}=... (or"
                " the --vary)", "vary")


def _certificate_cost(defn: Any, plans: Any) -> tuple[int, float]:
    """Distinct certificates of a sweep and their estimated cost (one design is built)."""
    from ..certificate import estimate_seconds
    from ..errordyn import error_dynamics
    from ..gains import design
    from ..sweeps.results import certificate_owners
    from ..sweeps.tasks import point_scenario

    owners = certificate_owners(plans)
    reps = [p for p in plans if p.status == "ok" and owners[p.index] == p.index]
    if not reps:
        return 0, 0.0
    try:
        first = point_scenario(defn.scenario, reps[0].assignments, defn.source)
        ed = error_dynamics(design(first))
        each = min(estimate_seconds(ed, "direct"), estimate_seconds(ed, "cascade"))
    except MultihopError:
        each = float("nan")
    return len(reps), each * len(reps)


def _quiet_dask() -> None:
    """Keep Dask's log lines (sockets, ports, closing workers) off the terminal: the
    summary line says what happened, and real failures reach the results as statuses."""
    import logging
    import warnings

    for name in ("distributed", "dask", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    warnings.filterwarnings("ignore", category=ResourceWarning)  # unclosed sockets at exit


def _echo_json(obj: Any) -> None:
    from ..io.summaries import dumps_json

    typer.echo(dumps_json(obj))


def _summary(ds: Any, output: Path, seconds: float, json_out: bool = False) -> None:
    from ..io.sweep_store import parameter_dims

    dims = parameter_dims(ds)
    status = ds["status"]
    counts = Counter(str(s) for s in status.values.ravel())
    shape = " x ".join(f"{d} {ds.sizes[d]}" for d in dims)
    parts = ", ".join(f"{n} {s}" for s, n in counts.most_common())
    if json_out:
        _echo_json({"output": str(output), "points": int(status.size), "runs": ds.sizes["run"],
                    "parameters": {d: ds[d].values.tolist() for d in dims},
                    "status": dict(counts), "seconds": seconds})
    typer.echo(f"wrote {output}: {status.size} points ({shape}) x"
               f" {ds.sizes['run']} runs in {seconds:.1f} s; {parts}", err=True)
    flat = status.stack(point=dims)
    for s in counts:
        if s == "ok":
            continue
        first = flat.where(flat == s, drop=True)
        where = {d: first[d].values[0] for d in dims}
        reason = str(ds["reason"].sel(where).values)
        at = ", ".join(f"{d} = {v}" for d, v in where.items())
        typer.echo(f"  {s} ({counts[s]} points), e.g. at {at}: {reason}", err=True)
    notes = dict.fromkeys(line for n in ds["notes"].values.ravel()
                          for line in str(n).split("\n") if line)
    for line in list(notes)[:3]:
        typer.echo(f"note: {line}", err=True)


def sweep_plot_cmd(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep results (.nc or .zarr).",
                                               show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the PNG files.")
                      ] = Path("."),
    x: Annotated[str | None, typer.Option(
        help="Swept parameter on the x axis (heat map, decay rate).", show_default=False)
    ] = None,
    y: Annotated[str | None, typer.Option(
        help="Swept parameter on the y axis of the heat map.", show_default=False)] = None,
    select: Annotated[list[str] | None, typer.Option(
        "--select", help="Show only these values of a swept parameter: name=value or"
                         " name=a,b,c (repeatable).")] = None,
) -> None:
    """Figures of a sweep: error envelopes vs the certified bound, steady-state heat map,
    decay rate."""
    from ..sweeps import load_sweep, save_figures

    ds = load_sweep(sweep_file)
    chosen = {}
    for item in select or []:
        name, eq, value = item.partition("=")
        if not eq or name.strip() not in ds.dims:
            raise InvalidInputError(f"cannot read --select {item!r}; write name=value with a"
                                    " swept parameter name", "select")
        kind = type(ds[name.strip()].values.flat[0].item())
        try:
            values = [kind(v.strip()) for v in value.split(",")]
        except ValueError as err:
            raise InvalidInputError(f"--select {item!r}: {err}", "select") from err
        chosen[name.strip()] = values[0] if len(values) == 1 else values
    for path in save_figures(ds, output, x=x, y=y, select=chosen or None):
        typer.echo(f"wrote {path}", err=True)


def register(app: typer.Typer) -> None:
    """Add ``sweep`` and ``sweep-plot`` to ``app`` (once; calling again changes nothing)."""
    have = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    if "sweep" not in have:
        app.command("sweep")(sweep_cmd)
    if "sweep-plot" not in have:
        app.command("sweep-plot")(sweep_plot_cmd)
