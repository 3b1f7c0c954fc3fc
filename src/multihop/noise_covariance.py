"""Second moments of the disturbances: what :func:`multihop.stationary` needs of the noise.

:class:`NoiseCovariance` holds the covariances of ``d_0``, ``d_i`` (held on
the simulator's hold step, or continuous white noise with intensities) and
of every message's ``w_ij``. :func:`entry_variance` is the variance of the
simulator's own noise models (the "gaussian" one is a Gaussian scaled onto
the sphere of its bound when outside it, not a Gaussian).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.special as sps
from numpy.typing import ArrayLike, NDArray

from .exceptions import InvalidInputError
from .model import Scenario
from .simulation.disturbances import BallNoise, BoxNoise, GaussianNoise, NoiseModel

__all__ = ["NoiseCovariance", "entry_variance"]

Array = NDArray[np.float64]


def entry_variance(model: NoiseModel | None, dim: int) -> float:
    """Variance of one entry of a ``dim``-block drawn by the simulator's ``model``.

    ``ball``: ``b² / (dim + 2)``; ``box``: ``b² / (3 dim)``; ``gaussian``
    (entries ``N(0, s²)``, ``s = b / 2``, scaled onto the sphere of radius ``b``
    when outside, i.e. ``|v|² = min(s² X, b²)`` with ``X ~ chi²_dim``):
    ``s² (dim F_{dim+2}(4) + 4 (1 - F_dim(4))) / dim``, ``F_k`` the chi-square
    distribution function, by ``E[X; X < c] = k F_{k+2}(c)``. Every model is
    isotropic, so the covariance of a block is this variance times ``I``.

    Parameters
    ----------
    model : NoiseModel or None
        The simulator's noise model (``None``: no noise).
    dim : int
        Size of the block.

    Returns
    -------
    float

    Examples
    --------
    >>> from multihop.simulation import BallNoise, BoxNoise, GaussianNoise
    >>> entry_variance(BallNoise(1.0), 2), entry_variance(BoxNoise(3.0), 3)
    (0.25, 1.0)
    >>> round(entry_variance(GaussianNoise(0.2), 1), 6)     # 0.01 without the scaling
    0.009205
    """
    if model is None or dim == 0:
        return 0.0
    b = model.bound
    if isinstance(model, BallNoise):
        return b * b / (dim + 2)
    if isinstance(model, BoxNoise):
        return b * b / (3 * dim)
    if not isinstance(model, GaussianNoise):  # pragma: no cover - NoiseModel is closed
        raise InvalidInputError(f"unknown noise model {model!r}", "noise")
    F = sps.gammainc   # chi-square cdf: F_k(x) = P(k / 2, x / 2)
    return float((b / 2) ** 2 * (dim * F(dim / 2 + 1, 2.0) + 4.0 * (1.0 - F(dim / 2, 2.0))) / dim)


def _psd(a: ArrayLike, dim: int, name: str) -> Array:
    """``a`` as a symmetric positive semidefinite ``dim x dim`` matrix (a scalar means ``a I``)."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(dim)
    if arr.shape != (dim, dim):
        raise InvalidInputError.at_field(f"has shape {arr.shape}; expected ({dim}, {dim})"
                                " (a covariance matrix, or a scalar for a multiple of I)", name)
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError.at_field("contains NaN or inf", name)
    if not np.allclose(arr, arr.T, atol=1e-12 * max(1.0, float(np.abs(arr).max(initial=0)))):
        raise InvalidInputError.at_field("is not symmetric", name)
    if dim and float(np.linalg.eigvalsh(arr).min()) < -1e-12 * max(1.0, float(np.abs(arr).max())):
        raise InvalidInputError.at_field("is not positive semidefinite (a covariance must be)",
                                name)
    out = 0.5 * (arr + arr.T)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class NoiseCovariance:
    """Second moments of the disturbances ``d_0``, ``d_i`` and ``w_ij``.

    Build it with :meth:`held` (the simulator's zero-order-hold noise),
    :meth:`white` (continuous white noise) or :meth:`from_scenario` (the
    scenario's ``[simulation.disturbances]``, exactly as the simulator draws them).

    Attributes
    ----------
    process : ndarray, shape (n, n)
        Held: ``Cov(d_0[g])`` of one hold step. White: intensity ``Q_0``.
    measurement : tuple of ndarray
        Per agent ``(m_i, m_i)``: ``Cov(d_i[g])`` (held) or intensity ``R_i`` (white).
    communication : tuple of ndarray
        Per edge ``(n, n)``: ``Cov(w_ij)`` of one message, edges ordered by
        receiver (agent order), then by in-neighbour (``Scenario.in_neighbours``).
    hold_step : float or None
        ``h`` for held noise; ``None`` for white noise.
    """

    process: Array
    measurement: tuple[Array, ...]
    communication: tuple[Array, ...]
    hold_step: float | None

    @property
    def white_noise(self) -> bool:
        """True for continuous white noise (no hold step)."""
        return self.hold_step is None

    @classmethod
    def held(cls, scenario: Scenario, hold_step: float, process: ArrayLike = 0.0,
             measurement: ArrayLike | Sequence[ArrayLike] = 0.0,
             communication: ArrayLike | Sequence[ArrayLike] = 0.0) -> NoiseCovariance:
        """Noise held on steps ``hold_step``; covariances per step (or per message).

        Parameters
        ----------
        scenario : Scenario
            Gives ``n``, the ``m_i`` and the edges.
        hold_step : float
            ``h`` (``period / h`` must be an integer).
        process : float or (n, n) array
            ``Cov(d_0[g])`` (a scalar ``s`` means ``s I``).
        measurement : float, (m, m) array, or one per agent
            ``Cov(d_i[g])``.
        communication : float, (n, n) array, or one per edge
            ``Cov(w_ij)``.

        Examples
        --------
        >>> from multihop import examples
        >>> nz = NoiseCovariance.held(examples.paper(), 0.001, 1e-4, 1e-4, [1e-5, 0, 0, 0])
        >>> len(nz.communication), float(nz.communication[0][0, 0])
        (4, 1e-05)
        """
        h = float(hold_step)
        if not (math.isfinite(h) and h > 0):
            raise InvalidInputError.at_field(f"must be > 0; got {hold_step!r}", "hold_step")
        T = scenario.network.period
        if abs(T / h - round(T / h)) > 1e-9 * max(1.0, T / h):
            raise InvalidInputError(f"`network.period` = {T} is not a multiple of `hold_step` ="
                                    f" {h}; choose h = T / N", "hold_step")
        return cls._build(scenario, process, measurement, communication, h)

    @classmethod
    def white(cls, scenario: Scenario, process: ArrayLike = 0.0,
              measurement: ArrayLike | Sequence[ArrayLike] = 0.0,
              communication: ArrayLike | Sequence[ArrayLike] = 0.0) -> NoiseCovariance:
        """Continuous white ``d_0``, ``d_i`` (intensities) and per-message ``w_ij`` covariances.

        Examples
        --------
        >>> from multihop import examples
        >>> NoiseCovariance.white(examples.paper(), 1e-3).white_noise
        True
        """
        return cls._build(scenario, process, measurement, communication, None)

    @classmethod
    def _build(cls, sc: Scenario, process: ArrayLike, measurement: Any, communication: Any,
               h: float | None) -> NoiseCovariance:
        n = sc.n
        ms = [a.m for a in sc.agents]
        edges = [(i, j) for i in range(sc.p) for j in sc.in_neighbours[i]]
        meas = _per(measurement, len(ms), "measurement")
        comm = _per(communication, len(edges), "communication")
        return cls(_psd(process, n, "process"),
                   tuple(_psd(v, m, f"measurement[{sc.names[i]}]")
                         for i, (v, m) in enumerate(zip(meas, ms, strict=True))),
                   tuple(_psd(v, n, f"communication[{sc.names[j]}->{sc.names[i]}]")
                         for v, (i, j) in zip(comm, edges, strict=True)), h)

    @classmethod
    def from_scenario(cls, scenario: Scenario, **overrides: Any) -> NoiseCovariance:
        """The covariances of the noise the simulator draws for ``scenario``.

        Parameters
        ----------
        scenario : Scenario
            Its ``[simulation]`` section (hold step, disturbance bounds and kind).
        **overrides
            Settings replacing the scenario's, as for :func:`multihop.simulate`
            (``process=``, ``kind=``, ``hold_step=`` ...).

        Raises
        ------
        InvalidInputError
            A disturbance given as samples or a function (no covariance known),
            or exchanges off the hold grid (``timer0`` not a multiple of ``h``).

        Examples
        --------
        >>> from multihop import examples
        >>> nz = NoiseCovariance.from_scenario(examples.paper(), process=0.02, kind="gaussian")
        >>> nz.hold_step, round(float(nz.process[0, 0]), 8)
        (0.001, 7.293e-05)
        """
        from .simulation.settings import Overrides, resolve_settings

        st = resolve_settings(scenario, Overrides(**overrides))
        sc, spec = st.scenario, st.spec
        h = float(spec.hold_step)  # type: ignore[arg-type]  # resolved: never None
        k0 = spec.timer0 / h
        if abs(k0 - round(k0)) > 1e-9 * max(1.0, k0):
            raise InvalidInputError.at_field(
                f"= {spec.timer0} is not a multiple of `simulation.hold_step`"
                f" = {h}: the exchanges fall inside hold steps; set timer0 = k * hold_step",
                "simulation.timer0")
        models = {}
        for name in ("process", "measurement", "communication"):
            src = getattr(st, name)
            if src is not None and not isinstance(src, BallNoise | BoxNoise | GaussianNoise):
                raise InvalidInputError.at_field(
                    "is given as samples or a function: its covariance is unknown;"
                    " give a bound (or use NoiseCovariance.held)", name)
            models[name] = src
        n = sc.n
        E = sum(len(v) for v in sc.in_neighbours)
        return cls._build(sc, entry_variance(models["process"], n),
                          [entry_variance(models["measurement"], a.m) for a in sc.agents],
                          [entry_variance(models["communication"], n)] * E, h)


def _per(value: Any, count: int, name: str) -> list[Any]:
    """One entry per item: a scalar or one matrix broadcast, or a sequence of ``count``."""
    arr = value if isinstance(value, list | tuple) else None
    if arr is None:
        return [value] * count
    if len(arr) != count:
        raise InvalidInputError.at_field(f"has {len(arr)} entries; expected {count} (one per"
                                f" {'agent' if name == 'measurement' else 'edge'})", name)
    return list(arr)
