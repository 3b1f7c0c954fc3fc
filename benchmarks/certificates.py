"""Certificate cost and tightness at the scale of the network (issue 10).

``python -m benchmarks.certificates [--quick]`` measures, for each network of
the issue's table, the time of ``multihop.certify`` in Python (after the import;
design and Lemma-1 matrices excluded and reported apart), the rung ``auto``
picked, the constants, their ratio to the worst case found by search
(:func:`multihop.certificate.worst_case` on small networks, the matrix-free
:func:`~multihop.certificate.tightness_sparse.worst_case_sparse` beyond), the
peak memory of the certificate alone (in a fresh process), the certified rate
alone at 1000 agents, and the growth exponent of ``certify`` in ``p`` on
in-degree-3 networks. Writes ``certificates.json`` and the markdown table
printed at the end (pasted into RESULTS.md).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent

#: (label, builder, args, goal seconds) of the issue's table
TABLE = [
    ("paper example (4 agents, n = 4)", "paper", (), 0.5),
    ("paper example, the paper's radius e^{-alpha T}", "paper-radius", (), 0.5),
    ("packaged ring20", "ring20", (), 3.0),
    ("30-agent directed ring, n = 16", "ring", (30, 16), 10.0),
    ("100 agents, in-degree 3, n = 16", "regular", (100, 16), 30.0),
    ("1000 agents, in-degree 3, n = 16", "regular", (1000, 16), 600.0),
]
GROWTH = (10, 30, 100, 300, 1000)


def _scenario(kind: str, args: tuple[int, ...]) -> Any:
    import multihop

    from .cases import random_regular, ring

    if kind == "paper-radius":
        return multihop.example_scenario("paper", overrides=["design.consensus=paper"])
    if kind in ("paper", "ring20"):
        return multihop.example_scenario(kind)
    return (ring if kind == "ring" else random_regular)(*args).scenario


def _design(kind: str, args: tuple[int, ...]) -> Any:
    import multihop

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return multihop.design(_scenario(kind, args))


def _certify_alone(kind: str, args: tuple[int, ...]) -> float:
    """Run in a fresh process for the peak memory: returns kappa."""
    from multihop import certify

    return certify(_design(kind, args)).kappa


def one(kind: str, args: tuple[int, ...], *, memory: bool = True) -> dict[str, Any]:
    """Time, rung, constants, worst case found and ratios for one network."""
    from multihop import certified_rate, certify, error_dynamics
    from multihop.certificate import worst_case
    from multihop.certificate.tightness_sparse import worst_case_sparse

    from ._common import peak_memory

    t = time.perf_counter()
    obs = _design(kind, args)
    t_design = time.perf_counter() - t
    t = time.perf_counter()
    rate = certified_rate(obs)
    t_rate = time.perf_counter() - t
    t = time.perf_counter()
    cert = certify(obs)
    t_cert = time.perf_counter() - t
    ed = error_dynamics(obs)
    t = time.perf_counter()
    wc = worst_case(ed, cert.rate) if ed.size <= 64 else worst_case_sparse(ed, cert.rate)
    t_wc = time.perf_counter() - t
    parts = ("kappa", "gamma_c", "gamma_d")
    out: dict[str, Any] = {
        "p": ed.p, "n": obs.scenario.n, "states": ed.size, "depth": obs.decomposition.max_hop,
        "design_seconds": t_design, "rate_seconds": t_rate, "certify_seconds": t_cert,
        "worst_case_seconds": t_wc, "method": cert.method, "rate": cert.rate,
        "requested_rate": cert.requested_rate, "certified_rate_alone": rate,
        **{k: getattr(cert, k) for k in parts},
        "worst_found": {k: getattr(wc, k) for k in parts},
        "ratio": {k: getattr(cert, k) / getattr(wc, k) if getattr(wc, k) > 0 else None
                  for k in parts},
        "notes": list(cert.notes),
    }
    if cert.method != "direct" and ed.size <= 500:
        # the exact rung as the reference the issue asks for ("within 2x of the exact sup")
        t = time.perf_counter()
        ref = certify(obs, method="direct")
        out["direct_reference"] = {"seconds": time.perf_counter() - t,
                                   **{k: getattr(ref, k) for k in parts}}
    if memory:
        out["memory"] = peak_memory(_certify_alone, kind, args)
    return out


def growth(ps: tuple[int, ...]) -> dict[str, Any]:
    """``certify`` time on random 3-regular networks (n = 16) and the fitted exponent."""
    from multihop import certify

    times = []
    for p in ps:
        obs = _design("regular", (p, 16))
        t = time.perf_counter()
        certify(obs, method="cascade")
        times.append(time.perf_counter() - t)
    slope = float(np.polyfit(np.log(ps), np.log(times), 1)[0]) if len(ps) > 1 else math.nan
    return {"p": list(ps), "seconds": times, "exponent": slope}


def render(res: dict[str, Any]) -> str:
    """The markdown tables of RESULTS.md."""
    lines = ["| network | states | depth | rung | certify s | goal s | met | rate | kappa"
             " (ratio) | gamma_C (ratio) | gamma_D (ratio) | peak RSS |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in res["table"]:
        r = row["result"]
        mem = r.get("memory", {}).get("rss_peak_bytes")
        rat = r["ratio"]
        lines.append(
            f"| {row['label']} | {r['states']} | {r['depth']} | {r['method']} |"
            f" {r['certify_seconds']:.3g} | {row['goal']:g} |"
            f" {'yes' if r['certify_seconds'] < row['goal'] else 'no'} | {r['rate']:.4g} |"
            + "".join(f" {r[k]:.4g} ({rat[k]:.3g}x) |" if rat[k] else f" {r[k]:.4g} (-) |"
                      for k in ("kappa", "gamma_c", "gamma_d"))
            + (f" {mem / 2**30:.2f} GiB |" if mem else " - |"))
    refs = [(row["label"], row["result"]) for row in res["table"]
            if "direct_reference" in row["result"]]
    for label, r in refs:
        ref = r["direct_reference"]
        lines += ["", f"{label}: the exact `direct` rung ({ref['seconds']:.3g} s, not part of"
                  " `auto` within the default budget) gives "
                  + ", ".join(f"{k} {ref[k]:.4g}" for k in ("kappa", "gamma_c", "gamma_d"))
                  + f"; the `{r['method']}` kappa is {r['kappa'] / ref['kappa']:.3g}x of it"
                  f" (between this and {r['ratio']['kappa']:.3g}x of the exact sup)."]
    g = res["growth"]
    lines += ["", f"Certified rate alone at 1000 agents: {res['rate_1000_seconds']:.3g} s"
              " (goal < 1 s).", "",
              "Growth of `certify` (cascade) on in-degree-3 networks, n = 16: "
              + ", ".join(f"p = {p}: {s:.3g} s" for p, s in zip(g["p"], g["seconds"],
                                                                 strict=True))
              + f"; exponent {g['exponent']:.2f} (goal <= 1.3)."]
    return "\n".join(lines)


def run(quick: bool = False, log: Any = print) -> dict[str, Any]:
    """Every row of the issue's table (``quick``: the two small ones, no growth fit)."""
    rows = TABLE[:1] if quick else TABLE
    table = []
    for label, kind, args, goal in rows:
        log(f"certificate: {label}")
        table.append({"label": label, "goal": goal,
                      "result": one(kind, args, memory=not quick)})
    res: dict[str, Any] = {"table": table}
    res["growth"] = growth((10, 30) if quick else GROWTH)
    obs = _design("regular", (1000, 16)) if not quick else _design("paper", ())
    from multihop import certified_rate

    t = time.perf_counter()
    certified_rate(obs)
    res["rate_1000_seconds"] = time.perf_counter() - t
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--output", type=Path, default=HERE)
    a = ap.parse_args()
    res = run(a.quick)
    a.output.mkdir(parents=True, exist_ok=True)
    (a.output / "certificates.json").write_text(json.dumps(res, indent=1, default=float))
    print(render(res))


if __name__ == "__main__":
    main()
