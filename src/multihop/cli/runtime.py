"""The ``multihop run``, ``replay``, ``agent`` and ``merge`` commands (wired by :func:`register`).

Thin like :mod:`multihop.cli`: errors are :class:`~multihop.exceptions.MultihopError`
subclasses, which ``multihop.cli.main`` prints as one line on stderr with exit
status 2. Ctrl-C stops the processes, prints one line and exits with 130.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from ..exceptions import Interrupted, InvalidInputError, MultihopError

__all__ = ["ReplayMismatchError", "agent_cmd", "merge_cmd", "register", "replay_cmd",
           "run_cmd"]

#: the replay must match the live estimates to this relative difference
REPLAY_TOLERANCE = 1e-6

SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Override a scenario value: dotted.path=value (repeatable).")]
DesignOpt = Annotated[Path | None, typer.Option(
    "--design", help="Use this design JSON (default: design the scenario).", show_default=False)]
BasePortOpt = Annotated[int | None, typer.Option(
    "--base-port", help="Agent k listens on UDP port base-port + k [default: 27000].",
    show_default=False)]
KeyOpt = Annotated[Path | None, typer.Option(
    "--key-file", help="Shared key file: every datagram carries an HMAC-SHA256 tag"
                       " [default: a fresh random key for this run].", show_default=False)]
InsecureOpt = Annotated[bool, typer.Option(
    "--insecure", help="No authentication: anyone who can reach the ports can inject"
                       " estimates.")]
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
    from ..io.files import check_output_path

    check_output_path(path, force=force)


def _check_not_input(source: Path, target: Path, flag: str) -> None:
    """Refuse an output that is the input file itself (``--force`` would destroy it)."""
    if source.exists() and target.exists() and source.resolve() == target.resolve():
        raise InvalidInputError(f"{flag} {str(target)!r} is the live trace being replayed:"
                                " writing it would destroy the input; choose another file",
                                "output")


def _check_duration(duration: float) -> None:
    if not (math.isfinite(duration) and duration > 0):
        raise InvalidInputError(f"--duration must be a number of seconds > 0; got {duration:g}"
                                " (the agents run that long in real time, e.g. --duration 5)",
                                "duration")


def _setup(scenario: Path, design_file: Path | None, sets: list[str] | None):
    from ..gains import design as make_design
    from ..io import load_design
    from ..runtime import load_runtime_scenario

    sc, table = load_runtime_scenario(scenario, sets or [])
    obs = load_design(design_file, sc) if design_file is not None else make_design(sc)
    if design_file is not None:
        from .common import warn_if_not_triangular

        warn_if_not_triangular(obs)  # run as stored; certificates refuse it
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
    seed: Annotated[int | None, typer.Option(
        "--seed", help="Seed of the plant's disturbances and of the injected loss and jitter"
                       " [default: simulation.seed].", show_default=False)] = None,
    agents_per_process: Annotated[int | None, typer.Option(
        "--agents-per-process", help="Agents per process, run by one scheduler task (one"
                                     " wake-up per event instant for all of them), each with"
                                     " its own socket and clock [default: about two"
                                     " processes per core].", show_default=False)] = None,
    insecure: InsecureOpt = False,
    hosts: Annotated[Path | None, typer.Option(
        "--hosts", help="TOML map [agents] name = 'host:port': the addresses the agents bind"
                        " (addresses of this machine, e.g. loopback aliases 127.0.0.x).",
        show_default=False)] = None,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Run the agents as processes exchanging UDP datagrams on this machine, in real time."""
    from ..runtime import LiveRunError, RuntimeConfig, parse_fault, run_live
    from ..runtime.config import load_hosts

    _check_duration(duration)
    _check_out(output, force)
    sc, table, obs = _setup(scenario, design_file, sets)
    x0, xhat0 = _initial(sc)
    cfg = RuntimeConfig.build(sc, table, base_port=base_port, loopback=True, duration=duration,
                              loss=loss, delay=delay, jitter=jitter,
                              seed=_seed(sc, seed), key=_key(key_file, insecure),
                              sample_period=sample_period,
                              hosts=load_hosts(hosts, sc) if hosts is not None else None)
    faults = [parse_fault(f, sc, duration) for f in fault or []]
    start = time.perf_counter()
    try:
        live = run_live(sc, obs, cfg, x0=x0, xhat0=xhat0, faults=faults, restart=restart,
                        keep=keep_run, agents_per_process=agents_per_process)
    except LiveRunError as err:
        if err.trace is not None:
            err.trace.save(output, force=True)
            raise LiveRunError(f"{err} (wrote what was recorded to {output})") from None
        raise
    except KeyboardInterrupt:  # main prints the one line and exits with 130
        raise Interrupted("interrupted: the agents' processes were stopped; nothing was"
                          f" written to {output}") from None
    live.save(output, force=True)
    tr, t = live.trajectory, live.trace
    e = tr.run(0).stacked_error_norm
    rejected = int(np.sum(t["reject_count"]))
    typer.echo(f"wrote {output}: {sc.p} agents, {duration:g} s in"
               f" {time.perf_counter() - start:.1f} s wall, {tr.t.size} records,"
               f" {t['msg_sender'].size} messages ({int(t['msg_lost'].sum())} not applied),"
               f" {rejected} datagrams rejected; stacked error {e[0]:.3g} -> {e[-1]:.3g}",
               err=True)
    typer.echo(_exchange_summary(t), err=True)
    typer.echo(_traffic_summary(sc, cfg, t, duration), err=True)


def _traffic_summary(sc, cfg, t: dict, duration: float) -> str:
    """Measured estimate traffic against the protocol's figure (the one `compare` reports)."""
    from ..runtime.codec import estimate_bits_per_second, wire_bytes

    measured = 8.0 * float(np.sum(t["count_estimate_bytes"])) / duration if duration else 0.0
    tagged = cfg.key is not None
    nominal = estimate_bits_per_second(sc.n, len(sc.network.edges), cfg.period, tagged)
    return (f"traffic: {measured / 1e3:.1f} kbit/s of estimates measured, {nominal / 1e3:.1f}"
            f" kbit/s for {len(sc.network.edges)} edges every {cfg.period:g} s"
            f" ({wire_bytes(sc.n, tagged)} bytes each: UDP/IP, header, {sc.n} floats"
            f"{', tag' if tagged else ''})")


def _exchange_summary(t: dict) -> str:
    """One line: on-time share, then the agents with late or missed estimates."""
    exp, late, miss = (np.asarray(t[k]) for k in ("count_expected", "count_late",
                                                   "count_missed"))
    total = int(exp.sum())
    on_time = int(np.asarray(t["count_applied"]).sum())
    share = 100.0 * on_time / total if total else 100.0
    bad = [f"{a}: {int(lt)} late, {int(ms)} missed" for a, lt, ms in
           zip(t["count_agent"], late, miss, strict=True) if lt or ms]
    more = f"; {'; '.join(bad[:8])}{' ...' if len(bad) > 8 else ''}" if bad else ""
    return f"exchanges: {on_time} of {total} estimates on time ({share:.2f} %){more}"


def _seed(sc, seed: int | None) -> int:
    if seed is not None:
        return int(seed)
    return int(sc.simulation.seed) if sc.simulation is not None else 0


def _key(key_file: Path | None, insecure: bool) -> bytes | None:
    """The key file's key, a fresh random one, or None with ``--insecure`` (warned)."""
    import secrets

    from ..runtime import load_key

    if insecure:
        if key_file is not None:
            raise InvalidInputError("give either --key-file or --insecure, not both",
                                    "insecure")
        typer.echo("warning: --insecure: datagrams carry no tag; anyone who can reach the"
                   " agents' ports can inject estimates", err=True)
        return None
    return load_key(key_file) if key_file is not None else secrets.token_bytes(32)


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
    from ..runtime import load_live, replay

    _check_out(output, force)
    _check_not_input(live_file, output, "-o")
    if plot is not None:
        _check_not_input(live_file, plot, "--plot")
        from ..io.files import check_output_path
        from ..plotting import figure_format

        figure_format(plot)
        check_output_path(plot, force=force)
    live = load_live(live_file)
    res = replay(live)
    res.trace.save(output, force=True)
    msg = (f"wrote {output}: replayed {res.steps} steps; live vs replay max relative difference"
           f" {res.max_rel_error:.3g}, message contents {res.content_error:.3g}")
    if plot is not None:
        import matplotlib.pyplot as plt

        from ..plotting import save_figure
        from ..runtime.plots import plot_replay

        fig = plot_replay(live.trajectory, res.trace.trajectory)
        try:
            save_figure(fig, plot, force=True)
        finally:
            plt.close(fig)
        msg += f"; figure {plot}"
    typer.echo(msg, err=True)
    problems = res.problems(REPLAY_TOLERANCE)
    if problems:
        raise ReplayMismatchError(f"{live_file} does not verify: {'; '.join(problems)}")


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
    hosts: Annotated[Path | None, typer.Option(
        "--hosts", help="TOML map [agents] name = 'host:port' (replaces [runtime.agents]).",
        show_default=False)] = None,
    key_file: KeyOpt = None,
    insecure: InsecureOpt = False,
    sample_period: SampleOpt = None,
    start_at: Annotated[float | None, typer.Option(
        "--start-at", help="Unix time of the start (rounded up to a multiple of the period;"
                           " default: the next one after now + 1 s). Exchanges fall on"
                           " multiples of the period of the wall clock either way.",
        show_default=False)] = None,
    samples: Annotated[Path | None, typer.Option(
        "--samples", help="Read the sensor from a recorded .npz (arrays t, y) instead of the"
                          " plant model.", show_default=False)] = None,
    sensor_udp: Annotated[str | None, typer.Option(
        "--sensor-udp", help="host:port: read the sensor from sample datagrams sent there.",
        show_default=False)] = None,
    inputs_file: Annotated[Path | None, typer.Option(
        "--inputs", help="Read the known inputs this agent knows from a recorded .npz (arrays"
                         " t, u) instead of [simulation.inputs].", show_default=False)] = None,
    seed: Annotated[int | None, typer.Option(
        "--seed", help="Seed of the plant model's disturbances [default: simulation.seed].",
        show_default=False)] = None,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Run one agent alone (its own machine): the addresses come from --hosts or [runtime].

    The agents of a deployment share one key file (``--key-file``), or all run
    ``--insecure``.
    """
    import tempfile

    from ..runtime.config import load_hosts, parse_address
    from ..runtime.record import read_record
    from ..runtime.sensors import FileSensor, UdpSensor
    from ..runtime.worker import build_nodes

    _check_duration(duration)
    _check_out(output, force, (".npz",))
    sc, table, obs = _setup(scenario, design_file, sets)
    if name not in sc.index:
        raise InvalidInputError(f"--name {name!r}: no such agent; agents are"
                                f" {', '.join(sc.names)}", "name")
    if key_file is None and not insecure:
        raise InvalidInputError("--key-file: the agents of a deployment share one key; give"
                                " each the same key file (or --insecure)", "key_file")
    x0, xhat0 = _initial(sc)
    i = sc.index[name]
    from ..runtime import RuntimeConfig

    source = None
    if inputs_file is not None:
        from ..runtime.inputs import FileSource, known_inputs

        if not sc.plant.ninputs:
            raise InvalidInputError("--inputs: the plant has no known inputs (give plant.B)",
                                    "inputs")
        source = FileSource.load(inputs_file, len(known_inputs(sc, i)))
    cfg = RuntimeConfig.build(sc, table, base_port=base_port, duration=duration,
                              key=_key(key_file, insecure), sample_period=sample_period,
                              seed=_seed(sc, seed),
                              hosts=load_hosts(hosts, sc) if hosts is not None else None)
    cfg = cfg.with_start(time.time() + 1.0 if start_at is None else start_at)
    folder = Path(tempfile.mkdtemp(prefix=f"multihop-agent-{i}-"))
    try:
        node = build_nodes(sc, obs, cfg, [i], 0, folder, x0, xhat0)[0]
    except OSError as err:
        raise InvalidInputError(f"cannot listen on {cfg.agents[i]}: {err}",
                                "runtime.agents") from err
    if samples is not None:
        node.sensor = FileSensor.load(samples, sc.agents[i].m)
    elif sensor_udp is not None:
        node.sensor = UdpSensor(parse_address(sensor_udp, "sensor_udp"), sc.agents[i].m,
                                cfg.key)
    if source is not None:
        node.inputs = source
    typer.echo(f"agent {name} on {cfg.agents[i][0]}:{cfg.agents[i][1]}, start at Unix time"
               f" {cfg.start:.3f}, {cfg.steps} steps of {cfg.step:g} s", err=True)
    try:
        asyncio.run(node.run(cfg.agents[i], 0))
        rec = read_record(node.head)
        _save_agent_record(output, rec, node.clock_offsets, cfg)
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    finally:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)       # the record is in the output now
    offsets: dict[int, float] = {}
    for row in rec["recv"]:
        j = int(row[0])
        offsets[j] = min(offsets.get(j, math.inf), row[3] - row[2])
    for j, o in offsets.items():
        typer.echo(f"clock offset + latency from {sc.names[j]}: {o * 1e3:.3f} ms (minimum)",
                   err=True)
    for j, (off, rtt) in sorted(node.clock_offsets.items()):
        typer.echo(f"clock offset of {sc.names[j]}: {off * 1e3:+.3f} ms (round trip"
                   f" {rtt * 1e3:.3f} ms)", err=True)
    c = rec["counts"]
    typer.echo(f"wrote {output}: {rec['steps'].shape[0]} steps, {c['jumps']} jumps, status"
               f" {rec['status']}, {c['applied']} of {c['expected']} estimates on time,"
               f" {c['late']} late, rejected {rec['rejections']}", err=True)


def _save_agent_record(output: Path, rec: dict, clock: dict, cfg: Any) -> None:
    from ..runtime.merge import agent_record_arrays

    arrays = agent_record_arrays(rec, clock, cfg)
    np.savez(output, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as bool


def merge_cmd(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file the agents ran.",
                                             show_default=False)],
    records: Annotated[list[Path], typer.Argument(
        help="The agents' records (.npz of `multihop agent -o`), one per agent.",
        show_default=False)],
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Live trace to write: .npz or .nc (`multihop replay` reads it).",
        show_default=False)],
    design_file: DesignOpt = None,
    force: ForceOpt = False,
    sets: SetOpt = None,
) -> None:
    """Merge the records of standalone agents (`multihop agent`) into one live trace."""
    from ..runtime.merge import merge_agents

    _check_out(output, force)
    sc, _table, obs = _setup(scenario, design_file, sets)
    x0, _ = _initial(sc)
    live = merge_agents(sc, obs, records, x0)
    live.save(output, force=True)
    t = live.trace
    typer.echo(f"wrote {output}: {sc.p} agents, {live.trajectory.t.size} records,"
               f" {t['msg_sender'].size} messages ({int(t['msg_lost'].sum())} not applied);"
               f" status {live.status}", err=True)
    typer.echo(_exchange_summary(t), err=True)


def register(app: typer.Typer) -> None:
    """Add ``run``, ``replay``, ``agent`` and ``merge`` to ``app`` (once)."""
    have = {c.name or getattr(c.callback, "__name__", "") for c in app.registered_commands}
    for name, fn in (("run", run_cmd), ("replay", replay_cmd), ("agent", agent_cmd),
                     ("merge", merge_cmd)):
        if name not in have:
            app.command(name)(fn)
