"""The ``multihop run``, ``replay`` and ``agent`` commands (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError` /
``ValueError`` subclasses, which ``multihop.cli.main`` prints as one line on
stderr with exit status 2. Ctrl-C stops the processes and exits with 130.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from .exceptions import InvalidInputError, MultihopError

__all__ = ["ReplayMismatchError", "agent_cmd", "register", "replay_cmd", "run_cmd"]

#: the replay must match the live estimates to this relative difference
REPLAY_TOLERANCE = 1e-6

SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Override a scenario value: dotted.path=value (repeatable).")]
DesignOpt = Annotated[Path | None, typer.Option(
    "--design", help="Use this design JSON (default: design the scenario).", show_default=False)]
BasePortOpt = Annotated[int | None, typer.Option(
    "--base-port", help="Agent k listens on UDP port base-port + k, the plant on base-port + p"
                        " [default: 47000].", show_default=False)]
KeyOpt = Annotated[Path | None, typer.Option(
    "--key-file", help="Shared key file: every datagram carries an HMAC-SHA256 tag.",
    show_default=False)]
SampleOpt = Annotated[float | None, typer.Option(
    "--sample-period", help="Sensor sampling and observer step (divides the period)"
                            " [default: runtime.sample_period or period / 100].",
    show_default=False)]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")]


class ReplayMismatchError(MultihopError, ValueError):
    """The replay does not reproduce the live estimates."""


def _check_out(path: Path, force: bool, suffixes: tuple[str, ...] = (".npz", ".nc")) -> None:
    if path.suffix.lower() not in suffixes:
        raise InvalidInputError(f"cannot write {str(path)!r}: use a {' or '.join(suffixes)}"
                                " file name", "output")
    from .io.files import check_output_path

    check_output_path(path, force=force)


def _setup(scenario: Path, design_file: Path | None, sets: list[str] | None):
    from .gains import design as make_design
    from .io import load_design
    from .runtime import load_runtime_scenario

    sc, table = load_runtime_scenario(scenario, sets or [])
    obs = load_design(design_file, sc) if design_file is not None else make_design(sc)
    return sc, table, obs


def _initial(sc):
    if sc.simulation is None:
        raise InvalidInputError(
            f"scenario {sc.name!r} has no [simulation] section: the plant needs x0 (add"
            " [simulation] with x0, or --set 'simulation.x0=[...]' --set"
            " simulation.duration=1)", "simulation.x0")
    spec = sc.simulation.resolved(period=sc.network.period, n=sc.n, names=sc.names)
    return np.asarray(spec.x0, dtype=float), np.asarray(spec.xhat0, dtype=float)


def run_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.", show_default=False)],
    duration: Annotated[float, typer.Option(
        "--duration", help="Seconds of real time to run.", show_default=False)],
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Live trace to write: .npz or .nc.", show_default=False)],
    design_file: DesignOpt = None,
    base_port: BasePortOpt = None,
    loss: Annotated[float, typer.Option("--loss", help="Drop each estimate with this"
                                                       " probability.")] = 0.0,
    delay: Annotated[float, typer.Option("--delay", help="Delay each estimate by this many"
                                                         " seconds.")] = 0.0,
    jitter: Annotated[float, typer.Option(
        "--jitter", help="Vary the delay uniformly by +- this many seconds.")] = 0.0,
    fault: Annotated[list[str] | None, typer.Option(
        "--fault", help="AGENT:START-STOP: kill that agent's process at START and restart it"
                        " at STOP (seconds; repeatable).")] = None,
    key_file: KeyOpt = None,
    sample_period: SampleOpt = None,
    restart: Annotated[str, typer.Option(
        "--restart", help="checkpoint (the last estimate recorded) | zero (the initial"
                          " estimate): how a restarted agent starts.")] = "checkpoint",
    keep_run: Annotated[Path | None, typer.Option(
        "--keep-run", help="Keep the processes' records and logs in this folder.",
        show_default=False)] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the injected loss and"
                                                     " jitter.")] = 0,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Run plant and agents as processes exchanging UDP datagrams on 127.0.0.1, in real time."""
    from .runtime import LiveRunError, RuntimeConfig, load_key, parse_fault, run_live

    _check_out(output, force)
    sc, table, obs = _setup(scenario, design_file, sets)
    x0, xhat0 = _initial(sc)
    cfg = RuntimeConfig.build(sc, table, base_port=base_port, loopback=True, duration=duration,
                              loss=loss, delay=delay, jitter=jitter, seed=seed,
                              key=load_key(key_file), sample_period=sample_period)
    faults = [parse_fault(f, sc, duration) for f in fault or []]
    start = time.perf_counter()
    try:
        live = run_live(sc, obs, cfg, x0=x0, xhat0=xhat0, faults=faults, restart=restart,
                        keep=keep_run)
    except LiveRunError as err:
        if err.trace is not None:
            err.trace.save(output, force=True)
            raise LiveRunError(f"{err} (wrote what was recorded to {output})") from None
        raise
    except KeyboardInterrupt:
        typer.echo("interrupted: the processes were stopped", err=True)
        raise typer.Exit(130) from None
    live.save(output, force=True)
    tr, t = live.trajectory, live.trace
    e = tr.run(0).stacked_error_norm
    rejected = int(np.sum(t["reject_count"]))
    typer.echo(f"wrote {output}: {sc.p} agents, {duration:g} s in"
               f" {time.perf_counter() - start:.1f} s wall, {tr.t.size} records,"
               f" {t['msg_sender'].size} messages ({int(t['msg_lost'].sum())} not applied),"
               f" {rejected} datagrams rejected; stacked error {e[0]:.3g} -> {e[-1]:.3g}",
               err=True)


def replay_cmd(
    live_file: Annotated[Path, typer.Argument(help="Live trace from `multihop run`.",
                                              show_default=False)],
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Replayed trajectory to write: .npz or .nc.",
        show_default=False)],
    plot: Annotated[Path | None, typer.Option(
        "--plot", help="Figure overlaying live and replayed error norms (.png, .pdf ...).",
        show_default=False)] = None,
    force: ForceOpt = False,
) -> None:
    """Recompute a live run from its trace with the simulator's flow and jump; compare."""
    from .runtime import load_live, replay

    _check_out(output, force)
    if plot is not None:
        from .io.files import check_output_path
        from .plotting import figure_format

        figure_format(plot)
        check_output_path(plot, force=force)
    live = load_live(live_file)
    res = replay(live)
    res.trace.save(output, force=True)
    msg = (f"wrote {output}: replayed {res.steps} steps; live vs replay max relative difference"
           f" {res.max_rel_error:.3g}, message contents {res.content_error:.3g}")
    if plot is not None:
        import matplotlib.pyplot as plt

        from .plotting import save_figure
        from .runtime.plots import plot_replay

        fig = plot_replay(live.trajectory, res.trace.trajectory)
        try:
            save_figure(fig, plot, force=True)
        finally:
            plt.close(fig)
        msg += f"; figure {plot}"
    typer.echo(msg, err=True)
    worst = max(res.max_rel_error, 0.0 if math.isnan(res.content_error) else res.content_error)
    if not worst <= REPLAY_TOLERANCE:
        raise ReplayMismatchError(
            f"the replay differs from the live run by {worst:.3g} (relative), more than"
            f" {REPLAY_TOLERANCE:g}: the deployment did not run the designed observer")


def agent_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (its [runtime] table"
                                                  " gives the addresses).", show_default=False)],
    name: Annotated[str, typer.Option("--name", help="The agent to run.", show_default=False)],
    duration: Annotated[float, typer.Option(
        "--duration", help="Seconds to run from the start.", show_default=False)],
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="The agent's record (.npz).", show_default=False)],
    design_file: DesignOpt = None,
    base_port: BasePortOpt = None,
    key_file: KeyOpt = None,
    sample_period: SampleOpt = None,
    start_at: Annotated[float | None, typer.Option(
        "--start-at", help="Unix time of the start (rounded up to a multiple of the period;"
                           " default: the next one after now + 1 s). Exchanges fall on"
                           " multiples of the period of the wall clock either way.",
        show_default=False)] = None,
    samples: Annotated[Path | None, typer.Option(
        "--samples", help="Read the sensor from a recorded .npz (arrays t, y) instead of the"
                          " plant process.", show_default=False)] = None,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Run one agent alone (its own machine): the addresses come from [runtime]."""
    from .runtime import RuntimeConfig, load_key
    from .runtime.agent import AgentNode
    from .runtime.observer import LocalObserver
    from .simulation.engine import ObserverMatrices

    _check_out(output, force, (".npz",))
    sc, table, obs = _setup(scenario, design_file, sets)
    if name not in sc.index:
        raise InvalidInputError(f"--name {name!r}: no such agent; agents are"
                                f" {', '.join(sc.names)}", "name")
    _, xhat0 = _initial(sc)
    i = sc.index[name]
    cfg = RuntimeConfig.build(sc, table, base_port=base_port, duration=duration,
                              key=load_key(key_file), sample_period=sample_period)
    cfg = cfg.with_start(time.time() + 1.0 if start_at is None else start_at)
    sensor = _recorded_sensor(samples, sc.agents[i].m) if samples is not None else None
    node = AgentNode(LocalObserver(ObserverMatrices.from_design(obs), i), cfg, output, 0,
                     xhat0[i], sensor)
    typer.echo(f"agent {name} on {cfg.agents[i][0]}:{cfg.agents[i][1]}, start at Unix time"
               f" {cfg.start:.3f}, {cfg.steps} steps of {cfg.step:g} s", err=True)
    try:
        code = asyncio.run(node.run(cfg.agents[i], 0))
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    except OSError as err:
        raise InvalidInputError(f"cannot listen on {cfg.agents[i]}: {err}", "runtime.agents") \
            from err
    rec = node.record
    assert rec is not None
    offsets: dict[int, float] = {}
    for j, _, stamp, recv in rec.received:
        offsets[j] = min(offsets.get(j, math.inf), recv - stamp)
    for j, o in offsets.items():
        typer.echo(f"clock offset + latency from {sc.names[j]}: {o * 1e3:.3f} ms (minimum)",
                   err=True)
    typer.echo(f"wrote {output}: {len(rec.steps)} steps, {len(rec.jumps)} jumps, status"
               f" {rec.status}, rejected {node.rejections.as_dict()}", err=True)
    if code:
        raise typer.Exit(code)


def _recorded_sensor(path: Path, m: int):
    try:
        with np.load(path, allow_pickle=False) as z:
            t, y = np.asarray(z["t"], dtype=float), np.asarray(z["y"], dtype=float)
    except (OSError, ValueError, KeyError) as err:
        raise InvalidInputError(f"--samples {str(path)!r}: need an .npz with arrays t (S,)"
                                f" and y (S, m_i) ({err})", "samples") from err
    y = y.reshape(t.size, -1)
    if y.shape[1] != m or t.size == 0 or np.any(np.diff(t) < 0):
        raise InvalidInputError(f"--samples {str(path)!r}: y must be ({t.size}, {m}) with t"
                                " non-decreasing", "samples")

    def sensor(now: float) -> np.ndarray:
        return y[max(0, int(np.searchsorted(t, now, side="right")) - 1)]

    return sensor


def register(app: typer.Typer) -> None:
    """Add ``run``, ``replay`` and ``agent`` to ``app`` (once)."""
    have = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    for name, fn in (("run", run_cmd), ("replay", replay_cmd), ("agent", agent_cmd)):
        if name not in have:
            app.command(name)(fn)
