"""The user's simulation specification: horizon, initial conditions, disturbances, timing.

Part of the data model (:mod:`multihop.model` re-exports every name): frozen
dataclasses validated once, in ``__post_init__``. Bounds that depend on the
scenario (the period, ``n``, the agent names) are checked by
:meth:`SimulationSpec.resolved`. The spec is kept as the user gave it
(``None`` stays ``None``); each run resolves it against the scenario it runs
(:func:`multihop.simulation.settings.resolve_settings`), so that a scenario
whose period is changed gets the new default hold step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from ._validation import as_matrix, as_positive, as_vector
from .exceptions import InvalidInputError

__all__ = ["DISTURBANCE_KINDS", "INTERPOLATIONS", "DisturbanceSpec", "Dropout", "InputSignal",
           "SimulationSpec", "TimingSpec"]

DISTURBANCE_KINDS = ("ball", "box", "gaussian")

#: how a table of inputs is read between its rows
INTERPOLATIONS = ("previous", "linear")


@dataclass(frozen=True, eq=False)
class InputSignal:
    """A known input ``u(t)`` given as a table: piecewise constant or piecewise linear.

    Parameters
    ----------
    t : array_like, shape (K,)
        Increasing times (seconds), ``t[0] >= 0``.
    u : array_like, shape (K, q)
        The input at those times, one column per input (column ``k`` of
        ``plant.B``). A single input may be given as a flat list.
    interpolation : {"previous", "linear"}
        ``"previous"``: ``u(t) = u[k]`` on ``[t[k], t[k+1])`` (a step table);
        ``"linear"``: linear between rows. Before ``t[0]`` and after the last
        row the first and last rows hold.

    Notes
    -----
    The simulator holds ``u`` on each hold step ``[g h, (g + 1) h)`` at its
    value at ``g h`` (zero-order hold) and integrates ``B u`` exactly there
    (:mod:`multihop.simulation.engine`). A ``"previous"`` table whose times
    are multiples of the hold step is therefore simulated exactly (a time
    within ``1e-9 h`` of a hold-step start counts as at it); a
    ``"linear"`` table is sampled, with an error of order ``h |du/dt|``.

    Examples
    --------
    >>> sig = InputSignal([0.0, 1.0], [[0.0], [2.0]], "linear")
    >>> sig.at(0.25).tolist(), sig.width
    ([0.5], 1)
    >>> InputSignal([0.0, 1.0], [1.0, -1.0]).at([0.5, 1.0, 7.0]).ravel().tolist()
    [1.0, -1.0, -1.0]
    """

    t: NDArray[np.float64]
    u: NDArray[np.float64]
    interpolation: str = "previous"

    def __post_init__(self) -> None:
        t = as_vector(self.t, "simulation.inputs.t")
        u = np.asarray(self.u, dtype=float)
        if u.ndim == 1:
            u = u.reshape(-1, 1)
        u = as_matrix(u, "simulation.inputs.u")
        if t.size == 0:
            raise InvalidInputError.at_field("is empty; give at least one time",
                                    "simulation.inputs.t")
        if u.shape[0] != t.size:
            raise InvalidInputError.at_field(
                f"has {u.shape[0]} rows; expected {t.size}, one per"
                " entry of simulation.inputs.t", "simulation.inputs.u")
        if t[0] < 0 or np.any(np.diff(t) <= 0):
            raise InvalidInputError.at_field(
                "must be increasing and start at t >= 0",
                "simulation.inputs.t")
        if self.interpolation not in INTERPOLATIONS:
            raise InvalidInputError.at_field(
                f"= {self.interpolation!r} is unknown; use"
                f" one of {', '.join(map(repr, INTERPOLATIONS))}",
                "simulation.inputs.interpolation")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)

    @property
    def width(self) -> int:
        """Number of inputs ``q``."""
        return int(self.u.shape[1])

    def at(self, times: float | NDArray[np.float64] | Sequence[float]) -> NDArray[np.float64]:
        """``u`` at ``times``: shape ``(q,)`` for a scalar, else ``(len(times), q)``."""
        tt = np.asarray(times, dtype=float)
        flat = np.atleast_1d(tt)
        if self.interpolation == "linear":
            out = np.stack([np.interp(flat, self.t, self.u[:, k]) for k in range(self.width)],
                           axis=-1) if self.width else np.zeros((flat.size, 0))
        else:
            idx = np.clip(np.searchsorted(self.t, flat, side="right") - 1, 0, self.t.size - 1)
            out = self.u[idx]
        return out[0] if tt.ndim == 0 else out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, InputSignal):
            return NotImplemented
        return (np.array_equal(self.t, other.t) and np.array_equal(self.u, other.u)
                and self.interpolation == other.interpolation)

    __hash__ = None  # type: ignore[assignment]  # holds arrays


@dataclass(frozen=True)
class DisturbanceSpec:
    """Bounds on ``sup_t |.|`` of the disturbances, and how they are drawn.

    Parameters
    ----------
    process : float
        Bound on the process disturbance ``d_0`` (>= 0).
    measurement : float
        Bound on each measurement noise ``d_i`` (>= 0).
    communication : float
        Bound on each communication disturbance ``w_ij`` (>= 0).
    kind : {"ball", "box", "gaussian"}
        Distribution of the random selections within the bounds.
    """

    process: float = 0.0
    measurement: float = 0.0
    communication: float = 0.0
    kind: str = "ball"

    def __post_init__(self) -> None:
        for name in ("process", "measurement", "communication"):
            value = as_positive(getattr(self, name), f"simulation.disturbances.{name}",
                                allow_zero=True)
            object.__setattr__(self, name, value)
        if self.kind not in DISTURBANCE_KINDS:
            raise InvalidInputError.at_field(
                f"= {self.kind!r} is unknown; use one of"
                f" {', '.join(repr(k) for k in DISTURBANCE_KINDS)}",
                "simulation.disturbances.kind",
            )


@dataclass(frozen=True)
class TimingSpec:
    """Non-ideal communication: timer jitter, delay and packet loss.

    Parameters
    ----------
    jitter : float
        Half-width ``epsilon_tau`` of the window ``[T - eps, T + eps]`` in which
        each agent's timer fires; ``0 <= jitter < period / 2``.
    delay : float
        Fixed transmission delay in seconds; ``0 <= delay < period``.
    loss : float
        Probability that a message is lost; ``0 <= loss < 1``.
    """

    jitter: float = 0.0
    delay: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        for name in ("jitter", "delay", "loss"):
            value = as_positive(getattr(self, name), f"simulation.timing.{name}", allow_zero=True)
            object.__setattr__(self, name, value)
        if self.loss >= 1:
            raise InvalidInputError.at_field(
                f"= {self.loss} must lie in [0, 1) (a probability;"
                " 1 would mean no message ever arrives)",
                "simulation.timing.loss",
            )

    def check(self, period: float) -> None:
        """Check the bounds that depend on the exchange period ``T``."""
        if self.jitter >= period / 2:
            raise InvalidInputError.at_field(
                f"= {self.jitter} must be < period/2 ="
                f" {period / 2:g} so that consecutive exchanges cannot overlap",
                "simulation.timing.jitter",
            )
        if self.delay >= period:
            raise InvalidInputError.at_field(
                f"= {self.delay} must be < period = {period:g}"
                " (a message must arrive before the next one is sent)",
                "simulation.timing.delay",
            )


@dataclass(frozen=True)
class Dropout:
    """Agent ``agent`` sends nothing over the time interval ``[start, stop)``.

    Parameters
    ----------
    agent : str
        Name of the silent agent.
    start, stop : float
        The interval in seconds, ``0 <= start < stop``.
    """

    agent: str
    start: float
    stop: float

    def __post_init__(self) -> None:
        if not isinstance(self.agent, str) or not self.agent:
            raise InvalidInputError.at_field(
                f"must be an agent name; got {self.agent!r}",
                "simulation.dropout.agent",
            )
        start = as_positive(self.start, "simulation.dropout.start", allow_zero=True)
        stop = as_positive(self.stop, "simulation.dropout.stop", allow_zero=True)
        if stop <= start:
            raise InvalidInputError.at_field(
                f"= {stop} must be > start = {start}",
                "simulation.dropout.stop",
            )
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", stop)


@dataclass(frozen=True, eq=False)
class SimulationSpec:
    """What to simulate: horizon, initial conditions, disturbances, timing.

    Parameters
    ----------
    duration : float
        Simulated time in seconds (> 0).
    x0 : array_like, shape (n,)
        Initial plant state.
    xhat0 : array_like, shape (p, n), optional
        Initial estimates, one row per agent; ``None`` means zeros (filled in
        at run time by :meth:`resolved`).
    hold_step : float, optional
        Zero-order-hold step ``h`` of the disturbances; ``period / h`` must be
        an integer. ``None`` means ``period / 100`` of the period run (filled in at run
        time by :meth:`resolved`).
    seed : int
        Seed of :func:`numpy.random.default_rng` (>= 0).
    timer0 : float
        Initial timer value in ``[0, period)``.
    disturbances : DisturbanceSpec
        Bounds and kinds of ``d_0``, ``d_i`` and ``w_ij``.
    timing : TimingSpec
        Timer jitter, transmission delay and message loss.
    dropout : sequence of Dropout
        Agents that send nothing over given intervals.
    inputs : InputSignal, optional
        The known input ``u(t)`` (``q`` = the plant's inputs); ``None``: zero.

    Examples
    --------
    >>> spec = SimulationSpec(10.0, [1.0, 0.0]).resolved(period=0.1, n=2, names=("a", "b"))
    >>> spec.hold_step, spec.xhat0.shape
    (0.001, (2, 2))
    """

    duration: float
    x0: NDArray[np.float64]
    xhat0: NDArray[np.float64] | None = None
    hold_step: float | None = None
    seed: int = 0
    timer0: float = 0.0
    disturbances: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    dropout: tuple[Dropout, ...] = ()
    inputs: InputSignal | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "duration", as_positive(self.duration, "simulation.duration"))
        set_(self, "x0", as_vector(self.x0, "simulation.x0"))
        if self.xhat0 is not None:
            set_(self, "xhat0", as_matrix(self.xhat0, "simulation.xhat0"))
        if self.hold_step is not None:
            set_(self, "hold_step", as_positive(self.hold_step, "simulation.hold_step"))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) \
                or self.seed < 0:
            raise InvalidInputError.at_field(
                f"must be an integer >= 0; got {self.seed!r}", "simulation.seed"
            )
        set_(self, "seed", int(self.seed))
        set_(self, "timer0", as_positive(self.timer0, "simulation.timer0", allow_zero=True))
        for name, cls in (("disturbances", DisturbanceSpec), ("timing", TimingSpec)):
            if not isinstance(getattr(self, name), cls):
                raise InvalidInputError.at_field(f"must be a {cls.__name__}",
                                        f"simulation.{name}")
        dropout = tuple(self.dropout)
        for k, d in enumerate(dropout):
            if not isinstance(d, Dropout):
                raise InvalidInputError.at_field("must be a Dropout",
                                        f"simulation.dropout[{k}]")
        set_(self, "dropout", dropout)
        if self.inputs is not None and not isinstance(self.inputs, InputSignal):
            raise InvalidInputError.at_field("must be an InputSignal",
                                    "simulation.inputs")

    def resolved(self, *, period: float, n: int, names: Sequence[str],
                 ninputs: int | None = None) -> SimulationSpec:
        """Return a copy with defaults filled in and checked against the scenario.

        Parameters
        ----------
        period : float
            Exchange period ``T`` of the network.
        n : int
            Number of plant states.
        names : sequence of str
            Agent names, in order (``p = len(names)``).
        ninputs : int, optional
            Number of known inputs of the plant; checked against ``inputs``.

        Raises
        ------
        InvalidInputError
            ``x0`` or ``xhat0`` of the wrong shape, ``hold_step`` not dividing
            the period, ``timer0``, jitter or delay too large for the period
            (also ``timer0 + jitter >= period``: a timer could fire at ``t = 0``),
            a dropout naming an unknown agent.
        """
        p = len(names)
        if self.x0.shape != (n,):
            raise InvalidInputError.at_field(
                f"has length {self.x0.size}; expected n = {n}"
                " (one entry per plant state)",
                "simulation.x0",
            )
        xhat0 = np.zeros((p, n)) if self.xhat0 is None else self.xhat0
        if xhat0.shape != (p, n):
            raise InvalidInputError.at_field(
                f"has shape {xhat0.shape[0]}x{xhat0.shape[1]}; expected"
                f" {p}x{n} (one row of n = {n} entries per agent, in the order of [[agents]])",
                "simulation.xhat0",
            )
        h = period / 100 if self.hold_step is None else self.hold_step
        steps = period / h
        if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise InvalidInputError.at_field(
                f"= {h} does not divide the period {period:g}"
                f" (period/hold_step = {steps:.6g}); choose period/N for an integer N,"
                f" e.g. {period / max(1, round(steps)):g}",
                "simulation.hold_step",
            )
        if self.timer0 >= period:
            raise InvalidInputError.at_field(
                f"= {self.timer0} must lie in [0, period) = [0, {period:g})",
                "simulation.timer0",
            )
        self.timing.check(period)
        if self.timing.jitter > 0 and self.timer0 + self.timing.jitter >= period:
            raise InvalidInputError.at_field(
                f"= {self.timer0} plus `simulation.timing.jitter` ="
                f" {self.timing.jitter} must be < period = {period:g}, so that no timer can"
                " fire at t = 0; lower timer0",
                "simulation.timer0",
            )
        for k, d in enumerate(self.dropout):
            if d.agent not in names:
                raise InvalidInputError.at_field(
                    f"= {d.agent!r} is not an agent; known"
                    f" agents: {', '.join(repr(a) for a in names)}",
                    f"simulation.dropout[{k}].agent",
                )
        if ninputs is not None and self.inputs is not None and self.inputs.width != ninputs:
            raise InvalidInputError.at_field(
                f"has {self.inputs.width} column(s); the plant has"
                f" {ninputs} input(s) (columns of plant.B): give one column per input",
                "simulation.inputs.u")
        return SimulationSpec(self.duration, self.x0, xhat0, h, self.seed, self.timer0,
                              self.disturbances, self.timing, self.dropout, self.inputs)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimulationSpec):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays
