"""Where an agent's known inputs ``u`` come from: the :class:`Source` protocol.

A plant ``dx/dt = A x + B u + d_0`` with known inputs (``[plant] B``) runs
live as it is simulated: the plant model (:mod:`.plant`) adds ``B u`` to its
held input, and each agent's observer copies ``B_i^u u`` in its flow
(:mod:`.observer`, the engine's maps), with ``B_i^u = B diag(known_i)`` the
columns of the inputs agent ``i`` knows (``[[agents]] inputs = [...]``;
default all). The inputs it does not know enter its error as a disturbance,
as in the simulator (:mod:`multihop.unknown_inputs` certifies their gain).

An agent asks its source for the inputs **it knows**, ``read(t) -> u_i``
(shape ``(q_i,)``, in the order of the input indices), at the grid times
``t_m = m h`` and holds the answer on the step ``t_m -> t_{m+1}``, exactly
as it holds its sensor's sample (:mod:`.sensors`). Like a sensor, a source
has a ``live`` attribute: ``False`` when ``read(t)`` may be called after
the fact (a table, a file), ``True`` for a device read at the time.

Two sources ship:

* :class:`ScenarioSource`: the scenario's ``[simulation.inputs]`` table
  sampled as the simulator samples it: the value at the start ``g H`` of
  each hold step (``H`` = ``simulation.hold_step``, a multiple ``r h`` of
  the sample period; step ``m`` uses ``g = m // r``), so the live run sees
  the simulator's ``u`` bit for bit. The default of ``multihop run``.
* :class:`FileSource`: recorded inputs ``(t, u)`` of an ``.npz``, the last
  row at or before ``t`` (zero-order hold); ``multihop agent --inputs``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..model import InputSignal, Scenario

__all__ = ["FileSource", "ScenarioSource", "Source", "held_at", "hold_ratio", "known_inputs",
           "load_table", "scenario_source"]

Array = NDArray[np.float64]


class Source(Protocol):
    """A source of known inputs: ``read(t) -> u_i`` (shape ``(q_i,)``), ``t`` seconds since ``t_0``.

    ``u_i`` holds the inputs the agent knows (:func:`known_inputs`), in the
    order of their indices (columns of ``plant.B``).

    Attributes
    ----------
    live : bool
        True: read at the time (a device); False: any ``t`` may be read later.
    """

    live: bool

    def read(self, t: float) -> Array:
        """The known inputs at ``t`` (held until the next read)."""
        ...  # pragma: no cover - a protocol


def known_inputs(scenario: Scenario, index: int) -> tuple[int, ...]:
    """The indices of the plant's inputs agent ``index`` knows (all by default).

    Examples
    --------
    >>> from multihop.io.scenario import example_scenario
    >>> known_inputs(example_scenario("robots"), 0)
    (0, 1)
    >>> known_inputs(example_scenario("paper"), 0)
    ()
    """
    q = scenario.plant.ninputs
    return tuple(int(k) for k in np.flatnonzero(scenario.agents[index].knows(q)))


def hold_ratio(hold_step: float, step: float, what: str) -> int:
    """``r = hold_step / step``, an integer >= 1, or a clear error naming ``what``.

    Examples
    --------
    >>> hold_ratio(0.01, 0.005, "inputs")
    2
    """
    ratio = float(hold_step) / float(step)
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise InvalidInputError.at_field(
            f"= {hold_step:g} is not a multiple of the sample"
            f" period {step:g}: with {what} the runtime holds them on the simulator's"
            " steps; set runtime.sample_period to hold_step / k", "simulation.hold_step")
    return round(ratio)


class ScenarioSource:
    """The inputs agent ``index`` knows, of a table ``signal``, on the simulator's hold grid.

    Parameters
    ----------
    signal : InputSignal or None
        ``[simulation.inputs]`` (None: ``u = 0``, as in the simulator).
    known : sequence of int
        The input indices the agent knows (:func:`known_inputs`).
    step : float
        The sample period ``h`` of the run.
    hold_step : float
        ``simulation.hold_step``: a multiple of ``step``.

    Examples
    --------
    >>> from multihop.model import InputSignal
    >>> src = ScenarioSource(InputSignal([0.0, 0.1], [[1.0, 5.0], [2.0, 6.0]]), (1,),
    ...                      0.01, 0.02)
    >>> src.read(0.0).tolist(), src.read(0.1).tolist()
    ([5.0], [6.0])
    >>> src.read_steps(8, 12).tolist()            # the hold steps g = 4, 4, 5, 5
    [[5.0], [5.0], [6.0], [6.0]]
    """

    live = False

    def __init__(self, signal: InputSignal | None, known: tuple[int, ...] | list[int],
                 step: float, hold_step: float) -> None:
        self.signal, self.known = signal, tuple(int(k) for k in known)
        self.h, self.H = float(step), float(hold_step)
        self.r = hold_ratio(self.H, self.h, "inputs")

    def values(self, g0: int, g1: int) -> Array:
        """The whole input vector ``u`` (q,) at the hold steps ``g0 <= g < g1``.

        The simulator's samples (:func:`multihop.simulate`): ``u(g H)``, a
        table break within ``1e-9 H`` of a hold start counting as at it.
        """
        sig = self.signal
        if sig is None:
            return np.zeros((max(0, g1 - g0), 0))
        nudge = 1e-9 * self.H if sig.interpolation == "previous" else 0.0
        times = np.arange(g0, g1) * self.H + nudge
        return np.asarray(sig.at(times), dtype=float).reshape(times.size, sig.width)

    def read_steps(self, m0: int, m1: int) -> Array:
        """``u_i`` held on the grid steps ``m0 <= m < m1``, shape (m1 - m0, q_i)."""
        count = max(0, m1 - m0)
        if self.signal is None or not self.known or count == 0:
            return np.zeros((count, len(self.known)))
        g = np.arange(m0, m1) // self.r
        U = self.values(int(g[0]), int(g[-1]) + 1)
        return np.ascontiguousarray(U[g - g[0]][:, list(self.known)])

    def read(self, t: float) -> Array:
        """``u_i`` held at ``t`` (the grid step at or before ``t``)."""
        m = max(0, math.floor(t / self.h + 1e-9))
        return self.read_steps(m, m + 1)[0]


def scenario_source(scenario: Scenario, index: int, step: float) -> ScenarioSource | None:
    """The :class:`ScenarioSource` of agent ``index`` (None for a plant without ``B``).

    ``[simulation.inputs]`` on ``simulation.hold_step`` (``u = 0`` without the
    table; the hold step is ``step`` without a ``[simulation]`` table).

    Examples
    --------
    >>> from multihop.io.scenario import example_scenario
    >>> src = scenario_source(example_scenario("robots"), 1, 0.001)
    >>> src.known, src.r, src.read(2.5).tolist()
    ((0, 1), 1, [0.0, 0.0])
    """
    if not scenario.plant.ninputs:
        return None
    spec = scenario.simulation
    if spec is None:
        return ScenarioSource(None, known_inputs(scenario, index), step, step)
    hold = spec.resolved(period=scenario.network.period, n=scenario.n,
                         names=scenario.names).hold_step
    return ScenarioSource(spec.inputs, known_inputs(scenario, index), step,
                          float(hold) if hold is not None else step)


def load_table(path: str | Path, columns: int, *, what: str, key: str, width: str,
               note: str = "") -> tuple[Array, Array]:
    """Arrays ``t`` (S,) and ``key`` (S, columns) of an ``.npz`` recorded table, checked.

    ``what`` names the table (and the field) in the messages, ``width`` its
    column count (``m_i``), ``note`` says what a column is. Shared by
    :class:`FileSource` and :class:`multihop.runtime.sensors.FileSensor`.

    Raises
    ------
    InvalidInputError
        The file is unreadable or its arrays do not fit.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            t, v = np.asarray(z["t"], dtype=float), np.asarray(z[key], dtype=float)
    except (OSError, ValueError, KeyError) as err:
        raise InvalidInputError(f"{what} {str(path)!r}: need an .npz with arrays t (S,)"
                                f" and {key} (S, {width}) ({err})", what) from err
    v = v.reshape(t.size, -1) if t.size else v.reshape(0, columns)
    if v.shape[1] != columns or t.size == 0 or np.any(np.diff(t) < 0) \
            or not np.all(np.isfinite(v)):
        raise InvalidInputError(f"{what} {str(path)!r}: {key} must be ({t.size}, {columns})"
                                f" finite values{note} with t non-decreasing", what)
    return t, v


def held_at(t: Array, values: Array, at: float) -> Array:
    """The row of ``values`` held at time ``at`` (zero-order hold on the times ``t``)."""
    return values[max(0, int(np.searchsorted(t, at, side="right")) - 1)]


class FileSource:
    """Recorded inputs: ``u[k]`` for the last ``t[k] <= t`` (the first before ``t[0]``).

    Parameters
    ----------
    t : ndarray, shape (S,)
        Non-decreasing times (seconds since the start).
    u : ndarray, shape (S, q_i)
        The inputs the agent knows, in the order of their indices.

    Examples
    --------
    >>> s = FileSource(np.array([0.0, 1.0]), np.array([[1.0], [2.0]]))
    >>> s.read(0.5).tolist(), s.read(1.0).tolist()
    ([1.0], [2.0])
    """

    live = False

    def __init__(self, t: Array, u: Array) -> None:
        self.t, self.u = np.asarray(t, dtype=float), np.asarray(u, dtype=float)

    @classmethod
    def load(cls, path: str | Path, q: int) -> FileSource:
        """From an ``.npz`` with arrays ``t`` (S,) and ``u`` (S, q_i).

        Raises
        ------
        InvalidInputError
            The file is unreadable or its arrays do not fit.
        """
        t, u = load_table(path, q, what="inputs", key="u", width="q_i",
                          note=" (one column per input this agent knows)")
        return cls(t, u)

    def read(self, t: float) -> Array:
        """The inputs held at ``t``."""
        return held_at(self.t, self.u, t)
