"""Worst cases reached by exact simulation over the declared set (lower bounds).

The flow and the jump are the simulator's (:class:`~multihop.simulation.engine.
Discretisation` and :meth:`~multihop.simulation.engine.ObserverMatrices.jump`);
only the schedule is chosen here, adversarially, within the declared set:

* **jitter**: every agent's intervals all ``T - eps``, all ``T + eps``,
  alternating, *phase drift* (even agents slow, odd agents fast, so the
  firing order keeps changing), random extremes and random uniform draws;
* **at most M consecutive losses**: bursts of ``M`` losses then one delivery
  on every edge in phase, staggered by edge, and random runs of at most ``M``;
* **delay**: the messages of every agent applied ``delay`` later (with or
  without compensation);
* **Bernoulli loss**: the simulator itself (Monte Carlo over runs), with the
  mean-square rate read from ``mean |e|^2``.

The plant is at rest (``x = 0``), so ``e = -xhat`` and the runs measure the
error dynamics only; states are renormalised to avoid under/overflow. For each
schedule ``kappa_found = max_t e^{rate t} |e(t)| / |e(0)|``, the sup over every
initial error (the whole basis is propagated: the spectral norm of the
transition matrix, up to :data:`OPERATOR_LIMIT` states), and the decay rate
``-(ln|e|)'`` over the second half of the horizon. ``refine`` adds a local
search over admissible schedules (:func:`search`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..gains import ObserverDesign
from ..simulation.engine import Discretisation, ObserverMatrices
from .spec import Imperfections

__all__ = ["OPERATOR_LIMIT", "SearchResult", "run_schedule", "search"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SearchResult:
    """Worst values found over the adversarial schedules.

    Attributes
    ----------
    kappa : float
        Largest ``e^{rate t} |e(t)| / |e(0)|``.
    decay : float
        Slowest exact decay rate of a *periodic* schedule of the set
        (``-ln rho(Phi) / P`` from its monodromy ``Phi`` over one schedule
        period ``P``; ``<= 0``: divergence), an upper bound on the rate any
        certificate can claim.
    schedule : str
        The schedule that gave ``decay``.
    tried : int
        Schedules simulated.
    decay_estimate : float
        Slowest decay over the second half of the finite runs (biased low by
        polynomial transients of Jordan chains).
    kappa_schedule : str
        The schedule that gave ``kappa``.
    """

    kappa: float
    decay: float
    schedule: str
    tried: int
    decay_estimate: float = math.inf
    kappa_schedule: str = ""

    @property
    def diverges(self) -> bool:
        """A periodic schedule of the set does not decay (exact Floquet rate <= 0)."""
        return self.decay <= 0


def run_schedule(design: ObserverDesign, e0: Array, intervals: Callable[[int, int], float],
                 delivered: Callable[[int, int, int], bool] | None, horizon: float,
                 delay: float = 0.0, compensated: bool = False, operator: bool = False,
                 ) -> tuple[Array, Array, Array, Array]:
    """Exact error norms at every event for a prescribed schedule.

    Parameters
    ----------
    e0 : ndarray (runs, p, n)
        Initial errors (``xhat(0) = -e0``, plant at rest).
    intervals : callable
        ``intervals(i, k)``: agent ``i``'s ``k``-th interval (``k = 0`` is the
        time to its first exchange).
    delivered : callable, optional
        ``delivered(i, k, e)``: is edge ``e``'s message at agent ``i``'s
        ``k``-th exchange delivered.
    horizon : float
    delay : float
        Every message applied this long after it is sent.
    compensated : bool
        Delayed messages predicted forward by the plant's flow over ``delay``.
    operator : bool
        The runs are the columns of one matrix (pass the basis, ``e0 = I``): ``log_norm``
        is then one row, ``ln`` of the spectral norm of the transition matrix, the worst
        ``|e(t)| / |e(0)|`` over *all* initial errors for this schedule.

    Returns
    -------
    t : ndarray (events,)
    log_norm : ndarray (runs, events)
        ``ln |e(t)|`` (stacked), just before and after every jump (one row if ``operator``).
    xhat, logscale : ndarray
        The estimates at ``horizon`` (``-e``), to be multiplied by ``exp(logscale)``
        (states are renormalised to avoid overflow).
    """
    mats = ObserverMatrices.from_design(design)
    disc = Discretisation(mats, held=False)
    p = mats.p
    R = e0.shape[0]
    x = np.zeros((R, mats.n))
    xh = -np.asarray(e0, dtype=float).copy()
    logscale = np.zeros(R)
    nxt = np.array([intervals(i, 0) for i in range(p)])
    rnd = np.zeros(p, dtype=np.int64)
    pending: list[tuple[float, NDArray[np.int64], Array, NDArray[np.bool_]]] = []
    Phi = disc.maps(delay).plant if (compensated and delay > 0) else None
    tol = 1e-12 * design.period
    t = 0.0
    ts: list[float] = [0.0]
    def size(v: Array) -> Array:
        if operator:
            return np.full(R, np.linalg.norm(v.reshape(R, -1), 2))
        return np.linalg.norm(v.reshape(R, -1), axis=1)

    logs: list[Array] = [np.log(size(xh))]
    while True:
        cand = [float(nxt.min())] + [a[0] for a in pending]
        tn = min(cand)
        if tn > horizon:
            break
        if tn > t:
            x, xh = disc.flow(x, xh, tn - t)
            t = tn
        ts.append(t)
        logs.append(logscale + np.log(size(xh)))
        firing = np.flatnonzero(nxt <= t + tol)
        edges_l, msgs_l, ok_l = [], [], []
        for i in firing:
            e = mats.edges_into[i]
            msg = xh[:, mats.senders[e]]
            if Phi is not None:
                msg = np.einsum("ab,rkb->rka", Phi, msg)
            ok = np.array([True if delivered is None else bool(delivered(int(i), int(rnd[i]),
                                                                          int(k))) for k in e])
            edges_l.append(e)
            msgs_l.append(msg)
            ok_l.append(ok)
            rnd[i] += 1
            nxt[i] = t + intervals(int(i), int(rnd[i]))
        batch = []
        if edges_l:
            item = (t + delay, np.concatenate(edges_l), np.concatenate(msgs_l, axis=1),
                    np.concatenate(ok_l))
            if delay > 0:
                pending.append(item)
            else:
                batch.append(item)
        due = [a for a in pending if a[0] <= t + tol]
        pending = [a for a in pending if a[0] > t + tol]
        batch += due
        if batch:
            ed = np.concatenate([b[1] for b in batch])
            ms = np.concatenate([b[2] for b in batch], axis=1)
            ok = np.broadcast_to(np.concatenate([b[3] for b in batch]), (R, ed.size))
            xh = mats.jump(xh, ed, ms, ok)
            ts.append(t)
            logs.append(logscale + np.log(size(xh)))
        s = np.linalg.norm(xh.reshape(R, -1), axis=1)
        if operator:
            s = np.full(R, s.max())
        if np.any(s > 1e50) or np.any(s < 1e-50):
            sc = np.where(s > 0, s, 1.0)
            xh = xh / sc[:, None, None]
            logscale += np.log(sc)
            pending = [(a, b, c / sc[:, None, None], d) for a, b, c, d in pending]
    if horizon > t:
        x, xh = disc.flow(x, xh, horizon - t)
    out = np.stack(logs, axis=1)
    return np.array(ts), out[:1] if operator else out, xh, logscale


def _jitter_schedules(T: float, eps: float, p: int, seed: int
                      ) -> dict[str, Callable[[int, int], float]]:
    rng = np.random.default_rng(seed)
    ext = rng.choice([-1.0, 1.0], size=(p, 100_000))
    uni = rng.uniform(-1.0, 1.0, size=(p, 100_000))
    return {
        "all short": lambda i, k: T - eps,
        "all long": lambda i, k: T + eps,
        "alternating": lambda i, k: T + eps * (1 if k % 2 else -1),
        "phase drift": lambda i, k: T + eps * (1 if i % 2 else -1),
        "staggered alternating": lambda i, k: T + eps * (1 if (k + i) % 2 else -1),
        "random extremes": lambda i, k: T + eps * float(ext[i, k % 100_000]),
        "random": lambda i, k: T + eps * float(uni[i, k % 100_000]),
    }


def _loss_patterns(M: int, E: int, seed: int) -> dict[str, Callable[[int, int, int], bool]]:
    rng = np.random.default_rng(seed)
    # random runs of at most M losses per edge
    pat = np.ones((E, 20_000), dtype=bool)
    for e in range(E):
        run = 0
        for k in range(pat.shape[1]):
            lose = run < M and rng.random() < 0.7
            pat[e, k] = not lose
            run = run + 1 if lose else 0
    return {
        "bursts in phase": lambda i, k, e: k % (M + 1) == M,
        "bursts staggered": lambda i, k, e: (k + e) % (M + 1) == M,
        "random runs": lambda i, k, e: bool(pat[e, k % 20_000]),
    }


def _decay(t: Array, logs: Array) -> float:
    """Decay rate over the second half: from the max of ``ln|e|`` over each quarter."""
    T_end = t[-1]
    q1 = (t >= 0.5 * T_end) & (t < 0.625 * T_end)
    q2 = t >= 0.875 * T_end
    if not q1.any() or not q2.any():
        return math.inf
    a = logs[:, q1].max(axis=1)
    b = logs[:, q2].max(axis=1)
    dt = float(t[q2].mean() - t[q1].mean())
    return float(np.min((a - b) / dt))


#: largest stacked error dimension ``p n`` for which the search propagates the whole basis
#: (the exact worst over initial errors); above it, ``starts`` random initial errors
OPERATOR_LIMIT = 400


def search(design: ObserverDesign, imp: Imperfections, rate: float, *, periods: int = 150,
           starts: int = 3, seed: int = 0, refine: int = 0) -> SearchResult:
    """Run the adversarial schedules of the declared set; worst ``kappa`` and decay found.

    Every schedule is admissible: each agent's first exchange is at its first
    interval (in ``[T - eps, T + eps]``, as the simulator's timer from phase 0)
    and no edge loses more than ``M`` messages in a row. Up to
    :data:`OPERATOR_LIMIT` error states the whole basis is propagated, so
    ``kappa`` is the spectral norm of the transition matrix: the worst over
    *every* initial error for that schedule, not over a few random ones.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    imp : Imperfections
        The declared set of imperfections.
    rate : float
        Rate at which ``kappa = e^{rate t} |e(t)| / |e(0)|`` is measured.
    periods : int
        Exchange periods simulated per schedule.
    starts : int
        Random initial errors per schedule, above :data:`OPERATOR_LIMIT` error states and
        for Bernoulli loss (Monte Carlo); unused otherwise.
    seed : int
        Seed of the initial errors and of the random schedules.
    refine : int
        Extra schedules tried by a local search (jitter and at most ``M`` losses): from
        the worst of the named schedules and of random per-edge burst patterns, flip
        interval signs (``T - eps`` / ``T + eps``) or delivery bits before the worst
        instant, keeping a change that raises ``kappa`` (a lower bound still: every
        schedule tried is admissible). ``0``: the named schedules only.

    Returns
    -------
    SearchResult

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> res = search(obs, Imperfections(jitter=0.02), 0.5, periods=30)
    >>> res.kappa >= 1.0, res.tried, res.decay > 0
    (True, 7, True)
    """
    sc = design.scenario
    T, p, n = design.period, sc.p, sc.n
    rng = np.random.default_rng(seed)
    operator = p * n <= OPERATOR_LIMIT and imp.loss == 0
    if operator:
        e0 = np.eye(p * n).reshape(p * n, p, n)
    else:
        e0 = rng.standard_normal((starts, p, n))
        e0 /= np.linalg.norm(e0.reshape(starts, -1), axis=1)[:, None, None]
    horizon = periods * T
    if imp.loss > 0:
        return _bernoulli(design, imp, rate, e0, horizon, seed)
    scheds = _jitter_schedules(T, imp.jitter, p, seed) if imp.jitter > 0 else \
        {"periodic": lambda i, k: T}
    E = sum(len(x) for x in sc.in_neighbours)
    M = imp.max_consecutive_losses or 0
    losses: dict[str, Callable[[int, int, int], bool] | None] = {"none": None}
    if imp.lossy:
        losses = dict(_loss_patterns(M, E, seed).items())
    worst_decay, name = _periodic(design, imp)
    best_k, est, tried, worst = 0.0, math.inf, 0, ""

    def run(f: Callable[[int, int], float], g: Callable[[int, int, int], bool] | None
            ) -> tuple[float, float, float]:
        t, logs, _, _ = run_schedule(design, e0, f, g, horizon, imp.delay, imp.compensated,
                                     operator=operator)
        v = np.exp(logs + rate * t[None]).max(axis=0)
        a = int(np.argmax(v))
        return float(v[a]), float(t[a]), _decay(t, logs)

    for sn, f in scheds.items():
        for ln, g in losses.items():
            k, _, d = run(f, g)
            tried += 1
            est = min(est, d)
            if k > best_k:
                best_k, worst = k, sn if ln == "none" else f"{sn}, {ln}"
    if refine > 0 and imp.delay == 0 and (imp.jitter > 0 or M > 0):
        k, label, used = _refine(run, T, imp.jitter, M, p, E, periods, refine, rng)
        tried += used
        if k > best_k:
            best_k, worst = k, label
    return SearchResult(best_k, worst_decay, name, tried, est, worst)


def _refine(run: Callable[..., tuple[float, float, float]], T: float, eps: float, M: int,
            p: int, E: int, periods: int, budget: int, rng: np.random.Generator
            ) -> tuple[float, str, int]:
    """Local search over admissible schedules (interval signs, delivery bits)."""
    K = int(periods * T / max(T - eps, 1e-300)) + 3
    ks = np.arange(K)

    def sched(S: Array, W: NDArray[np.bool_]) -> tuple[Callable[[int, int], float],
                                                      Callable[[int, int, int], bool] | None]:
        def f(i: int, k: int) -> float:
            return T + eps * float(S[i, min(k, K - 1)])

        def g(i: int, k: int, e: int) -> bool:
            return bool(W[e, min(k, K - 1)])
        return f, (g if M > 0 else None)

    starts: list[tuple[str, Array, NDArray[np.bool_]]] = []
    ones = np.ones((p, K))
    alt = np.where(ks % 2 == 1, 1.0, -1.0)[None] * ones
    signs = [("all long", ones), ("all short", -ones), ("alternating", alt),
             ("random extremes", rng.choice([-1.0, 1.0], size=(p, K)))] if eps > 0 else \
        [("periodic", ones)]
    words: list[tuple[str, NDArray[np.bool_]]] = [("", np.ones((E, K), dtype=bool))]
    if M > 0:
        words = [("bursts in phase", np.broadcast_to(ks % (M + 1) == M, (E, K)).copy())]
        for _ in range(max(1, budget // 4)):
            burst = rng.integers(0, M + 1, size=E)  # losses per burst, at most M
            phase = rng.integers(0, M + 1, size=E)
            words.append(("random bursts", (ks[None] + phase[:, None]) % (burst[:, None] + 1)
                          == burst[:, None]))
    for sn, S in signs:
        for wn, W in words:
            starts.append((", ".join(x for x in (sn if eps > 0 else "", wn) if x), S, W))
    used = 0
    best, label, S0, W0, at = 0.0, "", signs[0][1], words[0][1], 0.0
    for lab, S, W in starts[:max(budget // 2, 1)]:
        k, a, _ = run(*sched(S, W))
        used += 1
        if k > best:
            best, label, S0, W0, at = k, lab, S, W, a
    S, W, flips, attempts = S0.copy(), W0.copy(), 0, 0
    while used < budget and attempts < 20 * budget:  # an inadmissible flip is not run
        attempts += 1
        kmax = max(1, min(K - 1, int(at / max(T - eps, 1e-300)) + 1))
        S2, W2 = S.copy(), W.copy()
        if eps > 0 and (M == 0 or rng.random() < 0.5):
            i, k0 = int(rng.integers(p)), int(rng.integers(0, kmax))
            S2[i, k0:k0 + int(rng.integers(1, 6))] *= -1
        else:
            e, k0 = int(rng.integers(E)), int(rng.integers(0, kmax))
            W2[e, k0] = not W2[e, k0]
            if not _admissible(W2[e], M):
                continue
        k, a, _ = run(*sched(S2, W2))
        used += 1
        if k > best:
            best, S, W, at, flips = k, S2, W2, a, flips + 1
    return best, f"{label}, refined ({flips} changes)" if flips else label, used


def _admissible(row: NDArray[np.bool_], M: int) -> bool:
    """At most ``M`` losses (``False``) in a row."""
    run = 0
    for ok in row:
        run = 0 if ok else run + 1
        if run > M:
            return False
    return True


def _constant(tau: float) -> Callable[[int, int], float]:
    """The interval schedule ``(agent, k) -> tau``."""
    return lambda i, k: tau


def _periodic(design: ObserverDesign, imp: Imperfections) -> tuple[float, str]:
    """Slowest exact rate over the periodic schedules (monodromy from the basis)."""
    sc = design.scenario
    T, p, n = design.period, sc.p, sc.n
    eps, M = imp.jitter, imp.max_consecutive_losses or 0
    cases: list[tuple[str, Callable[[int, int], float], Callable[[int, int, int], bool] | None,
                      float]] = []
    if imp.delay > 0:
        return math.inf, "none (delay: no periodic search)"
    if eps > 0 and M == 0:
        cases += [("all short", lambda i, k: T - eps, None, T - eps),
                  ("all long", lambda i, k: T + eps, None, T + eps),
                  ("alternating", lambda i, k: T + eps * (1 if k % 2 else -1), None, 2 * T),
                  ("staggered alternating",
                   lambda i, k: T + eps * (1 if (k + i) % 2 else -1), None, 2 * T)]
    elif M > 0:
        for nm, tau in ((("all long", T + eps), ("all short", T - eps)) if eps > 0
                        else (("periodic", T),)):
            fixed = _constant(tau)
            cases += [(f"{nm}, bursts in phase", fixed,
                       lambda i, k, e: k % (M + 1) == M, (M + 1) * tau),
                      (f"{nm}, bursts staggered", fixed,
                       lambda i, k, e: (k + e) % (M + 1) == M, (M + 1) * tau)]
    else:
        cases.append(("periodic", lambda i, k: T, None, T))
    basis = np.eye(p * n).reshape(p * n, p, n)
    worst, name = math.inf, ""
    for nm, iv, dl, P in cases:
        _, _, xh, ls = run_schedule(design, basis, iv, dl, P * (1 + 1e-12))
        Phi = (xh * np.exp(ls)[:, None, None]).reshape(p * n, p * n)
        rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
        r = -math.log(rho) / P if rho > 0 else math.inf
        if r < worst:
            worst, name = r, nm
    return worst, name


def _bernoulli(design: ObserverDesign, imp: Imperfections, rate: float, e0: Array,
               horizon: float, seed: int, runs: int = 200) -> SearchResult:
    """Mean-square decay from Monte Carlo runs of the simulator itself."""
    from ..simulation import simulate

    sc = design.scenario
    worst_k, worst_d = 0.0, math.inf
    for s in range(e0.shape[0]):
        traj = simulate(sc, design, runs=runs, duration=horizon, x0=np.zeros(sc.n),
                        xhat0=-e0[s], loss=imp.loss, delay=imp.delay, seed=seed + 1000 * s,
                        record="jumps", jitter=0.0, process=0.0, measurement=0.0,
                        communication=0.0)
        ms = np.mean(traj.stacked_error_norm ** 2, axis=0)
        t = traj.t
        worst_k = max(worst_k, float(np.max(np.sqrt(ms) * np.exp(rate * t))))
        with np.errstate(divide="ignore"):
            logs = 0.5 * np.log(ms)[None]
        worst_d = min(worst_d, _decay(t, logs))
    exact = ms_rate(design, imp.loss) if imp.delay == 0 else math.inf
    return SearchResult(worst_k, exact, "exact second moment" if math.isfinite(exact)
                        else "Monte Carlo", e0.shape[0], worst_d)


#: largest ``n p`` for which the exact second-moment operator ``(n p)^2 x (n p)^2`` is built
MS_EXACT_LIMIT = 40


def ms_rate(design: ObserverDesign, q: float) -> float:
    """Exact mean-square decay rate under Bernoulli loss ``q`` (small networks; else ``inf``).

    ``E[e e^T]`` just after the jumps obeys ``Sigma+ = Jbar F Sigma F^T Jbar^T +
    q (1 - q) sum_e G_e F Sigma F^T G_e^T`` (independent losses per edge), with
    ``F`` the flow over a period, ``G_e`` the jump increment of edge ``e`` and
    ``Jbar = I + (1 - q) sum_e G_e``
    (both from the simulator's maps); the rate is ``-ln rho / (2 T)`` for the
    spectral radius ``rho`` of that linear map.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    q : float
        Independent loss probability of every message, in ``[0, 1)``.

    Returns
    -------
    float
        The rate; ``inf`` (not computed) above :data:`MS_EXACT_LIMIT` error states.
    """
    mats = ObserverMatrices.from_design(design)
    p, n, E = mats.p, mats.n, mats.edges
    N = p * n
    if N > MS_EXACT_LIMIT:
        return math.inf
    disc = Discretisation(mats, held=False)
    basis = np.eye(N).reshape(N, p, n)
    _, xh = disc.flow(np.zeros((N, n)), basis, design.period)
    F = xh.reshape(N, N).T
    edges = np.arange(E)
    msgs = basis[:, mats.senders[edges]]
    Jbar = np.eye(N)
    incs = []
    for e in range(E):
        ok = np.zeros((N, E), dtype=bool)
        ok[:, e] = True
        Ge = mats.jump(basis, edges, msgs, ok).reshape(N, N).T - np.eye(N)
        Jbar = Jbar + (1 - q) * Ge
        incs.append(Ge @ F)
    K = np.kron(Jbar @ F, Jbar @ F)
    for GF in incs:
        K += q * (1 - q) * np.kron(GF, GF)
    rho = float(np.max(np.abs(np.linalg.eigvals(K))))
    return -math.log(rho) / (2 * design.period) if rho > 0 else math.inf
