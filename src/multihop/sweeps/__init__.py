"""Parameter sweeps: Monte Carlo runs of the observer over a grid of scenario values, on Dask.

* :mod:`.definition`: the varied parameters (``start:stop:count``,
  ``log:start:stop:count``, ``a,b,c``), the points, their seeds, the memory
  estimate;
* :mod:`.tasks`: what a worker computes: the certificate of a point, the
  simulation of a chunk of runs and its summaries;
* :mod:`.engine`: :func:`sweep`: Dask (a local cluster, or an existing one),
  finished chunks kept in ``<output>.parts/``, resuming;
* :mod:`.results`: the :class:`xarray.Dataset` and its files;
* :mod:`.stream`: :func:`stream_runs`: one huge Monte Carlo study (``10**6`` runs
  and more) streamed chunk by chunk to NetCDF files, resumable, in bounded memory;
* :mod:`.plotting`: error envelopes against the certified bound, a heat map of
  the steady-state error, the decay rate against a parameter.

See ``docs/sweeps.md``. Dask, xarray and matplotlib are imported only when
needed.
"""

from __future__ import annotations

from ..io.sweep_store import SWEEP_FORMAT, load_sweep, save_sweep
from .definition import Parameter, PointPlan, SweepDefinition, parse_values, point_seed
from .engine import SweepError, sweep
from .plotting import plot_decay_rate, plot_envelopes, plot_steady_heatmap, save_figures
from .stream import StreamedRuns, load_runs, stream_runs
from .tasks import STATUSES

__all__ = [
    "STATUSES",
    "SWEEP_FORMAT",
    "Parameter",
    "PointPlan",
    "StreamedRuns",
    "SweepDefinition",
    "SweepError",
    "load_runs",
    "load_sweep",
    "parse_values",
    "plot_decay_rate",
    "plot_envelopes",
    "plot_steady_heatmap",
    "point_seed",
    "save_figures",
    "save_sweep",
    "stream_runs",
    "sweep",
]
