"""The structured rung's pieces: weighted Schur test, lifted comparison, their rigour."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from multihop import design, error_dynamics, examples
from multihop.certificate.cascade import cascade_constants
from multihop.certificate.lifted import block_norm_matrix, choose_lift, lifted_powers
from multihop.certificate.schur import Sequence, nonneg_norm, tail_vector, weighted_norms


def _random_lower(rng, nb, diag_max=0.8, density=0.4, scale=1.0):
    H = np.tril(rng.uniform(0, scale, (nb, nb)) * (rng.uniform(size=(nb, nb)) < density), -1)
    H[np.diag_indices(nb)] = rng.uniform(0, diag_max, nb)
    return H


def _sequence(H, psi, B):
    Hs = sp.csr_array(H)
    th1, z = tail_vector(Hs, lower=True)
    th2, zt = tail_vector(Hs.T.tocsr(), lower=False)
    return Sequence(Hs, Hs.T.tocsr(), psi, sp.csr_array(B), z, zt, max(th1, th2))


def _exact(H, psi, B, K=400):
    vals, X = [], B.copy()
    for _ in range(K):
        vals.append(float(np.linalg.norm(psi[:, None] * X, 2)))
        X = H @ X
    return np.array(vals)


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), nb=st.integers(1, 12), m=st.integers(1, 4))
def test_weighted_norms_bound_the_exact_sup_and_sum(seed, nb, m):
    rng = np.random.default_rng(seed)
    H = _random_lower(rng, nb)
    psi = rng.uniform(0.5, 2.0, nb)
    B = rng.uniform(0, 1, (nb, m))
    s = _sequence(H, psi, B)
    exact = _exact(H, psi, B)
    sup, _ = weighted_norms([s], "sup")
    tot, _ = weighted_norms([s], "sum")
    assert sup >= exact.max() * (1 - 1e-9)
    assert tot >= exact.sum() * (1 - 1e-9)
    # never looser than plain Schur's test on the same terms (within the tail allowance)
    schur = max(math.sqrt(float((psi[:, None] * np.linalg.matrix_power(H, k) @ B).sum(0).max())
                          * float((psi[:, None] * np.linalg.matrix_power(H, k) @ B).sum(1).max()))
                for k in range(60))
    assert sup <= schur * (1 + 1e-6) or sup <= 1.05 * exact.max()


def test_weighted_norms_is_close_to_exact_where_schur_is_not():
    # a travelling pulse: Schur's test is loose, Collatz-Wielandt is not
    nb = 20
    H = np.diag(np.full(nb - 1, 1.5), -1) + np.diag(np.full(nb, 0.5))
    psi, B = np.ones(nb), np.eye(nb)
    exact = _exact(H, psi, B).max()
    sup, _ = weighted_norms([_sequence(H, psi, B)], "sup")
    assert exact * (1 - 1e-9) <= sup <= 1.02 * exact


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), r=st.integers(1, 8), c=st.integers(1, 8))
def test_nonneg_norm_is_a_tight_upper_bound(seed, r, c):
    X = np.random.default_rng(seed).uniform(0, 1, (r, c))
    exact = float(np.linalg.norm(X, 2))
    got = nonneg_norm(sp.csr_array(X))
    assert exact * (1 - 1e-12) <= got <= 1.01 * exact


def test_block_norms_and_lifted_powers_are_submultiplicative():
    rng = np.random.default_rng(3)
    sizes = [2, 1, 3, 2]
    ne = sum(sizes)
    rows = np.split(np.arange(ne), np.cumsum(sizes)[:-1])
    M = sp.csr_array(np.tril(rng.standard_normal((ne, ne)) * 0.4))
    Ph = [np.eye(k) * rng.uniform(0.5, 2) for k in sizes]
    Pmh = [np.linalg.inv(x) for x in Ph]
    G = lifted_powers(M, rows, Ph, Pmh, 3)
    Md = M.toarray()
    for s in range(4):
        Ms = np.linalg.matrix_power(Md, s)
        for a, ra in enumerate(rows):
            for b, rb in enumerate(rows):
                true = np.linalg.norm(Ph[a] @ Ms[np.ix_(ra, rb)] @ Pmh[b], 2)
                assert G[s][a, b] == pytest.approx(true, rel=1e-9, abs=1e-14)
    H = block_norm_matrix(M, rows, Ph, Pmh).toarray()
    assert np.all(G[3].toarray() <= np.linalg.matrix_power(H, 3) * (1 + 1e-9) + 1e-15)
    assert np.all(G[3].toarray() <= (G[2] @ G[1]).toarray() * (1 + 1e-9) + 1e-15)


def test_choose_lift_respects_the_budget():
    ring = sp.csr_array(np.eye(10) + np.roll(np.eye(10), 1, axis=1))
    per = np.full(10, 3)
    q_small = choose_lift(ring, per, 4, budget=1e3)
    q_big = choose_lift(ring, per, 4, budget=1e6, q_max=8)
    assert 1 <= q_small < q_big == 8


def _ring_design():
    sc = examples.paper(local_abscissa=-5.0)
    return design(sc)


@pytest.mark.slow  # lifted norms up to a fine grid (~1.2 s)
def test_lifting_tightens_and_stays_above_the_exact_sup():
    obs = _ring_design()
    ed = error_dynamics(obs)
    rate, T = obs.rate, obs.period
    k0, gc0, gd0, d0 = cascade_constants(ed, rate, lift_budget=0)
    k1, gc1, gd1, d1 = cascade_constants(ed, rate)
    assert d0.lift == 1 < d1.lift
    assert k1 <= k0 * (1 + 1e-9)
    assert gc1 <= gc0 * (1 + 1e-9)
    assert gd1 <= gd0 * (1 + 1e-9)
    M = ed.J_eps @ ed.flow_matrix(T)
    X, exact = np.eye(ed.size), 1.0
    for _ in range(400):
        X = (M @ X) * math.exp(rate * T)
        exact = max(exact, float(np.linalg.norm(X, 2)))
    assert k1 >= exact * (1 - 1e-9)


@pytest.mark.slow
def test_cascade_constants_are_continuous_in_the_rate():
    """A hair above the rate (the ladder runs there) the cascade's constants barely move.

    Regression: a Lyapunov block norm ``P ~ s I`` of large scale ``s`` was once preferred to
    ``P = I`` (the same norm) and inflated kappa 2.7x on the paper's radius.
    """
    import math

    from multihop import design
    from multihop.certificate.cascade import cascade_constants
    from multihop.certificate.rate import choose_rate
    from multihop.errordyn import error_dynamics
    from multihop.examples import paper

    obs = design(paper(consensus="paper"))
    ed = error_dynamics(obs)
    eta_used, _ = choose_rate(ed, obs.rate, 1e-2)
    rate = -math.log(eta_used) / obs.period
    at = cascade_constants(ed, rate)[:3]
    above = cascade_constants(ed, rate * (1 + 1e-6))[:3]
    for a, b in zip(at, above, strict=True):
        assert a <= b * (1 + 1e-9)          # a faster rate never certifies smaller constants
        assert b <= 1.001 * a
