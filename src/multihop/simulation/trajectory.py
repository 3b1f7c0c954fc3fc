"""Simulation results as hybrid arcs: :class:`Trajectory` (a batch of runs) and one run of it.

Hybrid time domain (HyEQ convention)
------------------------------------
A result is a list of records ``(t_k, j_k, x_k, xhat_k)`` with ``t`` non
decreasing. ``j`` counts the jumps so far. At a recorded jump both the value
just before and just after it are kept, at the same ``t``, with ``j``
incremented on the second. Simultaneous exchanges of several agents are one
jump (the map is applied synchronously).

Shapes
------
Every trajectory is a batch of ``R >= 1`` runs that share ``t``, ``j`` and the
jump times, and its arrays keep the leading ``runs`` axis whatever ``R`` is:
``x`` ``(R, K, n)``, ``xhat`` ``(R, K, p, n)``, ``d_sup``, ``w_sup``,
``messages_delivered`` ``(R,)``. Run ``r`` used the seed ``seed + r``;
:meth:`Trajectory.run` gives it as a :class:`TrajectoryRun` (``x`` ``(K, n)``,
``xhat`` ``(K, p, n)``, scalars), a view on the batch's arrays.

Files: :mod:`multihop.io.trajectory` (:func:`multihop.save_trajectory`,
:func:`multihop.load_trajectory`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario

__all__ = ["TRAJECTORY_FORMAT", "Trajectory", "TrajectoryRun"]

#: the ``format`` tag of trajectory files (:mod:`multihop.io.trajectory`)
TRAJECTORY_FORMAT = "multihop-trajectory-1"

Array = NDArray[np.float64]


def _ro(a: Any, dtype: Any = float) -> NDArray[Any]:
    """``a`` as a read-only array: a fresh array of the simulator is frozen in place, not copied."""
    fresh = isinstance(a, np.ndarray) and a.dtype == dtype and a.base is None \
        and a.flags.c_contiguous
    a = a if fresh else np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


class _Arc:
    """Errors and jump bookkeeping shared by a batch and one run (``...`` is the run axis)."""

    t: Array
    j: NDArray[np.int64]
    x: Array
    xhat: Array
    scenario: Scenario

    @property
    def names(self) -> tuple[str, ...]:
        """Agent names."""
        return self.scenario.names

    @property
    def error(self) -> Array:
        """``e_i = x - xhat_i``, shape ``(..., K, p, n)``."""
        return self.x[..., None, :] - self.xhat

    @property
    def error_norm(self) -> Array:
        """``|e_i|`` per agent, shape ``(..., K, p)``."""
        return np.linalg.norm(self.error, axis=-1)

    @property
    def stacked_error_norm(self) -> Array:
        """``|col_i e_i|``, the norm of the paper's ISS bound, shape ``(..., K)``."""
        return np.linalg.norm(self.error, axis=(-2, -1))

    @property
    def jump_index(self) -> NDArray[np.int64]:
        """Indices ``k`` of the records just before a recorded jump (``k + 1`` is just after)."""
        same = (self.t[1:] == self.t[:-1]) & (self.j[1:] == self.j[:-1] + 1)
        return np.flatnonzero(same)


@dataclass(frozen=True, eq=False)
class Trajectory(_Arc):
    """A simulated hybrid arc of plant and observers: a batch of ``runs >= 1`` runs.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Record times (repeated at recorded jumps).
    j : ndarray of int, shape (K,)
        Jumps so far at each record.
    x : ndarray, shape (runs, K, n)
        Plant state.
    xhat : ndarray, shape (runs, K, p, n)
        Estimates, agents in scenario order.
    jump_times : ndarray, shape (J,)
        Every jump instant in ``[0, duration]`` (recorded or not).
    scenario : Scenario
        The scenario simulated; its ``simulation`` holds the settings used
        (the keyword arguments of :func:`~multihop.simulation.simulate` included).
    design : ObserverDesign or None
    seed : int
        Seed of run 0 (run ``r`` used ``seed + r``).
    d_sup, w_sup : ndarray, shape (runs,)
        Realised ``sup_t |d(t)|`` and ``sup_k |w(k)|`` of the stacked vectors
        (default zero; one value, or a scalar, is broadcast to every run).
    messages_sent : int
        Messages sampled in ``[0, duration]`` (per run).
    messages_delivered : ndarray of int, shape (runs,)
        Messages applied in ``[0, duration]`` and neither lost nor dropped
        (broadcast like ``d_sup``).
    discretisations : int
        Distinct step lengths for which exponentials were computed.
    record : str
        What was recorded: ``"all"``, ``"samples"``, ``"jumps"`` or ``"final"``.
    notes : tuple of str
        Remarks (e.g. user-supplied disturbance signals).

    Raises
    ------
    InvalidInputError
        Arrays whose shapes do not fit together (the message gives them all).

    Examples
    --------
    >>> from multihop.examples import oscillators
    >>> from multihop.simulation import simulate
    >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
    >>> traj = simulate(sc, duration=0.2, x0=[1.0, 0.0], record="jumps")
    >>> traj.t.tolist(), traj.j.tolist()
    ([0.0, 0.1, 0.1, 0.2, 0.2], [0, 0, 1, 1, 2])
    >>> traj.runs, traj.x.shape, traj.xhat.shape, traj.error_norm.shape
    (1, (1, 5, 2), (1, 5, 2, 2), (1, 5, 2))
    >>> one = traj.run(0)                  # one run, without the run axis
    >>> one.x.shape, one.seed, traj.jump_index.tolist()
    ((5, 2), 0, [1, 3])
    """

    t: Array
    j: NDArray[np.int64]
    x: Array
    xhat: Array
    jump_times: Array
    scenario: Scenario
    design: ObserverDesign | None
    seed: int
    d_sup: Array = field(default_factory=lambda: np.zeros(1))
    w_sup: Array = field(default_factory=lambda: np.zeros(1))
    messages_sent: int = 0
    messages_delivered: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(1, dtype=np.int64))
    discretisations: int = 0
    record: str = "all"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        set_ = object.__setattr__       # normalising the fields of a new instance
        for name in ("t", "x", "xhat", "jump_times"):
            set_(self, name, _ro(getattr(self, name)))
        set_(self, "j", _ro(self.j, np.int64))
        K = self.t.shape[0]
        n, p = self.scenario.n, self.scenario.p
        R = self.x.shape[0] if self.x.ndim == 3 else 0
        if R < 1 or self.t.ndim != 1 or self.j.shape != (K,) or self.x.shape != (R, K, n) \
                or self.xhat.shape != (R, K, p, n):
            raise InvalidInputError(
                f"inconsistent trajectory shapes: t {self.t.shape}, j {self.j.shape}, x"
                f" {self.x.shape}, xhat {self.xhat.shape}; expected t (K,), j (K,), x"
                f" (runs, K, n), xhat (runs, K, p, n) with runs >= 1, n = {n}, p = {p}",
                "trajectory")
        for name, dtype in (("d_sup", float), ("w_sup", float), ("messages_delivered",
                                                                 np.int64)):
            v = np.asarray(getattr(self, name), dtype=dtype)
            if v.shape not in ((), (1,), (R,)):
                raise InvalidInputError.at_field(
                    f"has shape {v.shape}; expected ({R},) (one value per run)", name)
            set_(self, name, _ro(v if v.shape == (R,) else np.broadcast_to(v, (R,)), dtype))
        set_(self, "seed", int(self.seed))
        set_(self, "notes", tuple(self.notes))

    @property
    def runs(self) -> int:
        """Number of runs ``R`` (the leading axis of ``x``, ``xhat`` ...)."""
        return int(self.x.shape[0])

    def run(self, k: int) -> TrajectoryRun:
        """Run ``k`` (seed ``seed + k``) without the run axis: a view on this batch.

        Raises
        ------
        IndexError
            ``k`` outside ``0 .. runs - 1``.

        Examples
        --------
        >>> from multihop.examples import oscillators
        >>> from multihop.simulation import simulate
        >>> sc = oscillators()          # agent "a" sees one oscillator, "b" hears "a"
        >>> batch = simulate(sc, duration=0.2, x0=[1.0, 0.0], runs=3, seed=7, process=0.1)
        >>> r = batch.run(2)
        >>> r.seed, r.x.shape, bool(np.shares_memory(r.x, batch.x)), type(r.d_sup).__name__
        (9, (43, 2), True, 'float')
        """
        if isinstance(k, bool) or not isinstance(k, int | np.integer) \
                or not 0 <= k < self.runs:
            raise IndexError(f"run {k!r} outside 0..{self.runs - 1} (this trajectory has"
                             f" {self.runs} run(s))")
        k = int(k)
        d_sup, w_sup = np.asarray(self.d_sup), np.asarray(self.w_sup)
        return TrajectoryRun(self.t, self.j, self.x[k], self.xhat[k], self.jump_times,
                             self.scenario, self.design, self.seed + k, float(d_sup[k]),
                             float(w_sup[k]), self.messages_sent,
                             int(np.asarray(self.messages_delivered)[k]), self.discretisations,
                             self.record, self.notes)


@dataclass(frozen=True, eq=False)
class TrajectoryRun(_Arc):
    """One run of a :class:`Trajectory` (:meth:`Trajectory.run`): no run axis.

    Attributes
    ----------
    t, j, jump_times, scenario, design, messages_sent, discretisations, record, notes
        As in the batch.
    x : ndarray, shape (K, n)
    xhat : ndarray, shape (K, p, n)
    seed : int
        The seed of this run.
    d_sup, w_sup : float
    messages_delivered : int
    """

    t: Array
    j: NDArray[np.int64]
    x: Array
    xhat: Array
    jump_times: Array
    scenario: Scenario
    design: ObserverDesign | None
    seed: int
    d_sup: float
    w_sup: float
    messages_sent: int
    messages_delivered: int
    discretisations: int
    record: str
    notes: tuple[str, ...]
