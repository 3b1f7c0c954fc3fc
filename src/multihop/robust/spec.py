"""The declared imperfections a robust certificate covers (validated once)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..exceptions import InvalidInputError

__all__ = ["Imperfections"]


@dataclass(frozen=True)
class Imperfections:
    """Network imperfections, with the simulator's semantics (:mod:`multihop.simulation.events`).

    Parameters
    ----------
    jitter : float
        Half-width ``eps``: every interval of every agent's timer lies in
        ``[T - eps, T + eps]`` (any sequence, chosen independently per agent).
    max_consecutive_losses : int, optional
        On every edge at most this many messages in a row are lost (any pattern).
    delay : float
        Every message is applied ``delay`` seconds after it was sampled.
    compensated : bool
        The receiver propagates a delayed estimate by ``expm(A delay)`` (time stamps).
    loss : float
        Every message is lost independently with this probability (mean-square).
    clock_offset : float
        Every agent's clock is off true time by a constant within
        ``[-clock_offset, clock_offset]``.
    start_window : float
        Agents start their timers at different instants within ``[0, start_window]``.

    Examples
    --------
    >>> Imperfections(jitter=0.02).covers
    {'jitter': 0.02}
    >>> Imperfections().nominal
    True
    """

    jitter: float = 0.0
    max_consecutive_losses: int | None = None
    delay: float = 0.0
    compensated: bool = False
    loss: float = 0.0
    clock_offset: float = 0.0
    start_window: float = 0.0

    def __post_init__(self) -> None:
        for name in ("jitter", "delay", "loss", "clock_offset", "start_window"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise InvalidInputError.at_field(f"must be a finite number >= 0; got {v!r}",
                                        name)
        if self.loss >= 1:
            raise InvalidInputError.at_field(f"= {self.loss} must lie in [0, 1) (a probability)",
                                    "loss")
        M = self.max_consecutive_losses
        if M is not None and (isinstance(M, bool) or not isinstance(M, int) or M < 0):
            raise InvalidInputError.at_field(
                f"must be an integer >= 0; got {M!r}",
                "max_consecutive_losses")
        if self.jitter > 0 and self.loss > 0:
            raise InvalidInputError(
                "jitter combined with Bernoulli loss is not certified (yet): certify them"
                " one at a time, or jitter with `max_consecutive_losses`", "jitter")
        if self.lossy and self.loss > 0:
            raise InvalidInputError(
                "give either `max_consecutive_losses` (worst case) or `loss` (mean-square),"
                " not both", "loss")

    @property
    def lossy(self) -> bool:
        """A worst-case loss bound ``M >= 1`` is declared."""
        return bool(self.max_consecutive_losses)

    @property
    def kind(self) -> str:
        """``"mean-square"`` for Bernoulli loss, else ``"worst-case"``."""
        return "mean-square" if self.loss > 0 else "worst-case"

    @property
    def nominal(self) -> bool:
        """The paper's ideal network: nothing declared, or only ``max_consecutive_losses = 0``.

        (At most 0 consecutive losses is no loss: the nominal certificate is the
        robust one, and it then covers the declaration.)
        """
        return not {k: v for k, v in self.covers.items() if k != "max_consecutive_losses"} \
            and not self.lossy

    @property
    def covers(self) -> dict[str, Any]:
        """The declared imperfections with their values (``Certificate.covers``)."""
        out: dict[str, Any] = {}
        if self.jitter > 0:
            out["jitter"] = self.jitter
        if self.max_consecutive_losses is not None:
            out["max_consecutive_losses"] = self.max_consecutive_losses
        if self.delay > 0:
            out["delay"] = self.delay
            out["compensated"] = self.compensated
        if self.loss > 0:
            out["loss"] = self.loss
        if self.clock_offset > 0:
            out["clock_offset"] = self.clock_offset
        if self.start_window > 0:
            out["start_window"] = self.start_window
        return out

    @property
    def uncovered(self) -> str | None:
        """Why no certificate covers the declared set (one line), or ``None``.

        A constant clock offset ``o`` and a start at ``s`` only move an agent's
        first exchange, to ``T + o + s``: that is the first interval of a jitter
        schedule exactly when ``|o| + s <= jitter``, so such sets are covered
        by the jitter certificate; larger ones are not certified.

        Examples
        --------
        >>> Imperfections(jitter=0.02, clock_offset=0.01, start_window=0.01).uncovered is None
        True
        >>> Imperfections(jitter=0.01, clock_offset=0.03).uncovered.split(":")[0]
        'clock offsets and start times up to 0.03 are not certified'
        """
        shift = self.clock_offset + self.start_window
        if shift <= self.jitter:
            return None
        return (f"clock offsets and start times up to {shift:g} are not certified: they move"
                f" each agent's first exchange to T + offset + start, which is a jitter"
                f" schedule only within the declared jitter {self.jitter:g}; declare"
                f" --jitter >= {shift:g} (it then covers them)")

    def check(self, period: float) -> None:
        """Bounds that depend on the period ``T`` (as the simulator's)."""
        if self.jitter >= period / 2:
            raise InvalidInputError.at_field(f"= {self.jitter} must be < period/2 ="
                                    f" {period / 2:g}", "jitter")
        if self.delay >= period - self.jitter:
            raise InvalidInputError.at_field(
                f"= {self.delay} must be < period - jitter ="
                f" {period - self.jitter:g} (a message must be applied before its"
                " receiver's next exchange)", "delay")
