"""What one agent records, append-only: ``agent-<i>-<segment>.<table>.f8`` and a head.

Each table is a file of float64 rows of fixed width, appended every
:data:`FLUSH_INTERVAL` seconds (:data:`GROUP_FLUSH_INTERVAL` in a process of
several agents) and when the agent stops; the rows of a
flush are written once and never rewritten, so the work of a run is
O(duration) and the memory holds one flush's rows. The head
``agent-<i>-<segment>.json`` (status, rejections, counts, last state) is
small and replaced atomically when the record opens, every
:data:`HEAD_EVERY` flushes and when it closes. A killed process leaves every
row up to its last flush (a torn last row is dropped by :func:`read_record`);
its last flushed state (the last ``steps`` row, or the ``jumps`` row of the
same step) is the checkpoint a restart starts from (:func:`load_checkpoint`).

Tables (``n`` states, ``m`` = this agent's ``m_i``, ``q`` the plant's known inputs):

==========  ====================================================================
``steps``   ``m, y_time, xhat (n), y (m), u (q)``: the estimate after the flow
            to ``t_m`` (before a jump), the sample held on ``m - 1 -> m`` and
            when it was read, and the input vector held on that step (the
            entries of inputs the agent does not know 0)
``jumps``   ``m, k, xhat (n)``: the step, the round and the estimate after
``sent``    ``receiver, k, time, dropped``
``recv``    ``sender, k, send_time, recv_time, applied_step, value (n)``: one row
            per estimate accepted from an in-neighbour (``applied_step`` -1: late
            or never applied), written when its fate is known
``exch``    ``k, time``: the exchanges as they happened on this agent's clock
``flush``   ``monotonic time, seconds spent, bytes written``: each flush (the
            record-keeping cost, written with the next flush)
==========  ====================================================================

Times are seconds since the run's start ``t_0``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FLUSH_INTERVAL", "GROUP_FLUSH_INTERVAL", "TABLES", "AgentRecord", "load_checkpoint",
           "read_record", "record_path"]

Array = NDArray[np.float64]
FLUSH_INTERVAL = 0.25
#: seconds between flushes in a process of several agents (:class:`.group.AgentGroup`):
#: each flush costs a ``write`` per table and agent; a faulted agent runs alone, so the
#: checkpoint a restart starts from stays :data:`FLUSH_INTERVAL` old at most
GROUP_FLUSH_INTERVAL = 1.0
#: flushes between two rewrites of the head (an atomic replace costs about a millisecond)
HEAD_EVERY = 40
TABLES = ("steps", "jumps", "sent", "recv", "exch", "flush")


def record_path(folder: str | os.PathLike[str], index: int, segment: int) -> Path:
    """Head file of agent ``index``, process ``segment`` (0 first, 1 after a restart ...)."""
    return Path(folder) / f"agent-{index}-{segment}.json"


def _widths(n: int, m: int, q: int = 0) -> dict[str, int]:
    return {"steps": 2 + n + m + q, "jumps": 2 + n, "sent": 4, "recv": 5 + n, "exch": 2,
            "flush": 3}


class AgentRecord:
    """The append-only log of one agent process.

    Parameters
    ----------
    head : path
        The head file (:func:`record_path`); the tables lie next to it.
    index, segment, n, m, start_step : int
    xhat0 : ndarray, shape (n,)
        The estimate this process starts from.
    q : int, optional
        The plant's known inputs (columns of ``u`` in ``steps``).
    """

    def __init__(self, head: str | os.PathLike[str], index: int, segment: int, n: int, m: int,
                 start_step: int, xhat0: Array, q: int = 0) -> None:
        self.head = Path(head)
        self.index, self.segment, self.n, self.m, self.q = index, segment, n, m, q
        self.start_step = start_step
        self.xhat0 = np.array(xhat0, dtype=float)
        self.widths = _widths(n, m, q)
        self.rows: dict[str, list[Array]] = {k: [] for k in TABLES}
        self.counts: dict[str, int] = {"applied": 0, "late": 0, "jumps": 0, "expected": 0}
        self.rejections: dict[str, int] = {}
        #: in-neighbour -> [clock offset, round trip] (seconds)
        self.clock: dict[str, list[float]] = {}
        self.final_step = start_step
        self.final_xhat = self.xhat0.copy()
        self.status = "running"
        self._fds: dict[str, int] = {}
        self.bytes_written = 0
        self._flushes = 0
        self._write_head()

    @property
    def head_due(self) -> bool:
        """True if the next :meth:`flush` rewrites the head (bring its fields up to date)."""
        return (self._flushes + 1) % HEAD_EVERY == 0

    def table_path(self, table: str) -> Path:
        """The file of ``table``."""
        return self.head.with_suffix(f".{table}.f8")

    # -- appending ------------------------------------------------------------------
    def add(self, table: str, row: Array) -> None:
        """Append one row (or a block of rows, shape (k, width)) to ``table``."""
        self.rows[table].append(np.asarray(row, dtype=float))

    def flush(self) -> None:
        """Append the rows since the last flush (the head every :data:`HEAD_EVERY` flushes).

        One ``write`` system call per table with rows (unbuffered: a process
        killed right after still leaves them in the file).
        """
        t0 = time.perf_counter()
        before = self.bytes_written
        for table, rows in self.rows.items():
            if not rows:
                continue
            data = b"".join(np.ascontiguousarray(r, dtype="<f8").tobytes() for r in rows)
            fd = self._fds.get(table)
            if fd is None:     # truncate: a folder kept from an earlier run starts afresh
                fd = self._fds[table] = os.open(self.table_path(table),
                                                os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                                                | os.O_APPEND, 0o644)
            while data:
                data = data[os.write(fd, data):]
            self.bytes_written += sum(r.size for r in rows) * 8
            rows.clear()
        self._flushes += 1
        if self._flushes % HEAD_EVERY == 0:
            self._write_head()
        self.rows["flush"].append(np.array([time.monotonic(), time.perf_counter() - t0,
                                            self.bytes_written - before]))

    def _write_head(self) -> None:
        head = {"index": self.index, "segment": self.segment, "n": self.n, "m": self.m,
                "q": self.q, "start_step": self.start_step, "xhat0": self.xhat0.tolist(),
                "final_step": self.final_step, "final_xhat": self.final_xhat.tolist(),
                "status": self.status, "rejections": self.rejections, "counts": self.counts,
                "clock": self.clock}
        tmp = self.head.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(head), encoding="utf-8")
        os.replace(tmp, self.head)

    def close(self) -> None:
        """Flush and close the tables (a table without rows is created empty)."""
        for table in TABLES:
            if table not in self._fds:
                self._fds[table] = os.open(self.table_path(table),
                                           os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND,
                                           0o644)
        self.flush()
        self._write_head()
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()


def read_record(head: str | os.PathLike[str]) -> dict[str, Any]:
    """The head's fields and each table as an array (a torn last row dropped).

    Returns
    -------
    dict
        The head (``index``, ``segment``, ``n``, ``m``, ``q``, ``start_step``, ``xhat0``,
        ``final_*``, ``status``, ``rejections``, ``counts``) and ``steps``, ``jumps``, ``sent``,
        ``recv``, ``exch`` of shape (rows, width).
    """
    path = Path(head)
    out: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    out["xhat0"] = np.array(out["xhat0"], dtype=float)
    out["final_xhat"] = np.array(out["final_xhat"], dtype=float)
    out["q"] = int(out.get("q", 0))                # records of version 1: no inputs
    for table, w in _widths(int(out["n"]), int(out["m"]), out["q"]).items():
        f = path.with_suffix(f".{table}.f8")
        a = np.fromfile(f, dtype="<f8") if f.is_file() else np.zeros(0)
        out[table] = a[: a.size // w * w].reshape(-1, w).astype(float)
    return out


def load_checkpoint(folder: str | os.PathLike[str], index: int, segment: int
                    ) -> tuple[int, Array] | None:
    """Last flushed ``(step, xhat)`` of agent ``index`` before process ``segment``, or None.

    The last ``steps`` row, replaced by the ``jumps`` row of that step if the
    jump was flushed too; the process's start when it flushed no step.
    """
    for s in range(segment - 1, -1, -1):
        path = record_path(folder, index, s)
        if not path.is_file():
            continue
        rec = read_record(path)
        n = int(rec["n"])
        best = (int(rec["start_step"]), rec["xhat0"])
        if rec["steps"].shape[0]:
            row = rec["steps"][-1]
            best = (int(row[0]), row[2:2 + n].copy())
        jumps = rec["jumps"]
        if jumps.shape[0] and int(jumps[-1, 0]) == best[0]:
            best = (best[0], jumps[-1, 2:].copy())
        if rec["steps"].shape[0] == 0 and int(rec["final_step"]) > best[0]:
            best = (int(rec["final_step"]), rec["final_xhat"])
        return best
    return None
