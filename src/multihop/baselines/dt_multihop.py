"""``dt-multihop``: the discrete-time multi-hop observer (del Nozal et al., Automatica 2019).

The seed paper's predecessor runs on the *sampled* plant
``x_{k+1} = A_T x_k``, ``A_T = e^{AT}``, ``y_i(k) = C_i x_k``: one update per
exchange, using only the samples ``y_i(kT)``.

Decomposition
-------------
The hop iteration of :mod:`multihop.decomposition` applied to the pairs
``(C_i, A_T)``: ``O_{i,0} = obs(C_i, A_T)``, ``O_{i,r} = O_{i,r-1} + sum_j O_{j,r-1}``;
``l_i`` is the first hop at which every eigenvalue ``mu`` of ``A_T`` left
unobservable has ``|mu| < e^{-alpha T}`` (discrete collective
alpha-detectability).

Pathological sampling: ``obs(C_i, e^{AT})`` is smaller than ``obs(C_i, A)``
when two eigenvalues ``lambda != lambda'`` seen by agent ``i`` have
``e^{lambda T} = e^{lambda' T}`` (``(lambda - lambda') T in 2 pi j Z``); e.g. the
paper's oscillators at ``+-j`` and ``+-2j`` for ``T = pi`` (and ``pi/2`` for the
second). Every such agent is listed (:attr:`DTMultiHop.pathological`). The
network may still restore observability through more hops (then the observer
is designable, with larger ``l_i``); when it does not, the method is
infeasible and reports the modes it cannot see.

Observer (predictor form)
-------------------------
At exchange ``k``, with messages ``xhat_j + w_ij``,

    xhat_i(kT+) = xhat_i + W_{i,0} L_i (y_i - C_i xhat_i)
                  + sum_{j in N_i} G_ij (xhat_j + w_ij - xhat_i),
    G_ij = sum_{r=1}^{l_i} W_{i,r} N_{i,j,r} W_{j,r-1}^T,

and ``xhat_i(t) = e^{A (t - kT)} xhat_i(kT+)`` in between, so that
``xhat_i((k+1)T-) = A_T xhat_i(kT+)``. In the coordinates ``W_{i,r}^T e_i`` the
error's diagonal blocks are ``E_0 - L'_i C_i W_{i,0}`` (``E_r = W_{i,r}^T A_T W_{i,r}``,
``L'_i = E_0 L_i``) and ``E_r (I - [N_{i,j,r}]_j Cbar_{i,r})``, the blocks of the hybrid
observer's Property 1 with ``expm(W^T A W T)`` replaced by ``E_r``.

Rate-matched tuning: the local poles are the images ``e^{lambda T}`` of the
hybrid observer's local poles (``local_abscissa (1 + 0.2 q / n_{i,0})``),
placed by :func:`scipy.signal.place_poles`; the consensus targets are the
scenario's family (``design.consensus``) at its radius, with the minimum-norm
gains ``[N_{i,j,r}]_j = (I - E_r^{-1} Gamma) Cbar^+`` of :mod:`multihop.gains`.
Then the error dynamics over one period has spectral radius ``e^{-alpha T}``
with the paper's targets (checked in the tests).

Messages: per edge ``j -> i`` and round, the ``sum_r n_{j,r-1}`` floats
``W_{j,r-1}^T xhat_j`` that ``G_ij`` uses.

References
----------
Á. R. del Nozal, P. Millán, L. Orihuela, A. Seuret, L. Zaccarian,
"Distributed estimation based on multi-hop subspace decomposition",
Automatica 99 (2019) 213-220.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..decomposition import iterate_hops  # the same hop iteration, on (C_i, e^{AT})
from ..gains import consensus_target, resolve_targets
from ..model import Plant
from ..subspaces import DEFAULT_RTOL, complement, observable_subspace
from . import imperfect
from ._common import (
    MethodRun,
    Problem,
    Realisation,
    Traffic,
    exchange_update,
    march,
    per_period_rate,
    spectral_radius,
)

__all__ = ["DTMultiHop", "design_dt", "run"]

Array = NDArray[np.float64]

NAME = "dt-multihop"

#: relative margin of the discrete detectability test |mu| < e^{-alpha T}
RADIUS_RTOL = 1e-9


@dataclass(frozen=True)
class DTMultiHop:
    """A discrete-time multi-hop design (or why there is none).

    Attributes
    ----------
    feasible : bool
    reason : str or None
        Why not feasible.
    pathological : tuple of str
        Agents whose sampled pair ``(C_i, e^{AT})`` observes less than ``(C_i, A)``.
    hops : tuple of int
        ``l_i`` (empty when infeasible).
    M : tuple of ndarray
        ``W_{i,0} L_i`` per agent, shapes ``(n, m_i)``.
    G : ndarray, shape (E, n, n)
        Consensus gains per edge (problem edge order).
    floats : tuple of int
        Floats per message, per edge.
    radius : float
        Spectral radius of the error dynamics over one period (``nan`` if infeasible).
    """

    feasible: bool
    reason: str | None
    pathological: tuple[str, ...]
    hops: tuple[int, ...]
    M: tuple[Array, ...]
    G: Array
    floats: tuple[int, ...]
    radius: float


def _local_gain(E0: Array, Ct: Array, poles: list[float]) -> Array:
    """``L`` with ``eig(E0 - E0 L Ct)`` at ``poles`` (rows of ``Ct`` compressed first)."""
    n0 = E0.shape[0]
    U, s, _ = sla.svd(Ct, full_matrices=False)
    k = int(np.sum(s > 1e-9 * (s[0] if s.size else 1.0)))
    Uk = U[:, :k]
    Cr = Uk.T @ Ct
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import scipy.signal as ssig  # here: importing it costs ~0.5 s at startup

            Lp = ssig.place_poles(E0.T, Cr.T, np.asarray(poles)).gain_matrix.T
    except (ValueError, np.linalg.LinAlgError):
        P = sla.solve_discrete_are(E0.T, Cr.T, np.eye(n0), np.eye(k))
        Lp = E0 @ P @ Cr.T @ np.linalg.inv(Cr @ P @ Cr.T + np.eye(k))
    return np.linalg.solve(E0, Lp) @ Uk.T


def design_dt(pb: Problem, *, rtol: float = DEFAULT_RTOL) -> DTMultiHop:
    """Decompose ``(C_i, e^{AT})`` and design the gains; infeasible designs say why.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> from multihop.baselines._common import build_problem, with_period
    >>> from multihop.simulation import Overrides
    >>> sc = example_scenario("paper", ["design.consensus=paper"])
    >>> d = design_dt(build_problem(sc, 1, Overrides(duration=0.2)))
    >>> pi = design_dt(build_problem(with_period(sc, math.pi), 1,
    ...                              Overrides(duration=7.0, hold_step=math.pi / 100)))
    >>> d.feasible, d.hops, round(d.radius, 6) == round(math.exp(-0.1), 6)
    (True, (1, 2, 1, 2), True)
    >>> pi.pathological, pi.hops      # each agent sees one state; the ring restores the rest
    (('1', '2', '3', '4'), (3, 3, 3, 3))
    """
    sc = pb.scenario
    A, T, n, p = sc.plant.A, pb.period, sc.n, sc.p
    spec = resolve_targets(sc.design, T)
    alpha = spec.rate
    Ad = sla.expm(A * T)
    bound = math.exp(-alpha * T)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        patho = []
        for ag in sc.agents:
            Qc, _ = observable_subspace(ag.C, A, rtol=rtol, what="continuous")
            Qd, _ = observable_subspace(ag.C, Ad, rtol=rtol, what="sampled")
            if Qd.shape[1] < Qc.shape[1]:
                patho.append(ag.name)
        st = iterate_hops(sc.replace(plant=Plant(Ad)), rtol)
    notes = sorted({str(w.message) for w in caught})
    empty = DTMultiHop(False, None, tuple(patho), (), (), np.zeros((0, n, n)), (), math.nan)

    def ok(eigs: NDArray[np.complex128]) -> bool:
        return not eigs.size or float(np.max(np.abs(eigs))) < bound * (1 - RADIUS_RTOL)

    failing = []
    for ag, us in zip(sc.agents, st.unobs, strict=True):
        if not any(ok(u) for u in us):
            mods = ", ".join(f"{abs(z):.4g}" for z in us[-1] if abs(z) >= bound)
            failing.append(f"agent {ag.name!r} cannot see modes of e^(AT) with |mu| = {mods}")
    if failing:
        why = (f"not collectively detectable on the sampled pairs (C_i, e^(AT)) at T = {T:g}"
               f" for rate {alpha:g} (needs |mu| < e^(-rate T) = {bound:.4g}): "
               + "; ".join(failing))
        if patho:
            why += (f". Pathological sampling: (C_i, e^(AT)) loses observability for agents"
                    f" {', '.join(repr(a) for a in patho)}")
        return DTMultiHop(False, why + (f" [{'; '.join(notes)}]" if notes else ""),
                          empty.pathological, (), (), empty.G, (), math.nan)
    hops = tuple(next(r for r, u in enumerate(us) if ok(u)) for us in st.unobs)
    W = []
    for i in range(p):
        Ws = list(st.W[i][: hops[i] + 1])
        Ws.append(complement(np.hstack(Ws)))
        W.append(Ws)
    M = []
    for i, ag in enumerate(sc.agents):
        W0 = W[i][0]
        n0 = W0.shape[1]
        if n0 == 0:
            M.append(np.zeros((n, ag.m)))
            continue
        E0 = W0.T @ Ad @ W0
        poles = [math.exp(spec.local_abscissa * (1 + 0.2 * q / n0) * T) for q in range(n0)]
        M.append(W0 @ _local_gain(E0, ag.C @ W0, poles))
    pos = {(int(i), int(j)): e for e, (i, j) in enumerate(zip(pb.receivers, pb.senders,
                                                              strict=True))}
    G = np.zeros((len(pos), n, n))
    floats = [0] * len(pos)
    for i in range(p):
        for r in range(1, hops[i] + 1):
            Wr = W[i][r]
            nr = Wr.shape[1]
            if nr == 0:
                continue
            nbrs = [j for j in sc.in_neighbours[i] if W[j][r - 1].shape[1] > 0]
            Cbar = np.vstack([W[j][r - 1].T @ Wr for j in nbrs])
            E = Wr.T @ Ad @ Wr
            Gam = consensus_target(spec.consensus, E, spec.consensus_radius, r, bound)  # type: ignore[arg-type]  # resolved: never None here (model.py types it Optional)
            Nst = (np.eye(nr) - np.linalg.solve(E, Gam)) @ np.linalg.pinv(Cbar)
            c = 0
            for j in nbrs:
                nj = W[j][r - 1].shape[1]
                G[pos[i, j]] += Wr @ Nst[:, c:c + nj] @ W[j][r - 1].T
                floats[pos[i, j]] += nj
                c += nj
    dt = DTMultiHop(True, None, tuple(patho), hops, tuple(M), G, tuple(floats), math.nan)
    rho = spectral_radius(error_matrix(pb, dt))
    return DTMultiHop(True, None, tuple(patho), hops, tuple(M), G, tuple(floats), rho)


def error_matrix(pb: Problem, dt: DTMultiHop) -> Array:
    """``Phi`` with ``col_i e_i((k+1)T-) = Phi col_i e_i(kT-)`` without disturbances."""
    sc = pb.scenario
    n, p = sc.n, sc.p
    Ad = sla.expm(sc.plant.A * pb.period)
    B = np.zeros((p * n, p * n))
    for i in range(p):
        B[i * n:(i + 1) * n, i * n:(i + 1) * n] = np.eye(n) - dt.M[i] @ sc.agents[i].C
    for e, (i, j) in enumerate(zip(pb.receivers, pb.senders, strict=True)):
        B[i * n:(i + 1) * n, i * n:(i + 1) * n] -= dt.G[e]
        B[i * n:(i + 1) * n, j * n:(j + 1) * n] += dt.G[e]
    return np.kron(np.eye(p), Ad) @ B


def _simulate(pb: Problem, dt: DTMultiHop, real: Realisation) -> Array:
    sc = pb.scenario
    Phi = sla.expm(sc.plant.A * pb.hold_step)

    def exchange(xh: Array, g: int, r: int) -> Array:
        return exchange_update(pb, real, xh, g, r, dt.M, dt.G)

    xh0 = np.broadcast_to(pb.xhat0, (real.runs, *pb.xhat0.shape))
    if pb.schedule is not None:        # jitter or delay: each agent at its own instants
        return imperfect.consensus(pb, real, xh0, lambda k: dt.M, lambda k: dt.G)
    return march(pb, real, xh0, lambda xh, g: xh @ Phi.T, exchange)


def run(pb: Problem) -> MethodRun:
    """Design and run the observer; an infeasible design gives no error series."""
    dt = design_dt(pb)
    diag = {"pathological_agents": list(dt.pathological), "hops": list(dt.hops),
            "radius": dt.radius, "target_radius": math.exp(-pb.scenario.design.rate
                                                           * pb.period)}
    if not dt.feasible:
        return MethodRun(NAME, None, None, Traffic(None, None, None), False, dt.reason,
                         diag)
    stable = dt.radius < 1
    return MethodRun(
        NAME, _simulate(pb, dt, pb.noisy), _simulate(pb, dt, pb.nominal),
        Traffic.periodic(list(dt.floats), pb.period), bool(stable),
        None if stable else f"error dynamics has spectral radius {dt.radius:.4g} >= 1", diag,
        per_period_rate(dt.radius, pb.period))
