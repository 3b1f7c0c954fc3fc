"""Issue 24: where users spend their time. ``python -m benchmarks.issue24 [--quick]``.

Measures, side by side in one process with one BLAS thread, runs interleaved
(engine, peer, engine, peer, ...) and the minimum of the repeats kept (the
machine is shared: the minimum is the least disturbed run):

1. default recording against ``record="jumps"`` (paper, 10 and 100 agents, 100 periods);
2. small networks: 10 agents, n = 12, against the plain exact peer
   (:class:`.peers.SparsePeer`), and the fixed cost of a call with its profile;
3. Monte Carlo on the paper's example (10 s, hold 1 ms, box noise at the paper's
   bounds, 1000 runs, final state) against the batched numpy peer
   (:func:`.peers.montecarlo_peer`) and the flop-rate and random-number bounds;
4. noisy networks against sparse forward Euler (dt = hold step = T / 10) at 100
   and 1000 agents;
5. start-up of ``import multihop`` and ``multihop --help`` against
   ``python -c "import numpy, scipy.linalg"``;
6. a streamed study of 10^5 runs (:func:`multihop.sweeps.stream_runs`): wall time and
   peak memory in a fresh process.

Writes ``benchmarks/issue24.json`` and the section between the ``issue24``
markers of ``benchmarks/RESULTS.md`` (every number there comes from the json).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import cProfile
import io
import json
import pstats
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from multihop import examples, simulate
from multihop.gains import design
from multihop.simulation.engine import ObserverMatrices
from multihop.simulation.plan import RunOptions, RunPlan
from multihop.simulation.settings import Overrides, resolve_settings
from multihop.simulation.stacked import STACKED_MAX, STACKED_RUNS, StackedLoop, use_stacked

from . import cases
from ._common import NOISE_BOUNDS, engine_states, make_noise, quiet_design, rel_error
from .baselines import Stacked
from .machine import period_flops
from .peers import SparsePeer, euler_peer, montecarlo_peer

HERE = Path(__file__).resolve().parent
START, END = "<!-- issue24:start -->", "<!-- issue24:end -->"


def interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Minimum seconds of each function, the functions called in turn ``repeats`` times."""
    for f in fns.values():
        f()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def _quiet(fn: Callable[..., Any], *a: Any, **kw: Any) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **kw)


def _noise_kw(T: float) -> dict[str, Any]:
    d, m, w = NOISE_BOUNDS
    return {"process": d, "measurement": m, "communication": w, "kind": "box",
            "hold_step": T / 10}


# -- 1. default recording ----------------------------------------------------------------
def recording(quick: bool) -> list[dict[str, Any]]:
    rows = []
    for case, noisy, periods in [(c, nz, k) for c in (cases.paper(), cases.random_regular(10, 12),
                                                      cases.random_regular(100, 12))
                                 for k in ((20,) if quick else (10, 100))
                                 for nz in (False, True)]:
        obs, sc = quiet_design(case), case.scenario
        T = sc.network.period
        if True:
            kw: dict[str, Any] = {"duration": periods * T, "x0": case.x0, "xhat0": case.xhat0}
            kw.update(_noise_kw(T) if noisy else
                      {"process": 0.0, "measurement": 0.0, "communication": 0.0})
            t = interleaved({
                "default": lambda kw=kw, sc=sc, obs=obs: _quiet(simulate, sc, obs, **kw),
                "jumps": lambda kw=kw, sc=sc, obs=obs: _quiet(simulate, sc, obs, record="jumps",
                                                              **kw)}, 3 if quick else 21)
            full = _quiet(simulate, sc, obs, seed=1, **kw)
            jumps = _quiet(simulate, sc, obs, seed=1, record="jumps", **kw)
            dev = rel_error(engine_states(full), engine_states(jumps))
            rows.append({"case": case.name, "noisy": noisy, "periods": periods,
                         "N": sc.n * (sc.p + 1),
                         "jumps_stacked": use_stacked(_plan(sc, obs, dict(kw, record="jumps")),
                                                      False),
                         "default_stacked": use_stacked(_plan(sc, obs, dict(kw, record="all")),
                                                        False),
                         "records": int(full.t.size), "records_jumps": int(jumps.t.size),
                         "default_s": t["default"],
                         "jumps_s": t["jumps"], "ratio": t["default"] / t["jumps"],
                         "deviation_at_jumps": dev})
    return rows


# -- 2. small networks -------------------------------------------------------------------
def _profile(fn: Callable[[], Any], calls: int) -> str:
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(8)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    keep = [ln for ln in lines if "{" in ln or "/" in ln][-8:]
    return "\n".join(ln.replace(str(HERE.parent) + "/", "") for ln in keep)


def small(quick: bool) -> dict[str, Any]:
    case = cases.random_regular(10, 12)
    obs, sc = quiet_design(case), case.scenario
    T = sc.network.period
    periods = 20 if quick else 100
    st = Stacked.from_design(obs)
    z0 = st.z0(case.x0, case.xhat0)
    rows = []
    for noisy in (False, True):
        noise = make_noise(case, periods, T / 10) if noisy else None
        kw: dict[str, Any] = {"duration": periods * T, "x0": case.x0, "xhat0": case.xhat0,
                              "record": "jumps"}
        kw.update(noise.simulate_kwargs() if noise is not None else {})
        peer = SparsePeer(st, None if noise is None else noise.hold)
        # engine and peer interleaved, each with its matrices in cache; the peer's setup
        # (per-agent expm, sparse assembly) apart: between the two it would evict them
        t = interleaved({
            "engine": lambda kw=kw: _quiet(simulate, sc, obs, **kw),
            "peer": lambda peer=peer, noise=noise: peer.run(z0, periods, noise)},
            3 if quick else 31)
        t.update(interleaved({"peer_with_setup": lambda noise=noise: SparsePeer(
            st, None if noise is None else noise.hold).run(z0, periods, noise)},
            2 if quick else 5))
        ref = engine_states(_quiet(simulate, sc, obs, **kw))
        dev = rel_error(peer.run(z0, periods, noise)[1::2], ref)
        rows.append({"noisy": noisy, "periods": periods, "engine_s": t["engine"],
                     "peer_s": t["peer"], "peer_setup_s": t["peer_with_setup"],
                     "speedup": t["peer"] / t["engine"], "deviation": dev})
    one = {"duration": T, "x0": case.x0, "xhat0": case.xhat0, "record": "jumps",
           "process": 0.0, "measurement": 0.0, "communication": 0.0}
    many = dict(one, duration=101 * T)
    t = interleaved({"one": lambda: simulate(sc, obs, **one),
                     "many": lambda: simulate(sc, obs, **many)}, 20 if quick else 200)
    marginal = (t["many"] - t["one"]) / 100
    plan = _plan(sc, obs, one)
    t_run = interleaved({"run": lambda: StackedLoop(_plan(sc, obs, many)).run(),
                         "build": lambda: _plan(sc, obs, many)}, 20 if quick else 200)
    return {"case": case.name, "n": st.n, "p": st.p, "N": st.n * (st.p + 1),
            "stacked": use_stacked(plan, False), "stacked_max": STACKED_MAX,
            "stacked_runs": STACKED_RUNS,
            "period_flops": period_flops(1, st.p, st.n, int(st.G.shape[0])),
            "dense_period_flops": 2 * (st.n * (st.p + 1)) ** 2,
            "rows": rows, "call_one_period_s": t["one"], "call_101_periods_s": t["many"],
            "loop_101_periods_s": t_run["run"] - t_run["build"],
            "marginal_period_s": marginal, "fixed_s": t["one"] - marginal,
            "crossover": crossover(quick),
            "profile": _profile(lambda: simulate(sc, obs, **one), 200)}


def _plan(sc: Any, obs: Any, kw: dict[str, Any]) -> RunPlan:
    """The run plan of ``simulate(sc, obs, **kw)`` (one run; ``record`` from ``kw``)."""
    ov = {k: v for k, v in kw.items() if k != "record"}
    return RunPlan.build(resolve_settings(sc, Overrides(**ov)), obs, ObserverMatrices.cached(obs),
                         RunOptions(None, kw["record"]), runs=1)


def crossover(quick: bool) -> list[dict[str, Any]]:
    """The stacked path against the per-agent kernels by size: one run, 100 periods, jumps."""
    from multihop.simulation import runner, stacked

    rows = []
    for p in ([10] if quick else [6, 10, 16, 20, 30, 50]):
        case = cases.random_regular(p, 12)
        obs, sc = quiet_design(case), case.scenario
        T = sc.network.period
        for noisy in (False, True):
            kw: dict[str, Any] = {"duration": 100 * T, "x0": case.x0, "xhat0": case.xhat0,
                                  "record": "jumps"}
            kw.update({"process": 0.04, "measurement": 0.04, "communication": 0.02,
                       "kind": "box", "hold_step": T / 10} if noisy else
                      {"process": 0.0, "measurement": 0.0, "communication": 0.0})

            def on(kw: dict[str, Any] = kw, sc: Any = sc, obs: Any = obs) -> Any:
                old = stacked.STACKED_MAX
                stacked.STACKED_MAX = 10**9             # the stacked path at any size
                try:
                    return _quiet(simulate, sc, obs, **kw)
                finally:
                    stacked.STACKED_MAX = old

            def off(kw: dict[str, Any] = kw, sc: Any = sc, obs: Any = obs) -> Any:
                runner.use_stacked = lambda plan, deterministic: False
                try:
                    return _quiet(simulate, sc, obs, **kw)
                finally:
                    runner.use_stacked = stacked.use_stacked

            t = interleaved({"stacked": on, "agents": off}, 3 if quick else 11)
            rows.append({"p": p, "N": 12 * (p + 1), "noisy": noisy, "stacked_s": t["stacked"],
                         "agents_s": t["agents"], "ratio": t["agents"] / t["stacked"],
                         "deviation": rel_error(engine_states(on()), engine_states(off()))})
    return rows


# -- 3. Monte Carlo ----------------------------------------------------------------------
def montecarlo(quick: bool) -> dict[str, Any]:
    sc = examples.paper(consensus="paper")
    obs = _quiet(design, sc)
    runs = 100 if quick else 1000
    duration, hold = (1.0 if quick else 10.0), 1e-3
    d, m, w = NOISE_BOUNDS
    kw = {"duration": duration, "hold_step": hold, "process": d, "measurement": m,
          "communication": w, "kind": "box", "record": "final"}
    st = Stacked.from_design(obs)
    spec = sc.simulation
    assert spec is not None
    z0 = st.z0(spec.x0, np.zeros((sc.p, sc.n)))
    t = interleaved({
        "engine": lambda: _quiet(simulate, sc, obs, runs=runs, seed=0, **kw),
        "peer": lambda: montecarlo_peer(st, z0, runs, duration, hold, NOISE_BOUNDS)},
        2 if quick else 3)
    # flops of the engine's work per run: per period L = T / h composed hold steps
    mats = ObserverMatrices.cached(obs)
    n, p, E = mats.n, mats.p, mats.edges
    mw = mats.own_width
    L = round(sc.network.period / hold)
    periods = round(duration / sc.network.period)
    deg = int(np.bincount(mats.receivers, minlength=p).max())
    per_period = (2 * (L + 1) * n * p * n + 2 * p * (n + L * mw) * n + 2 * (L + 1) * n * n
                  + 2 * p * (deg + 1) * n * n)
    flops = per_period * periods * runs
    u = np.random.default_rng(0).random((runs, (L + 1) * n))
    S = np.random.default_rng(1).random(((L + 1) * n, p * n))
    t_mm = interleaved({"mm": lambda: u @ S}, 20)["mm"]
    mm_rate = 2 * runs * (L + 1) * n * p * n / t_mm
    numbers = (round(duration / hold) * (n + int(mats.m.sum())) + periods * E * n) * runs
    from multihop.simulation.disturbances import CHUNK

    def padded(k: int) -> int:
        return -(-k // CHUNK) * CHUNK                 # drawn in whole chunks of indices
    drawn = (padded(round(duration / hold)) * (n + p * mats.B.shape[2])
             + padded(periods) * E * n) * runs
    buf = np.empty(2**16)
    rng = np.random.default_rng(0)

    def draw() -> None:
        for _ in range(16):
            rng.random(out=buf)

    t_rng = interleaved({"rng": draw}, 20)["rng"] / (16 * buf.size)
    flop_bound = flops / mm_rate
    rng_bound = numbers * t_rng
    return {"runs": runs, "duration": duration, "hold": hold, "engine_s": t["engine"],
            "peer_s": t["peer"], "engine_runs_per_s": runs / t["engine"],
            "peer_runs_per_s": runs / t["peer"], "speedup": t["peer"] / t["engine"],
            "flops": flops, "matmul_gflops": mm_rate / 1e9, "flop_bound_s": flop_bound,
            "random_numbers": numbers, "engine_numbers": drawn,
            "ns_per_number": t_rng * 1e9, "rng_bound_s": rng_bound,
            "x_flop_bound": t["engine"] / flop_bound,
            "x_flop_and_rng_bound": t["engine"] / (flop_bound + rng_bound),
            "profile": _profile(lambda: _quiet(simulate, sc, obs, runs=runs, seed=0, **kw), 1)}


# -- 4. against Euler --------------------------------------------------------------------
def euler(quick: bool) -> list[dict[str, Any]]:
    rows = []
    periods = 10 if quick else 100
    for p in ([100] if quick else [100, 1000]):
        case = cases.random_regular(p, 12)
        obs, sc = quiet_design(case), case.scenario
        T = sc.network.period
        noise = make_noise(case, periods, T / 10)
        st = Stacked.from_design(obs)
        z0 = st.z0(case.x0, case.xhat0)
        kw: dict[str, Any] = {"duration": periods * T, "x0": case.x0, "xhat0": case.xhat0,
                              "record": "jumps", **noise.simulate_kwargs()}
        t = interleaved({"engine": lambda kw=kw, sc=sc, obs=obs: _quiet(simulate, sc, obs, **kw),
                         "euler": lambda st=st, z0=z0, noise=noise: euler_peer(
                             st, z0, periods, noise, noise.hold)}, 3 if quick else 5)
        ref = engine_states(_quiet(simulate, sc, obs, **kw))
        exact = SparsePeer(st, noise.hold).run(z0, periods, noise)[1::2]
        eu = euler_peer(st, z0, periods, noise, noise.hold)
        rows.append({"case": case.name, "periods": periods, "engine_s": t["engine"],
                     "euler_s": t["euler"], "speedup": t["euler"] / t["engine"],
                     "engine_error": rel_error(ref, exact), "euler_error": rel_error(eu, exact),
                     "profile": _profile(lambda kw=kw, sc=sc, obs=obs: _quiet(
                         simulate, sc, obs, **kw), 1)})
    return rows


# -- 6. streamed study ------------------------------------------------------------------
_STREAM = """
import resource, sys, time, warnings
warnings.simplefilter("ignore")
from multihop import examples
from multihop.sweeps.stream import load_runs, stream_runs
runs, chunk, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
sc = examples.paper(consensus="paper")
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
stream_runs(sc, runs=runs, chunk=chunk, path=path, duration=1.0, hold_step=1e-3,
            process=0.04, measurement=0.04, communication=0.02, kind="box")
wall = time.perf_counter() - t0
n = load_runs(path).sizes["run"]
print(wall, before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, n)
"""


def streamed(quick: bool) -> dict[str, Any]:
    import tempfile

    runs, chunk = (2000, 500) if quick else (10**5, 10**4)
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", _STREAM, str(runs), str(chunk),
                              str(Path(tmp) / "study")], check=True, capture_output=True,
                             text=True, timeout=1800)
    wall, before, peak, n = out.stdout.split()
    assert int(n) == runs
    return {"runs": runs, "chunk": chunk, "duration": 1.0, "hold": 1e-3, "wall_s": float(wall),
            "rss_before_gib": int(before) / 2**20, "rss_peak_gib": int(peak) / 2**20,
            "runs_per_s": runs / float(wall),
            "extrapolated_1e6_s": float(wall) * 10**6 / runs}


# -- 5. start-up -------------------------------------------------------------------------
def startup(quick: bool) -> dict[str, Any]:
    py = sys.executable
    cli = shutil.which("multihop", path=str(Path(py).parent)) or "multihop"
    cmds = {"numpy_scipy": [py, "-c", "import numpy, scipy.linalg"],
            "import_multihop": [py, "-c", "import multihop"],
            "multihop_help": [cli, "--help"]}

    def runner(cmd: list[str]) -> Callable[[], None]:
        return lambda: subprocess.run(cmd, check=True, capture_output=True, timeout=120)

    t = interleaved({k: runner(c) for k, c in cmds.items()}, 3 if quick else 11)
    return {**{f"{k}_s": v for k, v in t.items()},
            "import_ratio": t["import_multihop"] / t["numpy_scipy"],
            "help_ratio": t["multihop_help"] / t["numpy_scipy"]}


# -- report ------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return f"{x:.3g}"


def report(res: dict[str, Any]) -> str:
    """The RESULTS.md section (markdown) from the measured results."""
    mc, sm, su = res["montecarlo"], res["small"], res["startup"]
    longest = max(r["periods"] for r in res["recording"])
    worst_rec = max((r for r in res["recording"] if r["periods"] == longest),
                    key=lambda r: r["ratio"])
    short = [r for r in res["recording"] if r["periods"] < longest]
    worst_short = max(short, key=lambda r: r["ratio"]) if short else None
    both = [r for r in res["recording"] if r.get("default_stacked")]
    worst_st = max(both, key=lambda r: r["ratio"]) if both else None
    worst_small = min(sm["rows"], key=lambda r: r["speedup"])
    worst_euler = min(res["euler"], key=lambda r: r["speedup"])

    def row(name: str, value: float, thr: float, ok: bool, note: str) -> str:
        verdict = "met" if ok else "**missed**"
        return f"| {name} | {_fmt(value)} | {_fmt(thr)} | {verdict} | {note} |"

    L = [START, "", "## (h) Where users spend their time (issue 24)", "",
         f"Generated by `python -m benchmarks.issue24` on {res['when']} ({res['seconds']:.0f} s);"
         f" load average at start {res['load'][0]}, at end {res['load'][1]} (2 cores shared with"
         " other sessions: every pair of timings is interleaved in one process, one BLAS"
         " thread, and the minimum of the repeats is kept).", "",
         "| target | measured | threshold |  | from |", "|---|---|---|---|---|",
         row(f"default recording within 1.5x of record='jumps', {longest} periods (worst case)",
             worst_rec["ratio"], 1.5, worst_rec["ratio"] <= 1.5,
             f"{worst_rec['case']} {'noisy' if worst_rec['noisy'] else 'noise-free'}"),
         *([row(f"default recording within 1.5x of record='jumps', {worst_short['periods']}"
                " periods (worst case)", worst_short["ratio"], 1.5,
                worst_short["ratio"] <= 1.5, f"{worst_short['case']}"
                f" {'noisy' if worst_short['noisy'] else 'noise-free'}")]
           if worst_short is not None else []),
         *([row("default recording within 1.5x of record='jumps', both on the stacked path"
                " (small networks; worst case)", worst_st["ratio"], 1.5,
                worst_st["ratio"] <= 1.5, f"{worst_st['case']} {worst_st['periods']} periods"
                f" {'noisy' if worst_st['noisy'] else 'noise-free'}")]
           if worst_st is not None else []),
         row("10 agents n = 12: simulate >= 3x the plain exact sparse peer (worst of"
             " noise-free / noisy)", worst_small["speedup"], 3, worst_small["speedup"] >= 3,
             "peer time / engine time, whole 100-period calls, peer matrices prebuilt"),
         row("fixed cost of a call < 200 us", sm["fixed_s"] * 1e6, 200, sm["fixed_s"] < 2e-4,
             "one-period call minus one marginal period (us)"),
         row("Monte Carlo >= 250 runs/s", mc["engine_runs_per_s"], 250,
             mc["engine_runs_per_s"] >= 250, f"{mc['runs']} runs, {mc['duration']:g} s, hold"
             f" {mc['hold']:g}, box noise, record='final'"),
         row("Monte Carlo >= 3x the batched numpy peer", mc["speedup"], 3, mc["speedup"] >= 3,
             f"peer {_fmt(mc['peer_runs_per_s'])} runs/s"),
         row("Monte Carlo within 2x of the flop-rate bound", mc["x_flop_bound"], 2,
             mc["x_flop_bound"] <= 2, f"bound {_fmt(mc['flop_bound_s'])} s; with the random"
             f" numbers {_fmt(mc['x_flop_and_rng_bound'])}x"),
         row("noisy, >= 3x forward Euler dt = 0.01 (worst of 100 / 1000 agents)",
             worst_euler["speedup"], 3, worst_euler["speedup"] >= 3, worst_euler["case"]),
         row("import multihop within 1.5x of import numpy, scipy.linalg", su["import_ratio"],
             1.5, su["import_ratio"] <= 1.5,
             f"{_fmt(su['import_multihop_s'])} s against {_fmt(su['numpy_scipy_s'])} s"),
         row("multihop --help within 1.5x of import numpy, scipy.linalg", su["help_ratio"], 1.5,
             su["help_ratio"] <= 1.5, f"{_fmt(su['multihop_help_s'])} s"), "",
         "### Why the misses are missed", "", *"\n\n".join(_why(res)).split("\n"), "",
         "### Default recording against record='jumps'", "",
         "Default: the output grid of `multihop.simulation.runner.grid_per_period` (about"
         " `PLOT_SAMPLES` points in all, at most 20 per period) and every jump; the samples are"
         " the exact flow from the last jump, evaluated in batches after the loop: on the"
         " stacked path (`multihop.simulation.stacked`, small networks) two block products"
         " per group of steps, else on the per-agent kernels"
         " (`multihop.simulation.fused.Records`). `path`: which path ran the default and"
         " record='jumps'. `deviation`: largest relative difference of the states at the"
         " jumps between the two recordings.", "",
         "| case | noise | periods | records | path (default / jumps) | default (ms) |"
         " jumps (ms) | ratio | deviation |",
         "|---|---|---|---|---|---|---|---|---|"]

    def path(on: Any) -> str:
        return "-" if on is None else "stacked" if on else "per-agent"
    for r in res["recording"]:
        L.append(f"| {r['case']} | {'box' if r['noisy'] else '-'} | {r['periods']} |"
                 f" {r['records']} | {path(r.get('default_stacked'))} /"
                 f" {path(r.get('jumps_stacked'))} | {_fmt(r['default_s'] * 1e3)} |"
                 f" {_fmt(r['jumps_s'] * 1e3)} | {_fmt(r['ratio'])} |"
                 f" {_fmt(r['deviation_at_jumps'])} |")
    L += ["", f"### Small networks ({sm['case']}, n = 12)", "",
          "`simulate(record='jumps')` (whole call, design given) against `benchmarks.peers."
          "SparsePeer` (CSR block matrices from per-agent `expm`, one loop over periods / hold"
          " steps; `peer + setup` includes building its matrices).", "",
          "| noise | periods | engine (ms) | peer (ms) | peer + setup (ms) | peer / engine |"
          " deviation |", "|---|---|---|---|---|---|---|"]
    for r in sm["rows"]:
        L.append(f"| {'held, h = T/10' if r['noisy'] else '-'} | {r['periods']} |"
                 f" {_fmt(r['engine_s'] * 1e3)} | {_fmt(r['peer_s'] * 1e3)} |"
                 f" {_fmt(r['peer_setup_s'] * 1e3)} | {_fmt(r['speedup'])} |"
                 f" {_fmt(r['deviation'])} |")
    L += ["", f"Fixed cost: a one-period call takes {_fmt(sm['call_one_period_s'] * 1e6)} us, a"
          f" marginal period {_fmt(sm['marginal_period_s'] * 1e6)} us, so the fixed cost is"
          f" {_fmt(sm['fixed_s'] * 1e6)} us. Profile of 200 one-period calls (cProfile, top by"
          " own time):", "", "```", sm["profile"], "```", ""]
    if sm.get("crossover"):
        L += [f"Which path: the stacked path (`multihop.simulation.stacked`) runs plain"
              " synchronous schedules with record='jumps' or 'final' while"
              f" N = n (p + 1) <= `STACKED_MAX` = {sm['stacked_max']} and runs <="
              f" `STACKED_RUNS` = {sm['stacked_runs']}, else the per-agent kernels. The"
              " crossover, one run, 100 periods, regular3-p with n = 12 (`agents / stacked`"
              " above 1: the stacked path is faster):", "",
              "| p | N | noise | stacked (ms) | per-agent (ms) | agents / stacked |"
              " deviation |", "|---|---|---|---|---|---|---|"]
        for r in sm["crossover"]:
            L.append(f"| {r['p']} | {r['N']} | {'held' if r['noisy'] else '-'} |"
                     f" {_fmt(r['stacked_s'] * 1e3)} | {_fmt(r['agents_s'] * 1e3)} |"
                     f" {_fmt(r['ratio'])} | {_fmt(r['deviation'])} |")
        L.append("")
    L += ["### Monte Carlo (paper example)", "",
          "| | seconds | runs/s |", "|---|---|---|",
          f"| `simulate(runs={mc['runs']}, record='final')` | {_fmt(mc['engine_s'])} |"
          f" {_fmt(mc['engine_runs_per_s'])} |",
          f"| batched numpy peer (`benchmarks.peers.montecarlo_peer`) | {_fmt(mc['peer_s'])} |"
          f" {_fmt(mc['peer_runs_per_s'])} |", "",
          f"Bounds: {mc['flops']:.3g} flops (composed hold steps, `benchmarks.issue24`) at the"
          f" measured matmul rate of the shared product's shape ({_fmt(mc['matmul_gflops'])}"
          f" GFlop/s) take {_fmt(mc['flop_bound_s'])} s; the {mc['random_numbers']:.3g} random"
          f" numbers at {_fmt(mc['ns_per_number'])} ns each (PCG64 `random`, measured) take"
          f" {_fmt(mc['rng_bound_s'])} s. Engine: {_fmt(mc['x_flop_bound'])}x the flop bound,"
          f" {_fmt(mc['x_flop_and_rng_bound'])}x flops plus random numbers. Profile of one call:",
          "", "```", mc["profile"], "```", "",
          "### Noisy networks against forward Euler (dt = hold step = T/10 = 0.01)", "",
          "| case | periods | engine (ms) | Euler (ms) | Euler / engine | engine error |"
          " Euler error |", "|---|---|---|---|---|---|---|"]
    for r in res["euler"]:
        L.append(f"| {r['case']} | {r['periods']} | {_fmt(r['engine_s'] * 1e3)} |"
                 f" {_fmt(r['euler_s'] * 1e3)} | {_fmt(r['speedup'])} |"
                 f" {_fmt(r['engine_error'])} | {_fmt(r['euler_error'])} |")
    for r in res["euler"]:
        L += ["", f"Profile of the engine on {r['case']}:", "", "```", r["profile"], "```"]
    st = res.get("stream")
    own = _stream_paragraph()
    if own is not None:                      # benchmarks/stream.py's paragraph, from its json
        L += ["", *own.rstrip("\n").split("\n")]
    elif st is not None:
        L += ["", "### A streamed study (`multihop.sweeps.stream_runs`)", "",
              f"{st['runs']:,} runs of the paper example ({st['duration']:g} s, hold"
              f" {st['hold']:g}, box noise), chunks of {st['chunk']:,} runs, each chunk's"
              " summaries one NetCDF file, in a fresh process:"
              f" {_fmt(st['wall_s'])} s ({_fmt(st['runs_per_s'])} runs/s), peak resident set"
              f" {_fmt(st['rss_peak_gib'])} GiB ({_fmt(st['rss_before_gib'])} GiB after the"
              " imports). Memory does not grow with `runs`: one chunk's simulation and"
              " summaries at a time. At that rate 10^6 runs take about"
              f" {_fmt(st['extrapolated_1e6_s'] / 60)} min (extrapolated; the 10 s horizon of"
              " the Monte Carlo rows above, ten times that)."]
    L += ["", "### Start-up", "", "| command | seconds (min) | / numpy + scipy.linalg |",
          "|---|---|---|",
          f"| `python -c 'import numpy, scipy.linalg'` | {_fmt(su['numpy_scipy_s'])} | 1 |",
          f"| `python -c 'import multihop'` | {_fmt(su['import_multihop_s'])} |"
          f" {_fmt(su['import_ratio'])} |",
          f"| `multihop --help` | {_fmt(su['multihop_help_s'])} | {_fmt(su['help_ratio'])} |",
          "", END]
    return "\n".join(L)


def _stream_paragraph() -> str | None:
    """The streamed study's paragraph of ``benchmarks/stream.py`` from ``stream.json``, if any.

    That script measures the study and owns its paragraph; this section keeps it
    as it is instead of writing the older measurement of ``issue24.json``.
    """
    import importlib

    path = HERE / "stream.json"
    if not path.is_file():
        return None
    try:
        mod = importlib.import_module(".stream", __package__)
    except ImportError:
        return None
    return str(mod.paragraph(json.loads(path.read_text(encoding="utf-8"))))


def _why(res: dict[str, Any]) -> list[str]:
    """The explanation of each missed target, with its numbers from ``res``."""
    mc, sm = res["montecarlo"], res["small"]
    out = []
    longest = max(r["periods"] for r in res["recording"])
    short = [r for r in res["recording"] if r["periods"] < longest and r["ratio"] > 1.5
             and not r.get("jumps_stacked")]
    big = max((r["ratio"] for r in res["recording"]
               if r["periods"] == longest and not r.get("jumps_stacked")), default=float("nan"))
    if short:
        w = max(short, key=lambda r: r["ratio"])
        out_mb = w["records"] * w["N"] * 8 / 2**20
        out.append(
            f"**Default recording of short runs.** At {w['periods']} periods the default"
            f" grid keeps {w['records']} records against"
            f" {w['records_jumps']} with record='jumps' (at most"
            " `SAMPLES_PER_PERIOD` = 20 samples per period, about `PLOT_SAMPLES` in all), and"
            " every sample is an exact flow of the whole network from the last jump. The"
            " samples of a stretch are now one batched flow"
            " (`BlasKernels.flow_many`: the step maps of every sample offset side by side,"
            " three products for all of them instead of three per sample); the worst case is"
            f" {_fmt(w['ratio'])}x ({w['case']}, {_fmt(w['default_s'] * 1e3)} ms against"
            f" {_fmt(w['jumps_s'] * 1e3)} ms)."
            " What is left is the output itself: ten times the records of record='jumps',"
            " each a flow over every agent (the same flops per sample as a period's flow),"
            f" {_fmt(out_mb)} MiB written, and their layout into"
            " `(runs, K, p, n)`. Within 1.5x would mean two or three samples per period, too"
            " few for a figure of a few periods, so the default grid is kept (changing it"
            " would change every documented default output). Longer runs keep about"
            " `PLOT_SAMPLES` samples in all, so the grid thins out: at"
            f" {longest} periods the default on the per-agent kernels is within"
            f" {_fmt(big)}x of record='jumps' (worst case).")
    slow = [r for r in res["recording"] if r["ratio"] > 1.5 and r.get("jumps_stacked")]
    if slow:
        st_rows = [r for r in res["recording"] if r.get("default_stacked")]
        held = [r for r in slow if not r.get("default_stacked")]
        text = ("**Default recording of small networks.** record='jumps' (and 'final') of a"
                " small network runs on the stacked path (`multihop.simulation.stacked`,"
                " below), and so does now the default recording (the default grid): the"
                " jumps' recursion as for record='jumps', then every sample the exact flow"
                " from its jump, `A z+_k + B u` with `u` the held values of the hold steps"
                " since the jump (noise-free `F_s z+_k`), the samples of all the periods with"
                " the same steps two block products (the plant's rows from `(x, d_0)`, each"
                " agent's from `(x, d_0, xhat_i, d_i)`), laid out by the walk of"
                " `fused.SyncLoop` over the same windows (`fused.window_instants`, kept per"
                " schedule).")
        if st_rows:
            b = max(st_rows, key=lambda r: r["ratio"])
            text += (f" There the worst ratio is {_fmt(b['ratio'])}x ({b['case']},"
                     f" {b['periods']} periods, {_fmt(b['default_s'] * 1e3)} ms against"
                     f" {_fmt(b['jumps_s'] * 1e3)} ms, {b['records']} records against"
                     f" {b['records_jumps']}): what is left is the samples' flops, each a flow"
                     " of every agent (noise-free 2 p n^2 + n^2 multiply-adds, as on the"
                     " per-agent path; with held noise also the held values of up to a"
                     " period's hold steps), against a record='jumps' call that is, noise-free,"
                     " mostly its fixed cost.")
        if held:
            h = max(held, key=lambda r: r["ratio"])
            text += (" With held noise the default stays on the per-agent kernels (a sample"
                     " then needs the held values of every hold step since the jump, `A_o z+_k"
                     " + B_o u_k` with `u_k` the period's held values: not done here), so the"
                     f" faster stacked jumps leave a ratio up to {_fmt(h['ratio'])}x"
                     f" ({h['case']}, {h['periods']} periods:"
                     f" {_fmt(h['default_s'] * 1e3)} ms against"
                     f" {_fmt(h['jumps_s'] * 1e3)} ms).")
        out.append(text)
    free = next(r for r in sm["rows"] if not r["noisy"])
    noisy = next(r for r in sm["rows"] if r["noisy"])
    if min(free["speedup"], noisy["speedup"]) < 3:
        loop = sm.get("loop_101_periods_s")
        out.append(
            f"**Small networks.** Both calls now run on the stacked path"
            f" (`multihop.simulation.stacked`, N = {sm['N']} <= `STACKED_MAX` ="
            f" {sm['stacked_max']}): noise-free, the 100 states after the jumps are powers of"
            " the period map `M = J F` applied by doubling (one product per power of two,"
            " `M^(2^j)` kept per design), the states before them one block product; noisy,"
            " the forcing of every period is one product and the recursion one"
            f" `(1, N) @ (N, N)` product per period ({_fmt(noisy['speedup'])}x the peer)."
            f" Noise-free the engine is {_fmt(free['speedup'])}x the peer: the peer's period"
            f" is two CSR products ({_fmt(free['peer_s'] / free['periods'] * 1e6)} us), 3x"
            f" means the whole call in {_fmt(free['peer_s'] / 3 * 1e6)} us. Of the engine's"
            f" {_fmt(free['engine_s'] * 1e6)} us the fixed cost of a call is"
            f" {_fmt(sm['fixed_s'] * 1e6)} us (settings, plan and streams, the result's"
            " validation: the profile below)"
            + (f", the loop of 101 periods {_fmt(loop * 1e6)} us" if loop else "")
            + f", bounded by the dense products: the powers are"
            f" {_fmt(100 * sm['dense_period_flops'] / 1e6)} Mflop (a dense N x N product per"
            f" period, against {_fmt(sm['period_flops'] / 1e3)} kflop of the per-agent"
            " blocks), and no product on the stacked state is cheaper than its N^2 reads."
            " 3x would need the period in well under a microsecond and the fixed cost near"
            " 100 us: a compiled kernel (numba is not a dependency) and a plan without the"
            " per-call validation.")
    if sm["fixed_s"] >= 2e-4:
        out.append(
            f"**Fixed cost.** {_fmt(sm['fixed_s'] * 1e6)} us, profiled below: settings"
            " (cached per scenario and overrides), the integrator's streams and schedule, the"
            " records and the result's validation, each tens of microseconds of Python.")
    if mc["speedup"] < 3 or mc["engine_runs_per_s"] < 250 or mc["x_flop_bound"] > 2:
        floor = mc["rng_bound_s"] + mc["flop_bound_s"]
        out.append(
            f"**Monte Carlo.** {_fmt(mc['engine_runs_per_s'])} runs/s against the peer's"
            f" {_fmt(mc['peer_runs_per_s'])} ({_fmt(mc['speedup'])}x). The peer draws the same"
            f" random numbers ({mc['random_numbers']:.3g}: every hold step's `d` and every"
            " round's `w` of every run; the engine draws"
            f" {mc.get('engine_numbers', mc['random_numbers']):.3g}, whole chunks of"
            " `CHUNK` = 256 indices, so that a value depends on its seed and index only),"
            " but from one generator per call; the engine keeps one seeded stream per run"
            " (run `r` of a batch is the single run with seed `seed + r`, bitwise with"
            " `deterministic=True`). The random numbers are the work: at the measured"
            f" {_fmt(mc['ns_per_number'])} ns each they take {_fmt(mc['rng_bound_s'])} s,"
            f" {_fmt(mc['rng_bound_s'] / mc['flop_bound_s'])} times the flops"
            f" ({_fmt(mc['flop_bound_s'])} s at {_fmt(mc['matmul_gflops'])} GFlop/s). So"
            " within 2x of the flop-rate bound cannot be reached by any code that draws"
            " these numbers with PCG64 (the bound leaves them out), and 3x the peer means"
            f" {_fmt(mc['peer_s'] / 3)} s, "
            + ("below" if mc["peer_s"] / 3 < floor else "close to")
            + f" the {_fmt(floor)} s of random numbers plus flops: against that floor the"
            f" engine is {_fmt(mc['x_flop_and_rng_bound'])}x."
            " Done here, each bitwise the values before: the squared norms of a chunk in"
            " numpy's own summation order without its slow reduction over the short"
            " trailing axes (`disturbances.sum_squares`), the box noise scaled by scalars"
            " instead of broadcast products, chunks kept run-major when hold steps are"
            " composed (no transpose into index-major and back) and a period's held values"
            " read in one copy (`kernels.gather`). The profile above: drawing (`draw_runs`,"
            " the generator calls), the composed products (`_apply`), the copy of a"
            " period's noise (`gather`) and the norms. A study-level stream (one generator"
            " per chunk of runs) would save only the per-run call overhead, not the"
            " numbers, and gives up the per-run seeds: not done.")
    return out or ["Every target is met."]


def write_section(text: str, path: Path = HERE / "RESULTS.md") -> None:
    """Replace the issue 24 section of ``path`` (append it the first time)."""
    old = path.read_text(encoding="utf-8")
    if START in old and END in old:
        new = old[:old.index(START)] + text + old[old.index(END) + len(END):]
    else:
        new = old.rstrip("\n") + "\n\n" + text + "\n"
    path.write_text(new, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.issue24")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test)")
    ap.add_argument("--only", default="", help="comma-separated sections to run again")
    ap.add_argument("--output", type=Path, default=HERE)
    args = ap.parse_args(argv)
    out = args.output / "issue24.json"
    res: dict[str, Any] = json.loads(out.read_text()) if args.only and out.is_file() else {}
    t0 = time.perf_counter()
    load0 = [round(v, 2) for v in os.getloadavg()]
    sections = {"startup": startup, "recording": recording, "small": small,
                "montecarlo": montecarlo, "euler": euler, "stream": streamed}
    for name, fn in sections.items():
        if not args.only or name in args.only.split(","):
            print(f"[issue24] {name}", flush=True)
            res[name] = fn(args.quick)
    res["when"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    res["seconds"] = time.perf_counter() - t0
    res["load"] = [load0, [round(v, 2) for v in os.getloadavg()]]
    out.write_text(json.dumps(res, indent=1, default=float) + "\n", encoding="utf-8")
    if not args.quick:
        write_section(report(res), args.output / "RESULTS.md")
    else:
        report(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
