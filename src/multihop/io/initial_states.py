"""Per-run initial states from a file: ``x0`` ``(runs, n)`` and ``xhat0`` ``(runs, p, n)``.

Two formats, chosen by the suffix:

* ``.npz`` (:func:`numpy.savez`): an array ``x0`` of shape ``(runs, n)``, the
  plant's initial state of each run, and/or an array ``xhat0`` of shape
  ``(runs, p, n)``, the initial estimates of the ``p`` agents (one row per
  agent) of each run; no other arrays (:func:`save_initial_states` writes one);
* ``.csv``: ``x0`` only, one run per line, ``n`` comma-separated numbers (lines
  starting with ``#`` are comments).

Run ``r`` of a batch takes row ``r``. Every value must be finite. A run whose
``x0`` or ``xhat0`` the file does not give keeps the scenario's (or the
caller's) value. :func:`multihop.simulate` takes the arrays as ``x0=`` and
``xhat0=``; ``multihop simulate --initial-states FILE`` and ``multihop sweep
--initial-states FILE`` read the file.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = ["INITIAL_STATE_SUFFIXES", "InitialStates", "load_initial_states",
           "save_initial_states"]

#: suffixes :func:`load_initial_states` reads
INITIAL_STATE_SUFFIXES = (".npz", ".csv")

_FIELD = "initial_states"
_SHAPES = {"x0": "(runs, n)", "xhat0": "(runs, p, n)"}


def _bad(message: str) -> InvalidInputError:
    return InvalidInputError(message, _FIELD)


def _checked(name: str, value: object, source: str) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise _bad(f"`{name}` in {source} is not an array of numbers ({err}); give an array of"
                   f" shape {_SHAPES[name]}") from None
    ndim = 2 if name == "x0" else 3
    if arr.ndim != ndim or arr.shape[0] == 0:
        raise _bad(f"`{name}` in {source} has shape {arr.shape}; expected {_SHAPES[name]}, one"
                   " row per run")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = ", ".join(str(int(i)) for i in np.argwhere(bad)[0])
        raise _bad(f"`{name}` in {source} holds {int(bad.sum())} NaN or infinite value(s)"
                   f" (the first at index ({where})); every initial state must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class InitialStates:
    """Initial states of a batch of runs, validated (finite, consistent rows).

    Parameters
    ----------
    x0 : array_like, shape (runs, n), optional
        The plant's initial state of each run.
    xhat0 : array_like, shape (runs, p, n), optional
        The agents' initial estimates of each run.
    source : str
        Where they come from (a file name), for the messages.

    Raises
    ------
    InvalidInputError
        Neither array given, an array of the wrong number of dimensions, NaN or
        infinite values, or ``x0`` and ``xhat0`` with different numbers of rows
        (``field`` is ``initial_states``).

    Examples
    --------
    >>> s = InitialStates(x0=[[1.0, 0.0], [0.0, 1.0]])
    >>> s.runs, s.check(n=2, p=2).xhat0 is None
    (2, True)
    >>> s.rows(1, 2).x0.tolist()
    [[0.0, 1.0]]
    """

    x0: NDArray[np.float64] | None = None
    xhat0: NDArray[np.float64] | None = None
    source: str = field(default="the initial states", compare=False)

    def __post_init__(self) -> None:
        if self.x0 is None and self.xhat0 is None:
            raise _bad(f"{self.source} gives neither `x0` {_SHAPES['x0']} nor `xhat0`"
                       f" {_SHAPES['xhat0']}; give at least one")
        for name in ("x0", "xhat0"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _checked(name, value, self.source))
        if self.x0 is not None and self.xhat0 is not None and \
                self.x0.shape[0] != self.xhat0.shape[0]:
            raise _bad(f"{self.source}: `x0` has {self.x0.shape[0]} rows and `xhat0`"
                       f" {self.xhat0.shape[0]}; give one row per run in both")

    @property
    def runs(self) -> int:
        """Rows (runs) given."""
        arr = self.x0 if self.x0 is not None else self.xhat0
        assert arr is not None
        return int(arr.shape[0])

    def check(self, n: int, p: int, runs: int | None = None) -> InitialStates:
        """Check the shapes against a plant of ``n`` states, ``p`` agents and ``runs`` runs.

        Returns
        -------
        InitialStates
            ``self``.

        Raises
        ------
        InvalidInputError
            A shape that does not match; the message names the array, the
            expected and the actual shape, and the fix.
        """
        if self.x0 is not None and self.x0.shape[1] != n:
            raise _bad(f"`x0` in {self.source} has {self.x0.shape[1]} columns; the plant has"
                       f" n = {n} states: give shape (runs, {n})")
        if self.xhat0 is not None and self.xhat0.shape[1:] != (p, n):
            raise _bad(f"`xhat0` in {self.source} has shape {self.xhat0.shape}; expected"
                       f" (runs, p, n) = ({self.runs}, {p}, {n}): one row per agent of each"
                       " run")
        return self if runs is None else self.check_runs(runs)

    def check_runs(self, runs: int) -> InitialStates:
        """Check that there is one row per run of a study of ``runs`` runs (``self``).

        Raises
        ------
        InvalidInputError
            Another number of rows.
        """
        if self.runs != runs:
            raise _bad(f"{self.source} gives {self.runs} runs; the study has runs = {runs}:"
                       f" give one row per run, or set runs = {self.runs}")
        return self

    def rows(self, start: int, stop: int) -> InitialStates:
        """Runs ``start .. stop - 1`` only."""
        return InitialStates(None if self.x0 is None else self.x0[start:stop],
                             None if self.xhat0 is None else self.xhat0[start:stop],
                             self.source)

    def digest(self) -> str:
        """SHA-256 of the arrays (what a study's manifest records of them)."""
        h = hashlib.sha256()
        for name in ("x0", "xhat0"):
            arr = getattr(self, name)
            h.update(name.encode())
            if arr is not None:
                h.update(repr(arr.shape).encode())
                h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()


def _read_npz(path: Path, source: str) -> InitialStates:
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            other = [k for k in names if k not in _SHAPES]
            if other:
                raise _bad(f"{source} holds the array `{other[0]}`; an initial-states file"
                           f" holds only x0 {_SHAPES['x0']} and xhat0 {_SHAPES['xhat0']}")
            arrays = {k: z[k] for k in names}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise _bad(f"cannot read {source} as NPZ ({err}); write it with numpy.savez(path,"
                   " x0=..., xhat0=...)") from None
    return InitialStates(arrays.get("x0"), arrays.get("xhat0"), source)


def _read_csv(path: Path, source: str) -> InitialStates:
    try:
        x0 = np.loadtxt(path, delimiter=",", comments="#", ndmin=2, dtype=float)
    except (OSError, ValueError) as err:
        raise _bad(f"cannot read {source} as CSV ({err}); write one run per line, n"
                   " comma-separated numbers") from None
    return InitialStates(x0, None, source)


def load_initial_states(path: str | os.PathLike[str], *, n: int | None = None,
                        p: int | None = None, runs: int | None = None) -> InitialStates:
    """Read per-run initial states from ``.npz`` or ``.csv`` (see the module notes).

    Parameters
    ----------
    path : path-like
        The file.
    n, p : int, optional
        States of the plant and agents: when given, the shapes are checked
        (:meth:`InitialStates.check`).
    runs : int, optional
        When given, the file must hold this many runs.

    Returns
    -------
    InitialStates

    Raises
    ------
    InvalidInputError
        A missing file, another suffix, an unreadable file, an unknown array,
        a wrong shape, NaN or infinite values (``field`` is
        ``initial_states``).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "starts.npz"
    >>> _ = save_initial_states(f, x0=np.eye(3, 2))
    >>> load_initial_states(f, n=2, p=2).x0.shape
    (3, 2)
    >>> _ = np.savez(f, x0=[[1.0, np.nan]])
    >>> load_initial_states(f)
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: `x0` in 'starts.npz' holds 1 NaN or infinite \
value(s) (the first at index (0, 1)); every initial state must be finite
    """
    file = Path(path)
    source = repr(file.name)
    suffix = file.suffix.lower()
    if suffix not in INITIAL_STATE_SUFFIXES:
        raise _bad(f"cannot read initial states from {str(file)!r}: the file must end in"
                   f" {' or '.join(INITIAL_STATE_SUFFIXES)}")
    if not file.is_file():
        raise _bad(f"the initial-states file {str(file)!r} does not exist")
    states = _read_npz(file, source) if suffix == ".npz" else _read_csv(file, source)
    if n is not None and p is not None:
        states.check(n, p, runs)
    elif runs is not None:
        states.check_runs(runs)
    return states


def save_initial_states(path: str | os.PathLike[str], *, x0: object = None,
                        xhat0: object = None, force: bool = False) -> Path:
    """Write per-run initial states as ``.npz`` (checked as :class:`InitialStates`).

    Raises
    ------
    InvalidInputError
        As :class:`InitialStates`, a suffix other than ``.npz``, or an
        existing file without ``force``.
    """
    from .files import atomic_write

    file = Path(path)
    if file.suffix.lower() != ".npz":
        raise _bad(f"initial states are written as .npz; got {str(file)!r}")
    states = InitialStates(x0, xhat0, repr(file.name))  # type: ignore[arg-type]
    arrays = {k: getattr(states, k) for k in _SHAPES if getattr(states, k) is not None}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    return atomic_write(file, write, force=force)
