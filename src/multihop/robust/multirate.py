"""``kappa`` from bounds that are sums of ``t^m e^{-lambda_c t}`` over a few rates.

Why
---
A weighted sup norm with one weight loses the fact that most blocks decay
much faster than the certified rate (hop 0 under large local gains, high
hops under graded consensus radii), and a chain of ``k`` blocks then costs
``k`` factors ``1 / (1 - rho)``. Here every block ``a`` gets a weight
``lambda_a`` (at most what its norm allows, :func:`.contraction.block_limit`),
quantised to a few rates ``Lambda = {lambda_1 < ... < lambda_q}``, and its
bound is

    |x_a(t)| <= sum_{c, m} c_{a,c,m} t^m / m! e^{-lambda_c t}.

Transfer of one component ``(c, m)`` of an input block ``b`` into block ``a``
(its transitions, at a weight ``w <= lambda_a``, bounded by ``C_a(w)``, their
sum by ``S_a(w)``; ``g``, ``phi`` the jump and flow couplings at that weight,
:mod:`.comparison`):

* ``lambda_c <= lambda_a``: it stays in component ``c`` (at ``w = lambda_c``):
  times ``psi S g + phi`` when ``S`` is small, else it gains one degree:
  ``sum_{t_l <= t} t_l^m / m! <= t^m / m! + t^{m+1} / ((m+1)! tau_min)``;
* ``lambda_c > lambda_a``: in ``a``'s weight it decays by ``e^{-nu t}``,
  ``nu = lambda_c - lambda_a``, and enters ``(c_a, 0)`` with
  ``psi min(S s_m, C (2 s_m + nu^{-(m+1)} / tau_min)) g + phi s_m``,
  ``s_m = sup_t t^m e^{-nu t} / m!`` (a unimodal summand over jumps
  ``tau_min`` apart).

The initial error enters ``(c_a, 0)`` with ``K_a``. Finally
``kappa <= |sum_{c,m} s_m(lambda_c - rate) M_{c,m}|_2``, ``M_{c,m}`` the
non-negative map from ``|x_a(0)|`` to the coefficients (each term's sup over
``t`` taken separately; Schur's test on a sparse triangular system of size
``blocks x q x (depth + 1)``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve_triangular

from ..exceptions import CertificateError
from .blocks import Block
from .comparison import _schur, comparison
from .contraction import block_model
from .spec import Imperfections

__all__ = ["multirate_kappa", "multirate_kappa_q"]

Array = NDArray[np.float64]

#: the numbers of distinct rates tried (the best result is kept): one common weight
#: suits long chains of fast blocks, several suit a slow block feeding slow blocks
RATE_COUNTS = (1, 4)
#: weights are capped at ``rate + cap / T`` for each of these caps (the best is kept)
CAPS = (0.1, 0.25, 1.0)


def _smax(m: int, nu: float) -> float:
    """``sup_{t >= 0} t^m e^{-nu t} / m! = (m / (e nu))^m / m!``."""
    return 1.0 if m == 0 else (m / (math.e * nu)) ** m / math.factorial(m)


def _rates(lam: Array, rate: float, q: int) -> Array:
    """At most ``q`` rates: every block weight rounded down to one of them."""
    u = np.unique(lam)
    if u.size <= q:
        return u
    grid = np.geomspace(u[0], u[-1], q)
    grid[0] = u[0]
    return grid


def multirate_kappa(blks: list[Block], imp: Imperfections, T: float, rate: float,
                    limits: list[float], grid: int = 64,
                    counts: tuple[int, ...] = RATE_COUNTS) -> float:
    """The best :func:`multirate_kappa_q` over ``counts`` rates."""
    cache: dict[bytes, tuple[list[Any], Any]] = {}
    return min((multirate_kappa_q(blks, imp, T, rate, limits, grid, q, cap, cache)
                for q in counts for cap in CAPS), default=math.inf)


def multirate_kappa_q(blks: list[Block], imp: Imperfections, T: float, rate: float,
                      limits: list[float], grid: int, q: int, cap: float = 1.0,
                      cache: dict[bytes, tuple[list[Any], Any]] | None = None) -> float:
    """``kappa`` at ``rate`` (``inf`` when a block norm breaks down).

    Weights are capped at ``rate + cap / T``: a weight ``w`` costs ``e^{w T}`` in
    the sup over one interval, where the flow alone need not decay.
    """
    nb = len(blks)
    if nb == 0:
        return 0.0
    top = rate + cap / T  # higher weights cost e^{weight T} over one interval
    lam = np.array([min(x * (1 - 1e-6), top) if math.isfinite(x) else top for x in limits])
    if not np.all(lam > rate):
        return math.inf
    L = _rates(lam, rate, q)
    ca = np.array([int(np.searchsorted(L, x * (1 + 1e-12), side="right") - 1) for x in lam])
    lam = L[ca]
    tau_min = T - imp.jitter
    D = max(b.hop for b in blks) + 3
    nq = L.size
    try:
        per = []
        for c in range(nq):
            w = np.minimum(L[c], lam)
            key = w.tobytes()
            if cache is None or key not in cache:
                mods = [block_model(b, imp, T, float(w[a]), target=rate)
                        for a, b in enumerate(blks)]
                got = (mods, comparison(blks, mods, imp, T, w, grid).pieces)
                if cache is not None:
                    cache[key] = got
            per.append(got if cache is None else cache[key])
    except CertificateError:
        return math.inf

    def ix(a: int, c: int, m: int) -> int:
        return (a * nq + c) * D + m

    r_: list[int] = []
    c_: list[int] = []
    v_: list[float] = []
    base = per[0][1]
    for k, (a, b) in enumerate(zip(base.rows, base.cols, strict=True)):
        for c in range(nq):
            if c <= ca[a]:
                mods, pc = per[c]
                C, S = mods[a].C, mods[a].S
                gp, f = pc.psi[a] * pc.g[k], pc.phiF[k]
                mu = L[c] - rate
                geo = math.isfinite(S) and 1 + 1 / (mu * tau_min) > S
                for m in range(D):
                    r_.append(ix(a, c, m))
                    c_.append(ix(b, c, m))
                    v_.append(gp * (S if geo else C) + f)
                    if not geo and m + 1 < D:
                        r_.append(ix(a, c, m + 1))
                        c_.append(ix(b, c, m))
                        v_.append(gp * C / tau_min)
            else:
                mods, pc = per[ca[a]]
                C, S = mods[a].C, mods[a].S
                gp, f = pc.psi[a] * pc.g[k], pc.phiF[k]
                nu = L[c] - L[ca[a]]
                for m in range(D):
                    sm = _smax(m, nu)
                    via = min(C * (2 * sm + nu ** -(m + 1) / tau_min),
                              S * sm if math.isfinite(S) else math.inf)
                    r_.append(ix(a, ca[a], 0))
                    c_.append(ix(b, c, m))
                    v_.append(gp * via + f * sm)
    n_l = nb * nq * D
    G = sp.csr_array((np.array(v_), (np.array(r_, dtype=np.int64),
                                     np.array(c_, dtype=np.int64))), shape=(n_l, n_l))
    I_G = (sp.eye_array(n_l, format="csr") - G).tocsr()
    I_Gt = I_G.T.tocsr()
    K = np.array([per[ca[a]][1].K[a] for a in range(nb)])
    start = np.array([ix(a, ca[a], 0) for a in range(nb)])
    out_w = np.array([[_smax(m, L[c] - rate) for m in range(D)] for c in range(nq)])

    def fwd(v: Array) -> Array:
        y = np.zeros(n_l)
        y[start] = K * v
        z = np.asarray(spsolve_triangular(I_G, y, lower=True)).reshape(nb, nq, D)
        return (np.maximum(z, 0.0) * out_w[None]).sum(axis=(1, 2))

    def bwd(u: Array) -> Array:
        y = u[:, None, None] * out_w[None]
        z = np.asarray(spsolve_triangular(I_Gt, y.reshape(-1), lower=False))
        return np.maximum(K * z[start], 0.0)

    # e^{rate t} |x_a(t)| <= sum_{c,m} (M_cm xi)_a s_m(lambda_c - rate) = (N xi)_a
    total = _schur(fwd, bwd, nb)
    return total * (1 + 1e-9)
