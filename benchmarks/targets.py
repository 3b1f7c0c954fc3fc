"""The targets of issues 5 and 15, checked against the measured results.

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


def _issue15(res: dict[str, Any], p: int) -> list[dict[str, Any]]:
    """The targets of issue 15 (simulation speed near the hardware limit)."""
    out = []
    rows = _rows(res, p)

    def case(r: dict[str, Any]) -> str:
        return f"{r['case']} {'noisy' if r['noise'] else 'noise-free'}"

    for noisy, label in ((False, "noise-free"), (True, "noisy, hold step T/10")):
        got = [(r["ratios"]["dense"], r) for r in rows
               if r["noise"] == noisy and r["ratios"].get("dense") is not None]
        if got:
            worst, row = min(got, key=lambda g: g[0])
            out.append(_target(f"i15_dense_{'noisy' if noisy else 'free'}",
                               f"issue 15: >= 200x faster than stacked solve_ivp (RK45, rtol"
                               f" 1e-8), {p} agents, {label}", worst, 200.0, worst >= 200,
                               f"smallest over {len(got)} cases: {case(row)}"))
    got = [(r["ratios"]["solve_ivp"], r) for r in rows]
    if got:
        worst, row = min(got, key=lambda g: g[0])
        out.append(_target("i15_vectorised", f"issue 15: >= 20x faster than vectorised-RHS"
                           f" solve_ivp, {p} agents", worst, 20.0, worst >= 20,
                           f"smallest over {len(got)} cases: {case(row)}"))
    allrows = list(res["simulation"]["rows"])
    slow = min(allrows, key=lambda r: r["ratios"]["euler"])
    acc = min(r["ratios"]["euler_accuracy"] or 0.0 for r in allrows)
    out.append(_target("i15_euler", "issue 15: >= 3x faster than forward Euler dt = 0.01,"
                       " every case, at >= 1e12x better accuracy", slow["ratios"]["euler"],
                       3.0, slow["ratios"]["euler"] >= 3 and acc >= 1e12,
                       f"slowest: {case(slow)}; smallest accuracy ratio {acc:.3g}"))
    per = res["machine"].get("periods", [])
    batched = [pc for pc in per if pc["runs"] > 1]
    if batched:
        big = max(batched, key=lambda pc: pc["period_flops"])
        out.append(_target("i15_flops", "issue 15: a simulated period (flow + jump), 100 runs"
                           " batched, at >= 40 % of a matmul of equal flops",
                           big["fraction_of_square"], 0.4, big["fraction_of_square"] >= 0.4,
                           f"{big['case']} x {big['runs']} runs, noise-free,"
                           f" {big['gflops']:.3g} GFlop/s"))
    single = [pc for pc in per if pc["runs"] == 1]
    if single:
        big = max(single, key=lambda pc: pc["period_flops"])
        out.append(_target("i15_ideal", "issue 15: per-period cost <= 5x flop count / measured"
                           " batched-matmul rate, 1 run", big["over_ideal"], 5.0,
                           big["over_ideal"] <= 5,
                           f"{big['case']}: {big['period_seconds'] * 1e6:.3g} us per period"
                           f" against {big['ideal_seconds'] * 1e6:.3g} us"))
    for sweep in ("vs_p_regular3", "vs_p_ring"):
        sw = res["design"][sweep]
        for stage, label in (("simulate", "noise-free"), ("simulate_noisy", "noisy")):
            e = sw["exponents"].get(stage)
            out.append(_target(f"i15_growth_{sweep}_{stage}", f"issue 15: growth exponent"
                               f" in p <= 1.0: simulation, {label}, {sw['graph']}", e, 1.0,
                               None if e is None else e <= 1.0,
                               f"p = {[pt['p'] for pt in sw['points']]}"))
    for big in res["montecarlo"].get("large", []):
        mem = big["memory"]
        rss = mem.get("rss_peak_bytes")
        out.append(_target(f"i15_mc_{big['case']}", f"issue 15: simulate(runs={big['runs']})"
                           f" on {big['case']} in chunks within the documented memory bound",
                           None if rss is None else rss / GIB, big["bound_bytes"] / GIB,
                           None if rss is None else bool(big["within_bound"]),
                           f"peak resident set (GiB), chunks of {big['chunk']} runs,"
                           f" {big['seconds']:.3g} s"))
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
    einsum = big.get("flow_einsum", big["flow_engine"])
    out.append(_target("flops", "inner loop at >= 30 % of the matmul rate at large batch",
                       frac, 0.3, frac >= 0.3,
                       f"{big['case']} x {big['runs']} runs; the BLAS flow (default since issue"
                       f" 15; the einsum flow: {einsum['fraction_of_matmul']:.0%})"))
    out += _issue15(res, p)
    return out
