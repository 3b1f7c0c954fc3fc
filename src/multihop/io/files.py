"""Writing files safely: one output-path check and one atomic writer for every output.

:func:`check_output_path` is the one place that decides whether a path may be
written (its folder exists; an existing file only with ``force``);
:func:`atomic_write` checks it, then writes through a temporary file in the
same folder and renames it. The messages name the library's arguments
(``force=True``); the command line maps them to its flags
(:class:`~multihop.exceptions.OutputExistsError` carries the path).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..exceptions import InvalidInputError, OutputExistsError

__all__ = ["OutputExistsError", "atomic_write", "check_output_path", "package_version"]


def check_output_path(path: str | os.PathLike[str], *, force: bool = False,
                      folder_output: bool = False) -> Path:
    """``path`` as a :class:`~pathlib.Path` if it may be written, else raise.

    Parameters
    ----------
    path : path-like
        The output. Its folder must exist.
    force : bool
        Allow replacing an existing output at ``path``.
    folder_output : bool
        The output is itself a folder (a Zarr store), not a file.

    Raises
    ------
    InvalidInputError
        The folder of ``path`` does not exist, or ``path`` is a folder where a
        file is written (or a file where a folder is).
    ~multihop.exceptions.OutputExistsError
        ``path`` exists and ``force`` is False.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     p = check_output_path(Path(tmp) / "out.json")
    ...     _ = p.write_text("{}")
    ...     check_output_path(p)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    multihop.exceptions.OutputExistsError: '...out.json' exists; pass force=True to overwrite ...
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidInputError(
            f"cannot write {str(path)!r}: folder {str(folder)!r} does not exist; create it first",
            "output")
    if path.is_dir() != folder_output and path.exists():
        raise InvalidInputError(
            f"cannot write {str(path)!r}: it is a {'file' if folder_output else 'folder'};"
            f" give a {'folder' if folder_output else 'file'} name", "output")
    if path.exists() and not force:
        raise OutputExistsError(path)
    return path


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object], *,
                 force: bool = True, folder_output: bool = False) -> Path:
    """Write ``path`` through a temporary file in the same folder, then rename it.

    A failed or interrupted ``write`` never leaves a truncated file at ``path``
    (an existing file there is kept as it was). With ``folder_output`` the
    output is a folder (a Zarr store): ``write`` fills an empty temporary folder,
    which replaces ``path`` once complete.

    Parameters
    ----------
    path : path-like
        Destination. Its folder must exist (:func:`check_output_path`).
    write : callable
        Called with the temporary path; must create that file (or fill that
        folder).
    force : bool
        If False, refuse to replace an existing file.
    folder_output : bool
        The output is a folder.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InvalidInputError
        Missing folder, or existing file without ``force``
        (:class:`~multihop.exceptions.OutputExistsError`).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     p = atomic_write(Path(tmp) / "a.txt", lambda t: t.write_text("hi"))
    ...     p.read_text()
    'hi'
    """
    path = check_output_path(path, force=force, folder_output=folder_output)
    folder = path.parent if str(path.parent) else Path(".")
    if folder_output:
        tmp_path = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=folder))
    else:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                                   dir=folder)
        os.close(fd)
        tmp_path = Path(tmp)
    try:
        write(tmp_path)
        if folder_output:
            if path.exists():
                shutil.rmtree(path)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp_path, path)
    except BaseException:
        if folder_output:
            shutil.rmtree(tmp_path, ignore_errors=True)
        else:
            tmp_path.unlink(missing_ok=True)
        raise
    return path


def package_version() -> str:
    """The installed multihop version (written once, in pyproject.toml; ``importlib.metadata``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("multihop")
    except PackageNotFoundError:  # pragma: no cover - a source tree that is not installed
        return "0+unknown"
