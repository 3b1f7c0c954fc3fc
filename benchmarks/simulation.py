"""(a) The engine against solve_ivp and forward Euler, at measured accuracy.

For every case (the paper's example, directed rings and random 3-regular
graphs), noise-free and with held noise (the same explicit disturbance arrays
for every method), the stacked state just after each jump is compared with a
reference:

* the dense ``expm`` of the whole stacked system (:func:`.baselines.run_stacked_expm`)
  where ``n (p + 1)`` is moderate: an independent exact computation;
* otherwise the engine itself, which the smaller cases validate (against that
  reference and against DOP853 at ``rtol = 1e-12``).

Baselines on large networks run a shorter horizon and their time is
extrapolated per period (the work per period is the same every period).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from multihop.gains import ObserverDesign

from . import baselines as bl
from . import cases
from ._common import (
    engine_states,
    make_noise,
    quiet_design,
    rel_error,
    run_engine,
    timed,
    traced_peak,
)
from .config import Config

__all__ = ["build_cases", "run"]


def build_cases(cfg: Config) -> list[cases.Case]:
    """The paper's example, then rings and random 3-regular graphs of each size."""
    out = [cases.paper()]
    for p in cfg.sim_sizes:
        out.append(cases.ring(p, cfg.sim_n))
        out.append(cases.random_regular(p, cfg.sim_n))
    return out


def _method(label: str, timing: Any, periods: int, states: Any, ref: Any,
            memory: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"method": label, "periods": periods, "time": timing.as_dict(),
            "per_period": timing.median / periods,
            "error": None if ref is None else rel_error(states, ref[:periods]),
            "memory": memory}


def _case_row(cfg: Config, case: cases.Case, obs: ObserverDesign, noisy: bool,
              log: Any) -> dict[str, Any]:
    P = cfg.periods
    T = case.scenario.network.period
    noise = make_noise(case, P, T / cfg.hold_divisions) if noisy else None
    st = bl.Stacked.from_design(obs)
    z0 = st.z0(case.x0, case.xhat0)
    N = case.n * (case.p + 1)
    tag = f"{case.name} {'noisy' if noisy else 'noise-free'}"

    t_cold, _ = timed(lambda: run_engine(case, obs, P, noise, engine="events"), 1)
    t_eng, traj = timed(lambda: run_engine(case, obs, P, noise), cfg.repeats, budget=20.0)
    t_ev, ev = timed(lambda: run_engine(case, obs, P, noise, engine="events"), cfg.repeats,
                     budget=20.0)
    t_det, det = timed(lambda: run_engine(case, obs, P, noise, deterministic=True),
                       cfg.repeats, budget=20.0)
    eng = engine_states(traj)
    bitwise = bool(np.array_equal(det.xhat, ev.xhat) and np.array_equal(det.x, ev.x))
    dev = rel_error(eng, engine_states(ev))
    if cfg.reference_max_size >= N:
        ref, ref_label = bl.run_stacked_expm(st, z0, P, noise), "stacked expm"
        eng_err: float | None = rel_error(eng, ref)
    else:
        ref, ref_label, eng_err = eng, "engine (validated on the smaller cases)", None
    log(f"  {tag}: engine {t_eng.median:.3g} s, error {eng_err}")
    large = case.p >= cfg.large_p
    Pb = cfg.baseline_periods_large if large else P
    mem = cfg.quick or case.p >= 100

    t_rk, rk = timed(lambda: bl.run_solve_ivp(st, z0, Pb, noise), cfg.baseline_repeats,
                     budget=30.0)
    t_eu, eu = timed(lambda: bl.run_euler(st, z0, Pb, noise), cfg.baseline_repeats,
                     budget=30.0)
    def memory(fn: Any) -> dict[str, Any] | None:
        return traced_peak(fn) if mem else None

    row: dict[str, Any] = {
        "case": case.name, "p": case.p, "n": case.n, "edges": len(case.scenario.network.edges),
        "max_hops": max(obs.decomposition.hops), "noise": noisy,
        "hold_step": None if noise is None else noise.hold, "periods": P,
        "stacked_size": N, "reference": ref_label,
        "engine": {"method": "engine", "periods": P, "time": t_eng.as_dict(),
                   "per_period": t_eng.median / P, "error": eng_err,
                   "discretisations": traj.discretisations,
                   "memory": memory(lambda: run_engine(case, obs, P, noise)),
                   "first_call_seconds": t_cold.median},
        "events": {"method": "event queue (einsum)", "periods": P, "time": t_ev.as_dict(),
                   "per_period": t_ev.median / P},
        "deterministic": {"method": "fused, deterministic=True (einsum)", "periods": P,
                          "time": t_det.as_dict(), "per_period": t_det.median / P,
                          "bitwise_equal_to_events": bitwise},
        "fused_vs_events_deviation": dev,
        "solve_ivp": _method("solve_ivp RK45 (vectorised rhs)", t_rk, Pb, rk, ref,
                             memory(lambda: bl.run_solve_ivp(st, z0, Pb, noise))),
        "euler": _method("forward Euler dt = 0.01", t_eu, Pb, eu, ref,
                         memory(lambda: bl.run_euler(st, z0, Pb, noise))),
        "dop853": None, "dense": None,
    }
    log(f"  {tag}: solve_ivp {t_rk.median:.3g} s / {Pb} periods,"
        f" euler {t_eu.median:.3g} s")
    if not large:
        t_dp, dp = timed(lambda: bl.run_solve_ivp(st, z0, P, noise, method="DOP853",
                                                  rtol=1e-12, atol=1e-14),
                         cfg.baseline_repeats, budget=30.0)
        row["dop853"] = _method("solve_ivp DOP853 rtol 1e-12", t_dp, P, dp, ref)
        row["engine"]["error_vs_dop853"] = rel_error(eng, dp)
    if cfg.dense_max_size >= N:
        Pd = min(P, cfg.dense_periods) if case.p >= 100 else P
        t_de, de = timed(lambda: bl.run_solve_ivp_dense(st, z0, Pd, noise), 1, budget=60.0)
        row["dense"] = _method("solve_ivp RK45 (dense stacked matrix)", t_de, Pd, de, ref)
    e = row["engine"]["per_period"]
    row["ratios"] = {k: (row[k]["per_period"] / e if row[k] is not None else None)
                     for k in ("solve_ivp", "dop853", "dense", "euler", "events",
                               "deterministic")}
    return row


def run(cfg: Config, log: Any = print) -> tuple[dict[str, Any], dict[str, ObserverDesign]]:
    """Measure every case; return the results and the designs (reused by other sections)."""
    rows = []
    designs: dict[str, ObserverDesign] = {}
    design_time: dict[str, float] = {}
    for case in build_cases(cfg):
        t, obs = timed(lambda case=case: quiet_design(case), 1)
        designs[case.name] = obs
        design_time[case.name] = t.median
        log(f"(a) {case.name}: p = {case.p}, n = {case.n}, design {t.median:.3g} s,"
            f" max hops {max(obs.decomposition.hops)}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for noisy in (False, True):
                rows.append(_case_row(cfg, case, obs, noisy, log))
    validated = [r["engine"]["error"] for r in rows if r["engine"]["error"] is not None]
    worst = max(validated) if validated else None
    for r in rows:
        eng_err = r["engine"]["error"] if r["engine"]["error"] is not None else worst
        eu = r["euler"]["error"]
        r["ratios"]["euler_accuracy"] = (eu / eng_err if eu is not None and eng_err else None)
        r["ratios"]["solve_ivp_accuracy"] = (r["solve_ivp"]["error"] / eng_err
                                             if eng_err else None)
    return {"rows": rows, "design_seconds": design_time,
            "engine_error_worst_validated": worst,
            "noise_bounds": {"process": 0.04, "measurement": 0.04, "communication": 0.02,
                             "kind": "gaussian"}}, designs


def engine_error_floor(rows: list[dict[str, Any]]) -> float:
    """Largest validated engine error (for cases whose reference is the engine)."""
    vals = [r["engine"]["error"] for r in rows if r["engine"]["error"] is not None]
    return float(np.max(vals)) if vals else float("nan")
