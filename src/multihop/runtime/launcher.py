"""``run_live``: start the agents' processes on this machine, inject faults, collect.

Start-up: the agents are split into processes of at most ``K`` agents each
(``agents_per_process``; default :func:`default_agents_per_process`, about
two processes per core), on one scheduler task each, every agent with its
own socket, clock and record. Every process loads the run folder, prepares its matrices,
binds its ports, prints ``READY`` and waits; when all are ready (at most
:func:`ready_timeout` seconds, which grows with the number of processes) the
launcher picks ``t_0`` (the next multiple of ``T`` at least :data:`LEAD`
seconds ahead) and sends ``GO t_0`` to each. There is no plant process: each
agent computes its measurement from the seeded plant model
(:mod:`.plant`), and the launcher computes the same ground truth for the
trace.

Faults (``--fault AGENT:START-STOP``): the faulted agent runs alone in its
process, and a spare process of that agent is started and made ready with
the others; at ``START`` the agent's process is killed (SIGKILL: no
goodbye), at ``STOP`` the spare gets its ``GO`` and takes over the port from
its checkpoint, the last state its predecessor flushed (or from the initial
estimate with ``restart="zero"``).

Timing never ends a run: a process held up (a busy CPU, SIGSTOP) catches up
from its clock (:mod:`.agent`). A process that *dies* unscheduled ends the
run: the others are stopped (SIGTERM, they flush their records), the output
is written with what was recorded, and :class:`LiveRunError` is raised.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from ..exceptions import InvalidInputError, MultihopError
from ..gains import ObserverDesign
from ..model import InputSignal, Scenario
from .config import RuntimeConfig
from .trace import LiveTrace, assemble

__all__ = ["LEAD", "Fault", "LiveRunError", "default_agents_per_process", "parse_fault",
           "plan_processes", "ready_timeout", "run_live"]

#: seconds between the GO and t_0
LEAD = 0.5
POLL = 0.02
#: seconds the launcher waits after the end for the agents to finish their last flush
END_GRACE = 30.0


def ready_timeout(processes: int) -> float:
    """Seconds the processes may take to become READY: 60 s plus 5 s per process.

    Each process imports numpy and scipy and computes its exponentials; on a
    loaded machine they start one after another.

    Examples
    --------
    >>> ready_timeout(4), ready_timeout(50)
    (80.0, 310.0)
    """
    return 60.0 + 5.0 * processes


def default_agents_per_process(p: int, cores: int | None = None) -> int:
    """About two processes per core: ``ceil(p / (2 cores))``.

    Examples
    --------
    >>> default_agents_per_process(4, 2), default_agents_per_process(50, 2)
    (1, 13)
    """
    c = cores if cores is not None else (os.cpu_count() or 1)
    return max(1, math.ceil(p / (2 * max(1, c))))


def plan_processes(p: int, per_process: int, alone: Sequence[int] = ()
                   ) -> list[tuple[int, ...]]:
    """Agents ``0..p-1`` in groups of at most ``per_process``; those in ``alone`` by themselves.

    Examples
    --------
    >>> plan_processes(5, 2, alone=[1])
    [(1,), (0, 2), (3, 4)]
    """
    if per_process < 1:
        raise InvalidInputError.at_field(f"must be >= 1; got {per_process}",
                                "agents_per_process")
    solo = sorted(set(alone))
    rest = [i for i in range(p) if i not in solo]
    return [(i,) for i in solo] + [tuple(rest[k:k + per_process])
                                   for k in range(0, len(rest), per_process)]


class LiveRunError(MultihopError, RuntimeError):
    """A live run ended early (the output holds what was recorded); ``trace`` is it."""

    def __init__(self, message: str, trace: LiveTrace | None = None) -> None:
        super().__init__(message)
        self.trace = trace


@dataclass(frozen=True)
class Fault:
    """Kill agent ``agent`` (index) at ``start`` and restart it at ``stop`` (seconds)."""

    agent: int
    start: float
    stop: float


def parse_fault(text: str, scenario: Scenario, duration: float) -> Fault:
    """``"NAME:START-STOP"`` -> :class:`Fault`.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> parse_fault("3:1-1.5", sc, 3.0)
    Fault(agent=2, start=1.0, stop=1.5)
    """
    name, _, span = text.rpartition(":")
    a, _, b = span.partition("-")
    try:
        start, stop = float(a), float(b)
    except ValueError:
        start = stop = math.nan
    if name not in scenario.index:
        raise InvalidInputError(f"fault {text!r}: no agent {name!r}; agents are"
                                f" {', '.join(scenario.names)}", "fault")
    if not (0 < start < stop < duration):
        raise InvalidInputError(f"fault {text!r}: write AGENT:START-STOP with"
                                f" 0 < START < STOP < duration ({duration:g} s)", "fault")
    return Fault(scenario.index[name], start, stop)


@dataclass
class _Proc:
    indices: tuple[int, ...]
    segment: int
    popen: subprocess.Popen[str]
    log: IO[str]
    started: bool = False
    done: bool = field(default=False)


def _name(p: _Proc, names: Sequence[str]) -> str:
    who = ", ".join(names[i] for i in p.indices)
    return f"agent {who}" if len(p.indices) == 1 else f"agents {who}"


def _check_plant(scenario: Scenario, design: ObserverDesign, cfg: RuntimeConfig,
                 x0: np.ndarray) -> None:
    """The agents' plant model can be built (disturbances on the sample grid), here, once."""
    from ..simulation.engine import ObserverMatrices
    from .observer import LocalObserver
    from .plant import PlantModel

    obs = LocalObserver(ObserverMatrices.cached(design), 0)
    PlantModel.for_run(scenario, obs.disc.maps(cfg.step).plant, x0, cfg.step, cfg.seed)


def _with_inputs(scenario: Scenario, inputs: InputSignal) -> Scenario:
    """``scenario`` with ``inputs`` as its ``[simulation.inputs]`` (checked against ``B``)."""
    from dataclasses import replace

    from ..model_simulation import SimulationSpec

    if not isinstance(inputs, InputSignal):
        raise InvalidInputError.at_field("must be an InputSignal (a table t, u); a live run"
                                " reads it in every agent process", "inputs")
    q = scenario.plant.ninputs
    if inputs.width != q:
        raise InvalidInputError.at_field(f"has {inputs.width} column(s); the plant has {q}"
                                " input(s) (columns of plant.B)", "inputs")
    spec = scenario.simulation if scenario.simulation is not None else \
        SimulationSpec(1.0, np.zeros(scenario.n))     # only its inputs are read
    return replace(scenario, simulation=replace(spec, inputs=inputs))


def _check_ports(cfg: RuntimeConfig) -> None:
    for host, port in cfg.agents:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError as err:
                raise InvalidInputError(
                    f"UDP port {host}:{port} is not free ({err}): choose another"
                    " `base_port`", "base_port") from err


def _spawn(folder: Path, indices: tuple[int, ...], segment: int = 0) -> _Proc:
    log = open(folder / f"agent-{indices[0]}-{segment}.log", "w",  # noqa: SIM115
               encoding="utf-8")
    args = [sys.executable, "-m", "multihop.runtime.worker", str(folder / "run.json"),
            str(segment), ",".join(str(i) for i in indices)]
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    pop = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                           text=True, env=env)
    return _Proc(indices, segment, pop, log)


def _wait_ready(procs: Sequence[_Proc], timeout: float, names: Sequence[str]) -> None:
    end = time.monotonic() + timeout
    waiting = {p.popen.stdout.fileno(): p for p in procs if p.popen.stdout is not None}
    while waiting:
        left = end - time.monotonic()
        if left <= 0:
            late = sorted({names[i] for p in waiting.values() for i in p.indices})
            raise TimeoutError(f"{len(late)} of {len(names)} agents not ready after"
                               f" {timeout:g} s: {', '.join(late)} (a loaded machine: fewer"
                               " processes with a larger agents_per_process)")
        ready, _, _ = select.select(list(waiting), [], [], min(left, 1.0))
        for fd in ready:
            p = waiting.pop(fd)
            line = p.popen.stdout.readline() if p.popen.stdout else ""
            if line.strip() != "READY":
                raise RuntimeError(f"{_name(p, names)} failed to start (exit"
                                   f" {p.popen.wait(5)}); see {p.log.name}")


def _go(p: _Proc, t0: float) -> None:
    assert p.popen.stdin is not None
    try:
        p.popen.stdin.write(f"GO {t0!r}\n")
        p.popen.stdin.flush()
    except OSError:   # it died meanwhile: the monitor reports it
        return
    p.started = True


def _stop_all(procs: Sequence[_Proc], timeout: float = 5.0) -> None:
    for p in procs:
        if p.popen.poll() is None:
            p.popen.terminate()
    end = time.monotonic() + timeout
    for p in procs:
        try:
            p.popen.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait(5)


def run_live(scenario: Scenario, design: ObserverDesign, config: RuntimeConfig, *,
             x0: Sequence[float] | np.ndarray, xhat0: np.ndarray | None = None,
             faults: Sequence[Fault] = (), restart: str = "checkpoint",
             keep: str | os.PathLike[str] | None = None,
             agents_per_process: int | None = None,
             inputs: InputSignal | None = None) -> LiveTrace:
    """Run the agents as processes in real time on this machine; return the live trace.

    Parameters
    ----------
    scenario, design
    config : RuntimeConfig
        Its ``duration``; the start is chosen here.
    x0 : array_like, shape (n,)
        The plant's initial state (the agents' plant model and the ground truth).
    xhat0 : ndarray, shape (p, n), optional
        Default zeros.
    faults : sequence of Fault
    restart : {"checkpoint", "zero"}
        How a restarted agent starts: its last flushed estimate, or ``xhat0``.
    keep : path, optional
        Keep the run folder (records, logs) here; default a temporary folder,
        removed after a successful run.
    agents_per_process : int, optional
        Agents per process (one scheduler task); default :func:`default_agents_per_process`.
    inputs : InputSignal, optional
        Replaces the scenario's ``[simulation.inputs]``: the known input ``u(t)``
        of a plant with ``B``, which the plant model integrates and each agent
        reads the part it knows of (:mod:`.inputs`).

    Raises
    ------
    LiveRunError
        A process died or did not start; ``err.trace`` holds what was recorded
        (None if nothing started).
    """
    from ..io import design_to_dict
    from ..io.scenario import dumps_scenario

    if restart not in ("checkpoint", "zero"):
        raise InvalidInputError.at_field(f"must be 'checkpoint' or 'zero'; got {restart!r}",
                                "restart")
    if inputs is not None:
        scenario = _with_inputs(scenario, inputs)
    n, p = scenario.n, scenario.p
    names = scenario.names
    x0a = np.asarray(x0, dtype=float).reshape(n)
    xh0 = np.zeros((p, n)) if xhat0 is None else np.asarray(xhat0, dtype=float).reshape(p, n)
    K = default_agents_per_process(p) if agents_per_process is None else agents_per_process
    groups = plan_processes(p, K, [f.agent for f in faults])
    _check_plant(scenario, design, config, x0a)
    _check_ports(config)
    folder = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="multihop-run-"))
    folder.mkdir(parents=True, exist_ok=True)
    for old in (*folder.glob("agent-*-*.*"), *folder.glob("cpu-*-*.json")):
        old.unlink()             # a kept folder of an earlier run: its records would mix in
    timeout = ready_timeout(len(groups) + len(faults))
    (folder / "scenario.toml").write_text(dumps_scenario(scenario), encoding="utf-8")
    (folder / "design.json").write_text(json.dumps(design_to_dict(design)), encoding="utf-8")
    spec = {"folder": str(folder), "config": config.to_dict(), "x0": x0a.tolist(),
            "xhat0": xh0.tolist(), "restart": restart,
            "wait": timeout + config.duration + 60.0}
    (folder / "run.json").write_text(json.dumps(spec), encoding="utf-8")
    os.chmod(folder / "run.json", 0o600)        # it holds the key
    fault_rows = tuple((f.agent, f.start, f.stop) for f in faults)
    procs: list[_Proc] = []
    status = "ok"
    cfg = config
    try:
        workers = [_spawn(folder, g, 0) for g in groups]
        owner = {i: w for w in workers for i in w.indices}
        spares = [(f, _spawn(folder, (f.agent,), s + 1)) for s, f in
                  enumerate(sorted(faults, key=lambda f: f.start))]
        procs = [*workers, *(sp for _, sp in spares)]
        try:
            _wait_ready(procs, timeout, names)
        except (TimeoutError, RuntimeError) as err:
            _stop_all(procs)
            raise LiveRunError(f"the run did not start: {err}") from err
        cfg = config.with_start(time.time() + LEAD)
        t0 = cfg.start
        for q in workers:
            _go(q, t0)
        end = t0 + config.duration
        pending = list(spares)
        deadline = end + END_GRACE
        while time.time() < deadline:
            now = time.time() - t0
            for f, sp in list(pending):
                cur = owner[f.agent]
                if now >= f.start and cur.popen.poll() is None and cur.segment < sp.segment:
                    cur.popen.kill()
                    cur.popen.wait(5)
                    cur.done = True
                if now >= f.stop:
                    if cur.popen.poll() is None:   # START and STOP in one poll: kill first
                        cur.popen.kill()
                        cur.popen.wait(5)
                        cur.done = True
                    _go(sp, t0)
                    owner[f.agent] = sp
                    pending.remove((f, sp))
            current = list({id(w): w for w in owner.values()}.values())
            bad = [q for q in current if q.popen.poll() not in (None, 0) and not q.done]
            early = [q for q in current
                     if q.popen.poll() == 0 and time.time() < end - cfg.period]
            if bad or early:
                q = (bad or early)[0]
                status = f"{_name(q, names)} exited with status {q.popen.poll()} at" \
                         f" t = {time.time() - t0:.2f} s"
                break
            if not pending and all(q.popen.poll() is not None for q in current):
                break
            time.sleep(POLL)
        else:
            status = "timed out waiting for the agents"
    finally:
        _stop_all(procs)
        for q in procs:
            q.log.close()
            for pipe in (q.popen.stdin, q.popen.stdout):
                if pipe is not None:
                    with contextlib.suppress(OSError):   # a broken pipe of a dead process
                        pipe.close()
    trace = assemble(scenario, design, cfg, folder, x0a, status=status, faults=fault_rows)
    if status != "ok":
        raise LiveRunError(f"the live run ended early: {status}; run folder {folder}", trace)
    if keep is None:
        shutil.rmtree(folder, ignore_errors=True)
    return trace
