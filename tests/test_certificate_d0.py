"""gamma_C without the block-norm losses: d_0 in the stacked norm (cascade), exact cell Gramians
(direct). Checked against quadrature, explicit products and the achieved worst cases."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
from hypothesis import assume, given, settings
from scipy.integrate import quad_vec

from helpers import design_or_none
from multihop import certify, design, error_dynamics
from multihop.certificate import worst_case
from multihop.certificate.cascade import cascade_constants
from multihop.certificate.cascade_d0 import Chain
from multihop.certificate.direct import _cell_gramian, _gram_factor
from multihop.examples import deep_chain, oscillators
from strategies import scenarios


def _d0_only(ed):
    """The same error system with only the process disturbance ``d_0`` as input."""
    n = ed.design.scenario.n
    return replace(ed, R_sparse=ed.R_sparse[:, :n].tocsr())


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_cell_gramian_matches_quadrature(scale):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 6)) * scale - 2 * scale * np.eye(6)
    R = rng.standard_normal((6, 3))
    h = 0.01
    Q = _cell_gramian(A, R, h)

    def integrand(d):
        E = sla.expm(A * d)
        return E @ R @ R.T @ E.T

    ref, _ = quad_vec(integrand, 0.0, h, epsabs=0.0, epsrel=1e-12, limit=2000)
    assert np.allclose(Q, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())
    F = _gram_factor(Q)
    assert np.linalg.eigvalsh(F @ F.T - Q)[0] >= 0.0


def test_chain_tails_are_the_explicit_products():
    rng = np.random.default_rng(0)
    nb, q = 7, 3
    Gs = [sp.eye_array(nb, format="csr")]
    base = np.tril(rng.uniform(0, 0.4, (nb, nb)))
    for s in range(1, q + 1):
        Gs.append(sp.csr_array(np.linalg.matrix_power(base, s)))
    psi, b = rng.uniform(0.5, 2, nb), rng.uniform(0, 1, nb)
    ch = Chain(psi, b, Gs, np.ones(nb))
    t = ch.tails(8)
    for S in range(9):
        m, r = divmod(S, q)
        v = np.linalg.matrix_power(Gs[q].toarray(), m) @ b
        v = Gs[r].toarray() @ v
        assert t[S] == pytest.approx(np.linalg.norm(psi * v), rel=1e-9)
    # response: (I - G_q)^{-1} sum_{s<q} G_s unit, by the Neumann series
    x = sum(np.linalg.matrix_power(Gs[q].toarray(), m) @ sum(Gs[s].toarray() @ np.ones(nb)
                                                               for s in range(q))
            for m in range(200))
    assert ch.response() == pytest.approx(np.linalg.norm(psi * x), rel=1e-9)


@pytest.mark.slow  # over ~1 s: the fast tier stays under a minute
def test_d0_in_the_stacked_norm_is_valid_and_tight_on_a_ring():
    """The common-mode disturbance cancels in the innovations: the block comparison alone
    was ~10x above the worst case found here; the stacked bound is within 1.5x."""
    obs = design(deep_chain(8, 2))
    ed0 = _d0_only(error_dynamics(obs))
    wc = worst_case(ed0, obs.rate, grid=32)
    _, gc, _, _ = cascade_constants(ed0, obs.rate)
    assert wc.gamma_c <= gc <= 1.5 * wc.gamma_c
    _, gc_nolift, _, _ = cascade_constants(ed0, obs.rate, lift_budget=0)
    assert wc.gamma_c <= gc_nolift <= 2.0 * wc.gamma_c


@pytest.mark.slow
@settings(max_examples=10, deadline=None, derandomize=True)
@given(sc=scenarios(max_agents=4))
def test_random_d0_bound_is_never_below_the_worst_case(sc):
    obs = design_or_none(sc)
    assume(obs is not None)
    ed0 = _d0_only(error_dynamics(obs))
    wc = worst_case(ed0, obs.rate, grid=16)
    _, gc, _, _ = cascade_constants(ed0, obs.rate, grid=8)
    assert gc >= wc.gamma_c * (1 - 1e-9)
    assert math.isfinite(gc)


@pytest.mark.slow
def test_cell_gramians_tame_large_local_gains():
    """One agent with a large gain (|A_eps| 1e4, |R| 5e3): the point rule's Taylor remainder
    gave gamma_C 3.8e8 against 380 found; exact cell Gramians leave no remainder."""
    obs = design(oscillators([1.0, 2.0, 3.0, 4.0]))
    ed = error_dynamics(obs)
    cert = certify(obs, method="direct", dynamics=ed)
    wc = worst_case(ed, cert.rate, grid=128)
    assert wc.gamma_c <= cert.gamma_c <= 3.0 * wc.gamma_c


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_between_bounds_the_sup_over_each_cell(seed):
    """Interpolation with |A^2 E_s Y| (and phi) bounds |E_s Y| at every s of a cell."""
    from multihop.certificate._common import between, flow_grid

    obs = design(oscillators([1.0, 2.0, 3.0]))
    ed = error_dynamics(obs)
    rng = np.random.default_rng(seed)
    Y = rng.standard_normal((ed.size, 3))
    fg = flow_grid(ed, 16)
    A2 = np.matmul(ed.agent_flow, ed.agent_flow)
    p, n = ed.p, obs.scenario.n

    def norms(Z):
        return np.linalg.norm(Z, 2, axis=(-2, -1))

    v = norms(fg.apply(Y))
    a = norms(fg.apply(np.matmul(A2, Y.reshape(p, n, 3)).reshape(ed.size, 3)))
    b = between(fg, v, a)
    fine = flow_grid(ed, 16 * 64)
    w = norms(fine.apply(Y)).reshape(-1)
    for j in range(16):
        assert w[64 * j:64 * (j + 1) + 1].max() <= b[j] * (1 + 1e-9)


@pytest.mark.slow
@pytest.mark.xdist_group("five_oscillators")  # one worker computes the shared direct rung
def test_five_oscillators_within_10x_of_the_worst_case(five_oscillators_design,
                                                        five_oscillators_direct):
    """Gain ~9e6: phi(T/2048) ~ 200 once inflated every constant ~220x; interpolation
    between grid points (|A^2 E_s Y| instead of sup|E_δ|) removes it."""
    obs = five_oscillators_design
    ed = error_dynamics(obs)
    cert = five_oscillators_direct
    wc = worst_case(ed, cert.rate, grid=64)
    for part in ("kappa", "gamma_c", "gamma_d"):
        assert 1.0 <= getattr(cert, part) / getattr(wc, part) <= 10.0, part


@pytest.mark.slow  # the d0 bound node by node (~1.1 s)
def test_d0_bound_in_chunks_of_nodes_is_valid(monkeypatch):
    """Large ``n p``: the nodes of the period are propagated in chunks (the horizon is
    chosen on the first); the bound stays above the worst case and close to one chunk's."""
    import multihop.certificate.cascade_d0 as cd

    obs = design(deep_chain(8, 2))
    ed0 = _d0_only(error_dynamics(obs))
    _, whole, _, _ = cascade_constants(ed0, obs.rate)
    monkeypatch.setattr(cd, "_MAX_ENTRIES", 3 * ed0.size * obs.scenario.n)
    _, chunked, _, _ = cascade_constants(ed0, obs.rate)
    wc = worst_case(ed0, obs.rate, grid=32)
    assert wc.gamma_c <= chunked <= 1.2 * whole
