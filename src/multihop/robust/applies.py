"""Does a certificate bound a given run?  (Figures draw a bound only where it applies.)"""

from __future__ import annotations

from typing import Any

from ..certificate import Certificate

__all__ = ["not_covered"]

def not_covered(cert: Certificate, traj: Any) -> str | None:
    """Why ``cert`` does not bound the single run ``traj`` (``None``: it does).

    The run's ``[simulation]`` settings must lie in the declared set:
    jitter at most the covered one, the same delay (uncompensated runs: the
    plant-motion term is not drawn, so only a plant at rest qualifies), no
    Bernoulli loss for a worst-case certificate (random losses have unbounded
    runs), no dropout; a mean-square certificate bounds ``E|e|^2``, not a run.

    Examples
    --------
    >>> from multihop.certificate import Certificate, CombinedDetails
    >>> from types import SimpleNamespace as NS
    >>> c = Certificate("direct", 1.0, 1.0, 0.9, 0.9, 2.0, 3.0, 4.0, CombinedDetails({}))
    >>> run = NS(scenario=NS(simulation=NS(timing=NS(jitter=0.01, delay=0.0, loss=0.0),
    ...                                    dropout=())))
    >>> not_covered(c, run)
    'jitter 0.01 s'
    """
    why = cert.coverage_gaps(getattr(traj.scenario, "simulation", None))
    return "; ".join(why) if why else None
