"""A floor under the stationary error of *every* design meeting Property 1: the fresh message noise.

At each exchange agent ``i`` receives ``xhat_j + w_ij`` with ``w_ij`` drawn
afresh, independent of everything before and of the plant. So the part of
``e_i`` it injects, ``-sum_j G_ij w_ij``, adds its variance to the rest:
``E|e_i(t)|^2 >= E|injected part(t)|^2`` (the cross term vanishes).

On a hop block ``W_{i,r}`` the injection is ``-N w'`` with ``N Cbar = I - E^{-1} Gamma``
(:mod:`multihop.gains`), ``E = expm(W_{i,r}^T A W_{i,r} T)`` and, by Property 1,
``rho(Gamma) <= b = exp(-rate T)``. Then:

* the least variance over all ``N`` meeting the constraint is
  ``tr(X (Cbar^T S^{-1} Cbar)^{-1} X^T) >= s^2 |X|_F^2 / |Cbar|_2^2`` with
  ``X = E^{-1} (E - Gamma)`` and ``s^2`` the smallest eigenvalue of the
  messages' covariances (Gauss-Markov);
* when ``E`` is orthogonal (an oscillatory block), ``|X|_F = |E - Gamma|_F`` and,
  in a Schur basis ``U`` of ``Gamma``, every diagonal entry of ``U* E U`` has real
  part ``>= c = lambda_min((E + E^T) / 2)`` while every eigenvalue of ``Gamma``
  has modulus ``<= b``: ``|E - Gamma|_F^2 >= n_r (c - b)^2`` when ``c > b``;
* when moreover the block reduces ``A`` (it and its orthogonal complement are
  ``A``-invariant), ``A`` is skew on it and ``C_i W_{i,r} = 0``, it also reduces
  ``F_i = A - W_{i,0} L_i C_i``: its component evolves alone, by the rotation
  ``expm(W^T A W t)``, and keeps the injected norm over the whole period.

Under these conditions ``E|e_i(t)|^2 >= s^2 n_r (c - b)^2 / |Cbar|^2`` at every
``t``, whatever the gains; blocks that fail one of them contribute nothing, so
the floor is always valid (and zero when no block qualifies). For white noise
the Kalman-Bucy filter's mean square adds to it (the rest of the error is a
linear estimator's error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .gains import ObserverDesign
from .noise_covariance import NoiseCovariance

__all__ = ["CommunicationFloor", "communication_floor"]


@dataclass(frozen=True)
class CommunicationFloor:
    """The floor of :func:`communication_floor`.

    Attributes
    ----------
    rms : float
        ``sqrt(mean_i floor_i)``: no design meeting Property 1 at this rate has a
        lower time-averaged RMS error under this communication noise.
    per_agent_rms : tuple of float
        ``sqrt(floor_i)`` per agent.
    blocks : tuple of (str, int)
        The ``(agent, hop)`` blocks that met the conditions.
    """

    rms: float
    per_agent_rms: tuple[float, ...]
    blocks: tuple[tuple[str, int], ...]


def communication_floor(design: ObserverDesign, noise: NoiseCovariance) -> CommunicationFloor:
    """Lower bound on the stationary RMS error of any Property-1 design, from the message noise.

    Parameters
    ----------
    design : ObserverDesign
        Any design of the scenario (only its decomposition and rate are used:
        the bound holds for every gain meeting Property 1).
    noise : NoiseCovariance
        Its ``communication`` covariances are used.

    Returns
    -------
    CommunicationFloor

    Examples
    --------
    >>> from multihop import design, examples, stationary, NoiseCovariance
    >>> d = design(examples.paper())
    >>> nz = NoiseCovariance.held(d.scenario, 0.001, communication=1e-4)
    >>> floor = communication_floor(d, nz)
    >>> len(floor.blocks), floor.rms <= stationary(d, nz).rms
    (4, True)
    """
    sc, dec = design.scenario, design.decomposition
    A, T = sc.plant.A, sc.network.period
    b = math.exp(-design.rate * T)
    first = np.cumsum([0, *[len(v) for v in sc.in_neighbours]])
    per_agent = np.zeros(sc.p)
    used: list[tuple[str, int]] = []
    tol = 1e-9 * max(1.0, float(np.linalg.norm(A)))
    for i, ag in enumerate(dec.agents):
        for r in range(1, ag.hops + 1):
            Wr = ag.W[r]
            nr = Wr.shape[1]
            if nr == 0 or not sc.in_neighbours[i]:
                continue
            Ar = Wr.T @ A @ Wr
            E = sla.expm(Ar * T)
            rest = np.eye(sc.n) - Wr @ Wr.T
            invariant = (float(np.linalg.norm(A @ Wr - Wr @ Ar)) <= tol
                         and float(np.linalg.norm(Wr.T @ A @ rest)) <= tol)
            skew = float(np.linalg.norm(Ar + Ar.T)) <= tol
            blind = float(np.linalg.norm(sc.agents[i].C @ Wr)) <= tol
            c = float(np.linalg.eigvalsh(0.5 * (E + E.T)).min())
            if not (invariant and skew and blind and c > b):
                continue
            Cbar = np.vstack([dec.agents[j].W[r - 1].T @ Wr for j in sc.in_neighbours[i]])
            s2 = min(float(np.linalg.eigvalsh(noise.communication[e]).min())
                     for e in range(first[i], first[i + 1]))
            per_agent[i] += max(s2, 0.0) * nr * (c - b) ** 2 / float(np.linalg.norm(Cbar, 2)) ** 2
            used.append((sc.names[i], r))
    return CommunicationFloor(float(math.sqrt(per_agent.mean())),
                              tuple(float(math.sqrt(v)) for v in per_agent), tuple(used))
