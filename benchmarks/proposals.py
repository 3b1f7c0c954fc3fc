"""A proposed change to the engine, measured here side by side with the current one.

``Discretisation.flow`` applies the per-agent step maps with :func:`numpy.einsum`
(``"pab,rpb->rpa"``), whose C loop does not use BLAS: at large batches it runs at
1-3 % of the machine's matrix-product rate. :class:`MatmulDiscretisation`
computes the same products with :func:`numpy.matmul` on the runs-as-rows layout
``(p, runs, n) @ (p, n, n)`` (one BLAS ``dgemm`` per agent) and the shared input
``[x, d_0]`` as a single ``(runs, 2n) @ (2n, p n)`` product.

Not applied to :mod:`multihop.simulation.engine`, because it trades one
invariant: today run ``r`` of a batch is *bitwise* the single run with seed
``seed + r`` (``tests/test_simulation_timing.py``). With BLAS that holds only
as long as ``dgemm`` computes every output row in an order that does not depend
on the number of rows. A single row goes through ``dgemv`` (different order),
so the prototype pads single runs to two rows; with that, rows agree bitwise on
this machine's OpenBLAS kernel (checked by the benchmark, see RESULTS.md), but
other kernels (``OPENBLAS_CORETYPE``) are not guaranteed to.

:func:`patched_engine` swaps it into :func:`multihop.simulate` for one
measurement and restores the engine afterwards.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import NDArray

from multihop.simulation import Discretisation, ObserverMatrices
from multihop.simulation import plan as _plan  # where each chunk builds its Discretisation

__all__ = ["MatmulDiscretisation", "patched_engine"]

Array = NDArray[np.float64]


def _rows(M: Array, v: Array) -> Array:
    """``out[r, i] = M[i] @ v[r, i]`` as ``(p, R, b) @ (p, b, a)`` (M given transposed)."""
    return np.matmul(v.transpose(1, 0, 2), M).transpose(1, 0, 2)


class MatmulDiscretisation(Discretisation):
    """:class:`multihop.simulation.Discretisation` with BLAS products (see module notes)."""

    def __init__(self, mats: ObserverMatrices, held: bool) -> None:
        super().__init__(mats, held)
        self._blas: dict[float, tuple[Array, Array, Array, Array]] = {}

    def _transposed(self, s: float) -> tuple[Array, Array, Array, Array]:
        hit = self._blas.get(s)
        if hit is None:
            m = self.maps(s)
            c = np.ascontiguousarray
            p, n = m.Ad.shape[:2]
            hit = (c(m.Ad.transpose(0, 2, 1)),                              # (p, n, n)
                   c(m.Bu.reshape(p * n, -1).T),                            # (2n | n, p n)
                   c(m.Bdm.transpose(0, 2, 1)),                             # (p, m, n)
                   c(m.plant.T))
            if len(self._blas) > 4096:
                self._blas.pop(next(iter(self._blas)))
            self._blas[s] = hit
        return hit

    def flow(self, x: Array, xhat: Array, s: float, d0: Array | None = None,
             dm: Array | None = None) -> tuple[Array, Array]:
        """As :meth:`Discretisation.flow`, with ``numpy.matmul``."""
        AdT, BuT, BdmT, plantT = self._transposed(s)
        R = x.shape[0]
        if R == 1:  # dgemv orders its sums differently from dgemm: keep >= 2 rows
            x, xhat = np.concatenate([x, x]), np.concatenate([xhat, xhat])
            if d0 is not None:
                d0 = np.concatenate([d0, d0])
            if dm is not None:
                dm = np.concatenate([dm, dm])
        u = x
        if self.held:
            assert d0 is not None
            assert dm is not None
            u = np.concatenate([x, d0], axis=-1)
        p, n = xhat.shape[1:]
        xh = _rows(AdT, xhat)
        xh += (u @ BuT).reshape(-1, p, n)
        if self.held and dm is not None and dm.shape[-1]:
            xh += _rows(BdmT, dm)
        xn = u @ plantT
        if R == 1:
            return xn[:1], xh[:1]
        return xn, xh


@contextmanager
def patched_engine() -> Iterator[None]:
    """Within the block, :func:`multihop.simulate` uses :class:`MatmulDiscretisation`."""
    saved: Any = _plan.Discretisation
    _plan.Discretisation = MatmulDiscretisation  # type: ignore[misc]
    try:
        yield
    finally:
        _plan.Discretisation = saved
