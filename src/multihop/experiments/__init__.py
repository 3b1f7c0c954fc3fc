"""Section V of the paper ("Numerical simulations"), reproducible from one call.

Section V lives here, and only here: :mod:`.cases` (the four simulations and
the paper's settings), :mod:`.computation` (design, certificates, runs,
figures of merit), :mod:`.figures` (Figs. 2-5) and :mod:`.reports` (the
files); this package gathers their public names. The scenario itself is the
packaged ``paper`` example (``multihop example paper``), built in Python by
:func:`multihop.examples.paper`.

:func:`reproduce_paper` designs the observer of the packaged ``paper`` example
(T = 0.1 s, alpha = 1, local abscissa -5, every consensus radius
``e^{-alpha T}``, ``consensus = "paper"``), certifies it, simulates the four
cases of the paper for 10 s and writes Figs. 2-5 (PNG and PDF) and a summary
(``summary.json``, ``summary.md``).

The cases (:func:`paper_cases`)
-------------------------------
``nominal``
    Synchronous exchanges every ``T``, no disturbance.
``jitter`` (Fig. 3)
    Every agent's timer fires in ``[T - eps, T + eps]``, ``eps = T/10 = 0.01`` s.
``delay`` (Fig. 4)
    Every update arrives ``delta = 5e-3`` s after it was sent.
``noise`` (Fig. 5, and Fig. 2)
    ``|d|inf = 0.04`` and ``|w|inf = 0.02`` in the paper's convention, the
    norms of the *stacked* vectors ``d = (d_0, ..., d_p)`` and
    ``w = col_i col_j w_ij``. The simulator bounds each block on its own
    (:mod:`multihop.simulation.disturbances`), so the per-block bounds are
    scaled to make the stacked bounds exactly the paper's:
    ``process = measurement = 0.04 / sqrt(1 + p_s)`` (``p_s`` agents with a
    sensor) and ``communication = 0.02 / sqrt(E)`` (``E`` edges). Kind
    ``"gaussian"`` (the paper: "norm-bounded Gaussian"). The paper says that
    Fig. 2 was simulated with these disturbances, so Fig. 2 shows this case.

The paper gives neither ``x0`` nor a seed; both come from the example's
``[simulation]`` section (``x0 = (1, 0.5, -1, 0.5)``, zero initial
estimates, seed 0) and are recorded in the summary.

What the summary reports, per case
----------------------------------
* the final error levels: the mean of ``|x - xhat_i|`` (per agent) and of the
  stacked norm over the last :data:`FINAL_WINDOW` = 1 s;
* the fitted decay rate: minus the least-squares slope of ``log |e(t)|``
  (stacked) over a late window that stays above the noise floor
  (:func:`fit_decay`; the window is reported);
* the realised ``|d|inf`` and ``|w|inf`` (stacked), and the smallest margin
  ``bound(t) - |e(t)|`` of the ISS bound evaluated with them;
* once: the certified rate and constants of the default ``"direct"``
  certificate, the ``"paper"`` method's constants for reference, ``x0`` and
  the seed.

References
----------
Bertollo, Millán, Orihuela, Seuret, Zaccarian, "Distributed hybrid observer
with prescribed convergence rate for a linear plant using multi-hop
decomposition", Sec. V and Figs. 2-5.
"""

from __future__ import annotations

from .cases import (
    D_INF,
    DELAY,
    DURATION,
    FIGURES,
    JITTER,
    PAPER_OVERRIDES,
    W_INF,
    PaperCase,
    paper_cases,
)
from .computation import (
    FINAL_WINDOW,
    SUMMARY_FORMAT,
    CaseResult,
    DecayFit,
    PaperResult,
    compute_paper,
    fit_decay,
)
from .figures import paper_figures
from .reports import OUTPUTS, reproduce_paper

__all__ = [
    "DELAY",
    "DURATION",
    "D_INF",
    "FIGURES",
    "FINAL_WINDOW",
    "JITTER",
    "OUTPUTS",
    "PAPER_OVERRIDES",
    "SUMMARY_FORMAT",
    "W_INF",
    "CaseResult",
    "DecayFit",
    "PaperCase",
    "PaperResult",
    "compute_paper",
    "fit_decay",
    "paper_cases",
    "paper_figures",
    "reproduce_paper",
]
