"""Exact simulation of the distributed hybrid observer (paper Secs. II, III-B, V).

* :mod:`.engine`: the flow by matrix exponentials of per-agent augmented
  generators (zero-order hold of the disturbances) and the jump, edge by edge;
* :mod:`.events`: exchange timers, jitter, delay, loss, dropout, output
  samples, and the order of simultaneous events (the event queue, for
  asynchronous schedules);
* :mod:`.fused`: the synchronous path (no jitter, no delay): one batched flow
  and one batched jump per exchange, without per-agent events;
* :mod:`.kernels`: its batched kernels, BLAS (default) or einsum
  (``deterministic=True``: a run in a batch is bitwise the same run alone);
* :mod:`.stacked`: small networks on that path (``record="jumps"`` or
  ``"final"``, a few runs): one dense recursion on the stacked state;
* :mod:`.trigger`: event-triggered sends (send on delta);
* :mod:`.clocks`: per-agent clock offset and drift;
* :mod:`.links`: per-edge, bursty (Gilbert-Elliott) losses and switching graphs;
* :mod:`.batches`: large batches in chunks of runs within a memory bound;
* :mod:`.disturbances`: process / measurement / communication disturbances,
  the bound convention and the seeding;
* :mod:`.trajectory`: results as hybrid arcs ``(t, j)`` (their files:
  :mod:`multihop.io.trajectory`);
* :mod:`.plan`: one chunk of runs laid out (:class:`~.plan.RunPlan`), read by
  both loops;
* :mod:`.runner`: :func:`simulate` (settings, chunks, the event queue).

Examples
--------
>>> from multihop import example_scenario
>>> sc = example_scenario("paper")
>>> traj = simulate(sc, duration=1.0, record="jumps")
>>> traj.jump_times.size, traj.t.size        # t = 0, then 10 jumps (before, after)
(10, 21)
"""

from __future__ import annotations

from .clocks import AgentClocks
from .disturbances import (
    NOISE_KINDS,
    STREAMS,
    BallNoise,
    BoxNoise,
    GaussianNoise,
    NoiseModel,
    noise,
    run_streams,
    stacked_bounds,
)
from .engine import Discretisation, ObserverMatrices
from .links import EdgeLoss, GilbertElliott, SwitchingGraph
from .runner import RECORD_MODES, SAMPLES_PER_PERIOD, simulate
from .settings import Overrides
from .trajectory import TRAJECTORY_FORMAT, Trajectory, TrajectoryRun
from .trigger import EventTrigger

__all__ = [
    "NOISE_KINDS",
    "RECORD_MODES",
    "SAMPLES_PER_PERIOD",
    "STREAMS",
    "TRAJECTORY_FORMAT",
    "AgentClocks",
    "BallNoise",
    "BoxNoise",
    "Discretisation",
    "EdgeLoss",
    "EventTrigger",
    "GaussianNoise",
    "GilbertElliott",
    "NoiseModel",
    "ObserverMatrices",
    "Overrides",
    "SwitchingGraph",
    "Trajectory",
    "TrajectoryRun",
    "noise",
    "run_streams",
    "simulate",
    "stacked_bounds",
]
