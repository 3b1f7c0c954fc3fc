"""The worst-case search (`multihop.robust.search`): a lower bound, over admissible schedules.

The search is the other side of every robust certificate's check (the certificate must never
be beaten by it), so it is checked here against independent computations: the spectral norm
of a transition matrix multiplied out from the flow and jump maps, the sup over initial
errors, the admissibility of every schedule it tries.
"""

from __future__ import annotations

import numpy as np
import pytest

from multihop.robust import Imperfections, search
from multihop.robust.search import _admissible, run_schedule
from multihop.simulation.engine import Discretisation, ObserverMatrices


def _maps(obs):
    """Flow over ``T`` and each edge's jump increment, as matrices on the stacked error."""
    mats = ObserverMatrices.from_design(obs)
    disc = Discretisation(mats, held=False)
    p, n, E = mats.p, mats.n, mats.edges
    N = p * n
    basis = np.eye(N).reshape(N, p, n)
    _, xh = disc.flow(np.zeros((N, n)), basis, obs.period)
    F = xh.reshape(N, N).T
    edges = np.arange(E)
    msgs = basis[:, mats.senders[edges]]
    G = []
    for e in range(E):
        ok = np.zeros((N, E), dtype=bool)
        ok[:, e] = True
        G.append(mats.jump(basis, edges, msgs, ok).reshape(N, N).T - np.eye(N))
    return F, np.array(G)


def test_operator_norm_is_the_product_of_the_maps(paper_design):
    """Bursts of two losses in phase: the search's operator norm at every exchange equals the
    spectral norm of the product of flow and jump matrices formed independently."""
    obs = paper_design
    F, G = _maps(obs)
    T, N = obs.period, F.shape[0]
    periods = 12
    p, n = obs.scenario.p, obs.scenario.n
    t, logs, _, _ = run_schedule(obs, np.eye(N).reshape(N, p, n), lambda i, k: T,
                                 lambda i, k, e: k % 3 == 2, periods * T * (1 + 1e-12),
                                 operator=True)
    assert logs.shape[0] == 1
    P = np.eye(N)
    want = [1.0]
    for k in range(periods):
        P = F @ P
        want.append(np.linalg.norm(P, 2))  # before the k-th exchange
        P = (np.eye(N) + (G.sum(0) if k % 3 == 2 else 0)) @ P
        want.append(np.linalg.norm(P, 2))  # after it
    np.testing.assert_allclose(np.exp(logs[0]), want, rtol=1e-9)
    assert np.allclose(t[1::2], T * np.arange(1, periods + 1))


def test_operator_norm_bounds_every_initial_error(paper_design):
    """The operator norm is the sup over initial errors: no random start exceeds it."""
    obs = paper_design
    T, p, n = obs.period, obs.scenario.p, obs.scenario.n
    rng = np.random.default_rng(3)
    e0 = rng.standard_normal((20, p, n))
    e0 /= np.linalg.norm(e0.reshape(20, -1), axis=1)[:, None, None]

    def iv(i, k):
        return T + 0.02 * (1 if (k + i) % 2 else -1)
    _, many, _, _ = run_schedule(obs, e0, iv, None, 5.0)
    _, op, _, _ = run_schedule(obs, np.eye(p * n).reshape(p * n, p, n), iv, None, 5.0,
                               operator=True)
    assert np.all(many <= op + 1e-9)
    assert np.max(np.abs(many.max(axis=0) - op[0])) > 0  # and strictly more somewhere


def test_refinement_only_adds_admissible_schedules(paper_design):
    """``refine`` never lowers the worst transient, counts what it tried, and names it."""
    obs = paper_design
    imp = Imperfections(max_consecutive_losses=1)
    base = search(obs, imp, 0.3, periods=30)
    more = search(obs, imp, 0.3, periods=30, refine=12)
    assert more.kappa >= base.kappa
    assert more.tried == base.tried + 12
    assert more.kappa_schedule
    assert more.decay == base.decay  # the periodic (exact Floquet) part is unchanged


@pytest.mark.parametrize(("row", "M", "ok"), [
    ([True, False, True, False, False, True], 2, True),
    ([False, False, False, True], 2, False),
    ([True] * 5, 0, True),
    ([True, False], 0, False),
])
def test_admissible_counts_losses_in_a_row(row, M, ok):
    assert _admissible(np.array(row), M) is ok
