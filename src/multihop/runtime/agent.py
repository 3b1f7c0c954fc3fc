"""One agent as an asyncio UDP process: sample, flow, exchange, jump, record.

Clock model
-----------
The agent runs on the grid ``t_m = t_0 + m h`` of its own clock (``h`` the
sample period, ``N = T / h`` steps per period, ``t_0`` a multiple of ``T`` in
Unix time, so agents on hosts with disciplined clocks share the grid). The
wall clock is read once to anchor the grid on the monotonic clock, which then
schedules every step (a wall-clock step during a run does not move it).

At step ``m`` (woken at ``t_m``, or later if the process was held up: then
every overdue step is taken at once, in order) the agent

1. advances its estimate from ``t_{m-1}`` to ``t_m`` exactly with the latest
   sample held (:class:`.observer.LocalObserver`);
2. if ``m = k N``: sends ``xhat_i(t_m)`` to each out-neighbour (round ``k``);
3. if ``m = k N + D``: applies the jump (8) with the round-``k`` estimates
   that have arrived (``D h >= delay + jitter + guard``); a round-``k``
   estimate arriving later is counted ``late`` and never used;
4. asks the plant for a new sample (used from the next step on).

Every value that enters the estimate (samples, received estimates, the step
they were applied at) is recorded (:mod:`.record`), so :mod:`.replay` can
recompute the estimates exactly.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .codec import (
    KIND_ESTIMATE,
    KIND_REPLY,
    KIND_REQUEST,
    PLANT,
    DecodeError,
    Message,
    Rejections,
    decode,
    encode,
)
from .config import RuntimeConfig
from .observer import LocalObserver
from .record import FLUSH_INTERVAL, AgentRecord

__all__ = ["EXIT_PLANT_SILENT", "AgentNode", "Sensor"]

Array = NDArray[np.float64]
#: a sensor callback: seconds since the start -> the measurement ``y_i`` (m_i,)
Sensor = Callable[[float], Array]

EXIT_PLANT_SILENT = 3
#: rounds ahead of the receiver's own round still buffered
FUTURE_ROUNDS = 2


class AgentNode:
    """The agent ``index`` of a live run.

    Parameters
    ----------
    observer : LocalObserver
    config : RuntimeConfig
    record_file : path
        Where the record is flushed.
    segment : int
        0 for the first process of this agent, ``s`` after its ``s``-th restart.
    xhat0 : ndarray, shape (n,)
        Estimate at the first step (the initial estimate, or a checkpoint).
    sensor : callable, optional
        Read the measurement locally instead of asking the plant process.
    """

    def __init__(self, observer: LocalObserver, config: RuntimeConfig, record_file: Path,
                 segment: int, xhat0: Array, sensor: Sensor | None = None) -> None:
        self.obs, self.cfg, self.file, self.sensor = observer, config, Path(record_file), sensor
        self.i = observer.index
        self.N, self.D, self.h = config.steps_per_period, config.apply_steps, config.step
        self.K0 = config.first_round
        self.rng = np.random.default_rng([config.seed, self.i, segment])
        self.xhat = np.array(xhat0, dtype=float)
        self.y = np.zeros(observer.m)
        self.y_time = math.nan
        self.rejections = Rejections()
        self.last_seq: dict[int, int] = {}
        self.last_sample_seq = -1
        self.pending: dict[int, dict[int, int]] = {}   # round -> sender -> received row
        self.step = 0
        self.record: AgentRecord | None = None
        self.segment = segment
        self.transport: asyncio.DatagramTransport | None = None
        self._stop = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.exit_code = 0

    # -- time ------------------------------------------------------------------------
    def _since_start(self) -> float:
        return time.time() - self.cfg.start

    # -- receiving -------------------------------------------------------------------
    def datagram(self, data: bytes) -> None:
        """Handle one datagram; anything wrong with it is counted, never raised."""
        try:
            msg = decode(data, self.cfg.key)
            if msg.receiver != self.i:
                raise DecodeError("receiver", f"for {msg.receiver}")
            if msg.kind == KIND_ESTIMATE:
                self._estimate(msg)
            elif msg.kind == KIND_REPLY:
                self._sample(msg)
            else:
                raise DecodeError("kind", "a sample request sent to an agent")
        except DecodeError as err:
            self.rejections.add(err)
        except Exception:  # pragma: no cover - a bug must not stop the agent
            self.rejections.add(DecodeError("internal"))

    def _estimate(self, msg: Message) -> None:
        j = msg.sender
        if j == PLANT or not self.obs.accepts(j):
            raise DecodeError("sender", f"agent {j} is not an in-neighbour of {self.i}")
        if msg.values.size != self.obs.n:
            raise DecodeError("dimension", f"{msg.values.size} values; n = {self.obs.n}")
        if msg.seq <= self.last_seq.get(j, -1):
            raise DecodeError("stale", f"seq {msg.seq} <= {self.last_seq[j]}")
        k = msg.seq - self.K0
        if k < 0 or (k + 1) * self.N + self.D <= self.step:
            raise DecodeError("stale", f"round {k}, older than the previous one")
        if k * self.N > self.step + FUTURE_ROUNDS * self.N:
            raise DecodeError("future", f"round {k} while at step {self.step}")
        self.last_seq[j] = msg.seq
        rec = self.record
        assert rec is not None
        row = len(rec.received)
        rec.received.append((j, k, msg.send_time - self.cfg.start, self._since_start()))
        rec.received_value.append(msg.values)
        rec.applied.append(-1)
        if k * self.N + self.D <= self.step:
            raise DecodeError("late", f"round {k} arrived after its jump")
        self.pending.setdefault(k, {})[j] = row

    def _sample(self, msg: Message) -> None:
        if msg.sender != PLANT:
            raise DecodeError("sender", f"a sample from agent {msg.sender}")
        if msg.values.size != self.obs.m:
            raise DecodeError("dimension", f"{msg.values.size} values; m_i = {self.obs.m}")
        if msg.seq <= self.last_sample_seq:
            raise DecodeError("stale", f"sample seq {msg.seq} <= {self.last_sample_seq}")
        self.last_sample_seq = msg.seq
        self.y, self.y_time = msg.values, msg.send_time - self.cfg.start
        self._last_sample = time.monotonic()

    # -- sending ---------------------------------------------------------------------
    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.transport is not None and not self.transport.is_closing():
            with contextlib.suppress(OSError):   # e.g. a full socket buffer: a lost datagram
                self.transport.sendto(data, addr)

    def _request_sample(self, m: int) -> None:
        if self.obs.m == 0:
            return
        if self.sensor is not None:
            t = self._since_start()
            self.y, self.y_time = np.asarray(self.sensor(t), dtype=float).reshape(-1), t
            self._last_sample = time.monotonic()
            return
        msg = Message(KIND_REQUEST, self.i, PLANT, m, time.time(), np.zeros(0))
        self._send(encode(msg, self.cfg.key), self.cfg.plant)

    def _exchange(self, k: int) -> None:
        rec = self.record
        assert rec is not None
        if k * self.N + self.D > self.cfg.steps:
            return            # its jump would fall after the end of the run
        now = self._since_start()
        rec.exchanges.append((k, now))
        for r in self.obs.receivers:
            drop = bool(self.cfg.loss > 0 and self.rng.random() < self.cfg.loss)
            rec.sent.append((r, k, now, drop))
            if drop:
                continue
            data = encode(
                Message(KIND_ESTIMATE, self.i, r, self.K0 + k, time.time(), self.xhat),
                self.cfg.key)
            addr = self.cfg.agents[r]
            wait = self.cfg.delay
            if self.cfg.jitter > 0:
                wait = max(0.0, wait + self.rng.uniform(-self.cfg.jitter, self.cfg.jitter))
            if wait > 0 and self._loop is not None:
                self._loop.call_later(wait, self._send, data, addr)
            else:
                self._send(data, addr)

    def _jump(self, k: int, m: int) -> None:
        rec = self.record
        assert rec is not None
        rows = self.pending.pop(k, {})
        msgs = {j: rec.received_value[row] for j, row in rows.items()}
        for row in rows.values():
            rec.applied[row] = m
        self.xhat = self.obs.jump(self.xhat, msgs)
        rec.jumps.append((m, k))
        rec.jump_xhat.append(self.xhat.copy())
        for old in [r for r in self.pending if r < k]:
            del self.pending[old]

    # -- the loop --------------------------------------------------------------------
    def _advance(self, m: int) -> None:
        rec = self.record
        assert rec is not None
        self.xhat = self.obs.flow(self.xhat, self.y, self.h)
        self.step = m
        rec.steps.append(m)
        rec.xhat.append(self.xhat.copy())
        rec.y.append(self.y.copy())
        rec.y_time.append(self.y_time)
        if m % self.N == 0:
            self._exchange(m // self.N)
        if m % self.N == self.D:
            self._jump((m - self.D) // self.N, m)
        rec.final_step, rec.final_xhat = m, self.xhat.copy()

    def _flush(self) -> None:
        rec = self.record
        if rec is not None:
            rec.rejections = self.rejections.as_dict()
            rec.flush(self.file)

    def stop(self) -> None:
        """Finish after the current step (SIGTERM, SIGINT)."""
        self._stop = True

    async def run(self, bind: tuple[str, int], first_step: int | None = None) -> int:
        """Run until the last step, :meth:`stop`, or the plant falls silent; returns the exit code.

        ``first_step``: default the next grid step after now.
        """
        loop = asyncio.get_running_loop()
        self._loop = loop
        node = self

        class _Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                node.datagram(data)

            def error_received(self, exc: Exception) -> None:  # e.g. ICMP unreachable
                pass

        transport, _ = await loop.create_datagram_endpoint(_Proto, local_addr=bind)
        self.transport = transport   # type: ignore[assignment]
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
                loop.add_signal_handler(sig, self.stop)
        h, M = self.h, self.cfg.steps
        mono0 = time.monotonic() + (self.cfg.start - time.time())
        if first_step is None:
            first_step = max(0, math.ceil((time.monotonic() - mono0) / h))
        m = self.step = first_step
        self.record = AgentRecord(self.i, self.segment, self.obs.n, self.obs.m, m, self.xhat)
        self.record.final_step = m
        wait0 = mono0 + m * h - time.monotonic()
        if wait0 > 0:
            await asyncio.sleep(wait0)
        self._last_sample = time.monotonic()
        silent_after = max(1.0, 10 * self.cfg.period)
        if m % self.N == 0:
            self._exchange(m // self.N)
        self._request_sample(m)
        last_flush = time.monotonic()
        try:
            while m < M and not self._stop:
                delay = mono0 + (m + 1) * h - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                due = min(M, math.floor((time.monotonic() - mono0) / h + 1e-9))
                for s in range(m + 1, due + 1):
                    self._advance(s)
                m = max(m, due)
                self._request_sample(m)
                now = time.monotonic()
                if self.obs.m and now - self._last_sample > silent_after:
                    self.record.status = "plant silent"
                    self.exit_code = EXIT_PLANT_SILENT
                    break
                if now - last_flush > FLUSH_INTERVAL:
                    self._flush()
                    last_flush = now
            else:
                self.record.status = "stopped" if self._stop and m < M else "finished"
        finally:
            self._flush()
            transport.close()
        return self.exit_code
