"""Batches of runs: chunks within a memory bound, their concatenation, a progress bar.

A batch of ``runs`` is simulated in chunks of :func:`chunk_runs` runs, one
after the other (run ``r`` keeps the seed ``seed + r`` whatever the chunking);
the working memory of a chunk (state, temporaries and the noise blocks the
streams draw ahead) stays under :data:`CHUNK_BYTES`, and the chunks' records
are concatenated (:func:`concat_runs`). User arrays with a leading ``runs`` axis
are split with the runs (:func:`runs_slice`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .engine import ObserverMatrices
from .settings import Source
from .trajectory import Trajectory

__all__ = ["CHUNK_BYTES", "ProgressBar", "chunk_runs", "concat_runs", "runs_slice"]

#: working memory one chunk of runs may take (bytes), records not counted
CHUNK_BYTES = 512 * 1024**2


def chunk_runs(mats: ObserverMatrices, periods: float, runs: int,
               budget: int | None = None) -> int:
    """Runs per chunk so that one chunk's working memory stays under ``budget`` bytes.

    Per run: the noise blocks drawn ahead (:data:`~.disturbances.CHUNK` hold steps of
    ``d_0, d_i`` and exchange rounds of ``w, loss``, twice while a block is stacked),
    about 16 copies of the state and of the gathered messages (temporaries of a step),
    up to 32 hold values kept for ``sup |d|``, and the run's generators; once per chunk,
    the temporaries of drawing one run's block. Records are the result and not counted.

    Examples
    --------
    >>> from multihop import design, examples
    >>> mats = ObserverMatrices.from_design(design(examples.paper()))
    >>> chunk_runs(mats, 100, 10_000) <= 10_000, chunk_runs(mats, 100, 3)
    (True, 3)
    """
    from .disturbances import CHUNK

    n, p, E, m = mats.n, mats.p, mats.edges, mats.B.shape[2]
    blocks = CHUNK * (n + p * m + E * n + E)            # d_0, d_i, w, loss: one block each
    states = 16 * (4 * p + E + 1) * n                   # temporaries of a step and a jump
    holds = 3 * 32 * (n + p * m)                        # hold values stacked for sup |d|
    per_run = 8 * (2 * blocks + states + holds) + 16 * 1024   # + the run's generators
    fixed = 8 * 4 * CHUNK * max(E * n, p * m, n)        # one run's draw, while it is drawn
    limit = (CHUNK_BYTES if budget is None else budget) - fixed
    return max(1, min(runs, limit // max(per_run, 1)))


class ProgressBar:
    """A rich progress bar over the period windows of every chunk (or nothing)."""

    def __init__(self, show: bool, total: float) -> None:
        self.show, self.total, self.done = show, int(total), 0
        self._progress: Any = None
        self._task: Any = None
        self._step = max(1, self.total // 200)

    def __enter__(self) -> ProgressBar:
        if self.show:
            from rich.progress import Progress

            self._progress = Progress(transient=True)
            self._progress.__enter__()
            self._task = self._progress.add_task("simulating", total=self.total)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

    def __call__(self, k: int) -> None:
        if self._progress is not None and k % self._step == 0:
            self._progress.update(self._task, completed=self.done + k)

    def chunk_done(self, windows: int) -> None:
        """Advance the base count after one chunk."""
        self.done += windows


def concat_runs(parts: list[Trajectory], seed: int) -> Trajectory:
    """One batched trajectory of the chunks' trajectories (run ``r`` = seed ``seed + r``)."""
    def cat(name: str) -> Any:
        return np.concatenate([np.asarray(getattr(t, name)) for t in parts])

    first = parts[0]
    x = np.concatenate([t.x for t in parts])
    xh = np.concatenate([t.xhat for t in parts])
    return Trajectory(first.t, first.j, x, xh, first.jump_times, first.scenario, first.design,
                      seed, cat("d_sup"), cat("w_sup"), first.messages_sent,
                      cat("messages_delivered"),
                      max(t.discretisations for t in parts), first.record, first.notes)


def runs_slice(source: Source, dims: Sequence[int], width: int, first: int,
                runs: int) -> Source:
    """Rows ``first:first + runs`` of a user array with a leading ``runs`` axis (chunks)."""
    if not isinstance(source, np.ndarray):
        return source
    nd = source.ndim
    if nd in (3, 4) and source.shape[-2:] == (len(dims), width) \
            and all(d == width for d in dims):
        nd -= 1
    if nd == 3 and source.shape[0] >= first + runs and (first or source.shape[0] != runs):
        return source[first:first + runs]
    return source
