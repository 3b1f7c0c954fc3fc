"""Deep hop chains (issue 7): transients of the default targets and every certificate."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from helpers import propagate
from multihop import certify, design, error_dynamics
from multihop.examples import deep_chain


@pytest.fixture(scope="module")
def ring30():
    obs = design(deep_chain(30))
    return obs, error_dynamics(obs)


def _sphere(rng, dim, radius):
    """A random vector of norm ``radius`` (bounded noise at its bound)."""
    if dim == 0:
        return np.zeros(0)
    v = rng.standard_normal(dim)
    return v * (radius / np.linalg.norm(v))


def test_ring30_is_deep(ring30):
    obs, _ = ring30
    assert max(obs.decomposition.hops) == 20
    assert obs.meets_property1


def test_default_targets_keep_transient_small(ring30):
    """Peak |e(t)| / |e(0)| below 100 for random initial errors (paper targets: ~1e2-1e6)."""
    _, ed = ring30
    rng = np.random.default_rng(0)
    for _ in range(10):
        eps0 = rng.standard_normal(ed.size)
        _, norms = propagate(ed, eps0, periods=60, substeps=2)
        assert norms.max() / norms[0] < 100


def _monodromy_peak(obs, periods=300):
    """``max_k |M^k|`` over ``k <= periods`` (``M = J_eps expm(A_eps T)``, T = 0.1)."""
    ed = error_dynamics(obs)
    M = ed.J_eps @ sla.expm(ed.A_eps * 0.1)
    X, peak = np.eye(ed.size), 1.0
    for _ in range(periods):
        X = M @ X
        peak = max(peak, np.linalg.norm(X, 2))
    return peak


def test_paper_targets_amplify_on_deep_chains():
    paper = _monodromy_peak(design(deep_chain(20), consensus="paper"))
    assert paper > 100 * _monodromy_peak(design(deep_chain(20)))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["direct", "lyapunov", "paper"])
def test_every_rung_bound_holds_on_ring30(ring30, method):
    obs, ed = ring30
    cert = certify(obs, method=method, grid=8, dynamics=ed)
    assert np.isfinite([cert.kappa, cert.gamma_c, cert.gamma_d]).all()
    rng = np.random.default_rng(1)
    for d, w in ((0.0, 0.0), (0.04, 0.02)):
        eps0 = rng.standard_normal(ed.size)
        ts, norms = propagate(ed, eps0, periods=40, substeps=4,
                              d_draw=lambda d=d: _sphere(rng, ed.R.shape[1], d),
                              w_draw=lambda w=w: _sphere(rng, ed.S.shape[1], w))
        assert np.all(norms <= cert.bound(ts, np.linalg.norm(eps0), d, w))
