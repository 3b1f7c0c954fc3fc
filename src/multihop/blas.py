"""The BLAS thread policy of the certificates: one thread on small blocks.

The certificate rungs multiply many small matrices (``n x n`` blocks, or dense
``n p <= 1000``). BLAS threads only add contention there, and on a shared
machine they made one certificate 27x slower (390 s against 14.5 s with one
thread, back to back; issue 20). :func:`blas_threads` limits them with
threadpoolctl where the blocks are small; the user's own setting is restored
on exit.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ParamSpec, TypeVar

__all__ = ["ONE_THREAD_LIMIT", "blas_threads", "one_blas_thread"]

#: largest ``n p`` whose certificate runs its dense products on one BLAS thread
ONE_THREAD_LIMIT = 1000


@contextmanager
def blas_threads(size: int, structured: bool = False) -> Iterator[None]:
    """One BLAS thread inside a certificate on small blocks (``size <= ONE_THREAD_LIMIT``).

    The structured (sparse, block) rungs always use one thread. The
    environment variable ``MULTIHOP_BLAS_LIMIT=0`` turns the limit off (the
    benchmark of its effect uses it).

    Examples
    --------
    >>> import numpy as np
    >>> with blas_threads(16):
    ...     float(np.linalg.norm(np.eye(3)))
    1.7320508075688772
    """
    if os.environ.get("MULTIHOP_BLAS_LIMIT", "1") != "0" and (
            structured or size <= ONE_THREAD_LIMIT):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            yield
    else:
        yield


_P = ParamSpec("_P")
_R = TypeVar("_R")


def one_blas_thread(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` on one BLAS thread (computations over small blocks: see :func:`blas_threads`)."""
    @functools.wraps(fn)
    def inner(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with blas_threads(0, structured=True):
            return fn(*args, **kwargs)
    return inner
