"""Per-run initial states of a study: from a file, and spread by a distribution.

A study (a sweep's point, a streamed study) simulates runs ``0 .. runs - 1``;
run ``r`` uses the seed ``seed + r``. :class:`RunStarts` gives each run its own
initial state ``x0`` and initial estimates ``xhat0``:

1. the scenario's ``simulation.x0`` and ``simulation.xhat0`` (zero when left
   out), the same for every run;
2. replaced by row ``r`` of an initial-states file
   (:func:`multihop.io.initial_states.load_initial_states`) where it gives them;
3. then spread, in the order given, by ``name=law:scale`` entries:

   * ``x0=normal:s`` adds ``s N(0, I_n)`` to ``x0``;
   * ``xhat0=normal:s`` adds ``s N(0, I)`` to every agent's estimate;
   * ``error=normal:s`` sets ``xhat0_i = x0 - e_i``, ``e_i`` drawn per agent:
     the initial error ``e_i(0) = x0 - xhat0_i`` has the given law;
   * ``uniform:a`` instead of ``normal:s``: uniform on the box ``[-a, a]^n``.

The draws of run ``r`` come from its own generator,
``numpy.random.default_rng([seed + r, SPREAD_STREAM])``, apart from the
simulation's noise (which uses ``seed + r`` alone), so they do not depend on
how the runs are chunked, and one run is rerun alone with
:meth:`RunStarts.starts` and :func:`multihop.simulate` (``x0=``, ``xhat0=``,
``seed=``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..io.initial_states import InitialStates, load_initial_states

__all__ = ["LAWS", "SPREAD_NAMES", "SPREAD_STREAM", "RunStarts", "Spread"]

#: what a spread changes (see the module notes)
SPREAD_NAMES = ("x0", "xhat0", "error")
#: the laws of a spread
LAWS = ("normal", "uniform")
#: second word of the seed of the spread draws of a run (apart from its noise)
SPREAD_STREAM = 0x5EED_0001

Array = NDArray[np.float64]


def _spread_error(text: str, message: str) -> InvalidInputError:
    return InvalidInputError(f"initial spread {text!r}: {message}; write name=law:scale, e.g."
                             " error=normal:0.5 (name x0, xhat0 or error; law normal or"
                             " uniform)", "initial_spread")


@dataclass(frozen=True)
class Spread:
    """One ``name=law:scale`` spread of the initial states.

    Attributes
    ----------
    name : {"x0", "xhat0", "error"}
    law : {"normal", "uniform"}
    scale : float
        Standard deviation (``normal``) or half-width (``uniform``), > 0.

    Examples
    --------
    >>> Spread.parse("error=uniform:0.5")
    Spread(name='error', law='uniform', scale=0.5)
    >>> str(Spread("x0", "normal", 2.0))
    'x0=normal:2'
    """

    name: str
    law: str
    scale: float

    def __post_init__(self) -> None:
        text = f"{self.name}={self.law}:{self.scale}"
        if self.name not in SPREAD_NAMES:
            raise _spread_error(text, f"unknown name {self.name!r}")
        if self.law not in LAWS:
            raise _spread_error(text, f"unknown law {self.law!r}")
        scale = float(self.scale)
        if not (math.isfinite(scale) and scale > 0):
            raise _spread_error(text, "the scale must be a finite number > 0")
        object.__setattr__(self, "scale", scale)

    @classmethod
    def parse(cls, text: str) -> Spread:
        """Read ``name=law:scale``."""
        name, eq, rest = str(text).partition("=")
        law, colon, scale = rest.partition(":")
        if not eq or not colon:
            raise _spread_error(str(text), "cannot read it")
        try:
            value = float(scale)
        except ValueError:
            raise _spread_error(str(text), f"the scale {scale.strip()!r} is not a number"
                                ) from None
        return cls(name.strip(), law.strip(), value)

    def __str__(self) -> str:
        return f"{self.name}={self.law}:{self.scale:g}"

    def draw(self, rng: np.random.Generator, shape: tuple[int, ...]) -> Array:
        """One draw of the law, of ``shape``."""
        if self.law == "normal":
            return self.scale * rng.standard_normal(shape)
        return rng.uniform(-self.scale, self.scale, shape)


def _spreads(spread: Any) -> tuple[Spread, ...]:
    if spread is None:
        return ()
    if isinstance(spread, str | Spread):
        spread = [spread]
    if isinstance(spread, Mapping):
        spread = [f"{k}={v}" for k, v in spread.items()]
    if not isinstance(spread, Sequence):
        raise InvalidInputError.at_field("must be a sequence of name=law:scale"
                                " entries, e.g. ['error=normal:0.5']", "initial_spread")
    out = tuple(s if isinstance(s, Spread) else Spread.parse(s) for s in spread)
    names = [s.name for s in out]
    for name in set(names):
        if names.count(name) > 1:
            raise InvalidInputError(f"initial spread of `{name}` given twice; give it once",
                                    "initial_spread")
    if "error" in names and "xhat0" in names:
        raise InvalidInputError("the initial spreads `error` and `xhat0` both set the"
                                " estimates; give one of them", "initial_spread")
    return out


@dataclass(frozen=True)
class RunStarts:
    """Where every run of a study starts (see the module notes).

    Attributes
    ----------
    states : InitialStates or None
        Rows per run (``rows`` of them), or ``None``.
    spreads : tuple of Spread

    Examples
    --------
    >>> starts = RunStarts.build(spread=["error=normal:0.1"])
    >>> X0, XH0 = starts.starts(np.ones(2), np.zeros((3, 2)), seeds=[5, 6])
    >>> X0.tolist(), XH0.shape
    ([[1.0, 1.0], [1.0, 1.0]], (2, 3, 2))
    >>> bool(np.array_equal(XH0[1], starts.starts(np.ones(2), np.zeros((3, 2)), [6])[1][0]))
    True
    """

    states: InitialStates | None = None
    spreads: tuple[Spread, ...] = ()

    def __post_init__(self) -> None:
        if self.states is None and not self.spreads:
            raise InvalidInputError("per-run initial states need a file or a spread",
                                    "initial_states")

    @classmethod
    def build(cls, states: InitialStates | str | os.PathLike[str] | None = None,
              spread: Sequence[str | Spread] | Mapping[str, str] | str | None = None,
              ) -> RunStarts:
        """From an initial-states file (or :class:`InitialStates`) and spread entries.

        Raises
        ------
        InvalidInputError
            A bad file (:func:`load_initial_states`) or a bad spread entry.
        """
        if states is not None and not isinstance(states, InitialStates):
            states = load_initial_states(states)
        return cls(states, _spreads(spread))

    @classmethod
    def maybe(cls, states: Any = None, spread: Any = None) -> RunStarts | None:
        """:meth:`build`, or ``None`` when neither is given (a ``RunStarts`` as it is)."""
        if states is None and not spread:
            return None
        if isinstance(states, RunStarts) and not spread:
            return states
        return cls.build(states, spread)

    def check(self, n: int, p: int, runs: int) -> RunStarts:
        """Check the file's shapes against the plant and the study's ``runs`` (``self``)."""
        if self.states is not None:
            self.states.check(n, p, runs)
        return self

    def rows(self, start: int, stop: int) -> RunStarts:
        """The part for runs ``start .. stop - 1`` of the study (what one task needs)."""
        states = None if self.states is None else self.states.rows(start, stop)
        return RunStarts(states, self.spreads)

    def starts(self, x0: Any, xhat0: Any, seeds: Sequence[int] | NDArray[np.int64],
               ) -> tuple[Array, Array]:
        """Initial states of the runs with these seeds (row ``k`` of the file for seed ``k``).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            The scenario's initial state.
        xhat0 : array_like, shape (p, n)
            The scenario's initial estimates.
        seeds : sequence of int, length k
            Seeds of the runs (``seed + r``), in the order of the rows.

        Returns
        -------
        X0 : ndarray, shape (k, n)
        XH0 : ndarray, shape (k, p, n)
        """
        base = np.asarray(x0, dtype=float)
        est = np.asarray(xhat0, dtype=float)
        k = len(seeds)
        if self.states is not None and self.states.runs != k:
            raise InvalidInputError(f"{self.states.source} gives {self.states.runs} runs;"
                                    f" {k} asked", "initial_states")
        X0 = np.array(np.broadcast_to(base, (k, *base.shape)))
        XH0 = np.array(np.broadcast_to(est, (k, *est.shape)))
        if self.states is not None:
            if self.states.x0 is not None:
                X0[...] = self.states.x0
            if self.states.xhat0 is not None:
                XH0[...] = self.states.xhat0
        if self.spreads:
            for j, seed in enumerate(seeds):
                rng = np.random.default_rng([int(seed), SPREAD_STREAM])
                for s in self.spreads:
                    if s.name == "x0":
                        X0[j] += s.draw(rng, base.shape)
                    elif s.name == "xhat0":
                        XH0[j] += s.draw(rng, est.shape)
                    else:
                        XH0[j] = X0[j] - s.draw(rng, est.shape)
        return X0, XH0

    def to_dict(self) -> dict[str, Any]:
        """What a manifest records (the file by the SHA-256 of its arrays)."""
        st = self.states
        return {"file": None if st is None else {"runs": st.runs, "sha256": st.digest()},
                "spread": [str(s) for s in self.spreads]}
