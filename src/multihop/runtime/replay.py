"""``replay``: recompute a live run's estimates from its trace with the simulator's maps.

The replay knows nothing of the network: it takes the recorded sample and
known inputs held on each step, the recorded start (and restart) states,
and, at each recorded jump, the recorded messages applied there, and runs
them through each agent's :class:`~.observer.LocalObserver`: the held flow of
:class:`~multihop.simulation.engine.Discretisation` (``x = 0, d_0 = 0``,
the agent's own input ``(d_i, u) = (y, u)``, see :mod:`.observer`) and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump`, the maps of
:func:`multihop.simulate`, built from the design stored in the file.

The flow is composed as the live agent composes it: from each process start
and each event (exchange or jump step) to the next event, in one
:meth:`~.observer.LocalObserver.flow_steps` call (:mod:`.agent`). With a
sensor and an input source read after the fact (the plant model, the
scenario's inputs, a file) the replay then performs the live run's float
operations and reproduces its estimates bit for bit (``max_rel_error`` 0);
with a device read at the time, to rounding. Agreement shows the deployment
ran the designed observer; the replay also checks that each message carried
the sender's estimate at its exchange step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..simulation.engine import ObserverMatrices
from .agent import next_event
from .observer import LocalObserver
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
    p, n, width, q = mats.p, mats.n, int(mats.B.shape[2]), mats.q
    M, N, D, h = cfg.steps, cfg.steps_per_period, cfg.apply_steps, cfg.step
    Y = np.zeros((M + 1, p, width))
    U = np.zeros((M + 1, p, q))
    alive = np.zeros((M + 1, p), dtype=bool)
    si, sm = t["sample_agent"], t["sample_step"]
    if si.size and (sm.max() > M or si.max() >= p):
        raise InvalidInputError("the trace's samples do not fit the run's steps or agents",
                                "trace")
    Y[sm, si] = t["sample_value"].reshape(-1, width)[:, :width]
    if q:
        if "sample_input" not in t:
            raise InvalidInputError("the plant has known inputs but the trace records none"
                                    " (`sample_input`): record it with this version of"
                                    " `multihop run`", "trace")
        U[sm, si] = np.asarray(t["sample_input"], dtype=float).reshape(-1, q)
    alive[sm, si] = True
    starts: dict[int, list[tuple[int, Array]]] = {}
    for i, m, x in zip(t["segment_agent"], t["segment_step"], t["segment_xhat"], strict=True):
        if m <= M:
            starts.setdefault(int(i), []).append((int(m), np.array(x, dtype=float)))
            alive[m, i] = True
    jumpers = {(int(i), int(m)) for i, m in zip(t["jump_agent"], t["jump_step"], strict=True)}
    edges = set(zip(mats.receivers.tolist(), mats.senders.tolist(), strict=True))
    index = sc.index
    applied: dict[tuple[int, int], dict[int, Array]] = {}
    for snd, rcv, m, v in zip(t["msg_sender"], t["msg_receiver"], t["msg_applied_step"],
                              t["msg_value"], strict=True):
        if m >= 0:
            i, j = index[str(rcv)], index[str(snd)]
            if (i, j) not in edges:
                raise InvalidInputError(f"the trace applies a message {snd} -> {rcv}, which"
                                        " is not an edge of the design", "trace")
            applied.setdefault((i, int(m)), {})[j] = np.asarray(v, dtype=float)
    pre = np.full((M + 1, p, n), np.nan)
    jumps: dict[int, dict[int, Array]] = {}
    for i in range(p):
        obs = LocalObserver(mats, i)
        segs = sorted(starts.get(i, []), key=lambda r: r[0])
        for k, (m0, x0) in enumerate(segs):
            stop = segs[k + 1][0] if k + 1 < len(segs) else M + 1   # the next process
            x = x0
            pre[m0, i] = x
            s = m0 + 1
            while s < stop:
                e = min(next_event(s, N, D), M)
                rows = obs.flow_steps(x, Y[s:e + 1, i, :obs.m], h, U[s:e + 1, i] if q else None)
                upto = min(e, stop - 1)
                pre[s:upto + 1, i] = np.where(alive[s:upto + 1, i, None], rows[:upto - s + 1],
                                              np.nan)
                if e >= stop:
                    break
                x = rows[-1]
                if (i, e) in jumpers:
                    x = obs.jump(x, applied.get((i, e), {}))
                    jumps.setdefault(e, {})[i] = x.copy()
                s = e + 1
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
