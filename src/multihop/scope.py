"""Where the certificate applies: the cases Theorem 1 covers, and the ones it does not.

Theorem 1 of the paper bounds the error of the observer whose exchanges all
happen together every ``T`` seconds, every message arriving at once, with
bounded disturbances ``d`` and ``w``. Timer jitter, transmission delay,
message loss and dropouts leave that model: a figure may show how the
observer behaves there, but the certified bound does not apply and must not
be drawn as if it did; :func:`uncertified` says why, in words for a label.
"""

from __future__ import annotations

from typing import Any

__all__ = ["NOT_CERTIFIED", "uncertified"]

#: label shown instead of a bound where the certificate does not apply
NOT_CERTIFIED = "not certified for this case"


def uncertified(simulation: Any) -> str | None:
    """Why the certificate does not cover these simulation settings, or ``None`` if it does.

    Parameters
    ----------
    simulation : SimulationSpec or None
        The settings simulated (``Trajectory.scenario.simulation``); ``None``
        (no settings) counts as the nominal case.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper", overrides=["simulation.timing.delay=0.005"])
    >>> uncertified(sc.simulation)
    'not certified for this case (delay 0.005 s)'
    >>> uncertified(example_scenario("paper").simulation) is None
    True
    """
    from .certificate.coverage import coverage_gaps

    why = coverage_gaps(simulation)
    return f"{NOT_CERTIFIED} ({', '.join(why)})" if why else None
