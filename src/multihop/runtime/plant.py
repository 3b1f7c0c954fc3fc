"""The seeded plant of a live run: ``x`` on the step grid and every sensor's ``y_i``.

There is no plant process. Every agent process holds the same
:class:`PlantModel` (the scenario, ``x_0``, the seed) and computes its own
measurement ``y_i(t_m) = C_i x(t_m) + d_i(t_m)`` on the grid ``t_m = m h``;
the launcher computes the same ``x`` for the trace's ground truth. The only
traffic of a run is then the exchange every ``T``, as in a deployment.

Propagation
-----------
``x_{m+1} = Phi x_m + Gamma (d_0(m) + B u(m))`` with ``[Phi | Gamma]`` the plant block
of the engine's held step map (:meth:`~multihop.simulation.engine.Discretisation.maps`,
``expm([[A, I], [0, 0]] h)``), exact for ``d_0`` and ``u`` held on the step: the
simulator's plant, which sees the known input ``B u`` through its ``d_0``
column (:meth:`~multihop.simulation.engine.ObserverMatrices.with_inputs`). The
known inputs are the scenario's ``[simulation.inputs]`` on the simulator's
hold grid (:class:`.inputs.ScenarioSource`). The
disturbances are those of the simulator (:mod:`multihop.simulation.disturbances`):
``d_0`` and ``d_i`` are drawn from the ``process`` and ``measurement`` streams
of :func:`~multihop.simulation.disturbances.run_streams` (``seed``), one value
per hold step ``g`` of ``simulation.hold_step`` (a multiple ``q h`` of the
sample period: step ``m`` uses ``g = m // q``), so ``d`` has the simulator's
values and the same float operations run in every process: all agents see
the same ``x`` bit for bit.

States are computed in blocks of :data:`BLOCK` steps on demand, and only the
last :data:`KEEP` blocks are kept (bounded memory); asking for an older step
recomputes from ``x_0`` (a restarted agent does that once).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..model import InputSignal, Scenario
from ..simulation.disturbances import BlockStream, NoiseModel, noise, run_streams
from .inputs import ScenarioSource, hold_ratio

__all__ = ["BLOCK", "KEEP", "PlantModel", "plant_state"]

Array = NDArray[np.float64]
#: steps per computed block of plant states
BLOCK = 256
#: blocks kept in memory (agents of one process lagging each other by more recompute)
KEEP = 64


def plant_state(A: Array, x0: Array, t: Array | float) -> Array:
    """``x(t) = expm(A t) x0`` for each ``t`` (seconds since the start), shape ``(..., n)``.

    Examples
    --------
    >>> A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    >>> np.round(plant_state(A, np.array([1.0, 0.0]), [0.0, np.pi]), 12).tolist()
    [[1.0, 0.0], [-1.0, -0.0]]
    """
    import scipy.linalg as sla

    t = np.asarray(t, dtype=float)
    E = sla.expm(A[None] * t.reshape(-1, 1, 1))
    return (E @ x0).reshape(*t.shape, -1)


class PlantModel:
    """The plant and sensors of a scenario on the grid ``t_m = m h`` (see the module notes).

    Parameters
    ----------
    scenario : Scenario
    plant_map : ndarray, shape (n, 2n)
        ``[Phi | Gamma]`` over one step ``h`` (``Discretisation(..., held=True).maps(h).plant``).
    x0 : ndarray, shape (n,)
    step : float
        The sample period ``h``.
    seed : int
        Seed of the disturbance streams (the simulator's ``simulation.seed``).
    process, measurement : NoiseModel, optional
        The disturbance models (None: none).
    hold_step : float, optional
        Hold step of the disturbances and inputs; a multiple of ``step`` (default
        ``step``).
    inputs : InputSignal, optional
        The known input ``u(t)`` of a plant with ``B`` (None: ``u = 0``).

    Raises
    ------
    InvalidInputError
        ``hold_step`` is not a multiple of ``step`` while a disturbance or an
        input is on.

    Examples
    --------
    >>> from multihop import design
    >>> from multihop.examples import oscillators
    >>> from multihop.runtime.observer import LocalObserver
    >>> from multihop.simulation.engine import ObserverMatrices
    >>> sc = oscillators(relay=False)
    >>> obs = LocalObserver(ObserverMatrices.from_design(design(sc)), 0)
    >>> pm = PlantModel(sc, obs.disc.maps(0.01).plant, np.array([1.0, 0.0]), 0.01, seed=0)
    >>> bool(np.allclose(pm.state(100), [np.cos(1.0), -np.sin(1.0)]))
    True
    >>> pm.measure(0, 100).round(6).tolist()            # y_a = x_1
    [0.540302]
    """

    def __init__(self, scenario: Scenario, plant_map: Array, x0: Array, step: float,
                 seed: int, process: NoiseModel | None = None,
                 measurement: NoiseModel | None = None, hold_step: float | None = None,
                 inputs: InputSignal | None = None) -> None:
        n = scenario.n
        self.n, self.p, self.h = n, scenario.p, float(step)
        self.C = [np.array(a.C, dtype=float).reshape(-1, n) for a in scenario.agents]
        self.dims = [c.shape[0] for c in self.C]
        self.width = max(self.dims, default=0)
        pm = np.asarray(plant_map, dtype=float)
        if pm.shape != (n, 2 * n):
            raise InvalidInputError.at_field(f"has shape {pm.shape}; expected ({n}, {2 * n})",
                                    "plant_map")
        self.Phi, self.Gamma = np.ascontiguousarray(pm[:, :n]), np.ascontiguousarray(pm[:, n:])
        self.x0 = np.array(x0, dtype=float).reshape(n)
        self.seed = int(seed)
        self.process = process if process is not None and process.bound > 0 else None
        self.measurement = measurement if measurement is not None and measurement.bound > 0 \
            else None
        self.q = 1
        B = np.asarray(scenario.plant.B, dtype=float).reshape(n, -1)
        self.B = np.ascontiguousarray(B) if B.shape[1] and inputs is not None else None
        if (self.process or self.measurement or self.B is not None) and hold_step is not None:
            self.q = hold_ratio(hold_step, self.h, "disturbances" if self.B is None
                                else "inputs")
        self.inputs = None if self.B is None else ScenarioSource(
            inputs, tuple(range(self.B.shape[1])), self.h, self.q * self.h)
        self._reset()

    @classmethod
    def for_run(cls, scenario: Scenario, plant_map: Array, x0: Sequence[float] | Array,
                step: float, seed: int) -> PlantModel:
        """The model with the scenario's ``[simulation.disturbances]`` and ``[simulation.inputs]``.

        None of either without a ``[simulation]`` table.
        """
        spec = scenario.simulation
        if spec is None:
            return cls(scenario, plant_map, np.asarray(x0, dtype=float), step, seed)
        dist = spec.disturbances
        hold = spec.resolved(period=scenario.network.period, n=scenario.n,
                             names=scenario.names).hold_step
        return cls(scenario, plant_map, np.asarray(x0, dtype=float), step, seed,
                   noise(dist.kind, dist.process) if dist.process > 0 else None,
                   noise(dist.kind, dist.measurement) if dist.measurement > 0 else None,
                   hold, spec.inputs if scenario.plant.ninputs else None)

    def _reset(self) -> None:
        rng = run_streams(self.seed)
        n, dims, w = self.n, self.dims, self.width
        proc, meas = self.process, self.measurement
        self._d0 = BlockStream.random("process", lambda g, c: proc.draw(g, c, [n], n),
                                      [rng["process"]], [n], n) if proc else None
        self._dm = BlockStream.random("measurement", lambda g, c: meas.draw(g, c, dims, w),
                                      [rng["measurement"]], dims, w) if meas else None
        self._blocks: dict[int, tuple[Array, Array | None]] = {}
        self._next = 0
        self._x = self.x0.copy()

    def _block(self, b: int) -> tuple[Array, Array | None]:
        hit = self._blocks.get(b)
        if hit is not None:
            return hit
        if b < self._next:                      # released: recompute from x_0
            self._reset()
        while self._next <= b:
            m0 = self._next * BLOCK
            X = np.empty((BLOCK, self.n))
            D = np.zeros((BLOCK, self.p, self.width)) if self._dm is not None else None
            x = self._x
            BU = None
            if self.inputs is not None and self.B is not None:
                BU = self.inputs.read_steps(m0, m0 + BLOCK) @ self.B.T    # (BLOCK, n)
            for s in range(BLOCK):
                g = (m0 + s) // self.q
                X[s] = x
                if D is not None and self._dm is not None:
                    D[s] = self._dm.get(g)[0]
                if self._d0 is not None:
                    d0 = self._d0.get(g)[0, 0]
                    x = self.Phi @ x + self.Gamma @ (d0 if BU is None else d0 + BU[s])
                    self._d0.release(g)
                elif BU is not None:
                    x = self.Phi @ x + self.Gamma @ BU[s]
                else:
                    x = self.Phi @ x
                if self._dm is not None:
                    self._dm.release(g)
            self._x = x
            self._blocks[self._next] = (X, D)
            for old in [k for k in self._blocks if k <= self._next - KEEP]:
                del self._blocks[old]
            self._next += 1
        return self._blocks[b]

    def state(self, m: int) -> Array:
        """``x(t_m)``, shape (n,)."""
        X, _ = self._block(m // BLOCK)
        return X[m % BLOCK]

    def states(self, m0: int, m1: int) -> Array:
        """``x(t_m)`` for ``m0 <= m < m1``, shape (m1 - m0, n)."""
        out = np.empty((max(0, m1 - m0), self.n))
        m = m0
        while m < m1:
            X, _ = self._block(m // BLOCK)
            a = m % BLOCK
            take = min(BLOCK - a, m1 - m)
            out[m - m0:m - m0 + take] = X[a:a + take]
            m += take
        return out

    def measure(self, i: int, m: int) -> Array:
        """``y_i(t_m) = C_i x(t_m) + d_i(g)``, shape (m_i,)."""
        X, D = self._block(m // BLOCK)
        y = self.C[i] @ X[m % BLOCK]
        return y if D is None else y + D[m % BLOCK, i, : self.dims[i]]

    def measure_steps(self, i: int, m0: int, m1: int) -> Array:
        """``y_i(t_m)`` for ``m0 <= m < m1``, shape (m1 - m0, m_i): :meth:`measure` per row."""
        out = np.empty((max(0, m1 - m0), self.dims[i]))
        m = m0
        while m < m1:
            X, D = self._block(m // BLOCK)
            a = m % BLOCK
            take = min(BLOCK - a, m1 - m)
            Y = X[a:a + take] @ self.C[i].T
            if D is not None:
                Y += D[a:a + take, i, : self.dims[i]]
            out[m - m0:m - m0 + take] = Y
            m += take
        return out

    def measure_group(self, indices: Sequence[int], m0: int, m1: int) -> Array:
        """``y_i(t_m)`` of the agents ``indices`` (all of one ``m_i``) at once.

        Shape (len(indices), m1 - m0, m_i): one product with the stacked ``C_i``
        per block of states, the batched form of :meth:`measure_steps`.
        """
        idx = [int(i) for i in indices]
        mi = self.dims[idx[0]] if idx else 0
        if any(self.dims[i] != mi for i in idx):
            raise InvalidInputError("`measure_group` takes agents of one measurement size",
                                    "indices")
        K, S = len(idx), max(0, m1 - m0)
        out = np.empty((K, S, mi))
        if not (K and S and mi):
            return out
        C = np.concatenate([self.C[i] for i in idx])          # (K m_i, n)
        m = m0
        while m < m1:
            X, D = self._block(m // BLOCK)
            a = m % BLOCK
            take = min(BLOCK - a, m1 - m)
            Y = (X[a:a + take] @ C.T).reshape(take, K, mi).transpose(1, 0, 2)
            if D is not None:
                Y = Y + D[a:a + take, idx, :mi].transpose(1, 0, 2)
            out[:, m - m0:m - m0 + take] = Y
            m += take
        return out

    def time_of(self, t: float) -> int:
        """The grid step at (or just before) ``t`` seconds."""
        return max(0, math.floor(t / self.h + 1e-9))
