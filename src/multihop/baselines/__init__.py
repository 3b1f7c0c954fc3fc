"""Baselines the hybrid observer is compared with, on equal terms (:func:`multihop.compare`).

One module per method, each from its paper's equations (see its docstring
and ``docs/compare.md`` for the tuning rule):

* :mod:`.hybrid`: the paper's observer, run by :func:`multihop.simulation.simulate`, with
  the default gains (``hybrid``) or the noise-aware ones (``hybrid-noise``,
  :mod:`multihop.design_noise`);
* :mod:`.kalman`: centralised Kalman–Bucy filter with every sensor (the lower bound);
* :mod:`.kalman_sampled`: fusion centre receiving every ``y_i(kT)``;
* :mod:`.dt_multihop`: discrete-time multi-hop observer (del Nozal et al. 2019);
* :mod:`.kcf`: Kalman consensus filter (Olfati-Saber 2009);
* :mod:`.kim_shim`: continuous-communication observer (Kim, Shim, Cho 2016)
  emulated with sample-and-hold, and its model-based-hold variant.

:mod:`._common` holds the shared problem (settings, hold grid, the simulator's
noise streams); :mod:`.figures` draws the comparison.
"""

from __future__ import annotations

from collections.abc import Callable

from ..gains import ObserverDesign
from . import dt_multihop, hybrid, kalman, kalman_sampled, kcf, kim_shim
from ._common import HEADER_BYTES, MethodRun, Problem, Traffic, build_problem

__all__ = ["DEFAULT_METHODS", "HEADER_BYTES", "METHODS", "NEEDS_DESIGN", "MethodRun", "Problem",
           "Traffic", "build_problem", "runner"]

#: every method, by name, in the order of the tables
METHODS = ("hybrid", "hybrid-noise", "kalman", "kalman-sampled", "dt-multihop", "kcf",
           "kim-shim", "kim-shim-predictive")

#: what ``multihop compare`` runs without ``--methods``
DEFAULT_METHODS = ("hybrid", "hybrid-noise", "kalman", "kalman-sampled", "dt-multihop", "kcf",
                   "kim-shim")

#: methods that use the hybrid observer's design (its gains or its local observers)
NEEDS_DESIGN = frozenset({"hybrid", "kim-shim", "kim-shim-predictive"})


def runner(name: str) -> Callable[[Problem, ObserverDesign | None], MethodRun]:
    """The function running method ``name`` on a problem (and the hybrid design).

    Parameters
    ----------
    name : str
        A method of :data:`METHODS` (``"kalman"``, ``"kcf"``, ...).

    Examples
    --------
    >>> callable(runner("kcf"))
    True
    """
    table: dict[str, Callable[[Problem, ObserverDesign | None], MethodRun]] = {
        "hybrid": lambda pb, d: hybrid.run(pb, _need(d)),
        "hybrid-noise": lambda pb, d: hybrid.run_noise(pb),
        "kalman": lambda pb, d: kalman.run(pb),
        "kalman-sampled": lambda pb, d: kalman_sampled.run(pb),
        "dt-multihop": lambda pb, d: dt_multihop.run(pb),
        "kcf": lambda pb, d: kcf.run(pb),
        "kim-shim": lambda pb, d: kim_shim.run(pb, _need(d), "zoh"),
        "kim-shim-predictive": lambda pb, d: kim_shim.run(pb, _need(d), "model"),
    }
    return table[name]


def _need(design: ObserverDesign | None) -> ObserverDesign:
    assert design is not None, "this method needs the hybrid design"
    return design
