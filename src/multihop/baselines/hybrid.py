"""``hybrid``: the paper's distributed hybrid observer, run by :func:`multihop.simulation.simulate`.

Nothing is re-implemented: the runs are one batched :func:`~multihop.simulation.simulate`
call with the problem's settings and seeds (so run ``r`` uses ``seed + r`` and
the very disturbances the baselines see), recorded on the problem's grid
(``record="samples"``; at an exchange instant the value after the jump is
kept), and one noise-free call.

Messages: the traffic is that of the runtime's protocol
(:func:`multihop.runtime.codec.estimate_bits_per_second`, the figure
``multihop run`` measures): per edge and period one datagram with the full
estimate (``n`` floats), the 27-byte header, the 32-byte tag and the 28-byte
UDP/IP header. Agent ``i`` needs only ``W_{j,r-1}^T xhat_j`` for the hops
``r`` at which it has a gain from ``j`` (``sum_r n_{j,r-1} <= n`` floats,
:func:`edge_floats`, in the diagnostics as ``projection_floats``); the
protocol sends ``n`` so that one message format serves every hop.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..gains import ObserverDesign
from ..runtime.codec import estimate_bits_per_second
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
    # the runtime's protocol (multihop.runtime.codec): n floats, header and tag per edge
    E, n = len(pb.receivers), pb.scenario.n
    traffic = Traffic(E / pb.period, float(n), estimate_bits_per_second(n, E, pb.period))
    diag["projection_floats"] = edge_floats(pb, design)
    return MethodRun(NAME, noisy, nominal, traffic, True, None, diag)
