"""Robust certificates: the ISS bound under declared network imperfections.

========================  ===========================================================
module                    job
========================  ===========================================================
:mod:`.spec`              :class:`Imperfections`: what is declared (validated once)
:mod:`.blocks`            the ``(agent, hop)`` blocks of Lemma 1 per loss pattern
:mod:`.contraction`       robust contraction of one diagonal block (jitter, worst-case
                          losses by lifting, mean-square losses)
:mod:`.comparison`        the blocks coupled through a sup-norm comparison system
:mod:`.periodmap`         no jitter, no worst-case losses: the exact period map of
                          delay and Bernoulli loss (mean square), as the exact rung
:mod:`.losswords`         no jitter, at most M losses in a row: products of the period
                          map over the loss words
:mod:`.wordsups`          the admissible loss words enumerated (exact rows, full words,
                          periodic words)
:mod:`.lossdp`            the loss words' block bounds per counter state (runs of losses)
:mod:`.framepartition`    where the event frames apply: flowing and jumping
                          coordinates, the reads between receivers
:mod:`.jitterframe`       jitter where the firing order cannot matter (event frames)
:mod:`.onetimer`          one hybrid system on one jittered timer: the products over
                          its intervals, the event frames' building block
:mod:`.jitterhead`        several receivers, small jitter: a head of rounds over the
                          firing orders, the event frames after it
:mod:`.jittersplit`       finer event frames: a receiver's decoupled components, the
                          flowing input's exact image at each jump
:mod:`.loewner`           Loewner-order primitives of both (upper bounds, metrics)
:mod:`.certify`           :func:`certify_robust`: rate, constants, ``Certificate``
:mod:`.search`            worst cases reached by exact simulation (lower bounds)
:mod:`.gainsearch`        disturbance and noise gains reached by exact simulation, on
                          the synchronous schedule and drifted phases (lower bounds)
:mod:`.margins`           largest certifiable imperfections, with tightness evidence
========================  ===========================================================
"""

from __future__ import annotations

from .certify import RobustDetails, certify, certify_robust, robust_rate
from .gainsearch import GainSearchResult, gain_search
from .margins import Margin, Margins, margin, margins
from .search import SearchResult, ms_rate, search
from .spec import Imperfections

__all__ = ["GainSearchResult", "Imperfections", "Margin", "Margins", "RobustDetails",
           "SearchResult", "certify", "certify_robust", "gain_search", "margin", "margins",
           "ms_rate", "robust_rate", "search"]
