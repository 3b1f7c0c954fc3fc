"""Files a scenario refers to: ``[network] graph = "file"`` and ``[simulation.inputs] file``.

Both are read into the parsed TOML before validation (``graph`` becomes
``edges``; ``file`` becomes ``t`` and ``u``), so the schema and its messages
are those of tables written inline. Relative paths are taken from the
scenario file's folder.

Formats
-------
* Graph: GraphML (``.graphml``, :func:`networkx.read_graphml`; an undirected
  graph is a two-way link per edge), or an edge list (any other suffix,
  :func:`networkx.read_edgelist`): one ``sender receiver`` pair per line,
  ``#`` comments.
* Inputs: CSV (``.csv``): an optional header line, then one row per time,
  ``t, u_1, ..., u_q``; NetCDF (``.nc``): a variable ``u`` over the dimension
  ``time`` (and a second dimension for ``q > 1``), its ``time`` coordinate
  the times.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = ["read_edges", "read_external", "read_inputs"]


def _path(value: Any, base: Path | None, fieldname: str) -> Path:
    if not isinstance(value, str) or not value:
        raise InvalidInputError.at_field(f"must be a file name (a string); got {value!r}",
                                fieldname)
    path = Path(value)
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.is_file():
        raise InvalidInputError.at_field(f"= {value!r}: no such file ({path}); give a path"
                                " relative to the scenario file", fieldname)
    return path


def read_edges(path: str | Path) -> list[list[str]]:
    """Directed edges ``[sender, receiver]`` of a GraphML or edge-list file.

    Examples
    --------
    >>> import tempfile
    >>> f = Path(tempfile.mkdtemp()) / "g.txt"
    >>> _ = f.write_text("a b\\nb a  # two-way\\n")
    >>> read_edges(f)
    [['a', 'b'], ['b', 'a']]
    """
    import networkx as nx

    path = Path(path)
    try:
        if path.suffix.lower() == ".graphml":
            g = nx.read_graphml(path)
            g = g if g.is_directed() else g.to_directed()
        else:
            g = nx.read_edgelist(path, create_using=nx.DiGraph, nodetype=str, data=False)
    except Exception as err:  # networkx raises many kinds (parse errors, KeyError ...)
        raise InvalidInputError(f"`network.graph`: cannot read {path} as a graph ({err})",
                                "network.graph") from err
    return [[str(u), str(v)] for u, v in g.edges()]


def read_inputs(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times ``(K,)`` and inputs ``(K, q)`` from a CSV or NetCDF file (layouts above).

    Examples
    --------
    >>> import tempfile
    >>> f = Path(tempfile.mkdtemp()) / "u.csv"
    >>> _ = f.write_text("t,ax,ay\\n0,1,0\\n1,0,1\\n")
    >>> t, u = read_inputs(f)
    >>> t.tolist(), u.shape
    ([0.0, 1.0], (2, 2))
    """
    path = Path(path)
    fieldname = "simulation.inputs.file"
    try:
        if path.suffix.lower() == ".nc":
            import xarray as xr

            with xr.open_dataset(path, engine="h5netcdf") as ds:
                u = np.asarray(ds["u"].transpose("time", ...).values, dtype=float)
                t = np.asarray(ds["time"].values, dtype=float)
        else:
            text = path.read_text(encoding="utf-8").splitlines()
            rows = [ln for ln in text if ln.strip() and not ln.lstrip().startswith("#")]
            if rows and not _numeric(rows[0]):
                rows = rows[1:]                         # a header line
            arr = np.array([[float(v) for v in r.split(",")] for r in rows], dtype=float)
            if arr.ndim != 2 or arr.shape[1] < 2:
                raise ValueError("expected rows t, u_1, ..., u_q (at least two columns)")
            t, u = arr[:, 0], arr[:, 1:]
    except InvalidInputError:
        raise
    except Exception as err:  # file formats fail in many ways; one message names the file
        raise InvalidInputError(f"`{fieldname}`: cannot read inputs from {path} ({err}); see"
                                " the layout in multihop.io.external", fieldname) from err
    return t, u.reshape(t.size, -1)


def _numeric(line: str) -> bool:
    try:
        [float(v) for v in line.split(",")]
    except ValueError:
        return False
    return True


def read_external(data: Mapping[str, Any], base: Path | None) -> Any:
    """``data`` with ``network.graph`` and ``simulation.inputs.file`` read in (a copy).

    Raises
    ------
    InvalidInputError
        A missing or unreadable file, or ``graph`` given with ``edges``.
    """
    net = data.get("network")
    sim = data.get("simulation")
    inputs = sim.get("inputs") if isinstance(sim, Mapping) else None
    has_graph = isinstance(net, Mapping) and "graph" in net
    has_file = isinstance(inputs, Mapping) and "file" in inputs
    if not (has_graph or has_file):
        return data
    out = copy.deepcopy(dict(data))
    if has_graph:
        if "edges" in net:  # type: ignore[operator]
            raise InvalidInputError.at_field("and `network.edges` are both given; keep"
                                    " one", "network.graph")
        out["network"] = {k: v for k, v in net.items() if k != "graph"}  # type: ignore[union-attr]
        out["network"]["edges"] = read_edges(_path(net["graph"], base,  # type: ignore[index]
                                                   "network.graph"))
    if has_file:
        if "t" in inputs or "u" in inputs:  # type: ignore[operator]
            raise InvalidInputError.at_field("and a table (t, u) are both"
                                    " given; keep one", "simulation.inputs.file")
        t, u = read_inputs(_path(inputs["file"], base,  # type: ignore[index]
                                 "simulation.inputs.file"))
        table = {k: v for k, v in inputs.items() if k != "file"}  # type: ignore[union-attr]
        table.update(t=t.tolist(), u=u.tolist())
        out["simulation"]["inputs"] = table
    return out
