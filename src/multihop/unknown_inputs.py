"""ISS gain ``gamma_u`` of the inputs an agent does not know (``[[agents]] inputs = [...]``).

Argument
--------
Agent ``i``'s observer copies ``B_i^u u = B S_i u`` with ``S_i`` the 0/1
diagonal of the inputs it knows. Its error ``e_i = x - xhat_i`` then obeys
``de_i/dt = (A - K_i) e_i + d_0 - B_i d_i + B (I - S_i) u``: the unknown part
``B (I - S_i) u`` enters each agent's error like a process disturbance of
its own, and the jumps do not see ``u`` at all. In the coordinates of Lemma 1
(``eps_{i,r} = W_{i,r}^T e_i``) the flow is therefore

    d eps/dt = A_eps eps + R d + R_u u,    R_u = col_i col_r W_{i,r}^T B (I - S_i),

the same hybrid system with one more flow input. The exact rung's bound on
the response to a flow input (:mod:`multihop.certificate.direct`:
``gamma_C = sup_s [int_0^T |E_u R| du + sum_k int_0^T |E_s M^k J E_u R| du]``)
uses nothing of ``R`` but its columns, so the same computation with ``R_u``
in place of ``R`` bounds the response to ``u``:

    |e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C |d|_inf + gamma_D |w|_inf
              + gamma_u |u|_inf

(superposition: the system is linear, the four parts add), at the certified
rate of the design. ``|u|_inf`` is the sup over time of the Euclidean norm of
the whole input vector (the known entries are multiplied by zero). Where
every agent knows every input ``R_u = 0`` and ``gamma_u = 0`` exactly.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .blas import blas_threads
from .certificate import Certificate, certified_rate
from .certificate.direct import direct_constants
from .errordyn import ErrorDynamics, error_dynamics
from .gains import ObserverDesign

__all__ = ["InputGain", "input_gain", "unknown_input_matrix"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class InputGain:
    """``gamma_u``: the gain from the unknown inputs to the stacked error.

    Attributes
    ----------
    gamma_u : float
        ``sup_t |e(t)| <= gamma_u |u|_inf`` from a zero error, no disturbance.
    rate : float
        The certified rate it goes with (the design's certificate).
    unknown : dict of str to tuple of int
        Per agent, the inputs it does not know (agents knowing all left out).
    method : str
        ``"direct"`` (the exact rung), or ``"none"`` when every input is known.
    seconds : float
        Wall time.
    """

    gamma_u: float
    rate: float
    unknown: dict[str, tuple[int, ...]]
    method: str
    seconds: float

    def bound(self, certificate: Certificate, t: float | Array, e0: float, d_inf: float = 0.0,
              w_inf: float = 0.0, u_inf: float = 0.0) -> float | Array:
        """The certificate's ISS bound plus ``gamma_u |u|_inf`` (same rate)."""
        return certificate.bound(t, e0, d_inf, w_inf) + self.gamma_u * u_inf


def unknown_input_matrix(ed: ErrorDynamics) -> Array:
    """``R_u`` (n_eps x q): how the inputs each agent does not know enter ``eps``."""
    sc = ed.design.scenario
    q = sc.plant.ninputs
    B = np.asarray(sc.plant.B)
    e = np.zeros((q, sc.p, sc.n))
    for i, ag in enumerate(sc.agents):
        e[:, i, :] = (B * ~ag.knows(q)[None, :]).T          # column k: B (I - S_i) e_k
    return ed.to_eps(e).T


def input_gain(design: ObserverDesign, *, dynamics: ErrorDynamics | None = None,
               rate: float | None = None) -> InputGain:
    """Certify ``gamma_u`` (argument in the module notes and docs/theory.md).

    Parameters
    ----------
    design : ObserverDesign
        The design, its agents' known inputs in its scenario (``Agent.inputs``).
    dynamics : ErrorDynamics, optional
        Lemma 1's matrices, if already built.
    rate : float, optional
        Rate of the bound; default :func:`multihop.certificate.certified_rate`.

    Raises
    ------
    CertificateError
        Above the exact rung's size (``n p > 2000``).

    Examples
    --------
    >>> import numpy as np
    >>> from multihop.gains import design
    >>> from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
    >>> pl = Plant([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    >>> sc = Scenario(pl, (Agent("a", [[1.0, 0.0]]), Agent("b", [[1.0, 0.0]], inputs=[])),
    ...               Network((("a", "b"), ("b", "a")), 0.1), DesignSpec(1.0))
    >>> g = input_gain(design(sc))
    >>> g.unknown, g.gamma_u > 0
    ({'b': (0,)}, True)
    """
    start = time.perf_counter()
    sc = design.scenario
    q = sc.plant.ninputs
    unknown = {a.name: tuple(int(k) for k in np.flatnonzero(~a.knows(q))) for a in sc.agents}
    unknown = {k: v for k, v in unknown.items() if v}
    r = certified_rate(design) if rate is None else float(rate)
    if not unknown or not np.any(sc.plant.B):
        return InputGain(0.0, r, unknown, "none", time.perf_counter() - start)
    ed = error_dynamics(design) if dynamics is None else dynamics
    Ru = sp.csr_array(unknown_input_matrix(ed))
    # the observer as stored (issue 26): the full closed loop, which the direct rung needs
    # no hop pattern for; dataclasses.replace keeps nothing cached of the other R
    swapped = dataclasses.replace(ed.full, R_sparse=Ru)
    with blas_threads(swapped.size):
        _kappa, gamma_u, _gd, _det = direct_constants(swapped, r)
    return InputGain(float(gamma_u), r, unknown, "direct", time.perf_counter() - start)
