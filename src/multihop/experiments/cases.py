"""The four cases of Section V and the paper's settings (what is simulated).

See :mod:`multihop.experiments` for the cases and the noise scaling.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..model import Scenario

__all__ = [
    "DELAY",
    "DURATION",
    "D_INF",
    "FIGURES",
    "JITTER",
    "PAPER_OVERRIDES",
    "W_INF",
    "PaperCase",
    "paper_cases",
]

#: the paper's Section V sets every consensus radius to exp(-alpha T) (``consensus = "paper"``);
#: the packaged template uses the recommended default ("graded"), so the reproduction says so
PAPER_OVERRIDES = ("design.consensus=paper",)
#: simulated time of every case (s), quick mode included: the runs cost well under a second,
#: and a shorter run would leave the nominal error still above the noise case's floor
DURATION = 10.0
#: the paper's timer jitter eps_tau = T/10 (s) and transmission delay delta (s)
JITTER = 0.01
DELAY = 5e-3
#: the paper's |d|inf and |w|inf (stacked vectors)
D_INF = 0.04
W_INF = 0.02
#: figure name -> (what it shows, the compared case or None)
FIGURES: dict[str, tuple[str, str | None]] = {
    "fig2": ("estimates of agent 3 against the plant states (noise case)", None),
    "fig3": ("error norms: nominal against timer jitter", "jitter"),
    "fig4": ("error norms: nominal against transmission delay", "delay"),
    "fig5": ("error norms: nominal against disturbances d, w", "noise"),
}



@dataclass(frozen=True)
class PaperCase:
    """One simulation of Section V.

    Attributes
    ----------
    name : str
        ``"nominal"``, ``"jitter"``, ``"delay"`` or ``"noise"``.
    description : str
    label : str
        Legend text of the case.
    overrides : Mapping
        Keyword overrides of :func:`multihop.simulate`.
    converges : bool
        The error tends to zero (no disturbance; exchanges exact or
        jittered): the fit window then runs to the end of the run. Otherwise
        (delay, noise) the error settles at a floor, measured as the final level.
    within_theorem : bool
        The case satisfies the hypotheses of Theorem 1 (synchronous periodic
        exchanges, disturbances ``d``, ``w`` only), so the ISS bound with the
        realised ``|d|inf``, ``|w|inf`` must hold. Jitter and delay lie
        outside (the paper invokes the intrinsic robustness of well-posed
        hybrid systems and "small delays included in w_ij"); their ISS margin
        is reported but not guaranteed (with d = w = 0 it fails for the delay).
    d_bound, w_bound : float
        Stacked bounds ``|d|inf``, ``|w|inf`` asked for (0 without noise).
    """

    name: str
    description: str
    label: str
    overrides: Mapping[str, Any]
    converges: bool
    within_theorem: bool
    d_bound: float = 0.0
    w_bound: float = 0.0


def paper_cases(scenario: Scenario) -> tuple[PaperCase, ...]:
    """The four cases of Section V for ``scenario``, noise scaled to the stacked bounds.

    Parameters
    ----------
    scenario : Scenario
        The paper example (or a variation); its sensors and edges set the
        per-block noise bounds.

    Returns
    -------
    tuple of PaperCase
        ``nominal``, ``jitter``, ``delay``, ``noise``, in that order.

    Examples
    --------
    >>> from multihop import examples
    >>> cases = paper_cases(examples.paper())   # the noise depends on sensors and edges only
    >>> [c.name for c in cases]
    ['nominal', 'jitter', 'delay', 'noise']
    >>> o = cases[3].overrides              # p_s = 4 sensors, E = 4 edges
    >>> round(o["process"] ** 2 + 4 * o["measurement"] ** 2, 12), o["communication"] * 2
    (0.0016, 0.02)
    """
    p_s = sum(1 for a in scenario.agents if a.m > 0)
    E = len(scenario.network.edges)
    block_d = D_INF / math.sqrt(1 + p_s)
    block_w = W_INF / math.sqrt(E) if E else 0.0
    return (
        PaperCase("nominal", "synchronous exchanges every T, no disturbance", "nominal", {},
                  True, True),
        PaperCase("jitter", f"timer jitter eps = T/10 = {JITTER:g} s (paper Fig. 3)",
                  f"jitter ε = {JITTER:g} s", {"jitter": JITTER}, True, False),
        PaperCase("delay", f"transmission delay delta = {DELAY:g} s (paper Fig. 4)",
                  f"delay δ = {DELAY:g} s", {"delay": DELAY}, False, False),
        PaperCase("noise", f"norm-bounded Gaussian d, w with |d|inf = {D_INF:g}, |w|inf ="
                  f" {W_INF:g} (stacked; paper Figs. 2 and 5)",
                  f"noise ‖d‖∞ = {D_INF:g}, ‖w‖∞ = {W_INF:g}",
                  {"process": block_d, "measurement": block_d, "communication": block_w,
                   "kind": "gaussian"}, False, True, D_INF, W_INF),
    )
