"""Entry point of the processes :mod:`.launcher` starts (``python -m multihop.runtime.worker``).

``worker SPEC SEGMENT I1,I2,...`` runs the agents ``I1, I2, ...`` (scenario
indices) in one process, on one scheduler task (:class:`.group.AgentGroup`),
each with its own socket, clock and record. The process loads the run's
files (``SPEC`` is ``run.json`` of the run folder), prepares every agent
(matrices, exponentials, the plant model, bound sockets), prints ``READY``
and waits (at most ``SPEC["wait"]`` seconds) for one line ``GO <t0>`` on its
standard input: ``t0`` is the run's start (Unix time). A restarted agent
(``SEGMENT > 0``) starts from its checkpoint at the next step of its clock.

Exit status: 0 done, 4 no GO in time, 5 cannot bind a port. After the run it
writes ``cpu-<first index>-<segment>.json``: the agents and the CPU seconds
the process used from ``GO`` to the end (benchmarks).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import select
import signal
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import RuntimeConfig

__all__ = ["EXIT_BIND", "EXIT_NO_GO", "build_nodes", "main", "run_nodes"]

EXIT_NO_GO, EXIT_BIND = 4, 5


def _load(spec: dict[str, Any]) -> tuple[Any, Any, RuntimeConfig]:
    from ..io import load_design
    from ..io.scenario import parse_scenario

    folder = Path(spec["folder"])
    with warnings.catch_warnings():      # the launcher has shown them already
        warnings.simplefilter("ignore")
        sc = parse_scenario((folder / "scenario.toml").read_text(encoding="utf-8"), "scenario")
        design = load_design(folder / "design.json", sc)
    return sc, design, RuntimeConfig.from_dict(spec["config"])


def _wait_go(timeout: float) -> float | None:
    print("READY", flush=True)
    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    if not ready:
        return None
    line = sys.stdin.readline().split()
    if len(line) != 2 or line[0] != "GO":
        return None
    return float(line[1])


def build_nodes(scenario: Any, design: Any, cfg: RuntimeConfig, indices: Sequence[int],
                segment: int, folder: Path, x0: Any, xhat0: Any, *,
                checkpoint: bool = True) -> list[Any]:
    """The :class:`.agent.AgentNode` of each index, plant model shared.

    Each node reads the known inputs it knows from the scenario's
    ``[simulation.inputs]`` (:func:`.inputs.scenario_source`).

    The sockets of the first process (``segment`` 0) are bound here, so that
    a port in use fails before the start; a spare binds at its restart.

    Raises
    ------
    OSError
        A port cannot be bound.
    """
    from ..simulation.engine import ObserverMatrices
    from .agent import AgentNode
    from .inputs import known_inputs, scenario_source
    from .observer import LocalObserver
    from .plant import PlantModel
    from .record import load_checkpoint, record_path
    from .sensors import ModelSensor

    mats = ObserverMatrices.from_design(design)
    nodes = []
    plant = None
    for i in indices:
        obs = LocalObserver(mats, i)
        maps = obs.disc.maps(cfg.step)       # the one exponential, before the clock starts
        obs.composed(cfg.step)               # and its composed powers
        if plant is None:
            plant = PlantModel.for_run(scenario, maps.plant, np.asarray(x0, dtype=float),
                                       cfg.step, cfg.seed)
            plant.state(0)
        start = np.array(xhat0[i], dtype=float)
        if segment > 0 and checkpoint:
            ck = load_checkpoint(folder, i, segment)
            if ck is not None:
                start = ck[1]
        sensor = ModelSensor(plant, i) if obs.m else None
        node = AgentNode(obs, cfg, record_path(folder, i, segment), segment, start, sensor,
                         inputs=scenario_source(scenario, i, cfg.step),
                         known=known_inputs(scenario, i))
        if segment > 0:
            nodes.append(node)       # a spare: its predecessor holds the port until the restart
            continue
        try:
            node.open_socket(cfg.agents[i])
        except OSError:
            for nd in nodes:
                if nd.sock is not None:
                    nd.sock.close()
            raise
        nodes.append(node)
    return nodes


async def run_nodes(nodes: Sequence[Any], first_step: int | None) -> int:
    """Run the nodes on this loop (:func:`.group.run_agents`); SIGTERM / SIGINT stop them all.

    The agents that read their sensor after the fact share one scheduler task
    (:class:`.group.AgentGroup`); an agent with a live device runs on its own.
    """
    loop = asyncio.get_running_loop()

    def stop() -> None:
        for nd in nodes:
            nd.stop()

    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
            loop.add_signal_handler(sig, stop)
    from .group import run_agents

    return await run_agents(nodes, first_step)


def main(argv: list[str]) -> int:
    """Run one worker; returns its exit status.

    It writes its process id to ``agent-<index>-<segment>.pid`` (one per agent) in the
    run folder.
    """
    spec_file, segment = Path(argv[0]), int(argv[1])
    indices = [int(s) for s in argv[2].split(",")]
    spec = json.loads(spec_file.read_text(encoding="utf-8"))
    folder = Path(spec["folder"])
    for i in indices:
        (folder / f"agent-{i}-{segment}.pid").write_text(str(os.getpid()), encoding="utf-8")
    sc, design, cfg = _load(spec)
    try:
        nodes = build_nodes(sc, design, cfg, indices, segment, folder, spec["x0"],
                            spec["xhat0"], checkpoint=spec.get("restart") != "zero")
    except OSError as err:
        print(f"agents {indices}: cannot bind: {err}", file=sys.stderr)
        return EXIT_BIND
    t0 = _wait_go(spec["wait"])
    if t0 is None:
        return EXIT_NO_GO
    cfg = replace(cfg, start=t0)
    for nd in nodes:
        nd.cfg = cfg
        nd.K0 = cfg.first_round
    if segment > 0:                          # the checkpoint may be newer than at READY
        from .record import load_checkpoint

        for nd in nodes:
            ck = load_checkpoint(folder, nd.i, segment)
            if ck is not None and spec.get("restart") != "zero":
                nd.xhat = ck[1]
    cpu0 = time.process_time()
    code = asyncio.run(run_nodes(nodes, 0 if segment == 0 else None))
    usage = {"agents": indices, "cpu_seconds": time.process_time() - cpu0,
             "duration": cfg.duration}
    (folder / f"cpu-{indices[0]}-{segment}.json").write_text(json.dumps(usage),
                                                             encoding="utf-8")
    return code


if __name__ == "__main__":  # pragma: no cover - a subprocess
    sys.exit(main(sys.argv[1:]))
