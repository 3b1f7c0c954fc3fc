"""The targets of issue 5, checked against the measured results.

Each target is a ratio on this machine; :func:`evaluate` returns, per target,
the measured value, the threshold, whether it is met, and the measurement it
comes from.
"""

from __future__ import annotations

from typing import Any

__all__ = ["GIB", "evaluate"]

GIB = 1024**3


def _target(key: str, text: str, value: float | None, threshold: float, met: bool | None,
            detail: str) -> dict[str, Any]:
    return {"key": key, "target": text, "value": value, "threshold": threshold, "met": met,
            "detail": detail}


def _rows(res: dict[str, Any], p: int) -> list[dict[str, Any]]:
    return [r for r in res["simulation"]["rows"] if r["p"] == p and r["case"] != "paper"]


def _solve_ivp(res: dict[str, Any], p: int) -> list[dict[str, Any]]:
    out = []
    rows = _rows(res, p)
    for key, label in (("solve_ivp", "vectorised rhs"), ("dense", "dense stacked matrix")):
        got = [(r["ratios"][key], r) for r in rows if r["ratios"].get(key) is not None]
        if not got:
            continue
        worst, row = min(got, key=lambda g: g[0])
        acc = all(r["engine"]["error"] is not None and r[key]["error"] is not None
                  and r["engine"]["error"] <= r[key]["error"] for _, r in got)
        out.append(_target(
            f"solve_ivp_{key}", f">= 100x faster than solve_ivp ({label}) at equal or better"
            f" accuracy, {p} agents, noise-free and noisy", worst, 100.0,
            worst >= 100 and acc,
            f"smallest ratio over {len(got)} cases: {row['case']}"
            f" {'noisy' if row['noise'] else 'noise-free'}; engine at least as accurate in"
            f" every case: {acc}"))
    return out


def _euler(res: dict[str, Any]) -> dict[str, Any]:
    rows = list(res["simulation"]["rows"])
    speed = min(r["ratios"]["euler"] for r in rows)
    acc = min(r["ratios"]["euler_accuracy"] or 0.0 for r in rows)
    slow = min(rows, key=lambda r: r["ratios"]["euler"])
    return _target("euler", "faster than forward Euler (dt = 0.01) at >= 1e4 times better"
                   " accuracy (every case)", speed, 1.0, speed > 1 and acc >= 1e4,
                   f"slowest ratio {speed:.3g} ({slow['case']}"
                   f" {'noisy' if slow['noise'] else 'noise-free'}); smallest accuracy ratio"
                   f" {acc:.3g}")


def _growth(res: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for sweep in ("vs_p_regular3", "vs_p_ring"):
        sw = res["design"][sweep]
        for stage, label in (("design_total", "design (decomposition + gains)"),
                             ("simulate", "simulation, noise-free"),
                             ("simulate_noisy", "simulation, noisy")):
            e = sw["exponents"].get(stage)
            emin = sw.get("exponents_of_minima", {}).get(stage)
            out.append(_target(f"growth_{sweep}_{stage}",
                               f"growth exponent in p <= 1.2: {label}, {sw['graph']}", e, 1.2,
                               None if e is None else e <= 1.2,
                               f"p = {[pt['p'] for pt in sw['points']]}; fitted to the"
                               f" minima: {'-' if emin is None else f'{emin:.3g}'}"))
    return out


def evaluate(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Every target with its measured value (``met`` is None where nothing was measured)."""
    out: list[dict[str, Any]] = []
    sizes = sorted({r["p"] for r in res["simulation"]["rows"] if r["case"] != "paper"})
    p = 100 if 100 in sizes else sizes[-1]
    out += _solve_ivp(res, p)
    out.append(_euler(res))
    out += _growth(res)
    mem = res["machine"]["memory_case"]
    rss = mem.get("rss_peak_bytes")
    out.append(_target("memory", f"{mem['p']} agents x n = {mem['n']} x {mem['periods']}"
                       " periods, noisy, simulated and stored, within 4 GiB peak",
                       None if rss is None else rss / GIB, 4.0,
                       None if rss is None else rss <= 4 * GIB,
                       "peak resident set of a fresh process (GiB); traced peak"
                       f" {mem.get('traced_peak_bytes', 0) / GIB:.3g} GiB"))
    mc = res["montecarlo"]
    out.append(_target("montecarlo", f"batched Monte Carlo ({mc['runs']} runs) >= 10x faster"
                       " than a loop of single runs", mc["speedup"], 10.0, mc["speedup"] >= 10,
                       f"runs differing from the loop: {mc['runs_differing_from_loop']}"))
    flows = res["machine"]["flows"]
    big = max(flows, key=lambda f: f["flow_flops"])
    frac = big["flow_engine"]["fraction_of_matmul"]
    out.append(_target("flops", "inner loop at >= 30 % of the matmul rate at large batch",
                       frac, 0.3, frac >= 0.3,
                       f"{big['case']} x {big['runs']} runs; proposed BLAS flow"
                       f" {big['flow_proposed']['fraction_of_matmul']:.0%}"))
    return out
