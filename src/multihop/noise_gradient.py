"""Exact gradient of the stationary mean-square error: the adjoint periodic Lyapunov equation.

:func:`multihop.stationary` (held noise, :mod:`multihop.stationary_covariance`)
computes, on the hold grid ``t = q h`` of one period (``T = N h``), the
covariance ``P_q`` of ``e = col_i e_i`` from

    P_{q+1} = Phi P_q Phi^T + Gamma S Gamma^T,   q = 0 .. N - 1,
    P_0     = J P_N J^T + W                      (the exchange; periodic),

``Phi = blockdiag_i Phi_i``, ``Gamma = blockdiag_i Gamma_i`` (the hold step
``[Phi_i, Gamma_i] = [I, 0] expm([[F_i, I], [0, 0]] h)``), ``S = 1 1^T (x) S_0
+ blockdiag_i B_i S_i B_i^T`` and ``W = blockdiag_i sum_j G_ij S_ij G_ij^T``,
and the time-averaged mean square

    f = (1 / (p T)) [ sum_{q < N} tr(P_q Z) + N sum_i tr(S_ii Z22_i) ],

``Z = blockdiag_i Z11_i`` and ``Z22_i`` the blocks of the exact step Gramian
``int_0^h expm(X_i s)^T E^T E expm(X_i s) ds`` (Van Loan).

Adjoint
-------
With ``Y = Z / (p T)``, the multipliers ``Lambda_q`` (the sensitivity of ``f``
to a perturbation of ``P_q``) obey the *adjoint* periodic recursion, backwards,

    Lambda_q = Y + Phi^T Lambda_{q+1} Phi,   q = N - 1 .. 0,
    Lambda_N = J^T Lambda_0 J,

so ``Lambda_0`` solves the adjoint discrete Lyapunov equation
``Lambda_0 = M^T Lambda_0 M + sum_{q < N} Phi^{q T} Y Phi^q`` with the
monodromy ``M = J Phi^N`` (the transpose of the primal one; unique as
``rho(M) < 1``). Then, for every data matrix, the first-order change of ``f`` is

    df = sum_q tr(dP-source_q Lambda_{q+1}) + tr(dW-source Lambda_0) + tr(P dZ) ...,

which gives, with ``P_sum = sum_{q<N} P_q`` and ``L_sum = sum_{q<N} Lambda_{q+1}``,

    dPhi   : 2 sum_q Lambda_{q+1} Phi P_q        dGamma : 2 L_sum Gamma S
    dS     : Gamma^T L_sum Gamma + N Z22 / (p T) dJ     : 2 Lambda_0 J P_N
    dW     : Lambda_0                            dZ11   : P_sum / (p T)

and through the matrix exponentials by their Fréchet derivatives
(:func:`scipy.linalg.expm_frechet`: the gradient of ``<G, expm(X)>`` is
``L_exp(X^T, G)``). One evaluation costs a forward and a backward sweep
(``O(N (p n)^3)``) and a few ``2n`` or ``4n`` exponentials per agent, whatever
the number of parameters: a finite-difference gradient costs one stationary
solution per parameter.

Only held noise (the simulator's) is covered; :func:`stationary_gradient`
refuses white noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .exceptions import InvalidInputError, MultihopError
from .noise_covariance import NoiseCovariance

__all__ = ["ADJOINT_LIMIT", "LoopGradient", "stationary_gradient"]

Array = NDArray[np.float64]

#: largest ``N (p n)^2`` stored by the forward sweep (about 400 MB of float64)
ADJOINT_LIMIT = 50_000_000


@dataclass(frozen=True)
class LoopGradient:
    """The time-averaged stationary mean square ``f`` and its gradient in the loop's matrices.

    Attributes
    ----------
    mean_square : float
        ``f = rms**2`` of :func:`multihop.stationary` (before its clipping at 0).
    F : ndarray, shape (p, n, n)
        ``df / dF_i``, ``F_i = A - B_i C_i`` the flow matrix of agent ``i``.
    B : ndarray, shape (p, n, m)
        ``df / dB_i`` through the measurement noise ``B_i S_i B_i^T`` only
        (the flow's dependence on ``B_i`` is in :attr:`F`).
    G : ndarray, shape (E, n, n)
        ``df / dG_e`` for the jump gain of every edge (through ``J`` and ``W``).
    """

    mean_square: float
    F: Array
    B: Array
    G: Array


def stationary_gradient(F: Array, B: Array, G: Array, receivers: NDArray[np.int64],
                        senders: NDArray[np.int64], period: float,
                        noise: NoiseCovariance) -> LoopGradient:
    """Stationary mean-square error of the loop and its exact gradient (adjoint method).

    Parameters
    ----------
    F : ndarray, shape (p, n, n)
        Flow matrices ``A - W_{i,0} L_i C_i``.
    B : ndarray, shape (p, n, m)
        ``W_{i,0} L_i`` (zero padded to ``m = max_i m_i``).
    G : ndarray, shape (E, n, n)
        Jump gains ``sum_r W_{i,r} N_{i,j,r} W_{j,r-1}^T``, edges ordered as
        ``noise.communication``.
    receivers, senders : ndarray of int, shape (E,)
    period : float
        ``T``, a multiple of ``noise.hold_step``.
    noise : NoiseCovariance
        Held noise.

    Returns
    -------
    LoopGradient

    Raises
    ------
    InvalidInputError
        White noise (no hold step), or a loop too large for the stored sweep.
    MultihopError
        The closed loop is not stable.

    Examples
    --------
    >>> import numpy as np
    >>> from multihop import design, examples, stationary
    >>> from multihop.simulation import ObserverMatrices
    >>> d = design(examples.paper())
    >>> nz = NoiseCovariance.held(d.scenario, 0.001, 1e-4, 1e-4, 1e-6)
    >>> mt = ObserverMatrices.from_design(d)
    >>> g = stationary_gradient(mt.A[None] - mt.K, mt.B, mt.G, mt.receivers, mt.senders,
    ...                         d.period, nz)
    >>> bool(np.isclose(g.mean_square, stationary(d, nz).rms ** 2, rtol=1e-9))
    True
    """
    if noise.hold_step is None:
        raise InvalidInputError("the adjoint gradient covers held noise only (the simulator's);"
                                " build the noise with NoiseCovariance.held or from_scenario",
                                "noise")
    p, n = F.shape[0], F.shape[1]
    h = float(noise.hold_step)
    N = round(period / h)
    pn = p * n
    if N * pn * pn > ADJOINT_LIMIT:
        raise InvalidInputError(f"the adjoint sweep would store N (p n)^2 = {N * pn * pn}"
                                f" numbers (more than {ADJOINT_LIMIT}); use finite differences",
                                "noise")
    fw = _forward(F, B, G, receivers, senders, N, h, noise)
    return _backward(fw, B, G, receivers, senders, N, h, noise)


@dataclass(frozen=True)
class _Forward:
    X: Array            # (p, 2n, 2n) hold-step generators
    Phi: Array          # (pn, pn) block diagonal
    Gam: Array          # (pn, pn) block diagonal
    S: Array            # (pn, pn) held-noise covariance of one step
    Sm: Array           # (p, n, n) B_i S_i B_i^T
    J: Array            # (pn, pn)
    Ps: Array           # (N + 1, pn, pn): P_0 .. P_N
    C: Array            # (p, 4n, 4n) Van Loan generators of the step Gramian
    Ec: Array           # (p, 4n, 4n) their exponentials
    Z: Array            # (p, 2n, 2n) step Gramians
    f: float


def _jump(G: Array, recv: NDArray[np.int64], send: NDArray[np.int64], p: int, n: int) -> Array:
    J = np.eye(p * n)
    for e in range(G.shape[0]):
        i, j = int(recv[e]), int(send[e])
        J[i * n:(i + 1) * n, i * n:(i + 1) * n] -= G[e]
        J[i * n:(i + 1) * n, j * n:(j + 1) * n] += G[e]
    return J


def _forward(F: Array, B: Array, G: Array, recv: NDArray[np.int64], send: NDArray[np.int64],
             N: int, h: float, noise: NoiseCovariance) -> _Forward:
    p, n = F.shape[0], F.shape[1]
    k = 2 * n
    X = np.zeros((p, k, k))
    X[:, :n, :n] = F
    X[:, :n, n:] = np.eye(n)
    E = sla.expm(X * h)
    Phi = sla.block_diag(*E[:, :n, :n])
    Gam = sla.block_diag(*E[:, :n, n:])
    Sm = np.zeros((p, n, n))
    for i, Si in enumerate(noise.measurement):
        Bi = B[i, :, :Si.shape[0]]
        Sm[i] = Bi @ Si @ Bi.T
    S = np.kron(np.ones((p, p)), noise.process) + sla.block_diag(*Sm)
    W = np.zeros((p * n, p * n))
    for e in range(G.shape[0]):
        i = int(recv[e])
        W[i * n:(i + 1) * n, i * n:(i + 1) * n] += G[e] @ noise.communication[e] @ G[e].T
    J = _jump(G, recv, send, p, n)
    Qs = Gam @ S @ Gam.T
    QT = np.zeros((p * n, p * n))
    PhiN = np.eye(p * n)
    for _ in range(N):
        QT = Phi @ QT @ Phi.T + Qs
        PhiN = Phi @ PhiN
    M = PhiN @ J
    if M.size and not float(np.max(np.abs(np.linalg.eigvals(M)))) < 1.0:
        raise MultihopError("the closed loop is not stable: there is no stationary covariance")
    Pm = sla.solve_discrete_lyapunov(M, QT + PhiN @ W @ PhiN.T)
    Pm = 0.5 * (Pm + Pm.T)
    Ps = np.empty((N + 1, p * n, p * n))
    Ps[0] = J @ Pm @ J.T + W
    for q in range(N):
        Ps[q + 1] = Phi @ Ps[q] @ Phi.T + Qs
    # exact step Gramian (as stationary_covariance._step_gram)
    C = np.zeros((p, 2 * k, 2 * k))
    C[:, :k, :k] = -np.swapaxes(X, -1, -2)
    C[:, :n, k:k + n] = np.eye(n)
    C[:, k:, k:] = X
    Ec = sla.expm(C * h)
    Zr = np.swapaxes(Ec[:, k:, k:], -1, -2) @ Ec[:, :k, k:]
    Z = 0.5 * (Zr + np.swapaxes(Zr, -1, -2))
    Psum = Ps[:N].sum(axis=0)
    T = N * h
    total = sum(float(np.trace(Psum[i * n:(i + 1) * n, i * n:(i + 1) * n] @ Z[i, :n, :n]))
                + N * float(np.trace((noise.process + Sm[i]) @ Z[i, n:, n:])) for i in range(p))
    return _Forward(X, Phi, Gam, S, Sm, J, Ps, C, Ec, Z, total / (p * T))


def _frechet_grad(X: Array, Gout: Array, h: float) -> Array:
    """Gradient in ``X`` of ``<Gout, expm(X h)>``, batched over the first axis."""
    return np.stack([h * sla.expm_frechet(h * x.T, g, compute_expm=False)
                     for x, g in zip(X, Gout, strict=True)])


def _backward(fw: _Forward, B: Array, G: Array, recv: NDArray[np.int64],
              send: NDArray[np.int64], N: int, h: float, noise: NoiseCovariance) -> LoopGradient:
    p, n = fw.Sm.shape[0], fw.Sm.shape[1]
    k = 2 * n
    pn = p * n
    w = 1.0 / (p * N * h)
    Y = sla.block_diag(*fw.Z[:, :n, :n]) * w
    Phi, J = fw.Phi, fw.J
    Y0 = np.zeros((pn, pn))
    PhiN = np.eye(pn)
    for _ in range(N):
        Y0 = Phi.T @ Y0 @ Phi + Y
        PhiN = Phi @ PhiN
    Mt = (J @ PhiN).T
    L0 = sla.solve_discrete_lyapunov(Mt, Y0)
    L0 = 0.5 * (L0 + L0.T)
    Lam = J.T @ L0 @ J                     # Lambda_N
    gPhi = np.zeros((pn, pn))
    Lsum = np.zeros((pn, pn))
    for q in range(N - 1, -1, -1):         # Lam = Lambda_{q+1}
        gPhi += Lam @ Phi @ fw.Ps[q]
        Lsum += Lam
        Lam = Y + Phi.T @ Lam @ Phi        # Lambda_q
    gPhi *= 2.0
    gGam = 2.0 * Lsum @ fw.Gam @ fw.S
    gS = fw.Gam.T @ Lsum @ fw.Gam
    gJ = 2.0 * L0 @ J @ fw.Ps[N]
    Psum = fw.Ps[:N].sum(axis=0)
    blk = [slice(i * n, (i + 1) * n) for i in range(p)]
    # the hold step: E_i = expm(X_i h), [Phi_i, Gamma_i] its first block row
    gE = np.zeros((p, k, k))
    gZ = np.zeros((p, k, k))
    gSm = np.zeros((p, n, n))
    for i, b in enumerate(blk):
        gE[i, :n, :n] = gPhi[b, b]
        gE[i, :n, n:] = gGam[b, b]
        gZ[i, :n, :n] = Psum[b, b] * w
        gZ[i, n:, n:] = N * w * (noise.process + fw.Sm[i])
        gSm[i] = gS[b, b] + N * w * fw.Z[i, n:, n:]
    gX = _frechet_grad(fw.X, gE, h)
    # the step Gramian: Z = sym(Ec22^T Ec12), Ec = expm(C h), C = [[-X^T, D], [0, X]]
    gEc = np.zeros_like(fw.Ec)
    gEc[:, :k, k:] = fw.Ec[:, k:, k:] @ gZ
    gEc[:, k:, k:] = fw.Ec[:, :k, k:] @ np.swapaxes(gZ, -1, -2)
    gC = _frechet_grad(fw.C, gEc, h)
    gX += -np.swapaxes(gC[:, :k, :k], -1, -2) + gC[:, k:, k:]
    gF = np.ascontiguousarray(gX[:, :n, :n])
    gB = np.zeros_like(B)
    for i, Si in enumerate(noise.measurement):
        m = Si.shape[0]
        gsm = 0.5 * (gSm[i] + gSm[i].T)
        gB[i, :, :m] = 2.0 * gsm @ B[i, :, :m] @ Si
    gG = np.zeros_like(G)
    for e in range(G.shape[0]):
        bi, bj = blk[int(recv[e])], blk[int(send[e])]
        gG[e] = -gJ[bi, bi] + gJ[bi, bj] + 2.0 * L0[bi, bi] @ G[e] @ noise.communication[e]
    return LoopGradient(fw.f, gF, gB, gG)
