"""Measure the consensus-target families on deep chains (issue 7, item 3).

    python -m benchmarks.consensus_targets [--quick]

For rings and paths of 10-50 agents with single-row sensors
(:func:`multihop.examples.deep_chain`) and each family of
:data:`multihop.model.CONSENSUS_TARGETS`, reports: the worst transient peak
``max_t |Phi(t,0)|`` (over all initial directions) and the peak over 20 random
initial errors, the time until ``|Phi(t,0)| <= 1e-3``, the steady error under
bounded noise (simulated: |d| = 0.04, |w| = 0.02 per block, mean of the stacked
error over the last quarter), the largest consensus gain (amplification of w),
and the certified rate. Writes ``benchmarks/consensus_targets.md``.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from multihop import design, error_dynamics, simulate
from multihop.certificate import certified_rate
from multihop.examples import deep_chain
from multihop.model import CONSENSUS_TARGETS


def transient(ed, T: float, periods: int = 3000) -> tuple[float, float, float | None]:
    s = np.linspace(0, T, 6)
    E = np.stack([ed.flow_matrix(x) for x in s])
    M = ed.J_eps @ E[-1]
    rng = np.random.default_rng(1)
    e0 = rng.standard_normal((ed.size, 20))
    e0 /= np.linalg.norm(e0, axis=0)
    X = np.eye(ed.size)
    peak = rpeak = 0.0
    t3 = None
    for k in range(periods):
        n = float(np.linalg.norm(E @ X, 2, axis=(1, 2)).max())
        peak = max(peak, n)
        rpeak = max(rpeak, float(np.linalg.norm(E @ X @ e0, axis=1).max()))
        if n < 1e-3 and t3 is None:
            t3 = k * T
            break
        X = M @ X
    return peak, rpeak, t3


def measure(p: int, path: bool, kind: str, duration: float) -> dict[str, object]:
    sc = deep_chain(p, path=path, consensus=kind)
    obs = design(sc)
    ed = error_dynamics(obs)
    T = sc.network.period
    peak, rpeak, t3 = transient(ed, T)
    gain = max(float(np.linalg.norm(g.gain, 2)) for row in obs.N for g in row if g.gain.size)
    rate = certified_rate(obs, dynamics=ed)
    traj = simulate(sc, obs, duration=duration, x0=np.ones(sc.n), process=0.04,
                    measurement=0.04, communication=0.02, kind="ball", hold_step=T / 10,
                    record="samples")
    late = traj.t >= 0.75 * duration
    steady = float(traj.run(0).stacked_error_norm[late].mean())
    return {"network": f"{'path' if path else 'ring'}-{p}", "targets": kind,
            "depth": max(obs.decomposition.hops), "peak": peak, "random_peak": rpeak,
            "t_1e-3": t3, "steady_noise": steady, "max_gain": gain, "rate": rate}


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    sizes = [10] if quick else [10, 30, 50]
    rows = []
    for p in sizes:
        for path in (False, True):
            for kind in CONSENSUS_TARGETS:
                t0 = time.perf_counter()
                row = measure(p, path, kind, duration=10.0 if quick else 40.0)
                row["seconds"] = time.perf_counter() - t0
                rows.append(row)
                print(row, flush=True)
    lines = ["# Consensus targets on deep chains", "",
             "Produced by `python -m benchmarks.consensus_targets`"
             f"{' --quick' if quick else ''}. Noise: |d_i|, |w_ij| <= 0.04 / 0.02 per block.",
             "", "| network | targets | depth | worst peak | random peak | t to 1e-3 (s) |"
             " steady error under noise | max gain | certified rate |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t3 = "> 300" if r["t_1e-3"] is None else f"{r['t_1e-3']:.1f}"
        lines.append(f"| {r['network']} | {r['targets']} | {r['depth']} | {r['peak']:.3g} |"
                     f" {r['random_peak']:.3g} | {t3} | {r['steady_noise']:.3g} |"
                     f" {r['max_gain']:.3g} | {r['rate']:.4g} |")
    out = os.path.join(os.path.dirname(__file__), "consensus_targets.md")
    with open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
