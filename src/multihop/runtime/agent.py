"""One agent of a live run: sense, flow, exchange, jump, record; never abort on timing.

An agent runs as an asyncio task of its own (:meth:`AgentNode.run`: an agent
with a live device, or alone) or with the other agents of its process on one
scheduler task (:class:`.group.AgentGroup`, which calls the public steps of
:class:`AgentNode`: :meth:`~AgentNode.flow_to`, :meth:`~AgentNode.exchange`,
:meth:`~AgentNode.take_round` and :meth:`~AgentNode.record_jump`).

Clock model
-----------
The agent runs on the grid ``t_m = t_0 + m h`` of its own clock (``h`` the
sample period, ``N = T / h`` steps per period, ``t_0`` a multiple of ``T`` in
Unix time, so agents on hosts with disciplined clocks share the grid). The
wall clock is read once to anchor the grid on the monotonic clock, which then
schedules every step (a wall-clock step during a run does not move it).

Steps
-----
Processing step ``m`` the agent

1. advances its estimate from ``t_{m-1}`` to ``t_m`` exactly with the sample
   ``y_i(t_{m-1})`` and the known inputs ``u_i(t_{m-1})`` held
   (:meth:`.observer.LocalObserver.flow_steps`; inputs from a
   :class:`.inputs.Source`);
2. if ``m = k N``: sends ``xhat_i(t_m)`` to each out-neighbour (round ``k``);
3. if ``m = k N + D``: applies the jump (8) with the round-``k`` estimates
   that have arrived (``D h >= delay + jitter + guard``).

With a sensor and an input source that can be read after the fact (``live =
False``: the seeded plant model, the scenario's inputs, a file) the agent
sleeps until its next exchange or jump and then processes every step up to
it, the flow from one event to the next always in one
:meth:`~.observer.LocalObserver.flow_steps` call from the estimate after the
event (so :mod:`.replay` repeats the same float operations); with a device
(``live = True``) it wakes at every step and reads it. Either way, an agent
that wakes late (held up by the CPU, stopped by a signal) first reads every
datagram that arrived meanwhile, then takes every overdue step in order: it catches up from its
clock and never gives up.

Messages
--------
A round-``k`` estimate is used if it is read before the receiver applies the
jump of round ``k`` (for a receiver that was held up, that jump comes late
too). One that arrives later is *late*: recorded with its real arrival time
(the kernel's receive time stamp where the socket offers it) and never
used. One that never arrives is *missed*: the jump simply has no
contribution from that sender (the loss semantics of the robust
certificates). The record counts expected, applied and late estimates.

Clock offsets
-------------
At each of its first :data:`PROBES` exchanges an agent sends each
in-neighbour ``j`` a clock probe (kind 2, its send time ``t_0``); ``j``
answers (kind 3) with ``t_0``, its receive time ``t_1`` and its send time
``t_2``, and the prober notes its receive time ``t_3``. Then
``offset = ((t_1 - t_0) + (t_2 - t_3)) / 2`` (``j``'s clock minus its own) and
``rtt = (t_3 - t_0) - (t_2 - t_1)``; the probe with the smallest ``rtt`` is
kept (:attr:`AgentNode.clock_offsets`, in the record's head).

Every datagram passes a per-sender rate limit (:class:`RateLimit`, by source
address, before any decoding) and the checks of :mod:`.codec`; whatever fails
is counted by reason, never raised.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .codec import (
    KIND_ESTIMATE,
    KIND_REPLY,
    KIND_REQUEST,
    PLANT,
    UDP_IP_BYTES,
    DecodeError,
    Message,
    Rejections,
    decode,
    encode,
)
from .config import RuntimeConfig
from .inputs import ScenarioSource, Source
from .observer import LocalObserver
from .record import FLUSH_INTERVAL, AgentRecord
from .sensors import ModelSensor, Sensor

__all__ = ["FUTURE_ROUNDS", "AgentNode", "RateLimit"]

Array = NDArray[np.float64]
#: rounds ahead of the receiver's clock still buffered
FUTURE_ROUNDS = 2
#: exchanges at whose time an agent probes its in-neighbours' clocks
PROBES = 3
#: datagrams read at most per wake-up of the socket
MAX_DRAIN = 4096
#: Linux SO_TIMESTAMPNS (the receive time stamp of each datagram), not exported by Python
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("qq")


class RateLimit:
    """A token bucket per source address: ``burst`` datagrams, refilled at ``rate`` per second.

    At most ``sources`` addresses are tracked; datagrams from further ones are refused.

    Examples
    --------
    >>> rl = RateLimit(rate=10.0, burst=2)
    >>> [rl.allow(("127.0.0.1", 1), 0.0) for _ in range(3)]
    [True, True, False]
    >>> rl.allow(("127.0.0.1", 1), 0.1), rl.allow(("127.0.0.1", 2), 0.1)
    (True, True)
    """

    def __init__(self, rate: float, burst: int, sources: int = 256) -> None:
        self.rate, self.burst, self.sources = float(rate), float(burst), sources
        self._b: dict[object, tuple[float, float]] = {}

    def allow(self, source: object, now: float) -> bool:
        """Take one token of ``source`` at time ``now`` (seconds); False if none is left."""
        tokens, last = self._b.get(source, (self.burst, now))
        if source not in self._b and len(self._b) >= self.sources:
            return False
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        ok = tokens >= 1.0
        self._b[source] = (tokens - 1.0 if ok else tokens, now)
        return ok


def next_event(s: int, N: int, D: int) -> int:
    """The first step ``e >= s`` with an exchange (``e % N == 0``) or a jump (``e % N == D``).

    Examples
    --------
    >>> [next_event(s, 10, 3) for s in (0, 1, 3, 4, 10)]
    [0, 3, 3, 10, 10]
    """
    r = s % N
    if r in (0, D):
        return s
    return s - r + (D if r < D else N)


class AgentNode:
    """Agent ``observer.index`` of a live run (its own socket, clock, random stream, record).

    Parameters
    ----------
    observer : LocalObserver
    config : RuntimeConfig
    head : path
        Its record's head file (:func:`.record.record_path`).
    segment : int
        0 for the first process of this agent, ``s`` after its ``s``-th restart.
    xhat0 : ndarray, shape (n,)
        Estimate at the first step (the initial estimate, or a checkpoint).
    sensor : Sensor, optional
        Where ``y_i`` comes from; None for a relay (``m_i = 0``).
    rate_limit : RateLimit, optional
        Default: a burst of 64 datagrams and 8 per period per source.
    inputs : Source, optional
        Where the known inputs ``u_i`` come from (plants with ``B``); None: ``u = 0``.
    known : sequence of int, optional
        The input indices this agent knows, the order of ``inputs.read``
        (:func:`.inputs.known_inputs`); default all ``q``.
    """

    def __init__(self, observer: LocalObserver, config: RuntimeConfig, head: Path,
                 segment: int, xhat0: Array, sensor: Sensor | None = None,
                 rate_limit: RateLimit | None = None, inputs: Source | None = None,
                 known: tuple[int, ...] | list[int] | None = None) -> None:
        self.obs, self.cfg, self.sensor = observer, config, sensor
        self.inputs = inputs if observer.q else None
        self.known = list(range(observer.q)) if known is None else [int(k) for k in known]
        #: the input vector (q,) held since the last read of a live source
        self.u = np.zeros(observer.q)
        self.head = Path(head)
        self.i = observer.index
        self.N, self.D, self.h = config.steps_per_period, config.apply_steps, config.step
        self.K0 = config.first_round
        self.rng = np.random.default_rng([config.seed, self.i, segment])
        self.xhat = np.array(xhat0, dtype=float)
        self.y = np.zeros(observer.m)
        self.y_time = math.nan
        self.rejections = Rejections()
        self.limit = rate_limit or RateLimit(8.0 / config.period, 64)
        self.last_seq: dict[int, int] = {}
        #: round -> sender -> (send time, arrival time, values)
        self.pending: dict[int, dict[int, tuple[float, float, Array]]] = {}
        self.step = 0
        self.segment = segment
        self.record: AgentRecord | None = None
        self.sock: socket.socket | None = None
        self._stop = False
        self._stamps = False
        self._reader = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mono0: float | None = None
        self.send_errors = 0
        #: bytes on the wire (UDP/IP included) of everything sent, and of the estimates
        self.bytes_sent = self.estimate_bytes = 0
        self._probes = 0
        #: the flow to the next event, computed ahead (rows of the steps table)
        self._ahead: Array | None = None
        #: in-neighbour -> (clock offset, round trip) of its best probe, seconds
        self.clock_offsets: dict[int, tuple[float, float]] = {}

    # -- time ------------------------------------------------------------------------
    def clock_step(self) -> int:
        """The step of this agent's clock now (its processed step before the start)."""
        if self._mono0 is None:
            return self.step
        return math.floor((time.monotonic() - self._mono0) / self.h + 1e-9)

    # -- receiving -------------------------------------------------------------------
    def drain(self) -> None:
        """Read every queued datagram (at most :data:`MAX_DRAIN`)."""
        sock = self.sock
        if sock is None:
            return
        for _ in range(MAX_DRAIN):
            try:
                data, anc, _flags, addr = sock.recvmsg(65536, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:       # e.g. an ICMP error report; the next datagram may be fine
                continue
            arrival = time.time()
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, ns = _TIMESPEC.unpack_from(raw)
                    arrival = sec + ns * 1e-9
            self.datagram(data, addr, arrival - self.cfg.start)

    def datagram(self, data: bytes, source: object = None, arrival: float | None = None
                 ) -> None:
        """Handle one datagram from ``source`` that arrived at ``arrival`` (seconds since t_0).

        Anything wrong with it is counted, never raised.
        """
        now = time.time() - self.cfg.start
        arrival = now if arrival is None else arrival
        try:
            if not self.limit.allow(source, now):
                raise DecodeError("rate")
            msg = decode(data, self.cfg.key)
            if msg.receiver != self.i:
                raise DecodeError("receiver", f"for {msg.receiver}")
            if msg.kind == KIND_REQUEST:
                self._probe_request(msg, arrival + self.cfg.start, source)
            elif msg.kind == KIND_REPLY:
                self._probe_reply(msg, arrival + self.cfg.start)
            else:
                self._estimate(msg, arrival)
        except DecodeError as err:
            self.rejections.add(err)
        except Exception:  # pragma: no cover - a bug must not stop the agent
            self.rejections.add(DecodeError("internal"))

    def _estimate(self, msg: Message, arrival: float) -> None:
        j = msg.sender
        if j == PLANT or not self.obs.accepts(j):
            raise DecodeError("sender", f"agent {j} is not an in-neighbour of {self.i}")
        if msg.values.size != self.obs.n:
            raise DecodeError("dimension", f"{msg.values.size} values; n = {self.obs.n}")
        if msg.seq <= self.last_seq.get(j, -1):
            raise DecodeError("stale", f"seq {msg.seq} <= {self.last_seq[j]}")
        k = msg.seq - self.K0
        if k < 0:
            raise DecodeError("stale", f"round {k} before the start")
        if k * self.N > max(self.step, self.clock_step()) + FUTURE_ROUNDS * self.N:
            raise DecodeError("future", f"round {k} while at step {self.step}")
        self.last_seq[j] = msg.seq
        stamp = msg.send_time - self.cfg.start
        if k * self.N + self.D <= self.step:      # its jump is done: late, recorded, unused
            self._record_recv(j, k, stamp, arrival, -1, msg.values)
            assert self.record is not None
            self.record.counts["late"] += 1
            raise DecodeError("late", f"round {k} arrived after its jump")
        self.pending.setdefault(k, {})[j] = (stamp, arrival, msg.values)

    def _probe_request(self, msg: Message, t1: float, source: object) -> None:
        if msg.sender not in self.obs.receivers or msg.values.size != 1:
            raise DecodeError("sender", f"a clock probe from {msg.sender}, not an out-neighbour")
        if not isinstance(source, tuple):
            return
        back = Message(KIND_REPLY, self.i, msg.sender, msg.seq, time.time(),
                       np.array([msg.values[0], t1]))
        self._send(encode(back, self.cfg.key), self.cfg.agents[msg.sender])

    def _probe_reply(self, msg: Message, t3: float) -> None:
        j = msg.sender
        if not self.obs.accepts(j) or msg.values.size != 2:
            raise DecodeError("sender", f"a clock reply from {j}, not an in-neighbour")
        t0, t1 = float(msg.values[0]), float(msg.values[1])
        t2 = msg.send_time
        rtt = (t3 - t0) - (t2 - t1)
        if not (rtt >= 0 and t3 - t0 < 10.0):
            raise DecodeError("stale", "a clock reply that fits no probe")
        offset = ((t1 - t0) + (t2 - t3)) / 2
        if j not in self.clock_offsets or rtt < self.clock_offsets[j][1]:
            self.clock_offsets[j] = (offset, rtt)

    def _probe(self, k: int) -> None:
        for j in self.obs.senders:
            probe = Message(KIND_REQUEST, self.i, j, k, time.time(), np.array([time.time()]))
            self._send(encode(probe, self.cfg.key), self.cfg.agents[j])

    def _record_recv(self, j: int, k: int, stamp: float, arrival: float, applied: int,
                     values: Array) -> None:
        assert self.record is not None
        self.record.add("recv", np.concatenate([[j, k, stamp, arrival, applied], values]))

    # -- sending ---------------------------------------------------------------------
    def _send(self, data: bytes, addr: tuple[str, int], estimate: bool = False) -> None:
        if self.sock is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:           # e.g. a full socket buffer: a lost datagram
            self.send_errors += 1
            return
        wire = UDP_IP_BYTES + len(data)
        self.bytes_sent += wire
        if estimate:
            self.estimate_bytes += wire

    def exchange(self, k: int) -> None:
        """Send the estimate of round ``k`` to every out-neighbour (with injected loss, delay)."""
        rec = self.record
        assert rec is not None
        if k * self.N + self.D > self.cfg.steps:
            return            # its jump would fall after the end of the run
        now = time.time() - self.cfg.start
        rec.add("exch", np.array([k, now]))
        if self._probes < PROBES and time.time() - self.cfg.start < (k + 1) * self.cfg.period:
            self._probes += 1
            self._probe(k)
        for r in self.obs.receivers:
            drop = bool(self.cfg.loss > 0 and self.rng.random() < self.cfg.loss)
            rec.add("sent", np.array([r, k, now, drop]))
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
                self._loop.call_later(wait, self._send, data, addr, True)
            else:
                self._send(data, addr, True)

    def _jump(self, k: int, m: int) -> None:
        rows = self.take_round(k)
        self.record_jump(k, m, rows, self.obs.jump(self.xhat, self.values_of(rows)))

    def take_round(self, k: int) -> dict[int, tuple[float, float, Array]]:
        """The round-``k`` estimates that arrived (sender -> (send time, arrival, values))."""
        return self.pending.pop(k, {})

    @staticmethod
    def values_of(rows: dict[int, tuple[float, float, Array]]) -> dict[int, Array]:
        """``{sender: xhat_j}`` of the rows of :meth:`take_round`."""
        return {j: v for j, (_, _, v) in rows.items()}

    def record_jump(self, k: int, m: int, rows: dict[int, tuple[float, float, Array]],
                    xhat: Array) -> None:
        """Record the jump of round ``k`` at step ``m`` with ``rows``; ``xhat`` after it."""
        rec = self.record
        assert rec is not None
        for j, (stamp, arrival, v) in rows.items():
            self._record_recv(j, k, stamp, arrival, m, v)
        self.xhat = xhat
        rec.final_xhat = xhat
        rec.counts["applied"] += len(rows)
        rec.counts["expected"] += len(self.obs.senders)
        rec.counts["jumps"] += 1
        rec.add("jumps", np.concatenate([[m, k], self.xhat]))
        for old in [r for r in self.pending if r < k]:
            self._forget(old)

    def _forget(self, k: int) -> None:
        for j, (stamp, arrival, v) in self.pending.pop(k, {}).items():
            self._record_recv(j, k, stamp, arrival, -1, v)

    # -- the steps -------------------------------------------------------------------
    def _advance_to(self, due: int) -> None:
        """Process the steps ``self.step + 1 .. due`` in order (flows, exchanges, jumps)."""
        N, D = self.N, self.D
        while self.step < due:
            e = min(next_event(self.step + 1, N, D), due)
            self.flow_to(e)
            if e % N == 0:
                self.exchange(e // N)
            elif e % N == D:
                self._jump((e - D) // N, e)
        if self.reads_after_the_fact and self.step < self.cfg.steps:
            # nothing but a jump changes xhat, and the samples are known: flow to the next
            # event now, off the critical path of the exchange or jump there; after the
            # other agents of this process woken at this instant (call_soon)
            if self._loop is not None:
                self._loop.call_soon(self._precompute, self.step)
            else:
                self._precompute(self.step)

    def flow_to(self, e: int) -> None:
        """Flow through the steps ``self.step + 1 .. e`` (no event before ``e``); record them."""
        rec = self.record
        assert rec is not None
        block = self._segment(self.step + 1, e)
        self.xhat = block[-1, 2:2 + self.obs.n].copy()
        rec.add("steps", block)
        self.step = e
        rec.final_step, rec.final_xhat = e, self.xhat

    def _precompute(self, at: int) -> None:
        if self.step != at or self.record is None or self._ahead is not None:
            return                            # it moved on meanwhile
        s = at + 1
        self._ahead = self._compute(s, min(next_event(s, self.N, self.D), self.cfg.steps))

    @property
    def reads_after_the_fact(self) -> bool:
        """The samples and inputs of future steps are known now (a relay, a model, a file)."""
        return (self.sensor is None or not self.sensor.live) and \
            (self.inputs is None or not self.inputs.live)

    @property
    def _wakes_every_step(self) -> bool:
        """A device to read at the time: a live sensor or a live input source."""
        return (self.sensor is not None and self.sensor.live and self.obs.m > 0) or \
            (self.inputs is not None and self.inputs.live)

    def held_inputs(self, s: int, e: int) -> Array | None:
        """The input vector (q,) held on each of the steps ``s..e`` (unknown entries 0)."""
        q, count = self.obs.q, e - s + 1
        if not q:
            return None
        U = np.zeros((count, q))
        src = self.inputs
        if src is None or not self.known:
            return U
        if src.live:
            U[:] = self.u
        elif isinstance(src, ScenarioSource):          # the scenario's table: one block
            U[:, self.known] = src.read_steps(s - 1, e)
        else:
            U[:, self.known] = np.array([src.read(float(t)) for t in np.arange(s - 1, e)
                                         * self.h], dtype=float).reshape(count, len(self.known))
        return U

    def _segment(self, s: int, e: int) -> Array:
        """Rows ``m, y_time, xhat, y, u`` of the steps ``s..e`` (no event inside).

        With samples known ahead the whole flow from ``s`` to the next event
        is computed at once (the rest kept for later), whatever ``e`` is: the
        replay computes it the same way.
        """
        ahead = self._ahead
        if ahead is not None and int(ahead[0, 0]) == s and int(ahead[-1, 0]) >= e:
            k = e - s + 1
            self._ahead = ahead[k:] if ahead.shape[0] > k else None
            return ahead[:k]
        self._ahead = None
        if self.reads_after_the_fact:
            full = self._compute(s, max(e, min(next_event(s, self.N, self.D), self.cfg.steps)))
            k = e - s + 1
            self._ahead = full[k:] if full.shape[0] > k else None
            return full[:k]
        return self._compute(s, e)

    def _compute(self, s: int, e: int) -> Array:
        Y, yt = self.samples(s, e)
        U = self.held_inputs(s, e)
        X = self.obs.flow_steps(self.xhat, Y, self.h, U)
        return self._rows(s, e, yt, X, Y, U)

    def samples(self, s: int, e: int) -> tuple[Array, Array]:
        """The samples held on the steps ``s..e`` (shape (e - s + 1, m_i)) and their times."""
        h, mi, count = self.h, self.obs.m, e - s + 1
        if self.sensor is None or mi == 0:
            return np.zeros((count, mi)), np.full(count, math.nan)
        if self.sensor.live:
            return np.broadcast_to(self.y, (count, mi)), np.full(count, self.y_time)
        yt: Array = np.arange(s - 1, e, dtype=np.float64) * h
        if isinstance(self.sensor, ModelSensor):       # the plant model: one block
            return self.sensor.read_steps(s - 1, e), yt
        Y: Array = np.array([self.sensor.read(float(t)) for t in yt], dtype=np.float64
                            ).reshape(count, mi)
        return Y, yt

    def _rows(self, s: int, e: int, yt: Array, X: Array, Y: Array, U: Array | None
              ) -> Array:
        """Rows ``m, y_time, xhat, y, u`` of the ``steps`` table for the steps ``s..e``."""
        n, mi, q = self.obs.n, self.obs.m, self.obs.q
        out = np.empty((e - s + 1, 2 + n + mi + q))
        out[:, 0] = np.arange(s, e + 1)
        out[:, 1] = yt
        out[:, 2:2 + n] = X
        out[:, 2 + n:2 + n + mi] = Y
        if U is not None:
            out[:, 2 + n + mi:] = U
        return out

    def _read_live(self) -> None:
        if self.sensor is not None and self.sensor.live and self.obs.m:
            t = time.time() - self.cfg.start
            self.y = np.asarray(self.sensor.read(t), dtype=float).reshape(self.obs.m)
            self.y_time = t
        if self.inputs is not None and self.inputs.live and self.known:
            t = time.time() - self.cfg.start
            self.u = np.zeros(self.obs.q)
            self.u[self.known] = np.asarray(self.inputs.read(t), dtype=float
                                            ).reshape(len(self.known))

    def flush(self) -> None:
        """Append the record's new rows (and the head's fields when the head is rewritten)."""
        rec = self.record
        if rec is not None:
            if rec.head_due:
                self._sync_head()
            rec.flush()

    def _sync_head(self) -> None:
        rec = self.record
        assert rec is not None
        rec.rejections = self.rejections.as_dict()
        rec.counts["send_errors"] = self.send_errors
        rec.counts["bytes_sent"] = self.bytes_sent
        rec.counts["estimate_bytes"] = self.estimate_bytes
        rec.clock = {str(j): list(v) for j, v in self.clock_offsets.items()}

    def stop(self) -> None:
        """Finish after the current step (SIGTERM, SIGINT)."""
        self._stop = True

    @property
    def stopping(self) -> bool:
        """True once :meth:`stop` was called."""
        return self._stop

    @property
    def mono0(self) -> float | None:
        """``t_0`` on the monotonic clock (None before :meth:`begin`)."""
        return self._mono0

    def set_flow_ahead(self, rows: Array) -> None:
        """Take ``rows`` (of the ``steps`` table) as the flow from this step to the next event.

        A scheduler that computed the flow of several agents at once
        (:class:`.group.AgentGroup`) hands each its part; :meth:`flow_to` then
        takes its steps from it.
        """
        self._ahead = rows

    def open_socket(self, bind: tuple[str, int]) -> socket.socket:
        """Bind this agent's UDP socket (non-blocking, with receive time stamps)."""
        fam = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        sock = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamps = True
            except OSError:
                self._stamps = False
            sock.bind(bind)
        except OSError:
            sock.close()
            raise
        self.sock = sock
        return sock

    def begin(self, bind: tuple[str, int], first_step: int | None, readers: bool = True
              ) -> int:
        """Open the socket (and its reader), anchor the clock, open the record; the first step.

        ``first_step``: default the next grid step after now (a restart).
        """
        loop = asyncio.get_running_loop()
        self._loop = loop
        sock = self.sock if self.sock is not None else self.open_socket(bind)
        if readers:
            loop.add_reader(sock.fileno(), self.drain)
        self._reader = readers
        h, M = self.h, self.cfg.steps
        mono0 = time.monotonic() + (self.cfg.start - time.time())
        self._mono0 = mono0
        if first_step is None:
            first_step = max(0, math.ceil((time.monotonic() - mono0) / h))
        m = self.step = min(first_step, M)
        self.record = AgentRecord(self.head, self.i, self.segment, self.obs.n, self.obs.m, m,
                                  self.xhat, q=self.obs.q)
        return m

    def end(self) -> None:
        """Read the last datagrams, record what is pending, close the record and socket."""
        rec, sock = self.record, self.sock
        assert rec is not None
        if sock is not None and self._loop is not None and self._reader:
            self._loop.remove_reader(sock.fileno())
        self.drain()
        for k in sorted(self.pending):
            self._forget(k)
        rec.status = "stopped" if self.step < self.cfg.steps else "finished"
        self._sync_head()
        rec.close()
        if sock is not None:
            sock.close()
        self.sock = None

    async def run(self, bind: tuple[str, int], first_step: int | None = None,
                  on_step: Callable[[int], None] | None = None) -> int:
        """Run until the last step or :meth:`stop`; returns 0.

        ``first_step``: default the next grid step after now (a restart).
        ``on_step``: called after each wake-up with the step reached (tests).
        """
        m = self.begin(bind, first_step)
        assert self._mono0 is not None
        mono0, h, M = self._mono0, self.h, self.cfg.steps
        live = self._wakes_every_step
        try:
            wait0 = mono0 + m * h - time.monotonic()
            if wait0 > 0:
                await asyncio.sleep(wait0)
            if m % self.N == 0:
                self.exchange(m // self.N)
            self._read_live()
            next_flush = time.monotonic() + FLUSH_INTERVAL
            while m < M and not self._stop:
                target = m + 1 if live else min(M, next_event(m + 1, self.N, self.D))
                now = time.monotonic()
                delay = min(mono0 + target * h, next_flush) - now
                if delay > 0:
                    await asyncio.sleep(delay)
                due = min(M, self.clock_step())
                if due > m:
                    self.drain()          # what arrived while we slept or were held up
                    self._advance_to(due)
                    m = due
                    self._read_live()
                    if on_step is not None:
                        on_step(m)
                now = time.monotonic()
                if now >= next_flush:
                    self.flush()
                    next_flush = max(next_flush + FLUSH_INTERVAL, now)
        finally:
            self.end()
        return 0
