"""``replay``: recompute a live run's estimates from its trace with the simulator's maps.

The replay knows nothing of the network: it takes the recorded sample held
on each step, the recorded start (and restart) states, and, at each recorded
jump, the recorded messages applied there, and runs them through
:class:`~multihop.simulation.engine.Discretisation` (all agents at once,
held flow with ``x = 0, d_0 = 0, d_i = y``, see :mod:`.observer`) and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump` (all receivers of
a step at once), the code of :func:`multihop.simulate`. Agreement with the
live estimates (to rounding) shows the deployment ran the designed observer;
it also checks that each message carried the sender's estimate at its
exchange step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..simulation.engine import Discretisation, ObserverMatrices
from .observer import held_flow
from .trace import LiveTrace, build_trajectory

__all__ = ["ReplayResult", "relative_difference", "replay"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """A replay and its comparison with the live run.

    Attributes
    ----------
    trace : LiveTrace
        The replayed trajectory with the live trace (and ``replay_*`` scalars).
    max_rel_error : float
        ``max |xhat_live - xhat_replay| / max |xhat_live|`` over all records.
    content_error : float
        The same for the messages' values against the replayed sender
        estimates at their exchange steps (NaN when no message arrived).
    steps : int
        Steps replayed.
    nonfinite : tuple of str
        Agents with a NaN or infinite estimate while they had a process.
    unfinished : tuple of str
        Agents whose record stops before the last step (a process that died).
    forged : int
        Datagrams rejected as unauthenticated or with a bad tag.
    """

    trace: LiveTrace
    max_rel_error: float
    content_error: float
    steps: int
    nonfinite: tuple[str, ...] = ()
    unfinished: tuple[str, ...] = ()
    forged: int = 0

    def problems(self, tolerance: float) -> list[str]:
        """What is wrong with the run, one phrase each (empty: the run verifies).

        ``tolerance`` bounds :attr:`max_rel_error` and :attr:`content_error`.
        """
        out = []
        if self.nonfinite:
            out.append(f"non-finite estimates of agent(s) {', '.join(self.nonfinite)}")
        if self.unfinished:
            out.append(f"agent(s) {', '.join(self.unfinished)} stopped before the end")
        if not self.max_rel_error <= tolerance:
            out.append(f"the replay differs from the live estimates by {self.max_rel_error:.3g}"
                       f" (relative), more than {tolerance:g}")
        if not (math.isnan(self.content_error) or self.content_error <= tolerance):
            out.append(f"applied messages differ from their senders' estimates by"
                       f" {self.content_error:.3g} (relative)")
        if self.forged:
            out.append(f"{self.forged} datagrams failed authentication")
        return out


def relative_difference(a: Array, b: Array) -> float:
    """``max |a - b| / max |a|`` over entries finite in ``a``; inf if NaNs differ.

    Examples
    --------
    >>> relative_difference(np.array([1.0, np.nan]), np.array([1.0 + 1e-9, np.nan]))
    1.000000082740371e-09
    """
    fa, fb = np.isfinite(a), np.isfinite(b)
    if a.shape != b.shape or not np.array_equal(fa, fb):
        return float("inf")
    if not fa.any():
        return 0.0
    scale = float(np.max(np.abs(a[fa])))
    return float(np.max(np.abs(a[fa] - b[fa]))) / (scale if scale > 0 else 1.0)


def replay(live: LiveTrace) -> ReplayResult:
    """Recompute the estimates of ``live`` from its trace (see the module notes).

    Raises
    ------
    InvalidInputError
        The file holds no design, or a trace inconsistent with it.
    """
    tr, cfg, t = live.trajectory, live.config, live.trace
    if tr.design is None:
        raise InvalidInputError("the live file holds no design; it cannot be replayed",
                                "design")
    sc = tr.scenario
    mats = ObserverMatrices.from_design(tr.design)
    disc = Discretisation(mats, held=True)
    p, n, width = mats.p, mats.n, int(mats.B.shape[2])
    M, N, h = cfg.steps, cfg.steps_per_period, cfg.step
    Y = np.zeros((M + 1, p, width))
    alive = np.zeros((M + 1, p), dtype=bool)
    si, sm = t["sample_agent"], t["sample_step"]
    if si.size and (sm.max() > M or si.max() >= p):
        raise InvalidInputError("the trace's samples do not fit the run's steps or agents",
                                "trace")
    Y[sm, si] = t["sample_value"].reshape(-1, width)[:, :width]
    alive[sm, si] = True
    starts: dict[int, list[tuple[int, Array]]] = {}
    for i, m, x in zip(t["segment_agent"], t["segment_step"], t["segment_xhat"], strict=True):
        if m <= M:
            starts.setdefault(int(m), []).append((int(i), x))
            alive[m, i] = True
    jumpers: dict[int, list[int]] = {}
    for i, m in zip(t["jump_agent"], t["jump_step"], strict=True):
        jumpers.setdefault(int(m), []).append(int(i))
    pos = {(int(r), int(s)): e for e, (r, s) in enumerate(zip(mats.receivers, mats.senders,
                                                                strict=True))}
    index = sc.index
    applied: dict[int, list[tuple[int, Array]]] = {}
    for snd, rcv, m, v in zip(t["msg_sender"], t["msg_receiver"], t["msg_applied_step"],
                              t["msg_value"], strict=True):
        if m >= 0:
            edge = pos.get((index[str(rcv)], index[str(snd)]))
            if edge is None:
                raise InvalidInputError(f"the trace applies a message {snd} -> {rcv}, which"
                                        " is not an edge of the design", "trace")
            applied.setdefault(int(m), []).append((edge, v))
    xh = np.zeros((1, p, n))
    pre = np.full((M + 1, p, n), np.nan)
    jumps: dict[int, dict[int, Array]] = {}
    for m in range(M + 1):
        if m > 0:
            xh = held_flow(disc, xh, Y[m][None], h)
        for i, x in starts.get(m, ()):
            xh[0, i] = x
        pre[m] = np.where(alive[m][:, None], xh[0], np.nan)
        if m in jumpers:
            rows = sorted(applied.get(m, []), key=lambda r: r[0])
            if rows:
                edges = np.array([r[0] for r in rows], dtype=np.int64)
                xh = mats.jump(xh, edges, np.stack([r[1] for r in rows])[None])
            jumps[m] = {i: xh[0, i].copy() for i in jumpers[m]}
    X = np.zeros((M + 1, n))
    at = np.clip(np.rint(tr.t / h).astype(np.int64), 0, M)      # the step of each record
    X[at] = tr.x[0]
    traj = build_trajectory(sc, tr.design, cfg, X, pre, jumps,
                            messages=(tr.messages_sent, int(tr.messages_delivered[0])),
                            notes=("replay of a live run",))
    err = relative_difference(tr.xhat, traj.xhat) if traj.xhat.shape == tr.xhat.shape \
        else float("inf")
    got = np.isfinite(t["msg_value"]).all(axis=1) if t["msg_value"].size else np.zeros(0, bool)
    live_v, replay_v = [], []
    for snd, k, v, ok in zip(t["msg_sender"], t["msg_round"], t["msg_value"], got, strict=True):
        m = int(k) * N
        if ok and 0 <= m <= M and np.isfinite(pre[m, index[str(snd)]]).all():
            live_v.append(v)
            replay_v.append(pre[m, index[str(snd)]])
    content = relative_difference(np.array(live_v), np.array(replay_v)) if live_v \
        else float("nan")
    first = np.r_[True, np.diff(at) > 0]              # the record before any jump of a step
    live_pre = np.full((M + 1, p, n), np.nan)
    live_pre[at[first]] = tr.xhat[0][first]
    bad = alive & ~np.isfinite(live_pre).all(axis=-1)
    names = sc.names
    nonfinite = tuple(names[i] for i in range(p) if bad[:, i].any())
    last = np.full(p, -1)
    if si.size:
        np.maximum.at(last, si, sm)
    for i, m in zip(t["segment_agent"], t["segment_step"], strict=True):
        last[i] = max(last[i], int(m))
    unfinished = tuple(names[i] for i in range(p) if last[i] < M)
    forged = int(sum(int(c) for r, c in zip(t["reject_reason"], t["reject_count"], strict=True)
                     if str(r) in ("unauthenticated", "bad-tag")))
    extra = dict(t)
    extra["replay_max_rel_error"] = np.float64(err)
    extra["replay_content_error"] = np.float64(content)
    return ReplayResult(LiveTrace(traj, extra, cfg, live.status), err, content, M + 1,
                        nonfinite, unfinished, forged)
