"""Per-agent clocks: a constant offset and a drift of each agent's timer.

Agent ``i``'s ``r``-th exchange (``r = 0, 1, ...``) happens at
``(r + 1) T (1 + drift_i) - timer0 + offset_i`` (plus its jitter draws, if
any): its timer measures ``T`` on a clock that runs slow by ``drift_i``
(``drift_i < 0``: fast). The agents then drift apart and jump one after
another, as with jitter (:mod:`.events`); every interval is
``T (1 + drift_i)``, so a drift ``|drift_i| T <= eps`` lies in the jitter set
``[T - eps, T + eps]`` that :func:`multihop.robust.certify_robust` certifies.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = ["AgentClocks"]


@dataclass(frozen=True)
class AgentClocks:
    """Offsets (seconds, ``[0, T)``) and drifts (relative, ``|drift| < 0.5``) by agent name.

    Agents not named have offset and drift 0.

    Parameters
    ----------
    offset : mapping of str to float, optional
        Agent name -> clock offset in seconds, in ``[0, T)``.
    drift : mapping of str to float, optional
        Agent name -> relative clock drift, ``|drift| < 0.5``.

    Examples
    --------
    >>> AgentClocks(offset={"a": 0.01}, drift={"b": 1e-3}).drift
    {'b': 0.001}
    """

    offset: Mapping[str, float] | None = None
    drift: Mapping[str, float] | None = None

    def __post_init__(self) -> None:
        for name, d in (("offset", self.offset), ("drift", self.drift)):
            for k, v in (d or {}).items():
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise InvalidInputError(f"`clocks.{name}[{k!r}]` must be a finite number;"
                                            f" got {v!r}", f"clocks.{name}")
        for k, v in (self.drift or {}).items():
            if not abs(v) < 0.5:
                raise InvalidInputError(f"`clocks.drift[{k!r}]` = {v} must satisfy |drift| <"
                                        " 0.5", "clocks.drift")

    def arrays(self, scenario: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(offsets, drifts)`` in agent order, checked against the scenario."""
        T = scenario.network.period
        out = []
        for name, d in (("offset", self.offset), ("drift", self.drift)):
            v = np.zeros(scenario.p)
            for k, x in (d or {}).items():
                if k not in scenario.index:
                    raise InvalidInputError(f"`clocks.{name}`: unknown agent {k!r}; agents:"
                                            f" {', '.join(scenario.names)}", f"clocks.{name}")
                v[scenario.index[k]] = float(x)
            out.append(v)
        if np.any(out[0] < 0) or np.any(out[0] >= T):
            raise InvalidInputError.at_field(f"values must lie in [0, period) = [0, {T:g})",
                                    "clocks.offset")
        return out[0], out[1]
