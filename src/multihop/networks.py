"""Generators of test and benchmark networks (kept for old imports).

:func:`deep_chain` now lives in :mod:`multihop.examples.chains`, with the other
example builders (:mod:`multihop.examples`); this module re-exports it.

Examples
--------
>>> from multihop.networks import deep_chain
>>> deep_chain(6).p
6
"""

from __future__ import annotations

from .examples.chains import deep_chain

__all__ = ["deep_chain"]
