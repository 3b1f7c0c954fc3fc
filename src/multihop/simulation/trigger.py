"""Event-triggered sends: an agent transmits only when what its receivers use has changed.

Agent ``j`` keeps the value ``h_j`` it last transmitted. When a receiver
samples it (at the receiver's exchange), ``j`` transmits a fresh value only if
``|Q_j^T (xhat_j - h_j)| > delta``, with ``Q_j`` an orthonormal basis of the
row space of the gains ``G_ij`` of its out-edges (the projection its receivers
use); otherwise the receiver uses ``h_j``. Its very first sample always
transmits. The hold error ``h_j - xhat_j`` is exactly a communication
disturbance ``w_ij`` with ``|G_ij w_ij| = |G_ij Q_j Q_j^T w_ij|`` and
``|Q_j^T w_ij| <= delta``, so Theorem 1's ISS bound gives the ultimate bound
``gamma_D delta sqrt(|E|)`` (:meth:`EventTrigger.ultimate_bound`). A message not
transmitted is not counted in ``Trajectory.messages_delivered``:
``messages_sent - messages_delivered`` is the number of messages saved
(without losses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = ["EventTrigger"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class EventTrigger:
    """Send-on-delta with threshold ``delta`` (state units, in the receivers' projection).

    Parameters
    ----------
    delta : float
        Threshold (> 0): agent ``j`` transmits only when
        ``|Q_j^T (xhat_j - h_j)|`` exceeds it (``h_j`` its last transmitted value).

    Examples
    --------
    >>> EventTrigger(0.01).ultimate_bound(gamma_d=2.0, edges=4)
    0.04
    """

    delta: float

    def __post_init__(self) -> None:
        d = self.delta
        if isinstance(d, bool) or not isinstance(d, int | float) or not math.isfinite(d) \
                or d < 0:
            raise InvalidInputError.at_field(f"must be a finite number >= 0; got {d!r}",
                                    "trigger.delta")

    def ultimate_bound(self, gamma_d: float, edges: int) -> float:
        """``gamma_D delta sqrt(|E|)``: the ISS bound's limit from the hold errors."""
        return float(gamma_d * self.delta * math.sqrt(edges))


class TriggerState:
    """Held values and the decisions of one simulation (runs, p, n)."""

    def __init__(self, spec: EventTrigger, mats: Any, runs: int) -> None:
        self.delta = float(spec.delta)
        p, n = mats.p, mats.n
        Q = []
        for j in range(p):
            out = mats.G[mats.senders == j]
            if out.size == 0:
                Q.append(np.zeros((n, 0)))
                continue
            _, s, vt = np.linalg.svd(out.reshape(-1, n), full_matrices=False)
            keep = s > 1e-12 * max(float(s.max(initial=0.0)), 1e-300)
            Q.append(vt[keep].T)
        width = max((q.shape[1] for q in Q), default=0)
        self.Q = np.zeros((p, n, width))
        for j, q in enumerate(Q):
            self.Q[j, :, :q.shape[1]] = q
        self.held = np.zeros((runs, p, n))
        self.fresh = np.zeros((runs, p), dtype=bool)   # has j transmitted once
        self.saved = np.zeros(runs, dtype=np.int64)

    def messages(self, xhat: Array, senders: NDArray[np.int64]) -> Array:
        """The values the receivers use for these edges' senders (updating the held ones)."""
        js = np.unique(senders)
        diff = np.einsum("jnk,rjn->rjk", self.Q[js], xhat[:, js] - self.held[:, js])
        send = (np.linalg.norm(diff, axis=-1) > self.delta) | ~self.fresh[:, js]
        self.held[:, js] = np.where(send[..., None], xhat[:, js], self.held[:, js])
        self.fresh[:, js] |= send
        sent_by = np.zeros((xhat.shape[0], xhat.shape[1]), dtype=bool)
        sent_by[:, js] = send
        self.saved += (~sent_by[:, senders]).sum(axis=-1)
        return self.held[:, senders].copy()
