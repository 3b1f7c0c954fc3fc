"""Writing files safely: one atomic writer shared by every output of multihop."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..exceptions import InvalidInputError

__all__ = ["atomic_write"]


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None], *,
                 force: bool = True) -> Path:
    """Write ``path`` through a temporary file in the same folder, then rename it.

    A failed or interrupted ``write`` never leaves a truncated file at ``path``
    (an existing file there is kept as it was).

    Parameters
    ----------
    path : path-like
        Destination. Its folder must exist.
    write : callable
        Called with the temporary path; must create that file.
    force : bool
        If False, refuse to replace an existing file.

    Raises
    ------
    InvalidInputError
        Missing folder, or existing file without ``force``.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidInputError(
            f"cannot write {str(path)!r}: folder {str(folder)!r} does not exist; create it first",
            "output")
    if path.exists() and not force:
        raise InvalidInputError(
            f"{str(path)!r} exists; pass --force to overwrite it", "output")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                               dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path
