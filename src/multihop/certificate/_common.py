"""Pieces shared by the rungs: the grid of flows, rigorous inflation, agent-major order."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics

Array = NDArray[np.float64]



@dataclass(frozen=True)
class FlowGrid:
    """Per-agent flows ``E_s`` on ``s_j = j T / grid`` and the inflation between points.

    ``E``: ``(grid + 1, p, n, n)``; ``phi``: ``sup_{δ <= h} |E_δ|`` (max over agents);
    ``perm``: agent-major order of the ``eps`` coordinates.
    """

    s: Array
    E: Array
    phi: float
    h: float
    perm: NDArray[np.int64]

    @property
    def grid(self) -> int:
        return int(self.s.size - 1)

    def apply(self, Y: Array) -> Array:
        """``E_{s_j} Y`` for every grid point: ``Y`` (ne, m) agent-major -> (grid+1, ne, m)."""
        K, p, n, _ = self.E.shape
        Yb = Y.reshape(p, n, Y.shape[-1])
        return np.matmul(self.E, Yb[None]).reshape(K, p * n, Y.shape[-1])

    def apply_stack(self, Z: Array) -> Array:
        """``E_{s_j} Z_c`` for a stack ``Z`` (c, ne, m) -> (grid+1, c, ne, m)."""
        K, p, n, _ = self.E.shape
        c, ne, m = Z.shape
        out = np.matmul(self.E[:, None], Z.reshape(1, c, p, n, m))
        return out.reshape(K, c, ne, m)

    def apply_one(self, j: int, Y: Array) -> Array:
        """``E_{s_j} Y`` for one grid point."""
        _, p, n, _ = self.E.shape
        return np.matmul(self.E[j], Y.reshape(p, n, Y.shape[-1])).reshape(p * n, Y.shape[-1])


def between(fg: FlowGrid, v: Array, a: Array | None) -> Array:
    """Bounds on ``sup`` over each grid cell of a sum of norms ``sum_k |E_s Y_k|``.

    ``v[j] = sum_k |E_{s_j} Y_k|`` at the ``grid + 1`` points (any trailing axes),
    ``a[j] = sum_k |A_eps^2 E_{s_j} Y_k|`` or ``None``. On ``[s_j, s_{j+1}]``,
    ``E_s Y = E_{s - s_j} Z`` with ``Z = E_{s_j} Y``: at most ``phi |Z|``; and
    ``E_{s_j + σ} Z`` is the linear interpolation of its end values up to
    ``h^2 / 8 sup|(E_σ Z)''| <= h^2 / 8 phi |A_eps^2 Z|``, a sum of norms of affine
    functions is convex (largest at an end): at most
    ``max(v_j, v_{j+1}) + h^2 / 8 phi a_j``. The smaller is returned, ``(grid, ...)``.
    The second wins when ``phi`` is large because the flow is very non-normal
    (large gains): the transient of a short step is in directions that
    ``E_{s_j} Y`` does not occupy.
    """
    out = fg.phi * v[:-1]
    if a is not None:
        out = np.minimum(out, np.maximum(v[:-1], v[1:]) + fg.h**2 / 8 * fg.phi * a[:-1])
    return out * (1 + 1e-12)


def flow_grid(ed: ErrorDynamics, grid: int, times: Array | None = None) -> FlowGrid:
    """Build the :class:`FlowGrid` of ``ed`` with ``grid`` cells per period."""
    T = ed.design.period
    s = np.linspace(0.0, T, grid + 1) if times is None else times
    h = T / grid
    E = ed.agent_flows(s)
    phi = float(sup_flow_norm(ed.agent_flow, h).max(initial=1.0))
    perm = np.asarray(ed.agent_order).reshape(-1)
    return FlowGrid(s, E, phi, h, perm)


def norm(X: Array) -> float:
    """Rigorous (rounded-up) spectral norm of one matrix."""
    return float(spectral_norms(X))


def cheap_norm(X: Array) -> float:
    """``sqrt(|X|_1 |X|_inf) >= |X|_2``: an upper bound in ``O(size)``."""
    if X.size == 0:
        return 0.0
    A = np.abs(X)
    return math.sqrt(float(A.sum(axis=0).max()) * float(A.sum(axis=1).max())) * (1 + 1e-12)


def row_block_norms(X: Array, p: int) -> Array:
    """Spectral norms of the ``p`` agent row blocks of ``X`` (agent-major rows)."""
    n = X.shape[0] // p
    return spectral_norms(X.reshape(p, n, X.shape[-1]))
