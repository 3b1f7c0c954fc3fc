"""Writing figures: the format from the suffix, atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..io import atomic_write
from .style import STYLE

__all__ = ["figure_format", "save_figure"]

Array = NDArray[np.float64]


def figure_format(path: str | os.PathLike[str]) -> str:
    """The matplotlib format named by the suffix of ``path`` (``"png"``, ``"pdf"`` ...).

    Parameters
    ----------
    path : path-like
        File name of the figure; only its suffix is read.

    Returns
    -------
    str
        The format, lower case, without the dot.

    Raises
    ------
    InvalidInputError
        A suffix matplotlib cannot write.

    Examples
    --------
    >>> figure_format("fig.PNG"), figure_format("out/fig.pdf")
    ('png', 'pdf')
    """
    from matplotlib.backend_bases import FigureCanvasBase

    fmt = Path(path).suffix.lower().lstrip(".")
    supported = FigureCanvasBase.get_supported_filetypes()
    if fmt not in supported:
        raise InvalidInputError(
            f"cannot write a figure as {str(path)!r}: use one of the suffixes"
            f" {', '.join('.' + s for s in sorted(supported))}", "output")
    return fmt


def save_figure(fig: Figure, path: str | os.PathLike[str], *, force: bool = True,
                dpi: float | None = None) -> Path:
    """Write ``fig`` to ``path`` atomically; the format comes from the suffix.

    Parameters
    ----------
    fig : Figure
        The figure to write.
    path : path-like
        ``.png``, ``.pdf``, ``.svg`` ... (any format matplotlib writes).
    force : bool
        Replace an existing file.
    dpi : float, optional
        Resolution of raster formats (default :data:`STYLE`'s 200).

    Raises
    ------
    InvalidInputError
        Unknown suffix, missing folder, or an existing file without ``force``.
    """
    path = Path(path)
    fmt = figure_format(path)
    resolution = STYLE["savefig.dpi"] if dpi is None else dpi

    def write(tmp: Path) -> None:
        # the tight box: no title, footer or legend outside the canvas is cut off
        fig.savefig(tmp, format=fmt, dpi=resolution, bbox_inches="tight", pad_inches=0.04)

    return atomic_write(path, write, force=force)
