"""(c) Monte Carlo: seeded noisy runs of the paper's example, batched against a loop.

``simulate(..., runs=R, seed=0)`` against ``[simulate(..., seed=r) for r in range(R)]``
with the paper's Fig. 5 noise (Gaussian, ``|d| <= 0.04``, ``|w| <= 0.02``),
default output grid and hold step. Run ``r`` of the batch must equal the
single run with seed ``r`` bitwise; the loop checks that for every run. The
proposed BLAS flow (:mod:`.proposals`) is timed on the same batch.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from multihop import simulate
from multihop.design import ObserverDesign

from . import cases
from ._common import NOISE_BOUNDS, peak_memory, quiet_design, timed
from .config import Config
from .proposals import patched_engine

__all__ = ["run"]


def _kw(duration: float) -> dict[str, Any]:
    d, m, w = NOISE_BOUNDS
    return {"duration": duration, "process": d, "measurement": m, "communication": w,
            "kind": "gaussian"}


def batched(obs: ObserverDesign, runs: int, duration: float) -> Any:
    """The batched call (module level, so that its peak memory can be measured apart)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(obs.scenario, obs, runs=runs, seed=0, **_kw(duration))


def run(cfg: Config, log: Any = print) -> dict[str, Any]:
    """Time the batch, the loop and the proposed flow; check the runs agree."""
    case = cases.paper()
    obs = quiet_design(case)
    R, dur = cfg.mc_runs, cfg.mc_duration
    reps = 1 if cfg.quick else 2
    t_batch, batch = timed(lambda: batched(obs, R, dur), reps, budget=60.0)
    log(f"(c) batch of {R}: {t_batch.median:.3g} s")
    mismatches = 0

    def loop() -> None:
        nonlocal mismatches
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for r in range(R):
                one = simulate(case.scenario, obs, seed=r, **_kw(dur))
                if not (np.array_equal(one.xhat, batch.xhat[r])
                        and np.array_equal(one.x, batch.x[r])):
                    mismatches += 1

    t_loop, _ = timed(loop, 1)
    log(f"(c) loop of {R}: {t_loop.median:.3g} s, {mismatches} runs differ from the batch")
    with patched_engine():
        t_prop, prop = timed(lambda: batched(obs, R, dur), reps, budget=60.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            singles = [simulate(case.scenario, obs, seed=r, **_kw(dur))
                       for r in (0, R // 2, R - 1)]
    prop_bitwise = all(np.array_equal(prop.xhat[r], s.xhat)
                       for r, s in zip((0, R // 2, R - 1), singles, strict=True))
    scale = float(np.abs(batch.xhat).max())
    prop_dev = float(np.abs(prop.xhat - batch.xhat).max()) / scale
    log(f"(c) proposed flow, batch of {R}: {t_prop.median:.3g} s")
    mem = peak_memory(batched, obs, R, dur)
    return {
        "case": case.name, "runs": R, "duration": dur, "records": int(batch.t.size),
        "hold_step": float(batch.scenario.simulation.hold_step),
        "noise": {"process": NOISE_BOUNDS[0], "measurement": NOISE_BOUNDS[1],
                  "communication": NOISE_BOUNDS[2], "kind": "gaussian"},
        "batched": t_batch.as_dict(), "loop": t_loop.as_dict(),
        "speedup": t_loop.median / t_batch.median,
        "runs_differing_from_loop": mismatches,
        "proposed_batched": t_prop.as_dict(),
        "proposed_speedup_vs_loop": t_loop.median / t_prop.median,
        "proposed_speedup_vs_batched": t_batch.median / t_prop.median,
        "proposed_bitwise_single": prop_bitwise,
        "proposed_relative_deviation": prop_dev,
        "batched_memory": mem,
    }
