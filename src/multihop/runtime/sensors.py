"""Where an agent's measurement ``y_i`` comes from: the :class:`Sensor` protocol.

An agent asks its sensor for ``y_i`` at the grid times ``t_m = m h``
(seconds since the run's start ``t_0``) and holds the answer on the step
``t_m -> t_{m+1}``. Three sensors ship:

* :class:`ModelSensor`: ``y_i = C_i x + d_i`` of the seeded plant
  (:class:`~multihop.runtime.plant.PlantModel`), the default of
  ``multihop run``: exactly the simulator's measurement;
* :class:`FileSensor`: recorded samples ``(t, y)``, the last one at or
  before ``t`` (zero-order hold);
* :class:`UdpSensor`: the latest sample datagram (kind 3 of :mod:`.codec`)
  a device sent to a UDP port.

Any object with a ``live`` attribute and a ``read(t)`` method is a sensor.
``live = False`` means ``read(t)`` is a function of ``t`` that may be called
after the fact (a model, a file): the agent then wakes only at its exchanges
and jumps and reads the steps in between at once. ``live = True`` (a device)
makes the agent wake at every step ``t_m`` and read then.
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .codec import KIND_REPLY, DecodeError, decode
from .inputs import held_at, load_table
from .plant import PlantModel

__all__ = ["FileSensor", "ModelSensor", "Sensor", "UdpSensor"]

Array = NDArray[np.float64]


class Sensor(Protocol):
    """A measurement source: ``read(t) -> y`` (shape ``(m_i,)``), ``t`` seconds since ``t_0``.

    Attributes
    ----------
    live : bool
        True: read at the time (a device); False: any ``t`` may be read later.
    """

    live: bool

    def read(self, t: float) -> Array:
        """The measurement at ``t`` (held until the next read)."""
        ...  # pragma: no cover - a protocol


class ModelSensor:
    """``y_i(t_m) = C_i x(t_m) + d_i`` of agent ``index`` from a :class:`PlantModel`.

    Examples
    --------
    >>> from multihop import design
    >>> from multihop.examples import oscillators
    >>> from multihop.runtime.observer import LocalObserver
    >>> from multihop.simulation.engine import ObserverMatrices
    >>> sc = oscillators()
    >>> obs = LocalObserver(ObserverMatrices.from_design(design(sc)), 0)
    >>> plant = PlantModel(sc, obs.disc.maps(0.01).plant, np.array([1.0, 0.0]), 0.01, 0)
    >>> ModelSensor(plant, 0).read(0.0).tolist()
    [1.0]
    """

    live = False

    def __init__(self, plant: PlantModel, index: int) -> None:
        self.plant, self.index = plant, index

    def read(self, t: float) -> Array:
        """``y_i`` at the grid step at or before ``t``."""
        return self.plant.measure(self.index, self.plant.time_of(t))

    def read_steps(self, m0: int, m1: int) -> Array:
        """``y_i(t_m)`` for the grid steps ``m0 <= m < m1`` at once, shape (m1 - m0, m_i)."""
        return self.plant.measure_steps(self.index, m0, m1)


class FileSensor:
    """Recorded samples: ``y[k]`` for the last ``t[k] <= t`` (the first before ``t[0]``).

    Parameters
    ----------
    t : ndarray, shape (S,)
        Non-decreasing sample times (seconds since the start).
    y : ndarray, shape (S, m_i)

    Examples
    --------
    >>> s = FileSensor(np.array([0.0, 1.0]), np.array([[1.0], [2.0]]))
    >>> s.read(0.5).tolist(), s.read(1.0).tolist()
    ([1.0], [2.0])
    """

    live = False

    def __init__(self, t: Array, y: Array) -> None:
        self.t, self.y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)

    @classmethod
    def load(cls, path: str | Path, m: int) -> FileSensor:
        """From an ``.npz`` with arrays ``t`` (S,) and ``y`` (S, m_i).

        Raises
        ------
        InvalidInputError
            The file is unreadable or its arrays do not fit.
        """
        t, y = load_table(path, m, what="samples", key="y", width="m_i")
        return cls(t, y)

    def read(self, t: float) -> Array:
        """The sample held at ``t``."""
        return held_at(self.t, self.y, t)


class UdpSensor:
    """The latest sample a device sent to ``bind`` (kind-3 datagrams of :mod:`.codec`).

    The device sends ``encode(Message(KIND_REPLY, PLANT, i, seq, time.time(), y), key)``
    with increasing ``seq``; anything else is counted in ``rejected`` and ignored.
    Until the first sample arrives ``read`` returns zeros.

    Parameters
    ----------
    bind : (host, port)
        Where to listen (a loopback or LAN address of this machine).
    m : int
        ``m_i``.
    key : bytes, optional
        The device's HMAC key.
    """

    live = True

    def __init__(self, bind: tuple[str, int], m: int, key: bytes | None = None) -> None:
        self.m, self.key = m, key
        self.sock = socket.socket(socket.AF_INET6 if ":" in bind[0] else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(bind)
        self.y = np.zeros(m)
        self.stamp = math.nan
        self.seq = -1
        self.rejected = 0

    def read(self, t: float) -> Array:
        """Drain the socket (at most 1000 datagrams) and return the newest sample."""
        for _ in range(1000):
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            try:
                msg = decode(data, self.key)
                if msg.kind != KIND_REPLY or msg.values.size != self.m or msg.seq <= self.seq:
                    raise DecodeError("kind")
            except DecodeError:
                self.rejected += 1
                continue
            self.seq, self.y, self.stamp = msg.seq, msg.values, msg.send_time
        return self.y

    def close(self) -> None:
        """Close the socket."""
        with contextlib.suppress(OSError):
            self.sock.close()

    def age(self) -> float:
        """Seconds since the newest sample was sent (inf before the first)."""
        return time.time() - self.stamp if math.isfinite(self.stamp) else math.inf
