"""What one agent process records, and its file (``agent-<i>-<segment>.npz``).

An agent appends as it runs and rewrites its file atomically every
:data:`FLUSH_INTERVAL` seconds and when it stops, so a killed process leaves
what it recorded up to its last flush. The last recorded state is its
checkpoint (:func:`load_checkpoint`).

Times are seconds since the run's start ``t_0``; steps are indices of the
grid ``t_m = t_0 + m h``; rounds are exchange indices ``k`` (``t = k T``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FLUSH_INTERVAL", "AgentRecord", "load_checkpoint", "record_path"]

FLUSH_INTERVAL = 0.25


def record_path(folder: str | os.PathLike[str], index: int, segment: int) -> Path:
    """File of agent ``index``, process ``segment`` (0 first, 1 after the first restart ...)."""
    return Path(folder) / f"agent-{index}-{segment}.npz"


class AgentRecord:
    """The log of one agent process (appended while running).

    Rows: ``steps`` (step ``m``, ``xhat`` after the flow to ``t_m`` and before
    any jump, the sample ``y`` held during the step ``m - 1 -> m`` and its
    plant time), ``jumps`` (step, round, ``xhat`` after), ``sent`` (receiver,
    round, send time, injected drop), ``received`` (sender, round, send time
    of the sender's clock, receive time, value, step it was applied at or
    ``-1``), ``exchanges`` (round, time), and rejection counts.
    """

    def __init__(self, index: int, segment: int, n: int, m: int, start_step: int,
                 xhat0: NDArray[np.float64]) -> None:
        self.index, self.segment, self.n, self.m = index, segment, n, m
        self.start_step = start_step
        self.xhat0 = np.array(xhat0, dtype=float)
        self.steps: list[int] = []
        self.xhat: list[NDArray[np.float64]] = []
        self.y: list[NDArray[np.float64]] = []
        self.y_time: list[float] = []
        self.jumps: list[tuple[int, int]] = []
        self.jump_xhat: list[NDArray[np.float64]] = []
        self.sent: list[tuple[int, int, float, bool]] = []
        self.received: list[tuple[int, int, float, float]] = []
        self.received_value: list[NDArray[np.float64]] = []
        self.applied: list[int] = []
        self.exchanges: list[tuple[int, float]] = []
        self.rejections: dict[str, int] = {}
        self.final_step = start_step
        self.final_xhat = self.xhat0.copy()
        self.status = "running"

    def arrays(self) -> dict[str, Any]:
        """The record as arrays (the keys of the file)."""
        n, m = self.n, self.m

        def col(rows: list[Any], k: int, dtype: Any) -> NDArray[Any]:
            return np.array([r[k] for r in rows], dtype=dtype)

        return {
            "index": self.index, "segment": self.segment, "start_step": self.start_step,
            "xhat0": self.xhat0, "status": self.status,
            "final_step": self.final_step, "final_xhat": self.final_xhat,
            "steps": np.array(self.steps, dtype=np.int64),
            "xhat": np.array(self.xhat, dtype=float).reshape(len(self.xhat), n),
            "y": np.array(self.y, dtype=float).reshape(len(self.y), m),   # m = 0: a relay
            "y_time": np.array(self.y_time, dtype=float),
            "jump_step": col(self.jumps, 0, np.int64), "jump_round": col(self.jumps, 1, np.int64),
            "jump_xhat": np.array(self.jump_xhat, dtype=float).reshape(-1, n),
            "sent_receiver": col(self.sent, 0, np.int64), "sent_round": col(self.sent, 1, np.int64),
            "sent_time": col(self.sent, 2, float), "sent_dropped": col(self.sent, 3, bool),
            "recv_sender": col(self.received, 0, np.int64),
            "recv_round": col(self.received, 1, np.int64),
            "recv_send_time": col(self.received, 2, float),
            "recv_time": col(self.received, 3, float),
            "recv_value": np.array(self.received_value, dtype=float).reshape(-1, n),
            "recv_applied": np.array(self.applied, dtype=np.int64),
            "exchange_round": col(self.exchanges, 0, np.int64),
            "exchange_time": col(self.exchanges, 1, float),
            "reject_reason": np.array(list(self.rejections), dtype=str),
            "reject_count": np.array(list(self.rejections.values()), dtype=np.int64),
        }

    def flush(self, path: str | os.PathLike[str]) -> None:
        """Rewrite the file atomically (:func:`multihop.io.atomic_write`)."""
        from ..io.files import atomic_write

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, **self.arrays())

        atomic_write(path, write)


def load_checkpoint(folder: str | os.PathLike[str], index: int, segment: int
                    ) -> tuple[int, NDArray[np.float64]] | None:
    """Last recorded ``(step, xhat)`` of agent ``index`` before process ``segment``, or None."""
    for s in range(segment - 1, -1, -1):
        path = record_path(folder, index, s)
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                return int(z["final_step"]), np.array(z["final_xhat"], dtype=float)
    return None
