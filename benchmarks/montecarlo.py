"""(c) Monte Carlo: seeded noisy runs, batched against a loop; large batches in chunks.

``simulate(..., runs=R, seed=0)`` against ``[simulate(..., seed=r) for r in range(R)]``
with the paper's Fig. 5 noise (Gaussian, ``|d| <= 0.04``, ``|w| <= 0.02``),
default output grid and hold step, on the paper's example.

* The default (BLAS) batch against the loop of default single runs: time, and
  the largest deviation of a batch run from the same run alone (rounding).
* ``deterministic=True``: its batch time, and *bitwise* equality of batch runs
  with single runs (checked on a spread of runs; the guarantee of that option).
* Large batches (:func:`large`): ``runs = 10_000`` on the paper's example and
  ``runs = 100`` on a 100-agent random 3-regular graph, ``record="final"``,
  simulated in chunks of :func:`multihop.simulation.runner.chunk_runs` runs; their
  time and peak memory, both measured in a fresh process against the documented bound
  (``CHUNK_BYTES`` of working memory per chunk plus the records).
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from multihop import simulate
from multihop.gains import ObserverDesign
from multihop.simulation import ObserverMatrices
from multihop.simulation.runner import CHUNK_BYTES, chunk_runs

from . import cases
from ._common import NOISE_BOUNDS, peak_memory, quiet_design, timed
from .config import Config

__all__ = ["large", "run"]


def _kw(duration: float) -> dict[str, Any]:
    d, m, w = NOISE_BOUNDS
    return {"duration": duration, "process": d, "measurement": m, "communication": w,
            "kind": "gaussian"}


def batched(obs: ObserverDesign, runs: int, duration: float, **options: Any) -> Any:
    """The batched call (module level, so that its peak memory can be measured apart)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(obs.scenario, obs, runs=runs, seed=0, **_kw(duration), **options)


def large(obs: ObserverDesign, runs: int, duration: float, hold: float | None,
          clock: str | None = None) -> None:
    """A large batch, only the final state recorded (module level: run in a fresh process).

    ``clock``: a file to write the call's wall time (seconds) into.
    """
    t0 = time.perf_counter()
    kw: dict[str, Any] = {"record": "final"}
    if hold is not None:
        kw["hold_step"] = hold
    if obs.scenario.simulation is None:
        kw["x0"] = np.ones(obs.scenario.n)
    traj = batched(obs, runs, duration, **kw)
    assert traj.xhat.shape[0] == runs
    if clock is not None:
        Path(clock).write_text(f"{time.perf_counter() - t0!r}\n", encoding="utf-8")


def _large_case(name: str, obs: ObserverDesign, runs: int, duration: float,
                hold: float | None, log: Any) -> dict[str, Any]:
    mats = ObserverMatrices.cached(obs)
    T = obs.scenario.network.period
    chunk = chunk_runs(mats, duration / T, runs)
    with tempfile.TemporaryDirectory() as tmp:
        clock = str(Path(tmp) / "seconds")
        mem = peak_memory(large, obs, runs, duration, hold, clock)
        seconds = float(Path(clock).read_text(encoding="utf-8")) \
            if Path(clock).is_file() else float("nan")
    records = 2 * runs * (mats.n + mats.p * mats.n) * 8    # <= 2 records per run
    # the records exist up to 4 times at the end (lists, stack, concatenation, Trajectory)
    bound = CHUNK_BYTES + 4 * records + mem.get("rss_before_bytes", 0)
    log(f"(c) {name} x {runs} runs in chunks of {chunk}: {seconds:.3g} s, {mem}")
    return {"case": name, "runs": runs, "duration": duration, "hold_step": hold,
            "chunk": chunk, "seconds": seconds, "memory": mem,
            "bound_bytes": bound, "within_bound": mem.get("rss_peak_bytes", bound + 1) <= bound}


def run(cfg: Config, log: Any = print) -> dict[str, Any]:
    """Time the batches and the loop; check the runs agree; the large chunked batches."""
    case = cases.paper()
    obs = quiet_design(case)
    R, dur = cfg.mc_runs, cfg.mc_duration
    reps = 1 if cfg.quick else 2
    t_batch, batch = timed(lambda: batched(obs, R, dur), reps, budget=60.0)
    log(f"(c) batch of {R}: {t_batch.median:.3g} s")
    t_det, det = timed(lambda: batched(obs, R, dur, deterministic=True), reps, budget=60.0)
    log(f"(c) deterministic batch of {R}: {t_det.median:.3g} s")
    scale = float(np.abs(batch.xhat).max())
    worst = 0.0

    def loop() -> None:
        nonlocal worst
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for r in range(R):
                one = simulate(case.scenario, obs, seed=r, **_kw(dur)).run(0)
                worst = max(worst, float(np.abs(one.xhat - batch.xhat[r]).max()))

    t_loop, _ = timed(loop, 1)
    log(f"(c) loop of {R}: {t_loop.median:.3g} s, largest deviation {worst / scale:.3g}")
    checked = sorted({0, 1, R // 3, R // 2, R - 1} | set(range(0, R, max(1, R // 20))))
    mismatches = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for r in checked:
            one = simulate(case.scenario, obs, seed=r, deterministic=True, **_kw(dur)).run(0)
            if not (np.array_equal(one.xhat, det.xhat[r]) and np.array_equal(one.x, det.x[r])):
                mismatches += 1
    mem = peak_memory(batched, obs, R, dur)
    big = [_large_case("paper", obs, cfg.mc_large_runs, cfg.mc_large_duration, None, log)]
    p_net, runs_net = cfg.mc_network
    net = cases.random_regular(p_net, cfg.sim_n)
    obs_net = quiet_design(net)
    big.append(_large_case(net.name, obs_net, runs_net, cfg.mc_large_duration,
                           net.scenario.network.period / 10, log))
    return {
        "case": case.name, "runs": R, "duration": dur, "records": int(batch.t.size),
        "hold_step": float(batch.scenario.simulation.hold_step),
        "noise": {"process": NOISE_BOUNDS[0], "measurement": NOISE_BOUNDS[1],
                  "communication": NOISE_BOUNDS[2], "kind": "gaussian"},
        "batched": t_batch.as_dict(), "loop": t_loop.as_dict(),
        "speedup": t_loop.median / t_batch.median,
        "deterministic_batched": t_det.as_dict(),
        "deterministic_speedup": t_loop.median / t_det.median,
        "batch_vs_single_relative_deviation": worst / scale,
        "runs_checked_bitwise": len(checked),
        "runs_differing_from_loop": mismatches,
        "batched_memory": mem,
        "large": big,
    }
