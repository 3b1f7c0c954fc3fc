"""The plant process: ``dx/dt = A x`` simulated exactly in real time, sampled on request.

The plant has no state to integrate: at Unix time ``t`` it is
``x(t) = expm(A (t - t_0)) x_0``, evaluated when a request arrives (one 4x4
exponential costs about 10 microseconds). Agent ``i`` sends a sample
request (kind 2, ``seq`` its step); the plant answers with ``y_i = C_i x(t)``
(kind 3, the same ``seq``, send time = ``t``). Requests are checked like any
datagram (:mod:`.codec`); rejected ones are counted and get no answer.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..model import Scenario
from .codec import KIND_REPLY, KIND_REQUEST, PLANT, DecodeError, Message, Rejections, decode, encode
from .config import RuntimeConfig

__all__ = ["PlantServer", "plant_state"]

Array = NDArray[np.float64]
#: the plant serves this long after the last step, so late agents get their samples
GRACE = 2.0


def plant_state(A: Array, x0: Array, t: Array | float) -> Array:
    """``x(t) = expm(A t) x0`` for each ``t`` (seconds since the start), shape ``(..., n)``.

    Examples
    --------
    >>> A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    >>> np.round(plant_state(A, np.array([1.0, 0.0]), [0.0, np.pi]), 12).tolist()
    [[1.0, 0.0], [-1.0, -0.0]]
    """
    t = np.asarray(t, dtype=float)
    E = sla.expm(A[None] * t.reshape(-1, 1, 1))
    return (E @ x0).reshape(*t.shape, -1)


class PlantServer:
    """Answers sample requests of the agents of ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    x0 : ndarray, shape (n,)
    config : RuntimeConfig
    """

    def __init__(self, scenario: Scenario, x0: Array, config: RuntimeConfig) -> None:
        self.A = np.array(scenario.plant.A, dtype=float)
        self.C = [np.array(a.C, dtype=float) for a in scenario.agents]
        self.x0 = np.array(x0, dtype=float)
        self.cfg = config
        self.rejections = Rejections()
        self.served = 0
        self.transport: asyncio.DatagramTransport | None = None
        self._stop = False

    def answer(self, data: bytes, now: float) -> bytes | None:
        """The reply to one datagram received at Unix time ``now``, or None (counted)."""
        try:
            msg = decode(data, self.cfg.key)
            if msg.kind != KIND_REQUEST:
                raise DecodeError("kind", "the plant only answers sample requests")
            if msg.receiver != PLANT:
                raise DecodeError("receiver", f"for {msg.receiver}")
            if not 0 <= msg.sender < len(self.C):
                raise DecodeError("sender", f"no agent {msg.sender}")
            if msg.values.size:
                raise DecodeError("dimension", "a request carries no values")
        except DecodeError as err:
            self.rejections.add(err)
            return None
        x = sla.expm(self.A * (now - self.cfg.start)) @ self.x0   # 2-D: 8x faster than a stack
        y = self.C[msg.sender] @ x
        self.served += 1
        return encode(Message(KIND_REPLY, PLANT, msg.sender, msg.seq, now, y), self.cfg.key)

    def stop(self) -> None:
        """Stop serving."""
        self._stop = True

    async def serve(self) -> dict[str, Any]:
        """Serve until ``start + duration + GRACE``; returns counts (served, rejected)."""
        loop = asyncio.get_running_loop()
        server = self

        class _Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                reply = server.answer(data, time.time())
                if reply is not None and server.transport is not None:
                    server.transport.sendto(reply, addr)

            def error_received(self, exc: Exception) -> None:
                pass

        transport, _ = await loop.create_datagram_endpoint(_Proto, local_addr=self.cfg.plant)
        self.transport = transport  # type: ignore[assignment]
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
                loop.add_signal_handler(sig, self.stop)
        end = self.cfg.start + self.cfg.duration + GRACE
        try:
            while not self._stop and time.time() < end:
                await asyncio.sleep(min(0.05, max(0.0, end - time.time())))
        finally:
            transport.close()
        return {"served": self.served, "rejected": self.rejections.as_dict()}
