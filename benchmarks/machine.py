"""(d) The machine's limit: inner-loop flop rate against numpy's matrix product; peak memory.

Flop counts (a multiply-add counts 2) of one held-noise flow step
(:meth:`multihop.simulation.Discretisation.flow`) for ``R`` runs, ``p`` agents,
``n`` states and ``m`` sensor rows:

    xhat <- Ad_i xhat_i      2 R p n^2
          + [Bx_i Bd0_i] u   2 R p n (2n)       (u = [x, d_0])
          + Bdi_i d_i        2 R p n m
    x    <- [Phi Gamma] u    2 R n (2n)

and of one jump over ``E`` edges: ``2 R E n^2`` (the products ``G_ij (xhat_j + w - xhat_i)``).
The references, measured in the same process just before: ``numpy.matmul`` of
exactly the flow's shapes ``(p, R, n) @ (p, n, n)``, and a square ``N x N``
product with the same flop count as one step (its rate is what BLAS reaches at
that size), plus a 512 x 512 product (the single-core peak).

The memory target: one noisy run of a random 3-regular graph (``p`` agents,
``n`` states, default hold step ``T / 100``, default output grid of 20 samples
per period plus every jump) in a fresh process; its peak resident set.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from multihop import simulate
from multihop.gains import ObserverDesign
from multihop.simulation import Discretisation, ObserverMatrices
from multihop.simulation.kernels import BlasKernels

from . import cases
from ._common import NOISE_BOUNDS, peak_memory, quiet_design
from .config import Config

__all__ = ["flow_flops", "period_flops", "rate", "run"]


def flow_flops(R: int, p: int, n: int, m: int) -> int:
    """Flops of one held-noise flow step (see the module notes).

    Examples
    --------
    >>> flow_flops(1, 1, 1, 1)
    12
    """
    return 2 * R * p * n * n + 4 * R * p * n * n + 2 * R * p * n * m + 4 * R * n * n


def rate(fn: Any, flops: float, seconds: float = 0.2, repeats: int = 5) -> dict[str, float]:
    """Median seconds per call of ``fn()`` (batches of calls lasting about ``seconds``)."""
    fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    inner = max(1, int(seconds / once))
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        per.append((time.perf_counter() - t0) / inner)
    s = float(np.median(per))
    return {"seconds": s, "gflops": flops / s / 1e9}


def period_flops(R: int, p: int, n: int, E: int) -> int:
    """Flops of one noise-free period: the flow (``Ad_i``, ``Bx_i``, ``Phi``) and the jump.

    The jump counts ``2 R (E + p) n^2``: each agent's ``(I - sum_j G_ij)`` and one
    ``G_ij`` per edge (:class:`multihop.simulation.kernels.BlasKernels`).

    Examples
    --------
    >>> period_flops(1, 1, 1, 1)
    10
    """
    return 4 * R * p * n * n + 2 * R * n * n + 2 * R * (E + p) * n * n


def _flow_case(name: str, obs: ObserverDesign, R: int, quick: bool) -> dict[str, Any]:
    mats = ObserverMatrices.from_design(obs)
    n, p, m = mats.n, mats.p, mats.B.shape[2]
    E = mats.edges
    rng = np.random.default_rng(0)
    x, xh = rng.standard_normal((R, n)), rng.standard_normal((R, p, n))
    d0, dm = rng.standard_normal((R, n)), rng.standard_normal((R, p, m))
    s = obs.period / 100
    sec = 0.05 if quick else 0.3
    cur = Discretisation(mats, True)
    blas = BlasKernels(mats, Discretisation(mats, True))
    f = flow_flops(R, p, n, m)
    out: dict[str, Any] = {"case": name, "runs": R, "p": p, "n": n, "m": m, "edges": E,
                           "flow_flops": f}
    out["flow_engine"] = rate(lambda: blas.flow(x, xh, s, d0, dm), f, sec)
    out["flow_einsum"] = rate(lambda: cur.flow(x, xh, s, d0, dm), f, sec)
    steps = [(s, d0, dm)] * 10
    L = len(steps)
    fc = 2 * R * p * n * (n + L * m) + 2 * R * (L + 1) * n * (p * n + n)
    out["composed_flops"] = fc
    out["flow_composed"] = rate(lambda: blas.flow_steps(x, xh, steps), fc, sec)
    edges = np.arange(E)
    msgs = xh[:, mats.senders] + 0.01
    out["jump_einsum"] = rate(lambda: mats.jump(xh, edges, msgs), 2 * R * E * n * n, sec)
    out["jump_engine"] = rate(lambda: blas.jump(xh, None, None), 2 * R * (E + p) * n * n, sec)
    Ad = cur.maps(s).Ad
    AdT = np.ascontiguousarray(Ad.transpose(0, 2, 1))
    xt = np.ascontiguousarray(xh.transpose(1, 0, 2))
    out["matmul_same_shapes"] = rate(lambda: np.matmul(xt, AdT), 2 * R * p * n * n, sec)
    N = max(16, round((f / 2) ** (1 / 3)))
    a, b = rng.standard_normal((N, N)), rng.standard_normal((N, N))
    out["square_N"] = N
    out["matmul_square_same_flops"] = rate(lambda: a @ b, 2 * N**3, sec)
    ref = out["matmul_square_same_flops"]["gflops"]
    for k in ("flow_engine", "flow_einsum", "flow_composed", "jump_engine", "jump_einsum"):
        out[k]["fraction_of_matmul"] = out[k]["gflops"] / ref
    out["flow_proposed"] = out["flow_engine"]        # issue 5's name for the BLAS flow
    return out


def _period_case(name: str, obs: ObserverDesign, R: int, periods: int,
                 quick: bool) -> dict[str, Any]:
    """Per-period cost of a noise-free ``simulate(runs=R, record="final")``, warm.

    The marginal cost: ``(t(2 P) - t(P)) / P`` from the medians of both horizons,
    so the fixed cost of a call (settings, seeding, the result) cancels.
    """
    mats = ObserverMatrices.cached(obs)
    n, p, E = mats.n, mats.p, mats.edges
    sc = obs.scenario

    def call(P: int) -> float:
        t0 = time.perf_counter()
        simulate(sc, obs, duration=P * sc.network.period, x0=np.ones(n), record="final",
                 runs=R, process=0.0, measurement=0.0, communication=0.0)
        return time.perf_counter() - t0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        call(periods)                                           # warm the caches
        one, two = [], []
        for _ in range(3 if quick else 5):
            one.append(call(periods))
            two.append(call(2 * periods))
    reps = [(float(np.median(two)) - float(np.median(one))) / periods]
    per = max(float(np.median(reps)), 1e-9)
    fl = period_flops(R, p, n, E)
    rng = np.random.default_rng(0)
    sec = 0.05 if quick else 0.3
    xt = rng.standard_normal((p, R, n))
    M = rng.standard_normal((p, n, n))
    mm = rate(lambda: np.matmul(xt, M), 2 * R * p * n * n, sec)
    N = max(16, round((fl / 2) ** (1 / 3)))
    a, b = rng.standard_normal((N, N)), rng.standard_normal((N, N))
    sq = rate(lambda: a @ b, 2 * N**3, sec)
    return {"case": name, "runs": R, "p": p, "n": n, "edges": E, "periods": periods,
            "period_seconds": per, "call_overhead_seconds": float(np.median(one)) - per * periods,
            "period_flops": fl, "gflops": fl / per / 1e9,
            "matmul_same_shapes": mm, "square_N": N, "matmul_square_same_flops": sq,
            "ideal_seconds": fl / (mm["gflops"] * 1e9),
            "over_ideal": per / (fl / (mm["gflops"] * 1e9)),
            "fraction_of_square": fl / per / 1e9 / sq["gflops"]}


def big_run(obs: ObserverDesign, periods: int) -> None:
    """The stored noisy simulation of the memory target (default grid and hold step)."""
    d, m, w = NOISE_BOUNDS
    sc = obs.scenario
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traj = simulate(sc, obs, duration=periods * sc.network.period,
                        x0=np.ones(sc.n), process=d, measurement=m, communication=w,
                        kind="gaussian")
    assert traj.xhat.shape[2:] == (sc.p, sc.n)


def run(cfg: Config, designs: dict[str, ObserverDesign], log: Any = print) -> dict[str, Any]:
    """Flop rates at the configured batches and the peak memory of the large stored run."""
    flows = []
    for name, R in cfg.flop_batches:
        obs = designs.get(name)
        if obs is None:
            case = cases.paper() if name == "paper" else cases.random_regular(
                int(name.split("-")[1]), cfg.sim_n)
            obs = quiet_design(case)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fl = _flow_case(name, obs, R, cfg.quick)
        flows.append(fl)
        log(f"(d) {name} x {R} runs: engine flow {fl['flow_engine']['gflops']:.3g} GF/s,"
            f" einsum {fl['flow_einsum']['gflops']:.3g},"
            f" square matmul N={fl['square_N']} {fl['matmul_square_same_flops']['gflops']:.3g}")
    period_rows = []
    for name, R in cfg.flop_batches:
        obs = designs.get(name) or quiet_design(
            cases.paper() if name == "paper" else cases.random_regular(
                int(name.split("-")[1]), cfg.sim_n))
        for runs in sorted({1, R}):
            pc = _period_case(name, obs, runs, 20 if cfg.quick else 200, cfg.quick)
            period_rows.append(pc)
            log(f"(d) {name} x {runs}: {pc['period_seconds'] * 1e6:.3g} us per period,"
                f" {pc['over_ideal']:.3g}x the matmul-rate ideal,"
                f" {pc['fraction_of_square']:.0%} of a square matmul")
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((512, 512)), rng.standard_normal((512, 512))
    peak = rate(lambda: a @ b, 2 * 512**3, 0.05 if cfg.quick else 0.3)
    p, n, periods = cfg.memory_case
    case = cases.random_regular(p, n)
    t0 = time.perf_counter()
    obs = quiet_design(case)
    t_design = time.perf_counter() - t0
    t0 = time.perf_counter()
    mem = peak_memory(big_run, obs, periods)
    wall = time.perf_counter() - t0
    stored = (periods * 22 + 1) * p * n * 8 * 1.0   # ~20 samples + 2 jump records per period
    log(f"(d) memory case {case.name}, n = {n}, {periods} periods: {mem}")
    return {"flows": flows, "periods": period_rows, "matmul_512": peak,
            "memory_case": {"case": case.name, "p": p, "n": n, "periods": periods,
                            "design_seconds": t_design, "wall_seconds_in_child": wall,
                            "estimated_stored_bytes": stored, **mem}}
