"""What every method of the comparison shares: one problem, one noise realisation, one grid.

Problem
-------
:func:`build_problem` resolves the scenario's ``[simulation]`` section with
the same :func:`~multihop.simulation.settings.resolve_settings` as
:func:`~multihop.simulation.simulate`, and draws the disturbances with the
simulator's own streams (:class:`~multihop.simulation.disturbances.BlockStream`
over :func:`~multihop.simulation.disturbances.run_streams` of ``seed + r``,
same block sizes and widths as the runner), so run ``r`` of every baseline
sees exactly the ``d_0``, ``d_i`` and ``w_ij`` of run ``r`` of the hybrid
observer.

Grid
----
Everything is advanced on the hold grid ``t_g = g h`` (``h`` the hold step),
on which the disturbances are constant: the plant by
``x_{g+1} = Phi x_g + Gamma d_0[g]`` with ``[Phi, Gamma]`` the first block row of
``expm([[A, I], [0, 0]] h)`` (exact zero-order hold), every observer by its
own exact step map. Exchange round ``r`` (``r = 0, 1, ...``) happens at
``t = (r + 1) T - timer0``, as in the simulator; a sampled measurement at
``t_g`` is ``y_i = C_i x_g + d_i[g]`` (the value held from ``t_g`` on).
Records are taken every ``stride`` hold steps (``T / 20`` by default), after
the exchange of that instant.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..model import DesignSpec, Network, Scenario
from ..noise_covariance import entry_variance
from ..simulation.disturbances import BlockStream, NoiseModel, run_streams
from ..simulation.runner import SAMPLES_PER_PERIOD
from ..simulation.settings import Overrides, RunSettings, resolve_settings
from .events import Schedule, build_schedule

__all__ = ["HEADER_BYTES", "HeldSystem", "MethodRun", "NoiseCovariances", "Problem",
           "Realisation", "Traffic", "abscissa", "build_problem", "entry_variance",
           "exchange_update", "initial_covariance", "march", "per_period_rate", "spectral_radius",
           "with_period"]

Array = NDArray[np.float64]

#: bytes of UDP (8) + IPv4 (20) headers counted for every message
HEADER_BYTES = 28


@dataclass(frozen=True)
class NoiseCovariances:
    """Covariances of the held disturbance samples (the tuning data of the filters).

    Attributes
    ----------
    process : ndarray, shape (n, n)
        ``Cov(d_0[g])``, one hold step.
    measurement : tuple of ndarray
        ``Cov(d_i[g])`` per agent, shapes ``(m_i, m_i)``.
    communication : ndarray, shape (n, n)
        ``Cov(w_ij(k))``.
    hold_step : float
        ``h``. A sequence of variance ``S`` held on steps ``h`` has the
        low-frequency spectral density of white noise of intensity ``S h``:
        :attr:`process_intensity`, :meth:`measurement_intensity`.
    """

    process: Array
    measurement: tuple[Array, ...]
    communication: Array
    hold_step: float

    @property
    def process_intensity(self) -> Array:
        """``Q_c = Cov(d_0) h``."""
        return self.process * self.hold_step

    def measurement_intensity(self, agents: tuple[int, ...]) -> Array:
        """``R_c = blockdiag_i Cov(d_i) h`` over ``agents``, floored at ``1e-12``."""
        return self.stacked_measurement(agents) * self.hold_step

    def stacked_measurement(self, agents: tuple[int, ...]) -> Array:
        """``blockdiag_i Cov(d_i)`` over ``agents``, floored at ``1e-12 I`` (positive definite)."""
        R = sla.block_diag(*[self.measurement[i] for i in agents]) if agents \
            else np.zeros((0, 0))
        return R + 1e-12 * np.eye(R.shape[0])


@dataclass(frozen=True)
class Traffic:
    """What a method sends: messages per second, floats per message, bits per second.

    ``None`` everywhere for continuous communication (an infinite rate).

    Attributes
    ----------
    messages_per_second, floats_per_message, bits_per_second : float or None
        Over the whole network; ``None`` for continuous communication.

    Examples
    --------
    >>> t = Traffic.periodic([2, 2, 4], 0.5)      # 3 messages every 0.5 s
    >>> t.messages_per_second, t.floats_per_message, t.bits_per_second
    (6.0, 2.6666666666666665, 2368.0)
    """

    messages_per_second: float | None
    floats_per_message: float | None
    bits_per_second: float | None

    @classmethod
    def periodic(cls, floats: list[int] | tuple[int, ...], period: float) -> Traffic:
        """One message of ``floats[k]`` float64 numbers per entry, every ``period``."""
        sent = [f for f in floats if f > 0]
        if not sent:
            return cls(0.0, 0.0, 0.0)
        bits = sum(64 * f + 8 * HEADER_BYTES for f in sent) / period
        return cls(len(sent) / period, sum(sent) / len(sent), bits)

    @classmethod
    def continuous(cls) -> Traffic:
        """Continuous exchange: no finite rate."""
        return cls(None, None, None)


@dataclass(frozen=True)
class Realisation:
    """Disturbances of every run on the hold grid (zeros for the noise-free run).

    Attributes
    ----------
    d0 : ndarray, shape (runs, S + 1, n)
    dm : ndarray, shape (runs, S + 1, p, m)
        ``d_i`` zero padded to ``m = max_i m_i``.
    w : ndarray, shape (runs, rounds, E, n)
        ``w_ij`` per exchange round and edge (edge order of
        :class:`~multihop.simulation.ObserverMatrices`).
    x : ndarray, shape (runs, S + 1, n)
        The plant state on the hold grid.
    delivered : ndarray of bool, shape (runs, rounds, E), optional
        False for a lost message (``simulation.timing.loss``, drawn from the
        simulator's ``"loss"`` stream exactly as it does); ``None``: none lost.
    """

    d0: Array
    dm: Array
    w: Array
    x: Array
    delivered: NDArray[np.bool_] | None = None

    def arrived(self, r: int) -> NDArray[np.bool_] | None:
        """``(runs, E)``: the messages of round ``r`` that arrive (``None``: all of them)."""
        return None if self.delivered is None else self.delivered[:, r]

    @property
    def runs(self) -> int:
        """Number of runs."""
        return int(self.x.shape[0])


@dataclass(frozen=True)
class Problem:
    """One comparison problem: scenario, settings, grid, network and noise.

    Attributes
    ----------
    scenario : Scenario
        Its ``simulation`` holds the resolved settings.
    settings : RunSettings
    overrides : Overrides
        The simulation settings (passed on to :func:`~multihop.simulation.simulate`).
    runs : int
    steps_per_period : int
        ``N = T / h``.
    steps : int
        ``S = duration / h``.
    first : int
        Hold index of exchange round 0, ``N - timer0 / h``.
    record : ndarray of int
        Hold indices of the records.
    receivers, senders : ndarray of int, shape (E,)
    covariances : NoiseCovariances
    noisy, nominal : Realisation
        The Monte Carlo runs, and one run without any disturbance.
    link_scale : ndarray, shape (E,), optional
        Factor on each edge's communication noise (``link_noise`` of
        :func:`build_problem`); ``None``: every link as declared.
    noise_budget : float
        Seconds allowed to the descent of the ``hybrid-noise`` design.
    schedule : Schedule, optional
        The simulator's exchange instants of every run with timer jitter or a
        message delay (:mod:`.events`); ``None``: the synchronous schedule.
    """

    scenario: Scenario
    settings: RunSettings
    overrides: Overrides
    runs: int
    steps_per_period: int
    steps: int
    first: int
    record: NDArray[np.int64]
    receivers: NDArray[np.int64]
    senders: NDArray[np.int64]
    covariances: NoiseCovariances
    noisy: Realisation = field(repr=False)
    nominal: Realisation = field(repr=False)
    link_scale: Array | None = None
    noise_budget: float = 30.0
    schedule: Schedule | None = None

    @property
    def edge_scales(self) -> Array:
        """Per edge, the factor on the communication noise's standard deviation (ones)."""
        return np.ones(self.receivers.size) if self.link_scale is None else self.link_scale

    @property
    def period(self) -> float:
        """Exchange period ``T``."""
        return float(self.scenario.network.period)

    @property
    def hold_step(self) -> float:
        """Hold step ``h``."""
        return float(self.settings.spec.hold_step)  # type: ignore[arg-type]  # resolved: never None here (model.py types it Optional)

    @property
    def times(self) -> Array:
        """Record times ``t = g h``."""
        return np.asarray(self.record * self.hold_step, dtype=np.float64)

    @property
    def rounds(self) -> int:
        """Exchange rounds in ``[0, duration]`` (of the nominal schedule)."""
        return max(0, (self.steps - self.first) // self.steps_per_period + 1)

    @property
    def message_rounds(self) -> int:
        """Rounds of messages drawn: :attr:`rounds`, or more when a jittered agent fires more."""
        return self.rounds if self.schedule is None else max(self.rounds, self.schedule.rounds)

    def round_at(self, g: int) -> int | None:
        """The exchange round at hold index ``g``, or ``None``."""
        q, rem = divmod(g - self.first, self.steps_per_period)
        return q if g >= self.first and rem == 0 else None

    @property
    def xhat0(self) -> Array:
        """Initial estimates ``(p, n)``."""
        return np.asarray(self.settings.spec.xhat0, dtype=float)

    def measure(self, real: Realisation, g: int, i: int) -> Array:
        """``y_i(t_g) = C_i x_g + d_i[g]``, shape ``(runs, m_i)``."""
        C = self.scenario.agents[i].C
        return real.x[:, g] @ C.T + real.dm[:, g, i, : C.shape[0]]


@dataclass(frozen=True)
class MethodRun:
    """The outcome of one method on a :class:`Problem`.

    Attributes
    ----------
    name : str
    error : ndarray or None
        ``x - xhat_i`` on the record grid, shape ``(runs, K, q, n)``
        (``q = 1`` for a centralised estimate, shared by every agent);
        ``None`` when the method could not be built.
    nominal_error : ndarray or None
        The same without disturbances, shape ``(1, K, q, n)``.
    traffic : Traffic
    stable : bool
    reason : str or None
        Why not ``stable`` (or why it could not be built).
    diagnostics : mapping
        Method-specific numbers (gains, radii, maximum period ...), JSON-ready.
    rate : float or None
        Asymptotic rate of the method's own noise-free error dynamics
        (``-ln(radius) / T`` per period, or ``-abscissa``); ``None`` if unknown.
    """

    name: str
    error: Array | None
    nominal_error: Array | None
    traffic: Traffic
    stable: bool
    reason: str | None = None
    diagnostics: Mapping[str, Any] = field(default_factory=dict)
    rate: float | None = None


def with_period(scenario: Scenario, period: float) -> Scenario:
    """The scenario at another exchange period (design defaults follow it at design time).

    An explicit consensus radius is kept when it still fits the new period,
    else left to its default rule.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request.
    period : float
        The new exchange period ``T`` in seconds.

    Returns
    -------
    Scenario

    Examples
    --------
    >>> from multihop.gains import resolve_targets
    >>> from multihop import example_scenario
    >>> sc = with_period(example_scenario("paper", ["design.consensus=paper"]), 3.0)
    >>> sc.network.period, round(resolve_targets(sc.design, 3.0).consensus_radius, 6)
    (3.0, 0.049787)
    """
    d = scenario.design
    if d.consensus_radius is not None and d.consensus_radius > math.exp(-d.rate * period):
        d = DesignSpec(d.rate, d.local_abscissa, None, d.consensus)
    return scenario.replace(network=Network(scenario.network.edges, float(period)), design=d)


def _check_supported(settings: RunSettings) -> None:
    spec = settings.spec
    if spec.dropout:
        raise InvalidInputError.at_field("is not supported by the comparison;"
                                " remove the dropout windows", "simulation.dropout")
    for name in ("process", "measurement", "communication"):
        src = getattr(settings, name)
        if src is not None and not isinstance(src, NoiseModel):
            raise InvalidInputError(
                f"`{name}` disturbance: the comparison needs random disturbances (a bound or a"
                " noise model), so that the filters can be tuned to their covariance; got"
                " user-supplied samples or a function", f"simulation.disturbances.{name}")


def _integer_ratio(a: float, b: float, what: str, field_: str) -> int:
    q = round(a / b)
    if q < 0 or abs(q * b - a) > 1e-9 * max(abs(a), b):
        raise InvalidInputError(f"{what} = {a:g} must be a multiple of the hold step"
                                f" {b:g} for the comparison", field_)
    return int(q)


def build_problem(scenario: Scenario, runs: int, overrides: Overrides,
                  link_noise: Mapping[tuple[str, str], float] | None = None,
                  noise_budget: float = 30.0) -> Problem:
    """Resolve settings, grid and disturbances for :func:`multihop.compare`.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and design request.
    runs : int
        Monte Carlo runs.
    overrides : mapping
        Keyword overrides of the scenario's simulation settings (as for
        :func:`multihop.simulate`).
    link_noise : mapping, optional
        ``(sender, receiver) -> factor``: that edge's communication noise is the
        declared one times ``factor`` (a very noisy link); the others keep it.
    noise_budget : float
        Seconds allowed to the ``hybrid-noise`` design's descent.

    Returns
    -------
    Problem

    Raises
    ------
    InvalidInputError
        Dropout, user-supplied disturbance signals, or a duration / timer not on
        the hold grid. Jitter, delay and loss are supported (every method on the
        simulator's schedule, :mod:`.events`).
    """
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise InvalidInputError.at_field(f"must be an integer >= 1; got {runs!r}", "runs")
    settings = resolve_settings(scenario, overrides)
    _check_supported(settings)
    sc, spec = settings.scenario, settings.spec
    h, T = float(spec.hold_step), float(sc.network.period)  # type: ignore[arg-type]  # resolved: never None here (model.py types it Optional)
    N = _integer_ratio(T, h, "`network.period`", "simulation.hold_step")
    S = math.floor(spec.duration / h + 1e-9)   # records end at S h <= duration
    first = N - _integer_ratio(spec.timer0, h, "`simulation.timer0`", "simulation.timer0")
    stride = next(s for s in range(max(1, N // SAMPLES_PER_PERIOD), 0, -1) if N % s == 0)
    record = np.arange(0, S + 1, stride, dtype=np.int64)
    if record[-1] != S:
        record = np.append(record, S)
    recv, send = [], []
    for i in range(sc.p):
        for j in sc.in_neighbours[i]:
            recv.append(i)
            send.append(j)
    n = sc.n
    m = [a.m for a in sc.agents]
    cov = NoiseCovariances(
        entry_variance(settings.process, n) * np.eye(n),  # type: ignore[arg-type]
        tuple(entry_variance(settings.measurement, mi) * np.eye(mi)  # type: ignore[arg-type]
              for mi in m),
        entry_variance(settings.communication, n) * np.eye(n),  # type: ignore[arg-type]
        h)
    scale = _link_scale(sc, recv, send, link_noise)
    tm = spec.timing
    sched = None
    if tm.jitter > 0 or tm.delay > 0:
        sched = build_schedule([spec.seed + r for r in range(int(runs))], sc.p, T, spec.timer0,
                               tm.jitter, tm.delay, S * h)
    proto = Problem(sc, settings, overrides, int(runs), N, S, first, record,
                    np.array(recv, dtype=np.int64), np.array(send, dtype=np.int64), cov,
                    _EMPTY, _EMPTY, scale, schedule=sched)
    noisy = _realise(proto, int(runs), noisy=True)
    nominal = _realise(proto, 1, noisy=False)
    if not (isinstance(noise_budget, int | float) and noise_budget > 0):
        raise InvalidInputError.at_field(f"must be a number of seconds > 0; got"
                                f" {noise_budget!r}", "noise_budget")
    return Problem(sc, settings, overrides, int(runs), N, S, first, record,
                   proto.receivers, proto.senders, cov, noisy, nominal, scale,
                   float(noise_budget), sched)


def _link_scale(sc: Scenario, recv: list[int], send: list[int],
                link_noise: Mapping[tuple[str, str], float] | None) -> Array | None:
    if not link_noise:
        return None
    pos = {(sc.names[j], sc.names[i]): e for e, (i, j) in enumerate(zip(recv, send,
                                                                       strict=True))}
    out = np.ones(len(recv))
    for key, f in link_noise.items():
        k = tuple(key)
        if k not in pos:
            raise InvalidInputError.at_field(f"names the edge {k!r}, which the network does"
                                    " not have; give (sender, receiver) of an edge",
                                    "link_noise")
        v = float(f)
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInputError.at_field(f"factor of {k!r} must be finite and >= 0;"
                                    f" got {f!r}", "link_noise")
        out[pos[k]] = v  # type: ignore[index]
    return out


_EMPTY = Realisation(np.zeros((0, 0, 0)), np.zeros((0, 0, 0, 0)), np.zeros((0, 0, 0, 0)),
                     np.zeros((0, 0, 0)))


def _draws(name: str, model: NoiseModel | None, seeds: list[int], dims: list[int], width: int,
           count: int) -> Array:
    """``count`` values of the simulator's stream ``name`` per run: ``(runs, count, B, width)``."""
    out = np.zeros((len(seeds), count, len(dims), width))
    if model is None or model.bound == 0 or count == 0 or not dims:
        return out
    rngs = [run_streams(s)[name] for s in seeds]
    stream = BlockStream.random(name, lambda rng, c: model.draw(rng, c, dims, width), rngs,
                                dims, width)
    for k in range(count):
        out[:, k] = stream.get(k)
        stream.release(k)
    return out


def _realise(pb: Problem, runs: int, *, noisy: bool) -> Realisation:
    sc, st = pb.scenario, pb.settings
    n, S, E = sc.n, pb.steps, pb.receivers.size
    m = [a.m for a in sc.agents]
    mw = max(m, default=0)
    seeds = [st.spec.seed + r for r in range(runs)]
    pick: Callable[[Any], Any] = (lambda s: s) if noisy else (lambda s: None)
    d0 = _draws("process", pick(st.process), seeds, [n], n, S + 1)[:, :, 0]
    dm = _draws("measurement", pick(st.measurement), seeds, m, mw, S + 1)
    w = _draws("communication", pick(st.communication), seeds, [n] * E, n, pb.message_rounds)
    if pb.link_scale is not None:
        w = w * pb.link_scale[None, None, :, None]
    A = sc.plant.A
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = A, np.eye(n)
    PG = sla.expm(M * pb.hold_step)[:n]
    Phi, Gam = PG[:, :n], PG[:, n:]
    x = np.zeros((runs, S + 1, n))
    x[:, 0] = np.asarray(st.spec.x0, dtype=float)
    for g in range(S):
        x[:, g + 1] = x[:, g] @ Phi.T + d0[:, g] @ Gam.T
    return Realisation(d0, dm, w, x, _losses(st, seeds, E, pb.message_rounds))


def _losses(st: RunSettings, seeds: list[int], E: int,
            rounds: int) -> NDArray[np.bool_] | None:
    """The simulator's loss draws: message ``e`` of round ``r`` arrives iff ``u >= loss``."""
    q = float(st.spec.timing.loss)
    if q <= 0 or E == 0 or rounds == 0:
        return None
    rngs = [run_streams(s)["loss"] for s in seeds]
    stream = BlockStream.random("loss", lambda rng, c: rng.random((c, 1, E)), rngs, [E], E)
    out = np.ones((len(seeds), rounds, E), dtype=bool)
    for r in range(rounds):
        out[:, r] = stream.get(r)[:, 0, :] >= q
        stream.release(r)
    return out


class HeldSystem:
    """Exact step maps of per-agent linear observers driven by held signals.

    Agent ``k`` obeys ``dxhat_k/dt = D_k xhat_k + Kx_k x + B_k d_k + U_k u_k`` with
    the plant ``dx/dt = A x + d_0``, ``d_0, d_k`` held on each step and the
    input ``u_k`` following ``du_k/dt = H u_k`` (``H = 0``: zero-order hold;
    ``H = A``: model-based hold). With ``z_k = (x, xhat_k, d_0, d_k, u_k)`` and
    ``dz_k/dt = F_k z_k``, the step map is ``expm(F_k s)`` (Van Loan's
    augmented exponential); its second block row is kept, its last block row
    advances ``u``. One batched ``expm`` per step length (cached).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    Kx, D : ndarray, shape (q, n, n)
    B : ndarray, shape (q, n, m)
    U : ndarray, shape (q, n, n), optional
    H : ndarray, shape (n, n), optional
    """

    def __init__(self, A: Array, Kx: Array, D: Array, B: Array, U: Array | None = None,
                 H: Array | None = None) -> None:
        q, n = Kx.shape[0], A.shape[0]
        m = B.shape[2]
        u = 0 if U is None else n
        size = 3 * n + m + u
        F = np.zeros((q, size, size))
        F[:, :n, :n] = A
        F[:, :n, 2 * n:3 * n] = np.eye(n)
        F[:, n:2 * n, :n] = Kx
        F[:, n:2 * n, n:2 * n] = D
        F[:, n:2 * n, 3 * n:3 * n + m] = B
        if U is not None:
            F[:, n:2 * n, 3 * n + m:] = U
            F[:, 3 * n + m:, 3 * n + m:] = np.zeros((n, n)) if H is None else H
        self._F, self.n, self.m, self.u = F, n, m, u
        self._cache: dict[float, tuple[Array, Array]] = {}

    def maps(self, s: float) -> tuple[Array, Array]:
        """``(row, hold)``: the second block row ``(q, n, size)`` and ``expm(H s)``."""
        hit = self._cache.get(s)
        if hit is None:
            Ex = sla.expm(self._F * s)
            n, m = self.n, self.m
            hit = (np.ascontiguousarray(Ex[:, n:2 * n]),
                   np.ascontiguousarray(Ex[0, 3 * n + m:, 3 * n + m:]))
            self._cache[s] = hit
        return hit

    def step(self, xhat: Array, x: Array, d0: Array, dm: Array, s: float,
             u: Array | None = None) -> tuple[Array, Array | None]:
        """Advance ``xhat`` (runs, q, n) by ``s``; returns ``(xhat, u)`` at the end."""
        row, hold = self.maps(s)
        n, m = self.n, self.m
        out = np.einsum("qab,rb->rqa", row[:, :, :n], x)
        out += np.einsum("qab,rqb->rqa", row[:, :, n:2 * n], xhat)
        out += np.einsum("qab,rb->rqa", row[:, :, 2 * n:3 * n], d0)
        if m:
            out += np.einsum("qab,rqb->rqa", row[:, :, 3 * n:3 * n + m], dm)
        if u is not None:
            out += np.einsum("qab,rqb->rqa", row[:, :, 3 * n + m:], u)
            u = u @ hold.T
        return out, u


def exchange_update(pb: Problem, real: Realisation, xh: Array, g: int, r: int,
                    local: Sequence[Array], edge: Array) -> Array:
    """One exchange round of a consensus-type observer at ``t_g`` (round ``r``).

    Returns ``xhat`` plus, for every agent with a sensor, ``local[i] (y_i -
    C_i xhat_i)``, and for every edge ``e = (j -> i)``, ``edge[e] (xhat_j +
    w_e - xhat_i)`` added to receiver ``i`` (``w``: communication noise).

    Parameters
    ----------
    pb : Problem
        The sampled problem (scenario, hold grid, exchange rounds, edges).
    real : Realisation
        The noise realisation (measurements and ``w``).
    xh : ndarray, shape (runs, p, n)
        Estimates just before the round.
    g, r : int
        Hold-grid index and exchange round.
    local : sequence of ndarray, shape (n, m_i)
        Innovation gain of each agent (ignored for an agent without a sensor).
    edge : ndarray, shape (E, n, n)
        Consensus gain of each edge, in the order of ``pb.receivers``.

    Returns
    -------
    ndarray, shape (runs, p, n)
    """
    out = xh.copy()
    for i, ag in enumerate(pb.scenario.agents):
        if ag.m:
            out[:, i] += (pb.measure(real, g, i) - xh[:, i] @ ag.C.T) @ local[i].T
    recv, send = pb.receivers, pb.senders
    if recv.size:
        diff = xh[:, send] + real.w[:, r] - xh[:, recv]
        ok = real.arrived(r)
        if ok is not None:      # a lost message contributes nothing
            diff = diff * ok[..., None]
        corr = np.einsum("eab,reb->rea", edge, diff)
        np.add.at(out, (slice(None), recv), corr)  # type: ignore[arg-type]  # numpy stubs reject a (slice, array) index in ufunc.at
    return out


def march(pb: Problem, real: Realisation, xhat0: Array,
          flow: Callable[[Array, int], Array],
          exchange: Callable[[Array, int, int], Array]) -> Array:
    """Run a sampled-data observer on the hold grid; returns ``x - xhat`` at the records.

    Parameters
    ----------
    xhat0 : ndarray, shape (runs, q, n)
    flow : callable
        ``flow(xhat, g)``: ``xhat`` at ``t_{g+1}`` from ``xhat`` at ``t_g``.
    exchange : callable
        ``exchange(xhat, g, r)``: the update of exchange round ``r`` at ``t_g``.

    Returns
    -------
    ndarray, shape (runs, K, q, n)
    """
    xh = np.array(xhat0, dtype=float)
    rec = set(pb.record.tolist())
    out = np.zeros((real.runs, pb.record.size, *xh.shape[1:]))
    k = 0
    with np.errstate(over="ignore", invalid="ignore"):
        for g in range(pb.steps + 1):
            r = pb.round_at(g)
            if r is not None:
                xh = exchange(xh, g, r)
            if g in rec:
                out[:, k] = real.x[:, g, None, :] - xh
                k += 1
            if g < pb.steps:
                xh = flow(xh, g)
    return out


def initial_covariance(pb: Problem) -> Array:
    """``P_0 = max(|x_0 - mean_i xhat_i(0)|² / n, 1e-12) I``: the initial error's energy.

    The covariance with which the Kalman-type baselines start; spread evenly
    over the states, as a user who knows only the size of the initial error
    would.
    """
    spec = pb.settings.spec
    e0 = np.asarray(spec.x0, dtype=float) - pb.xhat0.mean(axis=0)
    n = e0.size
    return max(float(e0 @ e0) / n, 1e-12) * np.eye(n)


def per_period_rate(radius: float, period: float) -> float | None:
    """``-ln(radius) / period``: the rate of a per-period contraction (``None`` if not one).

    Examples
    --------
    >>> round(per_period_rate(math.exp(-0.2), 0.1), 12)
    2.0
    """
    return -math.log(radius) / period if 0 < radius < 1 else (math.inf if radius == 0 else None)


def spectral_radius(M: Array) -> float:
    """``max |eig(M)|`` (0 for an empty matrix)."""
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def abscissa(M: Array) -> float:
    """``max Re eig(M)`` (``-inf`` for an empty matrix)."""
    return float(np.max(np.linalg.eigvals(M).real)) if M.size else -math.inf
