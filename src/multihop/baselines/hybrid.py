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

import math
import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..certificate.rate import design_radius
from ..design_noise import noise_design
from ..exceptions import MultihopError
from ..gains import ObserverDesign
from ..runtime.codec import estimate_bits_per_second
from ..simulation import Trajectory, simulate
from ..stationary_covariance import NoiseCovariance, StationaryLimitError, stationary
from ._common import MethodRun, Problem, Traffic, per_period_rate

__all__ = ["NOISE_NAME", "edge_floats", "noise_covariance", "on_grid", "run", "run_noise"]

Array = NDArray[np.float64]

NAME = "hybrid"
#: the hybrid observer with the noise-aware gains (multihop.design_noise)
NOISE_NAME = "hybrid-noise"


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


def _simulate(pb: Problem, design: ObserverDesign, runs: int, quiet: bool) -> Array:
    """``x - xhat_i`` at the records: one batched call, or one call a seed under jitter.

    With jitter every run has its own jump times, which ``simulate`` runs one
    seed at a time (run ``r`` with seed ``seed + r``, as the batched call would).
    """
    over: dict[str, Any] = pb.overrides.keywords()
    w = None
    if quiet:
        over.update(process=0.0, measurement=0.0, communication=0.0)
    elif pb.link_scale is not None:   # the realised per-link noise, in the simulator's order
        w = pb.noisy.w.reshape(pb.noisy.w.shape[0], pb.noisy.w.shape[1], -1)
    if runs == 1 or pb.settings.spec.timing.jitter == 0:
        if w is not None:
            over["communication"] = w
        return on_grid(pb, simulate(pb.scenario, design, runs=runs, sample_times=pb.times,
                                    record="samples", **over))
    seed = pb.settings.spec.seed
    out = []
    for r in range(runs):
        if w is not None:
            over["communication"] = w[r:r + 1]
        over["seed"] = seed + r
        out.append(on_grid(pb, simulate(pb.scenario, design, runs=1, sample_times=pb.times,
                                        record="samples", **over)))
    return np.concatenate(out, axis=0)


def noise_covariance(pb: Problem) -> NoiseCovariance:
    """The problem's noise as :class:`~multihop.NoiseCovariance` (held on ``h``)."""
    cov = pb.covariances
    E = int(pb.receivers.size)
    return NoiseCovariance.held(pb.scenario, pb.hold_step, cov.process, list(cov.measurement),
                                [cov.communication * s * s for s in pb.edge_scales[:E]])


def run(pb: Problem, design: ObserverDesign, name: str = NAME) -> MethodRun:
    """Simulate the hybrid observer on the problem (noisy runs and one noise-free run).

    ``diagnostics["stationary_rms"]`` is the exact prediction of
    :func:`multihop.stationary` for the problem's noise (``None`` above its size
    limit, and with jitter, delay or loss: it is the synchronous, lossless loop's).
    """
    noisy = _simulate(pb, design, pb.runs, quiet=False)
    nominal = _simulate(pb, design, 1, quiet=True)
    predicted: float | None = None
    if pb.schedule is None and pb.settings.spec.timing.loss == 0:
        try:   # the exact prediction is of the synchronous, lossless loop
            predicted = stationary(design, noise_covariance(pb)).rms
        except (StationaryLimitError, MultihopError):
            predicted = None
    radius = design_radius(design)
    diag = {"hops": list(design.decomposition.hops), "requested_rate": design.rate,
            "property1": bool(design.meets_property1), "monodromy_radius": radius,
            "stationary_rms": predicted, "projection_floats": edge_floats(pb, design),
            **_settling(design)}
    # the runtime's protocol (multihop.runtime.codec): n floats, header and tag per edge
    E, n = len(pb.receivers), pb.scenario.n
    traffic = Traffic(E / pb.period, float(n), estimate_bits_per_second(n, E, pb.period))
    return MethodRun(name, noisy, nominal, traffic,
                     radius < 1, None if radius < 1 else f"monodromy radius {radius:.4g} >= 1",
                     diag, per_period_rate(radius, pb.period))


#: the certified bound kappa e^{-rate t} |e(0)| must have fallen to this fraction of |e(0)|
SETTLED = 0.01

#: seconds allowed to the certificate behind the settling time (the ladder picks its rung)
SETTLING_BUDGET = 5.0


def _settling(design: ObserverDesign) -> dict[str, float]:
    """``kappa``, the certified rate and the time ``ln(kappa / SETTLED) / rate`` (or nothing)."""
    from ..certificate import certify

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cert = certify(design, budget=SETTLING_BUDGET)
    except MultihopError:
        return {}
    if not (cert.rate > 0 and math.isfinite(cert.kappa)):
        return {}
    return {"kappa": cert.kappa, "certified_rate": cert.rate,
            "settling_time": max(0.0, math.log(cert.kappa / SETTLED) / cert.rate)}


def run_noise(pb: Problem) -> MethodRun:
    """The hybrid observer with gains designed for the problem's noise (``hybrid-noise``)."""
    try:
        design, rep = noise_design(pb.scenario, noise_covariance(pb), budget=pb.noise_budget)
    except MultihopError as err:
        return MethodRun(NOISE_NAME, None, None, Traffic(None, None, None), False,
                         f"no noise design: {err}")
    out = run(pb, design, NOISE_NAME)
    diag = {**out.diagnostics, "stationary_rms_default": rep.rms_default,
            "kept_default": rep.kept_default, "design_seconds": rep.seconds,
            "design_out_of_budget": rep.out_of_budget}
    return MethodRun(out.name, out.error, out.nominal_error, out.traffic, out.stable,
                     out.reason, diag, out.rate)
