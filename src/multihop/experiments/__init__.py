"""Experiments: the paper's numerical section, reproducible from one call.

* :mod:`.paper`: Section V (Figs. 2-5): :func:`reproduce_paper`.
"""

from __future__ import annotations

from .paper import (
    CaseResult,
    DecayFit,
    PaperCase,
    PaperResult,
    fit_decay,
    paper_cases,
    paper_figures,
    reproduce_paper,
)

__all__ = ["CaseResult", "DecayFit", "PaperCase", "PaperResult", "fit_decay", "paper_cases",
           "paper_figures", "reproduce_paper"]
