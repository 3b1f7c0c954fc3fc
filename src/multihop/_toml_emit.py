"""Deprecated location of the TOML writer: scenario files are written by :mod:`tomli_w`.

Kept only so that ``sweeps/results.py`` (owned elsewhere) keeps importing
``dumps_toml``; new code calls :func:`tomli_w.dumps` directly.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["dumps_toml"]


def dumps_toml(data: Mapping[str, Any]) -> str:
    """TOML text of ``data`` (:func:`tomli_w.dumps`).

    Examples
    --------
    >>> import tomllib
    >>> data = {"name": "x", "plant": {"A": [[0.0, 1.0], [-1.0, 0.0]]}}
    >>> tomllib.loads(dumps_toml(data)) == data
    True
    """
    import tomli_w

    return tomli_w.dumps(data)
