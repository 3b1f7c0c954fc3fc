"""Entry point of the processes :mod:`.launcher` starts (``python -m multihop.runtime.worker``).

``worker plant SPEC`` or ``worker agent SPEC INDEX SEGMENT``. The process
loads the run's files (``SPEC`` is ``run.json`` of the run folder), prepares
everything, prints ``READY`` and waits (at most ``SPEC["wait"]`` seconds) for
one line ``GO <t0>`` on its standard input: ``t0`` is the run's start (Unix
time). A restarted agent (``SEGMENT > 0``) starts from its checkpoint.

Exit status: 0 done, 3 the plant fell silent, 4 no GO in time, 5 cannot bind
its port.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import RuntimeConfig

EXIT_NO_GO, EXIT_BIND = 4, 5


def _load(spec: dict[str, Any]) -> tuple[Any, Any, RuntimeConfig]:
    from ..io import load_design
    from ..scenario import parse_scenario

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


def main(argv: list[str]) -> int:
    """Run one worker; returns its exit status.

    It writes its process id to ``<role>-<index>-<segment>.pid`` in the run folder.
    """
    role, spec_file = argv[0], Path(argv[1])
    spec = json.loads(spec_file.read_text(encoding="utf-8"))
    tag = "plant-0-0" if role == "plant" else f"agent-{argv[2]}-{argv[3]}"
    (Path(spec["folder"]) / f"{tag}.pid").write_text(str(os.getpid()), encoding="utf-8")
    sc, design, cfg = _load(spec)
    if role == "plant":
        from .plant import PlantServer

        server = PlantServer(sc, np.array(spec["x0"], dtype=float), cfg)
        t0 = _wait_go(spec["wait"])
        if t0 is None:
            return EXIT_NO_GO
        server.cfg = replace(cfg, start=t0)
        try:
            asyncio.run(server.serve())
        except OSError as err:
            print(f"plant: cannot serve on {cfg.plant}: {err}", file=sys.stderr)
            return EXIT_BIND
        return 0
    from ..simulation.engine import ObserverMatrices
    from .agent import AgentNode
    from .observer import LocalObserver
    from .record import load_checkpoint, record_path

    index, segment = int(argv[2]), int(argv[3])
    obs = LocalObserver(ObserverMatrices.from_design(design), index)
    obs.disc.maps(cfg.step)              # the one exponential, before the clock starts
    t0 = _wait_go(spec["wait"])
    if t0 is None:
        return EXIT_NO_GO
    cfg = replace(cfg, start=t0)
    folder = Path(spec["folder"])
    xhat0 = np.array(spec["xhat0"][index], dtype=float)
    if segment > 0 and spec.get("restart", "checkpoint") == "checkpoint":
        ck = load_checkpoint(folder, index, segment)
        if ck is not None:
            xhat0 = ck[1]
    node = AgentNode(obs, cfg, record_path(folder, index, segment), segment, xhat0)
    try:
        return asyncio.run(node.run(cfg.agents[index], 0 if segment == 0 else None))
    except OSError as err:
        print(f"agent {index}: cannot bind {cfg.agents[index]}: {err}", file=sys.stderr)
        return EXIT_BIND


if __name__ == "__main__":  # pragma: no cover - a subprocess
    sys.exit(main(sys.argv[1:]))
