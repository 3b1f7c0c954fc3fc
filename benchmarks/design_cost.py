"""(b) Design cost: decomposition, gains, Lemma-1 matrices and certificates, vs p and vs n.

Per stage, the median wall time; the growth exponent is the slope of the
least-squares line through ``(log size, log seconds)`` (also fitted to the
minima of the repeats, less sensitive to a shared machine's load). Stages:

* ``decompose``: the hop iteration to its fixed point (:func:`multihop.decompose`);
* ``gains``: ``L_i`` and ``N_{i,j,r}`` (:func:`multihop.design` on that decomposition);
* ``simulate``: 100 periods of the engine, noise-free and with held noise
  (``record="jumps"``), to fit the simulation's growth at the same sizes;
* ``error_dynamics``: the dense ``n p x n p`` matrices of Lemma 1;
* ``certify_lyapunov``, ``certify_direct``: the two tight certificate rungs.

The last three are dense in the stacked error (``O((n p)^2)`` memory, up to
``O((n p)^3)`` time) and are only run while ``n p <= certificate_max_size``
(the direct certificate, the slowest, while ``n p <= direct_max_size``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from multihop import certify, decompose, design, error_dynamics

from . import cases
from ._common import make_noise, run_engine, timed
from .config import Config

__all__ = ["fit_exponent", "run"]


def fit_exponent(sizes: list[float], seconds: list[float]) -> float | None:
    """Slope of the least-squares line through ``(log size, log seconds)``.

    Examples
    --------
    >>> round(fit_exponent([10, 100, 1000], [1e-3, 1e-1, 1e1]), 6)
    2.0
    """
    pts = [(math.log(s), math.log(t)) for s, t in zip(sizes, seconds, strict=True)
           if t is not None and t > 0]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def _stages(case: cases.Case, cfg: Config, with_sim: bool) -> dict[str, Any]:
    sc = case.scenario
    reps = cfg.baseline_repeats
    out: dict[str, Any] = {"p": case.p, "n": case.n, "edges": len(sc.network.edges)}
    t, dec = timed(lambda: decompose(sc), reps, budget=20.0)
    out["decompose"], out["decompose_min"] = t.median, t.min
    out["max_hops"] = max(dec.hops)
    t, obs = timed(lambda: design(sc, decomposition=dec), reps, budget=20.0)
    out["gains"], out["gains_min"] = t.median, t.min
    out["design_total"] = out["decompose"] + out["gains"]
    out["design_total_min"] = out["decompose_min"] + out["gains_min"]
    if with_sim:
        P = 100 if not cfg.quick else cfg.periods
        noise = make_noise(case, P, sc.network.period / cfg.hold_divisions)
        t, _ = timed(lambda: run_engine(case, obs, P, None), reps, budget=20.0)
        out["simulate"], out["simulate_min"] = t.median, t.min
        t, _ = timed(lambda: run_engine(case, obs, P, noise), reps, budget=20.0)
        out["simulate_noisy"], out["simulate_noisy_min"] = t.median, t.min
    size = case.n * case.p
    if size <= cfg.certificate_max_size:
        t, ed = timed(lambda: error_dynamics(obs), 1)
        out["error_dynamics"] = t.median
        for method in ("lyapunov", "direct"):
            if method == "direct" and size > cfg.direct_max_size:
                continue

            def cert(method: str = method) -> Any:
                return certify(obs, method=method, dynamics=ed)
            t, _ = timed(cert, 1)
            out[f"certify_{method}"] = t.median
    return out


STAGES = ("decompose", "gains", "design_total", "simulate", "simulate_noisy", "error_dynamics",
          "certify_lyapunov", "certify_direct")


def _sweep(label: str, make: Callable[[int], cases.Case], sizes: tuple[int, ...], key: str,
           cfg: Config, with_sim: bool, log: Any) -> dict[str, Any]:
    points = []
    for s in sizes:
        case = make(s)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pt = _stages(case, cfg, with_sim)
        points.append(pt)
        log(f"(b) {label} {key} = {s}: " + ", ".join(
            f"{k} {pt[k]:.3g}" for k in STAGES if k in pt))
    exps, exps_min = {}, {}
    for st in STAGES:
        xs = [pt[key] for pt in points if st in pt]
        exps[st] = fit_exponent(xs, [pt[st] for pt in points if st in pt])
        if all(f"{st}_min" in pt for pt in points if st in pt):
            exps_min[st] = fit_exponent(xs, [pt[f"{st}_min"] for pt in points if st in pt])
    return {"graph": label, "vary": key, "points": points, "exponents": exps,
            "exponents_of_minima": exps_min}


def run(cfg: Config, log: Any = print) -> dict[str, Any]:
    """The sweeps over ``p`` (random 3-regular graphs and rings) and over ``n``."""
    n = cfg.design_p_n
    return {
        "vs_p_regular3": _sweep("regular3", lambda p: cases.random_regular(p, n), cfg.design_p,
                                "p", cfg, True, log),
        "vs_p_ring": _sweep("ring", lambda p: cases.ring(p, n), cfg.design_ring_p, "p", cfg,
                            True, log),
        "vs_n_regular3": _sweep("regular3", lambda m: cases.random_regular(cfg.design_n_p, m),
                                cfg.design_n, "n", cfg, False, log),
    }
