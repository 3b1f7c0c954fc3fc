"""``hybrid``: the paper's distributed hybrid observer, run by :func:`multihop.simulation.simulate`.

Nothing is re-implemented: the runs are one batched :func:`~multihop.simulation.simulate`
call with the problem's settings and seeds (so run ``r`` uses ``seed + r`` and
the very disturbances the baselines see), recorded on the problem's grid
(``record="samples"``; at an exchange instant the value after the jump is
kept), and one noise-free call.

Messages: per edge ``j -> i`` and period, agent ``i`` needs only
``W_{j,r-1}^T xhat_j`` for the hops ``r`` at which it has a gain from ``j``:
``sum_r n_{j,r-1} <= n`` floats (the blocks are orthogonal).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..gains import ObserverDesign
from ..simulation import Trajectory, simulate
from ._common import MethodRun, Problem, Traffic

__all__ = ["edge_floats", "on_grid", "run"]

Array = NDArray[np.float64]

NAME = "hybrid"


def edge_floats(pb: Problem, design: ObserverDesign) -> list[int]:
    """Floats each edge carries per exchange (problem edge order)."""
    dec = design.decomposition
    need: dict[tuple[int, int], set[int]] = {}
    for i, gains in enumerate(design.N):
        for g in gains:
            if g.gain.size:
                need.setdefault((i, g.sender), set()).add(g.hop - 1)
    return [sum(dec.agents[j].W[r].shape[1] for r in need.get((int(i), int(j)), ()))
            for i, j in zip(pb.receivers, pb.senders, strict=True)]


def on_grid(pb: Problem, traj: Trajectory) -> Array:
    """``x - xhat_i`` of a batched trajectory at the problem's records, ``(runs, K, p, n)``.

    A record time that is also a jump appears twice (before, after); the
    later record is kept.
    """
    idx = np.rint(traj.t / pb.hold_step).astype(np.int64)
    last = np.flatnonzero(np.r_[idx[1:] != idx[:-1], True])
    err = traj.error
    assert np.array_equal(idx[last], pb.record), "simulate's records are not on the grid"
    return np.ascontiguousarray(err[:, last])


def _simulate(pb: Problem, design: ObserverDesign, runs: int, quiet: bool) -> Trajectory:
    over: dict[str, Any] = pb.overrides.keywords()
    if quiet:
        over.update(process=0.0, measurement=0.0, communication=0.0)
    return simulate(pb.scenario, design, runs=runs, sample_times=pb.times, record="samples",
                    **over)


def run(pb: Problem, design: ObserverDesign) -> MethodRun:
    """Simulate the hybrid observer on the problem (noisy runs and one noise-free run)."""
    noisy = on_grid(pb, _simulate(pb, design, pb.runs, quiet=False))
    nominal = on_grid(pb, _simulate(pb, design, 1, quiet=True))
    diag = {"hops": list(design.decomposition.hops), "rate": design.rate,
            "property1": bool(design.meets_property1)}
    return MethodRun(NAME, noisy, nominal, Traffic.periodic(edge_floats(pb, design),
                                                            pb.period), True, None, diag)
