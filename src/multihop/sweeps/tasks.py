"""The work of a sweep, as plain functions a Dask worker runs.

Two kinds of task, each a pure function of its arguments (so a retried or
resumed task gives the same numbers):

* :func:`certify_point`: design and certificate of one point (once per point,
  however many runs);
* :func:`simulate_chunk`: runs ``seed0 .. seed0 + runs - 1`` of one point,
  batched through :func:`multihop.simulate` (one run at a time when the timers
  jitter), reduced to the stacked error norm on the common grid and per-run
  summaries.

Failures that follow from the inputs (an invalid point, a network that is not
detectable at the rate, a design or a computation that fails) are caught and
returned as a status and a reason, so they are stored once and never retried;
only ``MemoryError`` and ``OSError`` (the machine, not the input) escape, for
Dask to retry.

Summaries (per run, from every record of the simulation, on the fine grid of
``period / 20``)
------------------------------------------------------------------------------
``|e|`` is the stacked error norm ``|col_i(x - xhat_i)|`` and
``env(t) = max_{s >= t} |e(s)|`` its upper envelope.

* ``steady_mean`` / ``steady_max``: mean and max of ``|e|`` over the late
  window ``t >= (1 - window) duration``;
* ``decay_rate``: minus the slope of the least-squares line through
  ``log env(t)`` over the later half of the decaying part: the times before
  the late window where ``env > 10 steady_max`` (the decay down to ten times
  the noise floor), without their first half, where the estimates of the
  deeper hops are still filling in (NaN with fewer than three samples);
* ``settling_time``: first ``t`` with ``env(t) <= tolerance |e(0)|`` (NaN if
  never);
* ``d_sup`` / ``w_sup``: realised ``||d||_inf``, ``||w||_inf``;
* ``initial_error``: ``|e(0)|``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import DesignError, InvalidInputError, NotDetectableError

if TYPE_CHECKING:
    from ..model import Scenario
    from .initial import RunStarts

__all__ = ["RUN_FIELDS", "STATUSES", "certify_point", "classify", "point_scenario",
           "simulate_chunk", "summarise"]

Array = NDArray[np.float64]

#: ``"ok"``, then the failures in the order a point meets them
STATUSES = ("ok", "invalid", "not-detectable", "design-error", "error")

#: per-run summaries returned by :func:`simulate_chunk` (besides ``error_norm``, ``seed``)
RUN_FIELDS = ("steady_mean", "steady_max", "decay_rate", "settling_time", "d_sup", "w_sup",
              "initial_error")

#: point constants returned by :func:`certify_point`
POINT_FIELDS = ("certified_rate", "requested_rate", "kappa", "gamma_c", "gamma_d")

#: records per period of the fine grid the summaries are computed on
FINE_PER_PERIOD = 20


def classify(err: BaseException) -> tuple[str, str]:
    """Status and reason of a failure.

    Examples
    --------
    >>> classify(InvalidInputError("`x` must be > 0"))
    ('invalid', '`x` must be > 0')
    >>> classify(ZeroDivisionError("division by zero"))
    ('error', 'ZeroDivisionError: division by zero')
    """
    if isinstance(err, NotDetectableError):
        return "not-detectable", str(err)
    if isinstance(err, DesignError):
        return "design-error", str(err)
    if isinstance(err, InvalidInputError):
        return "invalid", str(err)
    return "error", f"{type(err).__name__}: {err}"


def _text(s: str) -> NDArray[np.str_]:
    return np.array(s, dtype=str)


@contextmanager
def _notes() -> Iterator[list[str]]:
    """Collect the warnings of a block as unique strings."""
    out: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield out
        finally:
            out.extend(dict.fromkeys(str(w.message) for w in caught))


def _guarded(fn: Callable[[], dict[str, Any]], failed: Callable[[str, str], dict[str, Any]],
             ) -> dict[str, Any]:
    notes: list[str] = []
    try:
        with _notes() as notes:
            out = fn()
    except (MemoryError, OSError):
        raise
    except Exception as err:  # deterministic: record it, do not retry
        out = failed(*classify(err))
    notes = list(dict.fromkeys([*out.pop("design_notes", ()), *notes]))  # the design's own
    out["notes"] = _text("\n".join(notes))
    return out


def point_scenario(base: dict[str, Any], assignments: Sequence[str], source: str) -> Scenario:
    """The scenario of one sweep point: the base file's data with the point's ``--set`` values."""
    from ..io.scenario import parse_scenario

    return parse_scenario(base, source, overrides=list(assignments))


def certify_point(base: dict[str, Any], assignments: Sequence[str], source: str,
                  ) -> dict[str, Any]:
    """Design and certify one point.

    Parameters
    ----------
    base : dict
        The sweep's base scenario data.
    assignments : sequence of str
        The point's ``path=value`` overrides.
    source : str
        Scenario name for the messages.

    Returns
    -------
    dict
        ``certified_rate``, ``requested_rate``, ``kappa``, ``gamma_c``,
        ``gamma_d`` (0-d float arrays, NaN on failure), ``status``, ``reason``,
        ``notes`` (0-d string arrays).
    """
    def work() -> dict[str, Any]:
        from ..certificate import certify
        from ..gains import design

        sc = point_scenario(base, assignments, source)
        obs = design(sc)
        cert = certify(obs)
        vals = (cert.rate, cert.requested_rate, cert.kappa, cert.gamma_c, cert.gamma_d)
        out: dict[str, Any] = {k: np.array(float(v)) for k, v in zip(POINT_FIELDS, vals,
                                                                      strict=True)}
        out.update(status=_text("ok"), reason=_text(""), design_notes=obs.notes)
        return out

    def failed(status: str, reason: str) -> dict[str, Any]:
        out: dict[str, Any] = {k: np.array(math.nan) for k in POINT_FIELDS}
        out.update(status=_text(status), reason=_text(reason))
        return out

    return _guarded(work, failed)


def simulate_chunk(base: dict[str, Any], assignments: Sequence[str], source: str, seed0: int,
                   runs: int, grid: Array, window: float, tolerance: float,
                   starts: RunStarts | None = None) -> dict[str, Any]:
    """Simulate runs ``seed0 .. seed0 + runs - 1`` of one point and reduce them.

    Parameters
    ----------
    base, assignments, source
        As for :func:`certify_point`.
    seed0 : int
        Seed of the first run of the chunk.
    runs : int
        Runs in the chunk.
    grid : ndarray, shape (S,)
        Common output times (those after the point's duration give NaN).
    window : float
        Late window as a fraction of the duration.
    tolerance : float
        Settling threshold relative to ``|e(0)|``.
    starts : RunStarts, optional
        Per-run initial states of these runs (its file part cut to them:
        :meth:`RunStarts.rows`); default the point's ``x0`` and ``xhat0``.

    Returns
    -------
    dict
        ``error_norm`` ``(runs, S)``, ``seed`` ``(runs,)`` and the
        :data:`RUN_FIELDS` ``(runs,)``, plus ``status``, ``reason``, ``notes``.
    """
    grid = np.asarray(grid, dtype=float)
    seeds = seed0 + np.arange(runs, dtype=np.int64)

    def work() -> dict[str, Any]:
        from ..gains import design
        from ..simulation import simulate
        from ..simulation.settings import resolve_settings

        sc = point_scenario(base, assignments, source)
        obs = design(sc)
        # the simulator's own resolution (defaults and every rule), not the raw section
        spec, T = resolve_settings(sc).spec, sc.network.period
        mine = grid[grid <= spec.duration * (1 + 1e-12)]
        h = T / FINE_PER_PERIOD
        fine = np.arange(math.floor(spec.duration / h + 1e-9) + 1) * h
        times = np.union1d(np.minimum(np.r_[fine, spec.duration], spec.duration), mine)

        if starts is None:
            X0 = XH0 = None
        else:
            xhat0 = np.zeros((sc.p, sc.n)) if spec.xhat0 is None else spec.xhat0
            starts.check(sc.n, sc.p, runs)
            X0, XH0 = starts.starts(spec.x0, xhat0, seeds)

        def one(seed: int, k: int, j: int) -> list[dict[str, Array]]:
            # deterministic: the numbers must not depend on how the runs are chunked
            per_run: dict[str, Any] = {} if X0 is None or XH0 is None else \
                {"x0": X0[j:j + k], "xhat0": XH0[j:j + k]}
            traj = simulate(sc, obs, runs=k, seed=int(seed), sample_times=times,
                            record="samples", deterministic=True, **per_run)
            err = traj.stacked_error_norm                       # (k, K)
            stats = summarise(traj.t, err, spec.duration, window, tolerance)
            stats["d_sup"] = np.asarray(traj.d_sup, dtype=float)
            stats["w_sup"] = np.asarray(traj.w_sup, dtype=float)
            stats["error_norm"] = _on_grid(traj.t, err, grid, mine.size, T)
            return [stats]

        if spec.timing.jitter > 0:  # own jump times per run: simulate() cannot batch them
            parts = [s for r in range(runs) for s in one(int(seeds[r]), 1, r)]
        else:
            parts = one(int(seed0), runs, 0)
        out: dict[str, Any] = {k: np.concatenate([p[k] for p in parts])
                               for k in ("error_norm", *RUN_FIELDS)}
        out.update(seed=seeds, status=_text("ok"), reason=_text(""), design_notes=obs.notes)
        return out

    def failed(status: str, reason: str) -> dict[str, Any]:
        out: dict[str, Any] = {k: np.full(runs, math.nan) for k in RUN_FIELDS}
        out.update(error_norm=np.full((runs, grid.size), math.nan), seed=seeds,
                   status=_text(status), reason=_text(reason))
        return out

    return _guarded(work, failed)


def _on_grid(t: Array, err: Array, grid: Array, valid: int, period: float) -> Array:
    """Values at the grid times (after the jump where one coincides); NaN past the end."""
    out = np.full((err.shape[0], grid.size), math.nan)
    idx = np.searchsorted(t, grid[:valid] + 1e-9 * period, side="right") - 1
    out[:, :valid] = err[:, np.clip(idx, 0, t.size - 1)]
    return out


def summarise(t: Array, err: Array, duration: float, window: float,
              tolerance: float) -> dict[str, Array]:
    """Per-run summaries of error norms ``err`` ``(R, K)`` recorded at ``t`` ``(K,)``.

    See the module notes for the definitions.

    Examples
    --------
    >>> t = np.linspace(0.0, 10.0, 101)
    >>> s = summarise(t, np.exp(-2.0 * t)[None, :], 10.0, 0.2, 0.01)
    >>> round(float(s["decay_rate"][0]), 6), round(float(s["settling_time"][0]), 1)
    (2.0, 2.4)
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    R = err.shape[0]
    late = t >= (1.0 - window) * duration * (1 - 1e-12)
    last = np.r_[t[1:] != t[:-1], True]  # one record per time (after a jump)
    env = np.maximum.accumulate(err[:, ::-1], axis=1)[:, ::-1]
    steady_max = err[:, late].max(axis=1) if late.any() else np.full(R, math.nan)
    # one row at a time: a mean over axis 1 of several rows may sum in another order than
    # that of one row, and a run's numbers must not depend on the runs beside it
    steady_mean = np.array([row.mean() for row in err[:, late & last]]) \
        if (late & last).any() else np.full(R, math.nan)
    e0 = err[:, 0]
    settled = env <= (tolerance * e0)[:, None]
    first = np.argmax(settled, axis=1)
    settling = np.where(settled.any(axis=1), t[first], math.nan)
    rate = np.full(R, math.nan)
    for r in range(R):
        decaying = last & ~late & (env[r] > 10.0 * steady_max[r]) & (env[r] > 0)
        if not decaying.any():
            continue
        ts = t[decaying]
        m = decaying & (t >= 0.5 * (ts[0] + ts[-1]))  # skip the start: hops still filling in
        if np.count_nonzero(m) >= 3 and np.ptp(t[m]) > 0:
            rate[r] = -np.polyfit(t[m], np.log(env[r, m]), 1)[0]
    return {"steady_mean": steady_mean, "steady_max": steady_max, "decay_rate": rate,
            "settling_time": settling, "initial_error": e0}
