"""ISS certificates (Theorem 1 of the paper): a ladder of rigorous methods.

Every method returns one :class:`Certificate` with the certified ``rate`` and
the constants of ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C |d| + gamma_D |w|``.

==============  =============================================================
module          rung
==============  =============================================================
:mod:`.direct`  exact transition matrices, dense (``n p <= 2000``); tightest
:mod:`.cascade` comparison system on ``(agent, hop)`` blocks; sparse, any size
:mod:`.lyapunov` verified quadratic Lyapunov function, dense
:mod:`.paper`   the paper's recipe (reference; 10^2-10^7 too loose)
:mod:`.rate`    which rate can be certified (the requested one when possible)
:mod:`.tightness` worst cases actually reached (lower bounds)
:mod:`.ladder`  ``certify`` / ``certify_all``: choice of rung within a budget
==============  =============================================================
"""

from __future__ import annotations

from ..exceptions import CertificateError
from .ladder import (
                     DEFAULT_BUDGET,
                     METHODS,
                     certified_rate,
                     certify,
                     certify_all,
                     combine,
                     estimate_seconds,
)
from .rate import choose_rate
from .result import (
                     CascadeDetails,
                     Certificate,
                     CombinedDetails,
                     DirectDetails,
                     LyapunovDetails,
                     PaperDetails,
)
from .tightness import WorstCase, worst_case

__all__ = ["DEFAULT_BUDGET", "METHODS", "CascadeDetails", "Certificate", "CertificateError",
           "CombinedDetails", "DirectDetails", "LyapunovDetails", "PaperDetails", "WorstCase",
           "certified_rate", "certify", "certify_all", "choose_rate", "combine",
           "estimate_seconds", "worst_case"]
