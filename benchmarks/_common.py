"""Shared helpers: timing with repeats and medians, noise inputs, errors, peak memory.

Timing is plain :func:`time.perf_counter` around the whole call; every
measurement is repeated and the median reported (with the minimum and the
spread), and every comparison in a table is measured in the same process,
one after the other, so the machine's load affects both sides alike.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import statistics
import time
import tracemalloc
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multihop import Trajectory, design, simulate
from multihop.gains import ObserverDesign
from multihop.simulation import GaussianNoise

from .baselines import Noise
from .cases import Case

__all__ = [
    "Timing",
    "engine_states",
    "make_noise",
    "peak_memory",
    "quiet_design",
    "rel_error",
    "run_engine",
    "timed",
    "traced_peak",
]

Array = NDArray[np.float64]

#: the paper's Fig. 5 bounds: |d_0|, |d_i| <= 0.04, |w_ij| <= 0.02
NOISE_BOUNDS = (0.04, 0.04, 0.02)


@dataclass(frozen=True)
class Timing:
    """Seconds of repeated runs: median, minimum, maximum and every sample."""

    median: float
    min: float
    max: float
    samples: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def timed(fn: Callable[[], Any], repeats: int = 3, *, warmup: bool = False,
          budget: float | None = None) -> tuple[Timing, Any]:
    """Time ``fn()`` ``repeats`` times; return the timing and the last result.

    ``budget``: stop repeating once the total exceeds this many seconds (at
    least one sample is always taken).
    """
    if warmup:
        fn()
    samples = []
    result = None
    total = 0.0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        dt = time.perf_counter() - t0
        samples.append(dt)
        total += dt
        if budget is not None and total > budget:
            break
    return Timing(statistics.median(samples), min(samples), max(samples), tuple(samples)), result


def quiet_design(case: Case) -> ObserverDesign:
    """``design(case.scenario)`` without the paper example's expected warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(case.scenario)


def make_noise(case: Case, periods: int, hold: float, seed: int = 1) -> Noise:
    """Gaussian held disturbances within the paper's Fig. 5 bounds, as explicit arrays."""
    rng = np.random.default_rng(seed)
    sc = case.scenario
    steps = round(periods * sc.network.period / hold)
    E = len(sc.network.edges)
    bd, bm, bw = NOISE_BOUNDS
    d0 = GaussianNoise(bd).draw(rng, steps, [sc.n], sc.n)[:, 0]
    m = [a.m for a in sc.agents]
    dm = GaussianNoise(bm).draw(rng, steps, m, max(m))
    flat = np.concatenate([dm[:, i, :mi] for i, mi in enumerate(m)], axis=1)
    w = GaussianNoise(bw).draw(rng, periods, [sc.n] * E, sc.n)
    return Noise(hold, d0, flat, w)


def run_engine(case: Case, obs: ObserverDesign, periods: int, noise: Noise | None,
               record: str = "jumps", **options: Any) -> Trajectory:
    """:func:`multihop.simulate` over ``periods`` exchange periods (``options``: engine=...)."""
    kw: dict[str, Any] = {} if noise is None else noise.simulate_kwargs()
    kw.update(options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(case.scenario, obs, duration=periods * case.scenario.network.period,
                        x0=case.x0, xhat0=case.xhat0, record=record, **kw)


def engine_states(traj: Trajectory) -> Array:
    """Stacked ``(x, xhat)`` just after each jump, shape ``(jumps, n (p + 1))``."""
    one = traj.run(0)
    after = one.jump_index + 1
    x = one.x[after]
    return np.concatenate([x, one.xhat[after].reshape(x.shape[0], -1)], axis=1)


def rel_error(z: Array, ref: Array) -> float:
    """``max_k |z_k - ref_k| / max_k |ref_k|`` (Euclidean norms of stacked states)."""
    scale = float(np.linalg.norm(ref, axis=-1).max())
    return float(np.linalg.norm(z - ref, axis=-1).max()) / scale


# -- peak memory --------------------------------------------------------------------------
def traced_peak(fn: Callable[[], Any]) -> dict[str, Any]:
    """Peak of the memory allocated during ``fn()`` (:mod:`tracemalloc`, numpy arrays included).

    Run separately from the timed runs (tracing slows allocation down).
    """
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return {"traced_peak_bytes": int(peak)}


# -- peak memory, in a fresh process ----------------------------------------------------
def _high_water() -> int:
    """Peak resident set of this process in bytes.

    ``VmHWM`` of ``/proc/self/status`` (per address space, so a fresh process
    starts from zero), else ``ru_maxrss``, which Linux carries over from the
    parent through fork and exec and so over-states a child of a large parent.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _child(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    base = _high_water()
    tracemalloc.start()
    try:
        fn(*args)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        conn.send({"traced_peak_bytes": int(peak), "rss_before_bytes": base,
                   "rss_peak_bytes": _high_water()})
    except Exception as err:
        conn.send({"error": f"{type(err).__name__}: {err}"})
    finally:
        conn.close()


def peak_memory(fn: Callable[..., Any], *args: Any) -> dict[str, Any]:
    """Peak memory of ``fn(*args)`` run alone in a fresh (spawned) process.

    Returns ``traced_peak_bytes`` (:mod:`tracemalloc`: Python objects and numpy
    arrays allocated by the call), ``rss_peak_bytes`` (the process's peak
    resident set, ``VmHWM``, imports and inputs included) and
    ``rss_before_bytes`` (the same before the call). ``fn`` must be a module
    level function and its arguments picklable.
    """
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, args))
    proc.start()
    child.close()
    try:
        out = parent.recv()
    except EOFError:
        out = {"error": "the measuring process died (out of memory?)"}
    proc.join()
    return out
