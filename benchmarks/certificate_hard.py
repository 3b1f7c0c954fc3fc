"""The hard cases of issue 10: each certifies, and each constant is within 10x of the worst found.

``python -m benchmarks.certificate_hard`` certifies (``auto``, budget :data:`BUDGET`) each case
of :data:`CASES`, searches the worst case with the dense search
(:func:`multihop.certificate.worst_case`, a fine grid: every value found is
achieved by an explicit initial error or disturbance) and writes the ratios
into ``results.json`` (key ``certificate_hard``); ``RESULTS.md`` section (e)
is re-rendered with them.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent

#: the time budget of ``auto`` here: the exact rung's (honest) estimate exceeds the default
#: 10 s on the five oscillators (about 35 s), where the cascade is far looser
BUDGET = 60.0
#: (label, builder name)
CASES = [
    ("large local gains: one agent sees four oscillators, one relay", "gains4"),
    ("larger gains: five oscillators (overflowed once)", "gains5"),
    ("small alpha T: paper example at alpha = 0.02", "small_alpha"),
    ("complex Jordan block, paper ring", "jordan"),
    ("complete graph, paper plant", "complete"),
    ("deep relay path, T = 1 s, the paper's consensus", "relay"),
    ("paper example with T = pi, alpha = 0.2", "period_pi"),
]


def scenario(kind: str) -> Any:
    """The scenario of one hard case."""
    import multihop
    from multihop import examples
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    paper = multihop.example_scenario("paper")
    if kind == "gains4":
        return examples.oscillators([1.0, 2.0, 3.0, 4.0])
    if kind == "gains5":
        return examples.oscillators([1.0, 2.0, 3.0, 4.0, 5.0])
    if kind == "small_alpha":
        return paper.replace(design=DesignSpec(0.02))
    if kind == "jordan":
        w = 1.0
        A = np.array([[0.0, w, 1.0, 0.0], [-w, 0.0, 0.0, 1.0],
                      [0.0, 0.0, 0.0, w], [0.0, 0.0, -w, 0.0]])
        rows = [np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((0, 4)),
                np.array([[0.0, 0.0, 1.0, 0.0]]), np.zeros((0, 4))]
        agents = tuple(Agent(a.name, c) for a, c in zip(paper.agents, rows, strict=True))
        return Scenario(Plant(A), agents, paper.network, DesignSpec(1.0), name="jordan")
    if kind == "complete":
        names = paper.names
        edges = tuple((a, b) for a in names for b in names if a != b)
        return paper.replace(network=Network(edges, paper.network.period))
    if kind == "relay":
        return examples.relay_path(consensus="paper")
    if kind == "period_pi":
        return paper.replace(network=Network(paper.network.edges, math.pi),
                             design=DesignSpec(0.2))
    raise ValueError(f"unknown hard case {kind!r}")


def one(kind: str) -> dict[str, Any]:
    """Certify one case (``auto``), search its worst case, and the ratios."""
    from multihop import certify, design, error_dynamics
    from multihop.certificate import worst_case

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        obs = design(scenario(kind))
    ed = error_dynamics(obs)
    t = time.perf_counter()
    cert = certify(obs, dynamics=ed, budget=BUDGET)
    t_cert = time.perf_counter() - t
    t = time.perf_counter()
    wc = worst_case(ed, cert.rate, grid=128)
    t_wc = time.perf_counter() - t
    parts = ("kappa", "gamma_c", "gamma_d")
    return {"states": ed.size, "method": cert.method, "rate": cert.rate,
            "requested_rate": cert.requested_rate, "certify_seconds": t_cert,
            "estimated_seconds": cert.estimated_seconds,
            "worst_case_seconds": t_wc, **{k: getattr(cert, k) for k in parts},
            "worst_found": {k: getattr(wc, k) for k in parts},
            "ratio": {k: getattr(cert, k) / getattr(wc, k) if getattr(wc, k) > 0 else None
                      for k in parts}}


def run(log: Any = print) -> list[dict[str, Any]]:
    """Every case of :data:`CASES`."""
    out = []
    for label, kind in CASES:
        log(f"hard case: {label}")
        out.append({"label": label, "kind": kind, "result": one(kind)})
    return out


def main() -> None:
    from .report import jsonable, render_hard_cases
    from .update_certificates import splice

    path = HERE / "results.json"
    res = json.loads(path.read_text())
    res["certificate_hard"] = run()
    path.write_text(json.dumps(jsonable(res), indent=1, sort_keys=False) + "\n")
    splice(res)
    print(render_hard_cases(res["certificate_hard"]))


if __name__ == "__main__":
    main()
