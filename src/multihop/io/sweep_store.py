"""Sweep result files: NetCDF ``.nc`` or Zarr ``.zarr`` (format ``multihop-sweep-1``).

The dataset's layout (variables, dimensions, attributes) is documented in
:mod:`multihop.sweeps.results`, which builds it; this module writes it
atomically (:func:`multihop.io.atomic_write`; a Zarr store through a
temporary folder beside it) and reads it back, checking the format.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..exceptions import InvalidInputError
from .files import atomic_write, check_output_path

__all__ = ["SWEEP_FORMAT", "check_sweep_path", "load_sweep", "parameter_dims", "save_sweep"]

#: the ``format`` attribute of a sweep dataset
SWEEP_FORMAT = "multihop-sweep-1"


def parameter_dims(ds: Any) -> tuple[str, ...]:
    """Names of the swept dimensions of a sweep dataset (those of ``status``).

    Raises
    ------
    InvalidInputError
        If ``ds`` is not a sweep dataset.
    """
    if ds.attrs.get("format") != SWEEP_FORMAT or "status" not in ds:
        raise InvalidInputError(f"not a multihop sweep (format {ds.attrs.get('format')!r};"
                                f" expected {SWEEP_FORMAT!r})", "sweep")
    return tuple(str(d) for d in ds["status"].dims)


def check_sweep_path(path: str | os.PathLike[str]) -> Path:
    """Check a results path: ``.nc``, or ``.zarr`` with zarr installed, in an existing folder.

    An existing output is accepted (:func:`multihop.sweep` decides with
    ``force`` / ``resume``).

    Raises
    ------
    InvalidInputError
        Another suffix, zarr missing for ``.zarr``, or a missing folder.

    Examples
    --------
    >>> check_sweep_path("sweep.csv")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    multihop.exceptions.InvalidInputError: cannot write a sweep as 'sweep.csv': use a '.nc' ...
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".zarr":
        try:
            import zarr  # noqa: F401
        except ImportError:
            raise InvalidInputError(
                f"cannot write {str(path)!r}: zarr is not installed; `pip install zarr`, or"
                " write a .nc file", "output") from None
    elif suffix != ".nc":
        raise InvalidInputError(f"cannot write a sweep as {str(path)!r}: use a '.nc' (NetCDF)"
                                " or '.zarr' file name", "output")
    return check_output_path(path, force=True, folder_output=suffix == ".zarr")


def save_sweep(ds: Any, path: str | os.PathLike[str]) -> Path:
    """Write a sweep dataset atomically: NetCDF (h5netcdf) or Zarr, by the suffix.

    An existing file (or Zarr folder) is replaced only once the new one is
    complete.

    Parameters
    ----------
    ds : xarray.Dataset
        The sweep, as built by :func:`multihop.sweep`.
    path : path-like
        Destination, ``.nc`` or ``.zarr`` (:func:`check_sweep_path`); its
        folder must exist.

    Returns
    -------
    Path
        ``path``.
    """
    path = check_sweep_path(path)
    if path.suffix.lower() == ".nc":
        return atomic_write(path, lambda p: ds.to_netcdf(p, engine="h5netcdf"))
    return atomic_write(path, lambda p: ds.to_zarr(p, mode="w"), folder_output=True)


def load_sweep(path: str | os.PathLike[str]) -> Any:
    """Read a sweep written by :func:`multihop.sweep` (``.nc`` or ``.zarr``), into memory.

    Parameters
    ----------
    path : path-like
        The sweep file (``.nc``) or Zarr folder (``.zarr``).

    Returns
    -------
    xarray.Dataset

    Raises
    ------
    InvalidInputError
        Missing file, unknown suffix, or not a sweep file.
    """
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise InvalidInputError(f"no such sweep file: {str(path)!r}", "sweep")
    suffix = path.suffix.lower()
    try:
        if suffix == ".zarr":
            ds = xr.open_zarr(path).load()
        elif suffix == ".nc":
            with xr.open_dataset(path, engine="h5netcdf") as f:
                ds = f.load()
        else:
            raise InvalidInputError(f"{path}: use a '.nc' or '.zarr' sweep file", "sweep")
    except (OSError, ValueError) as err:
        if isinstance(err, InvalidInputError):
            raise
        raise InvalidInputError(f"{path}: cannot read it as a sweep ({err})", "sweep") from err
    parameter_dims(ds)
    return ds
