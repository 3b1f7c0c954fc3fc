"""The plant of the data model: ``dx/dt = A x + B u + d_0``, its known inputs and state names.

Part of :mod:`multihop.model` (which re-exports :class:`Plant`): a frozen
dataclass validated once, in ``__post_init__``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validation import as_matrix
from .exceptions import InvalidInputError

__all__ = ["Plant", "arrays_equal"]


def arrays_equal(a: object, b: object) -> bool:
    """Field-wise equality for frozen dataclasses holding numpy arrays."""
    if type(a) is not type(b):
        return NotImplemented  # type: ignore[return-value]
    for f in a.__dataclass_fields__.values():  # type: ignore[attr-defined]
        if not f.compare:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)
                    and x.shape == y.shape and np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True


@dataclass(frozen=True, eq=False)
class Plant:
    """Linear plant ``dx/dt = A x + B u + d0`` with known inputs ``u`` (none by default).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, q), optional
        Input matrix of the known inputs ``u`` (``q`` inputs); ``None``: no input.
    states : sequence of str, optional
        One name per state (labels of tables, figures and files); default
        ``x1 .. xn``.
    units : sequence of str, optional
        One unit per state (``""`` for none); default no units.

    Examples
    --------
    >>> Plant([[0, 1], [-1, 0]]).n
    2
    >>> pl = Plant([[0, 1], [0, 0]], B=[[0], [1]], states=["p", "v"], units=["m", "m/s"])
    >>> pl.ninputs, pl.labels
    (1, ('p [m]', 'v [m/s]'))
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64] | None = None
    states: tuple[str, ...] | None = None
    units: tuple[str, ...] | None = None

    __eq__ = arrays_equal
    __hash__ = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "plant.A", square=True)
        if A.shape[0] == 0:
            raise InvalidInputError.at_field("is empty; the plant needs at least one state",
                                    "plant.A")
        object.__setattr__(self, "A", A)
        n = A.shape[0]
        B = np.zeros((n, 0)) if self.B is None else np.asarray(self.B, dtype=float)
        if B.ndim == 1 and B.size == n:
            B = B.reshape(n, 1)
        if B.size == 0:
            B = np.zeros((n, 0))
        B = as_matrix(B, "plant.B")
        if B.shape[0] != n:
            raise InvalidInputError.at_field(
                f"has {B.shape[0]} rows; expected n = {n} (one row per plant state,"
                " one column per input)", "plant.B")
        object.__setattr__(self, "B", B)
        for name in ("states", "units"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise InvalidInputError.at_field(f"must be a list of strings; got"
                                        f" {value!r}", f"plant.{name}")
            if len(value) != n:
                raise InvalidInputError.at_field(
                    f"has {len(value)} entries; expected n = {n} (one per"
                    " plant state)", f"plant.{name}")
            object.__setattr__(self, name, tuple(value))
        if self.states is not None and len(set(self.states)) != n:
            raise InvalidInputError.at_field(f"has duplicate names: {self.states}",
                                    "plant.states")

    @property
    def n(self) -> int:
        """Number of plant states."""
        return int(self.A.shape[0])

    @property
    def ninputs(self) -> int:
        """Number of known inputs ``q`` (columns of ``B``)."""
        return int(self.B.shape[1])  # type: ignore[union-attr]  # set in __post_init__

    @property
    def state_names(self) -> tuple[str, ...]:
        """The state names: ``states``, or ``x1 .. xn``."""
        return self.states if self.states is not None else tuple(
            f"x{k + 1}" for k in range(self.n))

    @property
    def labels(self) -> tuple[str, ...]:
        """``"name [unit]"`` per state (the name alone without a unit)."""
        units = self.units or ("",) * self.n
        return tuple(f"{s} [{u}]" if u else s for s, u in zip(self.state_names, units,
                                                              strict=True))

    @classmethod
    def from_statespace(cls, sys: Any, *, states: Sequence[str] | None = None,
                        units: Sequence[str] | None = None) -> Plant:
        """Take ``A`` and ``B`` of a continuous-time :class:`control.StateSpace`.

        ``B`` becomes the input matrix of the known inputs (an all-zero ``B``,
        which python-control needs for a system without inputs, means none). A non-zero ``D``
        (feedthrough ``y = C x + D u``) is rejected: the sensors measure
        ``C_i x`` only. The state names of the system become ``states`` unless
        given (python-control's default names ``x[k]`` are dropped).

        Raises
        ------
        InvalidInputError
            A discrete-time system, no ``A`` matrix, or a non-zero ``D``.

        Examples
        --------
        >>> import control
        >>> Plant.from_statespace(control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)).B
        array([[0.],
               [1.]])
        """
        if not hasattr(sys, "A") or not hasattr(sys, "C"):
            raise InvalidInputError("expected a control.StateSpace with A and C matrices", "plant")
        dt = getattr(sys, "dt", 0)
        if dt not in (0, None):
            raise InvalidInputError(
                f"the StateSpace plant must be continuous time (dt = 0); got dt = {dt}", "plant"
            )
        D = np.asarray(getattr(sys, "D", np.zeros((0, 0))), dtype=float)
        if D.size and np.any(D != 0):
            raise InvalidInputError(
                "the StateSpace plant has a non-zero D (y = C x + D u); multihop's sensors"
                " measure y_i = C_i x: subtract D u from the measurements and pass a system"
                " with D = 0", "plant.D")
        B = np.asarray(getattr(sys, "B", np.zeros((0, 0))), dtype=float)
        if states is None:
            names = list(getattr(sys, "state_labels", []) or [])
            if names and not all(re.fullmatch(r"x\[\d+\]", s) for s in names):
                states = names
        return cls(np.asarray(sys.A, dtype=float), B if B.size and np.any(B) else None,
                   None if states is None else tuple(states),
                   None if units is None else tuple(units))
