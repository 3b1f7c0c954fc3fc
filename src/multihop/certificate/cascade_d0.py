"""The process disturbance ``d_0`` in the stacked norm: exact for ``S`` periods, compared after.

``d_0`` enters every agent at once, and a block comparison (:mod:`.cascade`)
loses twice on it: the block norms of its response are added along paths
(the cancellation in each consensus innovation ``W_{j,r-1}^T (e_j - e_i)`` is
lost), and each block is bounded with its own worst ``d_0`` although all of
them share one. Here the response to ``d_0`` over the last ``S`` periods is
kept exact, as one stacked ``(n p) x n`` matrix per cell of the period, and
only what is older goes through the comparison.

Argument (agent-major coordinates; ``x(k)`` the error just after jump ``k``,
``E_s`` the block-diagonal flow, ``M = J E_T``, ``h = T / nu``, nodes
``tau_j = j h`` of ``tau = T - u``)::

    e(NT + s) = int_0^s E_{s-u} R0 d du                          (I0)
              + sum_{k<S} E_s M^k J int_0^T E_tau R0 d du
              + E_s M^S x(N - S)                                  (tail)

* On each cell ``[tau_j, tau_{j+1}]``, ``E_tau R0`` is the linear
  interpolation of its values at the nodes up to
  ``h^2 / 8 sup|E_v| |A^2 R0|`` (``f'' = E_tau A^2 R0``); a norm of an affine
  function is convex, so its mean over the cell is at most the mean of its
  end values (the trapezoid rule with rounding up): the recent part is at most
  ``sum_{k<S} sum_j w_j |E_s M^k J E_{tau_j} R0|`` (``w = h (1/2, 1, ..., 1, 1/2)``,
  exact sparse products, spectral norms of ``(n p) x n`` matrices).
* ``s`` runs over the phases ``s_g = g T / G``, ``g = 0..G``: for ``s`` between
  two phases, ``E_s Z`` is the linear interpolation of ``E_{s_g} Z`` and
  ``E_{s_{g+1}} Z`` up to ``(T/G)^2 / 8 c |E_{s_g} Z|``, ``c = sup_v |E_v| max_i |A_i^2|``,
  and a sum of norms of affine functions is convex: the bound is
  ``max_g max(F_g, F_{g+1}) + (T/G)^2 / 8 c F_g``.
* The interpolation remainder in ``tau`` and the tail go through the
  comparison: block norms of ``x(N - S)`` are at most the comparison's ``b*``
  (all periods), those of ``M^S x`` at most ``G_r G_q^m b*`` (``S = m q + r``,
  lifted) or ``H^S b*``.

Every piece is rigorous for every ``S``; the smallest total over the ``S``
tried is kept (the recent part only grows with ``S``, so the search stops once
it alone exceeds the best total). Cost: ``S`` sparse products with
``(nu + 1) n`` columns, and ``G + 1`` batched flows and norms of that size per
period.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..blockflow import spectral_norms, sup_flow_norm
from ..errordyn import ErrorDynamics

__all__ = ["Chain", "d0_stacked"]

Array = NDArray[np.float64]

#: relative size of the phase remainder ``(T/G)^2 / 8 c`` aimed at when choosing ``G``
_PHASE_RTOL = 0.01
#: most phases per period
_MAX_PHASES = 32
#: largest dense block of propagated columns (entries) held at once; nodes are chunked
_MAX_ENTRIES = 2.0e7


@dataclass(frozen=True)
class Chain:
    """One comparison for the older part: ``psi``, ``b*`` and the block norm matrices.

    ``G[s]`` bounds the block norms of ``M^s`` for ``s = 0..q`` (``q = len(G) - 1``,
    ``G_q`` lower triangular); without lifting ``G = [I, H]``. ``b*`` bounds
    the block norms of the response to ``d_0`` after every jump; ``unit`` is
    ``|P_a^{1/2}| |J_a|_F`` per block (block norms of ``J y`` per unit of
    ``|y|``) in the chain's block norms.
    """

    psi: Array
    bstar: Array
    G: list[sp.csr_array]
    unit: Array

    def tails(self, S_max: int) -> Array:
        """``|psi o G_r G_q^m b*|`` for ``S = m q + r = 0..S_max``."""
        q = len(self.G) - 1
        out = np.empty(S_max + 1)
        w = self.bstar.copy()
        for S in range(S_max + 1):
            r = S % q
            if r == 0 and S > 0:
                w = np.asarray(self.G[q] @ w)
            v = w if r == 0 else np.asarray(self.G[r] @ w)
            out[S] = float(np.linalg.norm(self.psi * v))
        return out * (1 + 1e-10)

    def response(self) -> float:
        """``|psi o (I - G_q)^{-1} sum_{s<q} G_s unit|``: output of ``unit`` every period."""
        q = len(self.G) - 1
        r = self.unit
        nb = r.size
        x = spsolve_triangular((sp.eye_array(nb, format="csr") - self.G[q]).tocsr(),
                               sum((np.asarray(self.G[s] @ r) for s in range(q)),
                                   np.zeros(nb)), lower=True)
        return float(np.linalg.norm(self.psi * np.maximum(x, 0.0))) * (1 + 1e-10)


def d0_stacked(ed: ErrorDynamics, M: sp.csr_array, J_am: sp.csr_array, R0: Array,
               chains: list[Chain], *, cells: int = 16, max_periods: int = 400,
               tail_rtol: float = 0.01,
               progress: Callable[[float], None] | None = None) -> tuple[float, int]:
    """Bound on ``sup_t |e_{d_0}(t)| / ||d_0||_inf`` past the current period (see module notes).

    Parameters
    ----------
    ed : ErrorDynamics
    M, J_am : sparse
        Monodromy ``J E_T`` and jump, agent-major.
    R0 : ndarray, shape (n p, n)
        The ``d_0`` columns of ``R``, agent-major.
    chains : list of Chain
        Comparisons for the tail and the remainder (at least one; the smallest
        bound is used for each ``S``).
    cells : int
        Cells of the period for the input.
    max_periods : int
        Most periods propagated exactly.
    tail_rtol : float
        Stop once the tail is below this fraction of the recent part.
    progress : callable, optional
        Called with the fraction done (an estimate: the horizon is found on the way).

    Returns
    -------
    bound : float
        The recent part, the interpolation remainder and the tail (without ``I0``).
    periods : int
        The ``S`` used.
    """
    T = ed.design.period
    p, n = ed.p, ed.design.scenario.n
    A = ed.agent_flow
    A2 = np.matmul(A, A)
    h = T / cells
    # phases: (T/G)^2 / 8 c <= rtol, c = sup_{v <= T/G} |E_v| max_i |A_i^2|
    A2n = float(spectral_norms(A2).max(initial=0.0))
    G = 1
    while G < _MAX_PHASES and (T / G) ** 2 / 8 * A2n * float(
            sup_flow_norm(A, T / G).max(initial=1.0)) > _PHASE_RTOL:
        G += max(1, G // 2)
    c_ph = (T / G) ** 2 / 8 * A2n * float(sup_flow_norm(A, T / G).max(initial=1.0))
    Eg = ed.agent_flows(np.linspace(0.0, T, G + 1))           # (G + 1, p, n, n)
    # interpolation remainder in tau: T h^2 / 8 theta |A^2 R0| per period, through a chain
    theta = float(spectral_norms(ed.agent_flows(np.linspace(0.0, T, 33))).max()) * float(
        sup_flow_norm(A, T / 32).max(initial=1.0))
    A2R0 = float(spectral_norms(np.matmul(A2, R0.reshape(p, n, n)).reshape(p * n, n)))
    size = T * h**2 / 8 * theta * A2R0
    rem = size * min(ch.response() for ch in chains) if size > 0 else 0.0
    Et = ed.agent_flows(np.arange(cells + 1, dtype=np.float64) * h)  # E_{tau_j}
    w = np.full(cells + 1, h)
    w[[0, -1]] = h / 2
    tails = np.min([ch.tails(max_periods) for ch in chains], axis=0)
    chunk = max(1, int(_MAX_ENTRIES // (p * n * n)))
    F = np.zeros((max_periods, G + 1))        # F[k, g]: period k's part at phase s_g
    S_used = max_periods
    for c0 in range(0, cells + 1, chunk):
        js = np.arange(c0, min(cells + 1, c0 + chunk))
        Y = np.asarray(J_am @ np.concatenate(
            [np.matmul(Et[j], R0.reshape(p, n, n)).reshape(p * n, n) for j in js], axis=1))
        best = np.inf
        for k in range(S_used):
            Yb = Y.reshape(p, n, -1)
            for g in range(G + 1):
                Z = np.matmul(Eg[g], Yb).reshape(p * n, js.size, n).transpose(1, 0, 2)
                F[k, g] += float(w[js] @ spectral_norms(np.ascontiguousarray(Z)))
            if c0 == 0 and k + 1 < S_used:
                # choose S on the first chunk (extrapolated to all nodes)
                rec = _recent(np.sum(F[:k + 1], axis=0), c_ph) * (cells + 1) / js.size
                best = min(best, rec + tails[k + 1])
                if tails[k + 1] <= tail_rtol * rec or rec >= best * (1 - 1e-3):
                    S_used = k + 1
            if progress is not None:
                # the horizon is known after the first chunk; before, a geometric guess
                est = S_used if c0 else max(2 * (k + 1), 16)
                progress(min(0.99, (c0 + js.size * min(1.0, (k + 1) / est)) / (cells + 1)))
            if k + 1 >= S_used:
                break
            Y = np.asarray(M @ Y)
    cum = np.cumsum(F[:S_used], axis=0)
    total = np.array([_recent(cum[S - 1], c_ph) for S in range(1, S_used + 1)]) \
        + tails[1:S_used + 1]
    i = int(np.argmin(total))
    return float(total[i] + rem) * (1 + 1e-10), i + 1


def _recent(c: Array, c_ph: float) -> float:
    """``max_g max(F_g, F_{g+1}) + c_ph F_g`` for cumulated ``F`` (G + 1,)."""
    return float(np.max(np.maximum(c[:-1], c[1:]) + c_ph * c[:-1]))
