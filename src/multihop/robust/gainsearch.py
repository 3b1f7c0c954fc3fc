"""Disturbance and noise gains reached by exact simulation (lower bounds on ``gamma_C, gamma_D``).

A certificate claims ``|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C |d|_inf +
gamma_D |w|_inf`` for every admissible schedule. From a zero error the claim
is ``sup_t |e(t)| <= gamma_C`` for every disturbance with ``|d(t)| <= 1``
(``d = (d_0, d_1, ..., d_p)``, the Euclidean norm of the whole vector at each
instant) and ``<= gamma_D`` for every communication noise whose round vector
(every edge's ``w`` of one exchange round) has norm at most 1. This module
finds such inputs and simulates them, so every value it returns is reached
by an admissible input on an admissible schedule: a lower bound on any sound
``gamma``.

**Schedules.** Each agent ``i`` exchanges at ``k T + phi_i`` with a constant
phase ``phi_i`` in ``[0, T)`` (agents with equal phases fire together, each
reading the values before any of them jumps). Under jitter ``eps > 0`` every
such schedule is admissible: from the synchronous start the timers drift to
the phases (intervals ``T + eps`` for ``phi_i / eps`` periods) and then keep
``T``; with zero input the error stays zero meanwhile, so the gains of the
phased schedule bound the certificate's from below. Phases a moment apart
(``ORDER_GAP``) realise each *firing order* of a round, the limit of small
jitter (:mod:`multihop.robust.jitterhead`). Without jitter only the
synchronous schedule is admissible.

**Rounds unpaired.** The noise bound is per *round*: the vector of every
edge's ``w`` at one round index. Without jitter a round is one instant. Under
jitter the timers also drift apart by whole periods (agent ``i`` ``m_i``
periods ahead after ``m_i T / eps`` intervals of ``T + eps``), and with
offsets ``m_i`` that differ by more than the horizon, no two agents' exchanges
within the horizon share a round index: each index's round vector holds one
agent's noise (the others' exchanges of that index lie before the horizon,
where the noise is zero, or after the output instant). So every noise with
each agent's own received noise of norm at most 1 per exchange is admissible
(``paired=False``), on the same phases, and it reaches more than the noise
paired in time: the limit of ``gamma_D`` as the jitter goes to 0 is this
unpaired gain, above the nominal one wherever two agents' noises add up at
one output instant.

**Inputs.** The error map is linear, ``e(t_f) = sum_c G_c d_c + sum_m H_m w_m``
(``d`` held on the cells of a grid, ``w_m`` the noise of the jump at point
``m``), so for an output direction ``v`` the input ``d_c = G_c^T v / |G_c^T
v|`` (and ``w`` normalised per round) maximises ``v . e(t_f)``; iterating ``v
<- e(t_f) / |e(t_f)|`` raises ``|e(t_f)|`` monotonically (a power-like ascent
of a convex function on the sphere). The adjoints ``G_c^T v`` use the step
matrices of :class:`multihop.simulation.engine.Discretisation` and
:meth:`~multihop.simulation.engine.ObserverMatrices.jump` applied to a basis;
the value reported is that of the simulator's own flow and jump driven by the
final input (``sup`` over the grid points, before and after every jump).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..exceptions import MultihopError
from ..gains import ObserverDesign
from ..simulation.engine import Discretisation, ObserverMatrices
from .spec import Imperfections

__all__ = ["NORM_SUM_OUTPUTS", "ORDER_GAP", "GainSearchResult", "drift_schedules",
           "gain_search", "phased_gains", "phased_norm_sums"]

Array = NDArray[np.float64]

ORDER_GAP = 1e-9
"""Phase gap, relative to ``T``, between agents that fire one after another in a round."""

NORM_SUM_OUTPUTS = 8
"""Output instants of the last period at which :func:`phased_norm_sums` sums (its default,
and :func:`gain_search`'s with ``norm_sums``)."""


@dataclass(frozen=True)
class GainSearchResult:
    """Largest gains reached over the schedules tried.

    Attributes
    ----------
    gamma_c, gamma_d : float
        Largest ``sup_t |e(t)|`` from a zero error per unit ``|d|_inf`` /
        ``|w|_inf`` (lower bounds on any sound ``gamma_C`` / ``gamma_D``).
    schedule_c, schedule_d : str
        The schedules that gave them.
    synchronous_c, synchronous_d : float
        The same on the synchronous schedule (the nominal network: the noise per round).
    tried : int
        Schedules simulated.
    norm_sum_c, norm_sum_d : float
        Largest :func:`phased_norm_sums` over the same schedules (``nan`` when not
        asked): what a bound that sums operator norms over rounds is at least.
    paired_d, schedule_paired_d : float, str
        Under jitter ``gamma_d`` is reached with the rounds unpaired (module docstring);
        these are the largest with the noise bounded per round at one instant, and its
        schedule (``gamma_d`` and its schedule without jitter).
    """

    gamma_c: float
    gamma_d: float
    schedule_c: str
    schedule_d: str
    synchronous_c: float
    synchronous_d: float
    tried: int
    norm_sum_c: float = math.nan
    norm_sum_d: float = math.nan
    paired_d: float = math.nan
    schedule_paired_d: str = ""


def drift_schedules(p: int, *, orders: int = 24, phases: int = 8, seed: int = 0
                    ) -> dict[str, tuple[float, ...]]:
    """Phases (in units of ``T``) that small jitter reaches by drift.

    The synchronous schedule, up to ``orders`` firing orders of a round (all
    ``p!`` when there are no more, else random ones), and ``phases`` random
    phase vectors (agent 1 at 0).

    Parameters
    ----------
    p : int
        Number of agents.
    orders : int
        Most firing orders.
    phases : int
        Random phase vectors.
    seed : int
        Seed of the random orders and phases.

    Returns
    -------
    dict of str to tuple of float
        Named phase vectors, in units of ``T``.

    Examples
    --------
    >>> s = drift_schedules(3, orders=6, phases=1)
    >>> len(s), s["synchronous"]
    (8, (0.0, 0.0, 0.0))
    """
    rng = np.random.default_rng(seed)
    out: dict[str, tuple[float, ...]] = {"synchronous": (0.0,) * p}
    if p > 1:
        perms = list(itertools.permutations(range(p))) if math.factorial(p) <= orders \
            else [tuple(rng.permutation(p).tolist()) for _ in range(orders)]
        for perm in perms[:orders]:
            ph = [0.0] * p
            for r, i in enumerate(perm):
                ph[i] = r * ORDER_GAP
            out["order " + " ".join(str(i + 1) for i in perm)] = tuple(ph)
        for k in range(phases):
            ph = [0.0, *rng.uniform(0.0, 1.0, p - 1).tolist()]
            out[f"phases {k + 1}"] = tuple(ph)
    return out


class _Plan:
    """The grid, the firing points and the step matrices of one phased schedule."""

    def __init__(self, design: ObserverDesign, phases: Sequence[float], periods: int,
                 steps: int) -> None:
        mats = ObserverMatrices.cached(design)    # step maps shared by every schedule
        self.mats, self.disc = mats, Discretisation(mats, held=True)
        T = design.period
        self.T, self.periods = T, periods
        p, n = mats.p, mats.n
        self.p, self.n, self.m = p, n, mats.B.shape[2]
        horizon = periods * T
        fire: dict[float, list[tuple[int, int]]] = {}
        for i, ph in enumerate(phases):
            for k in range(periods + 1):
                t = (k + float(ph)) * T
                if 0.0 < t <= horizon:
                    fire.setdefault(t, []).append((i, k))
        grid = set((np.arange(periods * steps + 1) * (T / steps)).tolist()) | set(fire)
        self.t = np.array(sorted(grid))
        self.firing = {int(np.searchsorted(self.t, t)): v for t, v in fire.items()}
        self.N = n + p * n
        self.D = n + p * self.m
        self.E = mats.G.shape[0]
        self._steps: dict[float, tuple[Array, Array]] = {}
        self._jumps = {m: self._jump(sorted(i for i, _ in v)) for m, v in self.firing.items()}
        C = np.zeros((p * n, self.N))
        for i in range(p):
            C[i * n:(i + 1) * n, :n] = np.eye(n)
            C[i * n:(i + 1) * n, n + i * n:n + (i + 1) * n] = -np.eye(n)
        self.C = C
        #: the noise columns of each agent's in-edges
        self.noise_cols = [(np.asarray(mats.edges_into[i], dtype=np.int64)[:, None] * n
                            + np.arange(n)[None]).ravel() for i in range(p)]

    def outputs(self, count: int) -> list[int]:
        """Indices of ``count`` output instants spread over the last period, and the end."""
        T, last = self.T, self.t.size - 1
        ks = {min(int(np.searchsorted(self.t, (self.periods - 1 + s) * T - 1e-12 * T)), last)
              for s in np.linspace(0.0, 1.0, count, endpoint=False)}
        return sorted(ks | {last})

    def step(self, h: float) -> tuple[Array, Array]:
        """``(F, G)``: the state ``(x, xhat)`` and held ``d`` over a step ``h``."""
        hit = self._steps.get(h)
        if hit is not None:
            return hit
        mp = self.disc.maps(h)
        n, p, m = self.n, self.p, self.m
        F = np.zeros((self.N, self.N))
        G = np.zeros((self.N, self.D))
        F[:n, :n] = mp.plant[:, :n]
        G[:n, :n] = mp.plant[:, n:]
        for i in range(p):
            r = slice(n + i * n, n + (i + 1) * n)
            F[r, r] = mp.Ad[i]
            F[r, :n] = mp.Bu[i][:, :n]
            G[r, :n] = mp.Bu[i][:, n:]
            G[r, n + i * m:n + (i + 1) * m] = mp.Bdm[i][:, :m]
        self._steps[h] = (F, G)
        return F, G

    def _jump(self, agents: list[int]) -> tuple[Array, Array, NDArray[np.int64]]:
        """``(Jx, Jw, edges)`` of the agents firing together (the simulator's jump on a basis)."""
        mats, n, p = self.mats, self.n, self.p
        edges = np.concatenate([mats.edges_into[i] for i in agents]).astype(np.int64)
        Jx = np.eye(self.N)
        basis = np.eye(p * n).reshape(p * n, p, n)
        out = mats.jump(basis, edges, basis[:, mats.senders[edges]])
        Jx[n:, n:] = out.reshape(p * n, p * n).T
        k = edges.size
        Jw = np.zeros((self.N, self.E * n))
        if k:
            wb = np.eye(k * n).reshape(k * n, k, n)
            outw = mats.jump(np.zeros((k * n, p, n)), edges, wb)
            cols = (edges[:, None] * n + np.arange(n)[None]).ravel()
            Jw[n:, cols] = outw.reshape(k * n, p * n).T
        return Jx, Jw, edges

    def adjoint(self, v: Array, last: int) -> tuple[dict[int, Array], dict[int, Array]]:
        """``G_c^T lam`` per cell and ``Jw_m^T lam`` per jump, for ``e(t_last) . v``."""
        lam = self.C.T @ v
        gd: dict[int, Array] = {}
        gw: dict[int, Array] = {}
        for m in range(last, -1, -1):
            jm = self._jumps.get(m)
            if jm is not None:
                gw[m] = jm[1].T @ lam
                lam = jm[0].T @ lam
            if m > 0:
                F, G = self.step(float(self.t[m] - self.t[m - 1]))
                gd[m - 1] = G.T @ lam
                lam = F.T @ lam
        return gd, gw

    def inputs(self, gd: dict[int, Array], gw: dict[int, Array], which: str,
               paired: bool = True) -> tuple[dict[int, Array], dict[int, Array]]:
        """The maximising inputs: ``d`` of unit norm per cell, ``w`` of unit norm per round
        (``paired``) or per agent's exchange (rounds unpaired: module docstring)."""
        if which == "c":
            return {c: _unit(g) for c, g in gd.items()}, {}
        if not paired:
            w: dict[int, Array] = {}
            for m, g in gw.items():
                w[m] = np.zeros_like(g)
                for agent, _k in self.firing[m]:
                    cols = self.noise_cols[agent]
                    w[m][cols] = _unit(g[cols])
            return {}, w
        rounds: dict[int, list[int]] = {}
        for m in gw:
            for _agent, k in self.firing[m]:
                rounds.setdefault(k, []).append(m)
        w = {}
        for ms in rounds.values():
            ms = sorted(set(ms))
            nn = math.sqrt(sum(float(gw[m] @ gw[m]) for m in ms))
            for m in ms:
                w[m] = gw[m] / nn if nn > 0 else 0.0 * gw[m]
        return {}, w

    def propagate(self, d: dict[int, Array], w: dict[int, Array], last: int) -> Array:
        """``e(t_last)`` with the step matrices (for the ascent)."""
        z = np.zeros(self.N)
        for m in range(last + 1):
            jm = self._jumps.get(m)
            if jm is not None:
                z = jm[0] @ z + (jm[1] @ w[m] if m in w else 0.0)
            if m < last:
                F, G = self.step(float(self.t[m + 1] - self.t[m]))
                z = F @ z + (G @ d[m] if m in d else 0.0)
        return self.C @ z  # type: ignore[no-any-return]

    def simulate(self, d: dict[int, Array], w: dict[int, Array], last: int) -> float:
        """``sup |e|`` over the points up to ``last``, by the simulator's flow and jump."""
        mats, disc, n, p, m = self.mats, self.disc, self.n, self.p, self.m
        x, xh = np.zeros((1, n)), np.zeros((1, p, n))
        best = 0.0
        for k in range(last + 1):
            jm = self._jumps.get(k)
            if jm is not None:
                edges = jm[2]
                msg = xh[:, mats.senders[edges]]
                if k in w:
                    msg = msg + w[k].reshape(mats.G.shape[0], n)[edges][None]
                xh = mats.jump(xh, edges, msg)
                best = max(best, _err(x, xh))
            if k < last:
                h = float(self.t[k + 1] - self.t[k])
                dk = d.get(k, np.zeros(self.D))
                width = disc.maps(h).Bdm.shape[-1]
                dm = np.zeros((1, p, width))
                dm[0, :, :m] = dk[n:].reshape(p, m)
                x, xh = disc.flow(x, xh, h, dk[None, :n], dm)
                best = max(best, _err(x, xh))
        return best


def _unit(g: Array) -> Array:
    nn = float(np.linalg.norm(g))
    return g / nn if nn > 0 else 0.0 * g


def _err(x: Array, xh: Array) -> float:
    return float(np.linalg.norm(x[:, None, :] - xh))


def phased_gains(design: ObserverDesign, phases: Sequence[float], *, periods: int = 50,
                 steps: int = 20, outputs: int = 4, iterations: int = 6, seed: int = 0,
                 paired: bool = True) -> tuple[float, float]:
    """``(gamma_C, gamma_D)`` reached on one phased schedule (lower bounds).

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    phases : sequence of float
        Agent ``i`` exchanges at ``(k + phases[i]) T``, ``phases[i]`` in ``[0, 1)``.
    periods : int
        Horizon, in periods (the inputs act over all of it).
    steps : int
        Cells of the held disturbance per period (the firing instants added).
    outputs : int
        Output instants tried in the last period (the end of the horizon, after its jumps,
        is tried too).
    iterations : int
        Ascent steps per output instant.
    seed : int
        Seed of the first output directions.
    paired : bool
        Bound the noise per round (``True``) or per agent's exchange (``False``: the
        rounds unpaired, admissible under jitter; module docstring).

    Returns
    -------
    tuple of float
        ``(gamma_C, gamma_D)``: the largest ``sup |e|`` reached per unit ``|d|_inf`` and
        per unit ``|w|_inf``.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> gc, gd = phased_gains(obs, [0.0] * 4, periods=20, steps=5, outputs=1, iterations=2)
    >>> 0.0 < gd <= gc
    True
    """
    plan = _Plan(design, _phases(design, phases).tolist(), periods, steps)
    return (_reach(plan, "c", True, outputs, iterations, seed),
            _reach(plan, "d", paired, outputs, iterations, seed))


def _reach(plan: _Plan, which: str, paired: bool, outputs: int, iterations: int,
           seed: int) -> float:
    """The ascent of :func:`phased_gains` for one gain, on one plan."""
    rng = np.random.default_rng(seed)
    best = 0.0
    for last in plan.outputs(outputs):
        v = _unit(rng.standard_normal(plan.p * plan.n))
        d: dict[int, Array] = {}
        w: dict[int, Array] = {}
        for _ in range(iterations):
            d, w = plan.inputs(*plan.adjoint(v, last), which, paired)
            e = plan.propagate(d, w, last)
            if not np.linalg.norm(e) > 0:
                break
            v = _unit(e)
        best = max(best, plan.simulate(d, w, last))
    return best


def phased_norm_sums(design: ObserverDesign, phases: Sequence[float], *, periods: int = 50,
                     steps: int = 20, outputs: int = NORM_SUM_OUTPUTS) -> tuple[float, float]:
    """The nominal certificate's kind of bound, evaluated on one phased schedule.

    ``sup_s [sum_c |C Phi(t_s, t_c) G_c| , sum_k |[C Phi(t_s, t_m) H_m]_{m in round k}|]``:
    a sum of operator norms over the cells of the held disturbance and over the
    rounds of noise, from the output instants of the last period back to ``t =
    0`` (just after and just before a jump there). With ``outputs`` covering
    every point of the last period it is at least the gain :func:`phased_gains`
    reaches on the same grid (the triangle inequality; the schedule repeats with
    period ``T``, so an earlier instant has fewer terms than the same phase in
    the last period) and below the ``int |E R|``-type sums of
    :mod:`multihop.certificate.direct`; where it exceeds a target on an
    admissible schedule, no bound that sums norms over rounds (as the nominal
    exact rung does) can meet that target for the declared set.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    phases : sequence of float
        Agent ``i`` exchanges at ``(k + phases[i]) T``, ``phases[i]`` in ``[0, 1)``.
    periods : int
        Horizon, in periods (the sums run back to ``t = 0``).
    steps : int
        Cells of the held disturbance per period (the firing instants added).
    outputs : int
        Output instants tried in the last period (and the end of the horizon).

    Returns
    -------
    tuple of float
        ``(gamma_C, gamma_D)`` of this kind of bound on this schedule.

    Examples
    --------
    >>> from multihop import certify, design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> nc, nd = phased_norm_sums(obs, [0.0] * 4, periods=30, steps=10, outputs=2)
    >>> nd <= certify(obs).gamma_d
    True
    """
    return _norm_sums(_Plan(design, _phases(design, phases).tolist(), periods, steps),
                      outputs)


def _norm_sums(plan: _Plan, outputs: int) -> tuple[float, float]:
    """:func:`phased_norm_sums` on one plan."""
    lasts = plan.outputs(outputs)
    best_c = best_d = 0.0
    ends = [(k, False) for k in lasts] + [(k, True) for k in lasts if k in plan.firing]
    for last, before in ends:           # before: the left limit at a jump (sup over t has it)
        X = plan.C.copy()
        gc = 0.0
        rounds: dict[int, list[Array]] = {}
        for m in range(last, -1, -1):
            jm = plan._jumps.get(m)
            if jm is not None and not (before and m == last):
                rounds.setdefault(plan.firing[m][0][1], []).append(X @ jm[1])
                X = X @ jm[0]
            if m > 0:
                F, G = plan.step(float(plan.t[m] - plan.t[m - 1]))
                gc += float(np.linalg.norm(X @ G, 2))
                X = X @ F
        gd = sum(float(np.linalg.norm(np.hstack(b), 2)) for b in rounds.values())
        best_c, best_d = max(best_c, gc), max(best_d, gd)
    return best_c, best_d


def _phases(design: ObserverDesign, phases: Sequence[float]) -> Array:
    p = design.scenario.p
    ph = np.asarray(phases, dtype=float)
    if ph.shape != (p,) or not np.all(np.isfinite(ph)) or np.any(ph < 0) or np.any(ph >= 1):
        raise MultihopError(f"phases: expected {p} values in [0, 1) (one per agent, in units"
                            f" of T), got {list(np.atleast_1d(ph))}")
    return ph


def gain_search(design: ObserverDesign, imp: Imperfections | None = None, *,
                schedules: Mapping[str, Sequence[float]] | None = None, periods: int = 50,
                steps: int = 20, outputs: int = 4, iterations: int = 6, seed: int = 0,
                norm_sums: bool = False) -> GainSearchResult:
    """The largest gains reached over the phased schedules the declared set admits.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    imp : Imperfections, optional
        Jitter only (or nothing: the nominal network, the synchronous schedule).
        Under jitter every phased schedule is admissible, and the noise with its rounds
        unpaired (module docstring): :func:`drift_schedules` unless ``schedules`` is
        given; ``gamma_d`` is then the unpaired one and ``paired_d`` the noise per round.
    schedules : mapping of str to phases, optional
        Named phase vectors (units of ``T``); they must include ``"synchronous"``
        or it is added.
    periods : int
        Horizon of each schedule, in periods (as :func:`phased_gains`).
    steps : int
        Cells of the held disturbance per period.
    outputs : int
        Output instants tried in the last period.
    iterations : int
        Ascent steps per output instant.
    seed : int
        Seed of the first output directions and of :func:`drift_schedules`.
    norm_sums : bool
        Also evaluate :func:`phased_norm_sums` on every schedule.

    Returns
    -------
    GainSearchResult

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> res = gain_search(obs, periods=20, steps=5, outputs=1, iterations=2)
    >>> res.tried, res.gamma_c == res.synchronous_c
    (1, True)
    """
    imp = imp if imp is not None else Imperfections()
    if imp.lossy or imp.delay > 0:
        raise MultihopError("gain_search: the phased schedules cover jitter and the nominal"
                            " network; pass an Imperfections with jitter only")
    p = design.scenario.p
    if schedules is None:
        schedules = drift_schedules(p, seed=seed) if imp.jitter > 0 else \
            {"synchronous": (0.0,) * p}
    elif imp.jitter == 0 and any(np.any(np.asarray(v) != 0) for v in schedules.values()):
        raise MultihopError("gain_search: without jitter only the synchronous schedule is"
                            " admissible; declare jitter > 0 for phased schedules")
    scheds = {"synchronous": (0.0,) * p, **dict(schedules)}
    best = {"c": (0.0, ""), "d": (0.0, ""), "u": (0.0, "")}
    sync = (0.0, 0.0)
    sums = (math.nan, math.nan)
    for name, ph in scheds.items():
        plan = _Plan(design, _phases(design, ph).tolist(), periods, steps)
        if norm_sums:
            nc, nd = _norm_sums(plan, NORM_SUM_OUTPUTS)
            sums = (nc, nd) if math.isnan(sums[0]) else (max(sums[0], nc), max(sums[1], nd))
        got = {"c": _reach(plan, "c", True, outputs, iterations, seed),
               "d": _reach(plan, "d", True, outputs, iterations, seed)}
        if imp.jitter > 0:
            got["u"] = _reach(plan, "d", False, outputs, iterations, seed)
        if name == "synchronous":
            sync = (got["c"], got["d"])
        for key, val in got.items():
            if val > best[key][0]:
                best[key] = (val, name)
    gd, sd = best["d"]
    if imp.jitter > 0 and best["u"][0] > gd:
        gd, sd = best["u"][0], best["u"][1] + ", rounds unpaired"
    return GainSearchResult(best["c"][0], gd, best["c"][1], sd, sync[0], sync[1],
                            len(scheds), *sums, paired_d=best["d"][0],
                            schedule_paired_d=best["d"][1])
