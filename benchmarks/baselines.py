"""What the engine is compared with: the stacked hybrid system integrated the plain way.

The stacked state is ``z = (x, xhat_1, ..., xhat_p)`` (``n (p + 1)`` numbers).
Between jumps

    dx/dt      = A x + d_0
    dxhat_i/dt = A xhat_i + K_i (x - xhat_i) + B_i d_i,   K_i = W_{i,0} L_i C_i, B_i = W_{i,0} L_i

and at every exchange ``xhat_i+ = xhat_i + sum_j G_ij (xhat_j + w_ij - xhat_i)``.
Everything here is built from the design directly (:class:`Stacked`), not from
:mod:`multihop.simulation.engine`, so that the comparisons are independent.

* :func:`run_solve_ivp`: ``scipy.integrate.solve_ivp`` on every period
  (noise-free) or every hold step (held noise), then the jump;
* :func:`run_solve_ivp_dense`: the same with the right-hand side written as one
  dense matrix of the whole stacked system, ``dz/dt = F z + G u``, the most
  literal reading of "integrate the stacked system" (``O((n p)^2)`` per
  evaluation and in memory: moderate sizes only);
* :func:`run_euler`: forward Euler with a fixed step;
* :func:`run_stacked_expm`: the exact flow as ``expm`` of the *whole* stacked
  generator (augmented with the held disturbances), a dense ``N x N`` matrix
  with ``N = n (p + 1) (+ n + sum m_i)``: the high-accuracy reference for
  moderate sizes, against which the engine itself is validated.

All runners return the stacked state just after each jump, shape
``(periods, n (p + 1))``. The exchanges are synchronous at ``t = k T``
(``timer0 = 0``, no jitter, delay or loss), hold steps are ``h = T / q``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from multihop.gains import ObserverDesign

__all__ = ["Noise", "Stacked", "run_euler", "run_solve_ivp", "run_solve_ivp_dense",
           "run_stacked_expm", "stacked_generator"]

Array = NDArray[np.float64]

#: tolerances of the plain solve_ivp baseline (the issue's)
RK45_RTOL, RK45_ATOL = 1e-8, 1e-10


@dataclass(frozen=True)
class Noise:
    """Held disturbances shared by every method of one comparison.

    Attributes
    ----------
    hold : float
        Hold step ``h`` (``T / h`` integer).
    process : ndarray, shape (steps, n)
        ``d_0`` per hold step.
    measurement : ndarray, shape (steps, sum m_i)
        ``d_i`` per hold step, agents in order.
    communication : ndarray, shape (rounds, E, n)
        ``w_ij`` per exchange round, edges ordered by receiver then in-neighbour.
    """

    hold: float
    process: Array
    measurement: Array
    communication: Array

    def simulate_kwargs(self) -> dict[str, object]:
        """Keyword arguments giving the same disturbances to :func:`multihop.simulate`."""
        return {"hold_step": self.hold, "process": self.process,
                "measurement": self.measurement, "communication": self.communication}


@dataclass(frozen=True)
class Stacked:
    """Matrices of the stacked hybrid system, built from a design.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    K : ndarray, shape (p, n, n)
    B : ndarray, shape (p, n, m)
        ``B_i`` zero padded to ``m = max m_i``.
    m : ndarray of int, shape (p,)
    G : ndarray, shape (E, n, n)
    recv, send : ndarray of int, shape (E,)
    period : float
    """

    A: Array
    K: Array
    B: Array
    m: NDArray[np.int64]
    G: Array
    recv: NDArray[np.int64]
    send: NDArray[np.int64]
    period: float

    @property
    def n(self) -> int:
        """Plant states."""
        return int(self.A.shape[0])

    @property
    def p(self) -> int:
        """Agents."""
        return int(self.K.shape[0])

    @classmethod
    def from_design(cls, obs: ObserverDesign) -> Stacked:
        """``K_i``, ``B_i`` and ``G_ij`` from the gains (edge order as in the engine)."""
        sc, dec = obs.scenario, obs.decomposition
        n, p = sc.n, sc.p
        m = np.array([a.m for a in sc.agents], dtype=np.int64)
        K = np.zeros((p, n, n))
        B = np.zeros((p, n, int(m.max(initial=0))))
        for i, ag in enumerate(dec.agents):
            Bi = ag.W[0] @ obs.L[i]
            B[i, :, : m[i]] = Bi
            K[i] = Bi @ sc.agents[i].C
        recv: list[int] = []
        send: list[int] = []
        pos: dict[tuple[int, int], int] = {}
        for i in range(p):
            for j in sc.in_neighbours[i]:
                pos[i, j] = len(recv)
                recv.append(i)
                send.append(j)
        G = np.zeros((len(recv), n, n))
        for i, gains in enumerate(obs.N):
            for g in gains:
                if g.gain.size:
                    G[pos[i, g.sender]] += (dec.agents[i].W[g.hop] @ g.gain
                                            @ dec.agents[g.sender].W[g.hop - 1].T)
        return cls(np.array(sc.plant.A, dtype=float), K, B, m, G, np.array(recv, dtype=np.int64),
                   np.array(send, dtype=np.int64), sc.network.period)

    # -- the hybrid system --------------------------------------------------------
    def rhs(self, z: Array, d0: Array, Bd: Array) -> Array:
        """``dz/dt`` for the held ``d_0`` (n) and ``B_i d_i`` stacked as ``Bd`` (p, n)."""
        n = self.n
        x = z[:n]
        X = z[n:].reshape(self.p, n)
        dz = np.empty_like(z)
        dz[:n] = self.A @ x + d0
        dX = X @ self.A.T + np.matmul(self.K, (x - X)[:, :, None])[:, :, 0] + Bd
        dz[n:] = dX.reshape(-1)
        return dz

    def jump(self, z: Array, w: Array | None) -> Array:
        """The consensus jump of every agent (``w``: (E, n) or None)."""
        n = self.n
        X = z[n:].reshape(self.p, n)
        diff = X[self.send] - X[self.recv]
        if w is not None:
            diff = diff + w
        corr = np.matmul(self.G, diff[:, :, None])[:, :, 0]
        delta = np.zeros_like(X)
        np.add.at(delta, self.recv, corr)
        out = z.copy()
        out[n:] = (X + delta).reshape(-1)
        return out

    def held_input(self, noise: Noise | None, g: int) -> tuple[Array, Array]:
        """``(d_0, B_i d_i)`` on hold step ``g`` (zeros without noise)."""
        if noise is None:
            return np.zeros(self.n), np.zeros((self.p, self.n))
        dm = np.zeros((self.p, self.B.shape[2]))
        flat = noise.measurement[g]
        off = 0
        for i, mi in enumerate(self.m):
            dm[i, :mi] = flat[off:off + mi]
            off += int(mi)
        return noise.process[g], np.matmul(self.B, dm[:, :, None])[:, :, 0]

    def z0(self, x0: Array, xhat0: Array) -> Array:
        """Stacked initial state."""
        return np.concatenate([np.asarray(x0, dtype=float), np.asarray(xhat0, float).ravel()])


def _holds_per_period(st: Stacked, noise: Noise | None) -> int:
    return 1 if noise is None else round(st.period / noise.hold)


def run_solve_ivp(st: Stacked, z0: Array, periods: int, noise: Noise | None = None, *,
                  method: str = "RK45", rtol: float = RK45_RTOL,
                  atol: float = RK45_ATOL) -> Array:
    """Integrate each period (or each hold step) with ``solve_ivp``, then jump.

    Returns
    -------
    ndarray, shape (periods, n (p + 1))
        The stacked state just after each jump.
    """
    q = _holds_per_period(st, noise)
    h = st.period / q
    z = np.array(z0, dtype=float)
    out = np.empty((periods, z.size))
    for k in range(periods):
        for s in range(q):
            d0, Bd = st.held_input(noise, k * q + s)
            t0 = k * st.period + s * h
            sol = solve_ivp(lambda _t, y, d0=d0, Bd=Bd: st.rhs(y, d0, Bd), (t0, t0 + h), z,
                            method=method, rtol=rtol, atol=atol, t_eval=[t0 + h])
            if not sol.success:  # pragma: no cover - defensive
                raise RuntimeError(f"solve_ivp failed: {sol.message}")
            z = sol.y[:, -1]
        z = st.jump(z, None if noise is None else noise.communication[k])
        out[k] = z
    return out


def run_solve_ivp_dense(st: Stacked, z0: Array, periods: int, noise: Noise | None = None, *,
                        rtol: float = RK45_RTOL, atol: float = RK45_ATOL) -> Array:
    """:func:`run_solve_ivp` (RK45) with the dense stacked matrix as right-hand side."""
    q = _holds_per_period(st, noise)
    h = st.period / q
    N = st.n * (st.p + 1)
    F = stacked_generator(st, noise is not None)
    Fz, Fu = np.ascontiguousarray(F[:N, :N]), np.ascontiguousarray(F[:N, N:])
    z = np.array(z0, dtype=float)
    out = np.empty((periods, N))
    for k in range(periods):
        for s in range(q):
            t0 = k * st.period + s * h
            c = np.zeros(N)
            if noise is not None:
                g = k * q + s
                c = Fu @ np.concatenate([noise.process[g], noise.measurement[g]])
            sol = solve_ivp(lambda _t, y, c=c: Fz @ y + c, (t0, t0 + h), z, method="RK45",
                            rtol=rtol, atol=atol, t_eval=[t0 + h])
            z = sol.y[:, -1]
        z = st.jump(z, None if noise is None else noise.communication[k])
        out[k] = z
    return out


def run_euler(st: Stacked, z0: Array, periods: int, noise: Noise | None = None, *,
              dt: float = 0.01) -> Array:
    """Forward Euler with step ``dt`` (``dt`` must divide the hold step or the period)."""
    q = _holds_per_period(st, noise)
    h = st.period / q
    sub = round(h / dt)
    if sub < 1 or abs(sub * dt - h) > 1e-12 * h:
        raise ValueError(f"Euler step {dt} must divide the hold step {h}")
    z = np.array(z0, dtype=float)
    out = np.empty((periods, z.size))
    for k in range(periods):
        for s in range(q):
            d0, Bd = st.held_input(noise, k * q + s)
            for _ in range(sub):
                z = z + dt * st.rhs(z, d0, Bd)
        z = st.jump(z, None if noise is None else noise.communication[k])
        out[k] = z
    return out


def stacked_generator(st: Stacked, held: bool) -> Array:
    """The dense generator of ``(x, xhat, [d_0, d_1..d_p])`` (zero rows for held inputs)."""
    n, p = st.n, st.p
    N = n * (p + 1)
    M = int(st.m.sum()) if held else 0
    size = N + (n + M if held else 0)
    F = np.zeros((size, size))
    F[:n, :n] = st.A
    off = n
    col = N + n
    for i in range(p):
        F[off:off + n, :n] = st.K[i]
        F[off:off + n, off:off + n] = st.A - st.K[i]
        if held:
            mi = int(st.m[i])
            F[off:off + n, col:col + mi] = st.B[i, :, :mi]
            col += mi
        off += n
    if held:
        F[:n, N:N + n] = np.eye(n)
    return F


def run_stacked_expm(st: Stacked, z0: Array, periods: int, noise: Noise | None = None) -> Array:
    """Exact reference: ``expm`` of the whole stacked (augmented) generator.

    One dense exponential of size ``N = n (p + 1)`` (noise-free, per period) or
    ``N + n + sum m_i`` (per hold step), then matrix-vector products.
    """
    q = _holds_per_period(st, noise)
    h = st.period / q
    held = noise is not None
    E = sla.expm(stacked_generator(st, held) * h)
    N = st.n * (st.p + 1)
    z = np.array(z0, dtype=float)
    out = np.empty((periods, N))
    for k in range(periods):
        for s in range(q):
            if held:
                assert noise is not None
                g = k * q + s
                z = E[:N] @ np.concatenate([z, noise.process[g], noise.measurement[g]])
            else:
                z = E @ z
        z = st.jump(z, None if noise is None else noise.communication[k])
        out[k] = z
    return out
