"""Validation helpers shared by the boundary objects (messages name the field)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .exceptions import InvalidInputError

__all__ = ["as_matrix", "as_positive", "as_vector"]


def as_matrix(
    value: Any,
    name: str,
    *,
    rows: int | None = None,
    cols: int | None = None,
    square: bool = False,
) -> NDArray[np.float64]:
    """Return ``value`` as a read-only 2-D float array, or raise a clear error.

    An empty list ``[]`` is accepted as a matrix with zero rows (``cols`` gives
    the number of columns, default 0).

    Parameters
    ----------
    value : array_like
        Nested lists or an array.
    name : str
        Field name used in the error message, e.g. ``"agents[2].C"``.
    rows, cols : int, optional
        Required number of rows / columns.
    square : bool
        Require a square matrix.

    Raises
    ------
    InvalidInputError
        Ragged, non-numeric, non-finite or wrongly shaped input, or an entry
        above :data:`LARGEST_ENTRY` in magnitude.

    Examples
    --------
    >>> as_matrix([[1, 2], [3, 4]], "A", square=True).shape
    (2, 2)
    >>> as_matrix([], "C", cols=4).shape
    (0, 4)
    """
    if isinstance(value, list | tuple) and len(value) == 0:
        arr = np.zeros((0, cols or 0))
    else:
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as err:
            raise InvalidInputError.at_field(
                f"must be a matrix of numbers given as a list of rows of equal length;"
                f" could not read it ({err})",
                name,
            ) from err
        if arr.ndim == 1 and arr.size > 0 and cols is not None and arr.size == cols:
            arr = arr.reshape(1, -1)
        if arr.ndim != 2:
            raise InvalidInputError.at_field(
                f"must be a 2-D matrix (a list of rows); got an array with"
                f" {arr.ndim} dimension(s), shape {arr.shape}",
                name,
            )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError.at_field("contains NaN or inf; all entries must be finite", name)
    _check_scale(arr, name)
    if square and arr.shape[0] != arr.shape[1]:
        raise InvalidInputError.at_field(
            f"must be square; got shape {arr.shape[0]}x{arr.shape[1]}", name
        )
    if rows is not None and arr.shape[0] != rows:
        raise InvalidInputError.at_field(
            f"has {arr.shape[0]} rows; expected {rows}", name
        )
    if cols is not None and arr.shape[1] != cols:
        raise InvalidInputError.at_field(
            f"has {arr.shape[1]} columns; expected {cols} (one per plant state)",
            name,
        )
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


#: largest magnitude of a matrix entry: the product of two larger ones overflows a double
LARGEST_ENTRY = 1e150


def _check_scale(arr: NDArray[np.float64], name: str) -> None:
    big = float(np.max(np.abs(arr))) if arr.size else 0.0
    if big > LARGEST_ENTRY:
        raise InvalidInputError.at_field(
            f"has an entry of magnitude {big:.3g}; multihop computes in double"
            f" precision, where products of entries above {LARGEST_ENTRY:.0e} overflow:"
            " rescale the states (their units) or the time unit so that the entries are"
            " moderate", name)


def as_vector(value: Any, name: str, *, length: int | None = None) -> NDArray[np.float64]:
    """Return ``value`` as a read-only 1-D float array of the given length.

    Examples
    --------
    >>> as_vector([1, 0, 1, 0], "x0", length=4)
    array([1., 0., 1., 0.])
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidInputError.at_field(f"must be a list of numbers ({err})", name) from err
    if arr.ndim != 1:
        raise InvalidInputError.at_field(
            f"must be a flat list of numbers; got shape {arr.shape}", name
        )
    if length is not None and arr.size != length:
        raise InvalidInputError.at_field(
            f"has length {arr.size}; expected {length}", name
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError.at_field("contains NaN or inf; all entries must be finite", name)
    arr.setflags(write=False)
    return arr


def as_positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0 with ``allow_zero``).

    Examples
    --------
    >>> as_positive(0.1, "period")
    0.1
    """
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise InvalidInputError.at_field(f"must be a number; got {value!r}", name) from err
    if not math.isfinite(x):
        raise InvalidInputError.at_field(f"must be finite; got {x}", name)
    if x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError.at_field(f"must be {bound}; got {x}", name)
    return x
