"""``run_live``: start the plant and one process per agent on loopback, inject faults, collect.

Start-up: every process loads the run folder, prepares its matrices, prints
``READY`` and waits; when all are ready the launcher picks ``t_0`` (the next
multiple of ``T`` at least :data:`LEAD` seconds ahead) and sends ``GO t_0``
to each. Faults (``--fault AGENT:START-STOP``): a spare process of that agent
is started and made ready with the others; at ``START`` the agent's process
is killed (SIGKILL: no goodbye), at ``STOP`` the spare gets its ``GO`` and
takes over the port from its checkpoint, the last state its predecessor
flushed (or from the initial estimate with ``restart="zero"``). Any other
death of the plant or of an agent ends the run: the others are stopped
(SIGTERM, they flush their records), the output is written with what was
recorded, and :class:`LiveRunError` is raised.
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

from ..exceptions import InvalidInputError, MultihopError, literal
from ..gains import ObserverDesign
from ..model import Scenario
from .config import RuntimeConfig
from .plant import GRACE
from .trace import LiveTrace, assemble

__all__ = ["LEAD", "Fault", "LiveRunError", "parse_fault", "run_live"]

#: seconds between the GO and t_0
LEAD = 0.5
#: seconds a process may take to become READY
READY_TIMEOUT = 120.0
POLL = 0.02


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
    >>> from multihop.scenario import example_scenario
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
        raise InvalidInputError(f"{{fault}} {literal(repr(text))}: no agent"
                                f" {literal(repr(name))}; agents are"
                                f" {literal(', '.join(scenario.names))}", "fault",
                                options={"fault": "fault"})
    if not (0 < start < stop < duration):
        raise InvalidInputError(f"{{fault}} {literal(repr(text))}: write AGENT:START-STOP with"
                                f" 0 < START < STOP < duration ({duration:g} s)", "fault",
                                options={"fault": "fault"})
    return Fault(scenario.index[name], start, stop)


@dataclass
class _Proc:
    role: str
    index: int
    segment: int
    popen: subprocess.Popen[str]
    log: IO[str]
    started: bool = False
    done: bool = field(default=False)


def _check_ports(cfg: RuntimeConfig) -> None:
    for host, port in (*cfg.agents, cfg.plant):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError as err:
                raise InvalidInputError(
                    f"UDP port {host}:{port} is not free ({literal(str(err))}): choose another"
                    " {base_port}", "base_port", options={"base_port": "base_port"}) from err


def _spawn(role: str, folder: Path, index: int = 0, segment: int = 0) -> _Proc:
    log = open(folder / f"{role}-{index}-{segment}.log", "w", encoding="utf-8")  # noqa: SIM115
    args = [sys.executable, "-m", "multihop.runtime.worker", role, str(folder / "run.json")]
    if role == "agent":
        args += [str(index), str(segment)]
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    pop = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                           text=True, env=env)
    return _Proc(role, index, segment, pop, log)


def _wait_ready(procs: Sequence[_Proc], timeout: float) -> None:
    end = time.monotonic() + timeout
    waiting = {p.popen.stdout.fileno(): p for p in procs if p.popen.stdout is not None}
    while waiting:
        left = end - time.monotonic()
        if left <= 0:
            late = [f"{p.role} {p.index}" for p in waiting.values()]
            raise TimeoutError(f"processes not ready after {timeout:g} s: {late}")
        ready, _, _ = select.select(list(waiting), [], [], min(left, 1.0))
        for fd in ready:
            p = waiting.pop(fd)
            line = p.popen.stdout.readline() if p.popen.stdout else ""
            if line.strip() != "READY":
                raise RuntimeError(f"{p.role} {p.index} failed to start (exit"
                                   f" {p.popen.poll()}); see {p.log.name}")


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
             keep: str | os.PathLike[str] | None = None) -> LiveTrace:
    """Run plant and agents as processes in real time on 127.0.0.1; return the live trace.

    Parameters
    ----------
    scenario, design
    config : RuntimeConfig
        Its ``duration``; the start is chosen here.
    x0 : array_like, shape (n,)
    xhat0 : ndarray, shape (p, n), optional
        Default zeros.
    faults : sequence of Fault
    restart : {"checkpoint", "zero"}
        How a restarted agent starts: its last flushed estimate, or ``xhat0``.
    keep : path, optional
        Keep the run folder (records, logs) here; default a temporary folder,
        removed after a successful run.

    Raises
    ------
    LiveRunError
        The plant or an agent died, or did not start; ``err.trace`` holds what
        was recorded (None if nothing started).
    """
    from ..io import design_to_dict
    from ..scenario import dumps_scenario

    if restart not in ("checkpoint", "zero"):
        raise InvalidInputError(f"`restart` must be 'checkpoint' or 'zero'; got {restart!r}",
                                "restart")
    n, p = scenario.n, scenario.p
    x0a = np.asarray(x0, dtype=float).reshape(n)
    xh0 = np.zeros((p, n)) if xhat0 is None else np.asarray(xhat0, dtype=float).reshape(p, n)
    _check_ports(config)
    folder = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="multihop-run-"))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.toml").write_text(dumps_scenario(scenario), encoding="utf-8")
    (folder / "design.json").write_text(json.dumps(design_to_dict(design)), encoding="utf-8")
    spec = {"folder": str(folder), "config": config.to_dict(), "x0": x0a.tolist(),
            "xhat0": xh0.tolist(), "restart": restart,
            "wait": READY_TIMEOUT + config.duration + 60.0}
    (folder / "run.json").write_text(json.dumps(spec), encoding="utf-8")
    os.chmod(folder / "run.json", 0o600)        # it holds the key
    fault_rows = tuple((f.agent, f.start, f.stop) for f in faults)
    procs: list[_Proc] = []
    status = "ok"
    cfg = config
    try:
        plant = _spawn("plant", folder)
        agents = {i: _spawn("agent", folder, i, 0) for i in range(p)}
        spares = [(f, _spawn("agent", folder, f.agent, s + 1)) for s, f in
                  enumerate(sorted(faults, key=lambda f: f.start))]
        procs = [plant, *agents.values(), *(sp for _, sp in spares)]
        try:
            _wait_ready(procs, READY_TIMEOUT)
        except (TimeoutError, RuntimeError) as err:
            _stop_all(procs)
            raise LiveRunError(f"the run did not start: {err}") from err
        cfg = config.with_start(time.time() + LEAD)
        t0 = cfg.start
        for q in (plant, *agents.values()):
            _go(q, t0)
        end = t0 + config.duration
        pending = list(spares)
        deadline = end + GRACE + 30.0
        while time.time() < deadline:
            now = time.time() - t0
            for f, sp in list(pending):
                cur = agents[f.agent]
                if now >= f.start and cur.popen.poll() is None and cur.segment < sp.segment:
                    cur.popen.kill()
                    cur.popen.wait(5)
                    cur.done = True
                if now >= f.stop:
                    if cur.popen.poll() is None:   # START and STOP in one poll: kill first
                        cur.popen.kill()
                        cur.popen.wait(5)
                    _go(sp, t0)
                    agents[f.agent] = sp
                    pending.remove((f, sp))
            bad = [q for q in (plant, *agents.values())
                   if q.popen.poll() not in (None, 0) and not q.done]
            early = [q for q in agents.values()
                     if q.popen.poll() == 0 and time.time() < end - cfg.period]
            if plant.popen.poll() is not None and time.time() < end:
                bad.append(plant)
            if bad or early:
                q = (bad or early)[0]
                status = f"{q.role} {q.index} exited with status {q.popen.poll()} at" \
                         f" t = {time.time() - t0:.2f} s"
                break
            if all(q.popen.poll() is not None for q in agents.values()):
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
