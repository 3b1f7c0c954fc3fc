"""Lemma 1: structure of A_eps, J_eps and agreement with the observer equations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, given

from helpers import design_or_none, observer_period
from multihop import design, error_dynamics, examples
from strategies import scenarios

PAPER_RADIUS = math.exp(-0.1)


def radius_design(radius=PAPER_RADIUS):
    """Sec. V with the ``"radius"`` consensus family at ``radius``."""
    return design(examples.paper(consensus_radius=radius, consensus="radius"))


def check_structure(ed):
    """Block lower triangular by hop; within a hop, block diagonal by agent."""
    hop_of = np.empty(ed.size, int)
    agent_of = np.empty(ed.size, int)
    for i, r, a, b in ed.blocks:
        hop_of[a:b] = r
        agent_of[a:b] = i
    above = hop_of[:, None] < hop_of[None, :]
    same_hop_other = (hop_of[:, None] == hop_of[None, :]) & (agent_of[:, None] != agent_of[None, :])
    other_agent = agent_of[:, None] != agent_of[None, :]
    for M in (ed.A_eps, ed.J_eps):
        scale = max(1.0, np.abs(M).max())
        assert np.abs(M[above]).max(initial=0) <= 1e-9 * scale
        assert np.abs(M[same_hop_other]).max(initial=0) <= 1e-9 * scale
    # the flow never couples agents
    assert np.abs(ed.A_eps[other_agent]).max(initial=0) <= 1e-9 * max(1, np.abs(ed.A_eps).max())
    # increasing hop order
    assert np.all(np.diff(hop_of) >= 0)


def test_paper_structure_and_robust_radius():
    ed = error_dynamics(radius_design())
    check_structure(ed)
    assert ed.size == 16
    assert ed.eta == math.exp(-0.1) or abs(ed.eta - math.exp(-0.1)) < 1e-12
    # the whole-matrix eigenvalues are perturbed by the Jordan chains; the blocks are not
    assert abs(ed.eta - math.exp(-0.1)) < abs(
        np.max(np.abs(np.linalg.eigvals(ed.monodromy()))) - math.exp(-0.1)) + 1e-15


def test_eps_coordinates_are_isometric():
    ed = error_dynamics(radius_design())
    rng = np.random.default_rng(0)
    e = rng.standard_normal((4, 4))
    eps = ed.to_eps(e)
    assert np.linalg.norm(eps) == pytest_approx(np.linalg.norm(e))
    np.testing.assert_allclose(ed.from_eps(eps), e, atol=1e-12)


def pytest_approx(x):
    return pytest.approx(x, rel=1e-12)


def _lemma1_matches_observer(obs, periods=3, seed=0):
    ed = error_dynamics(obs)
    sc = obs.scenario
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(sc.n)
    xhat = rng.standard_normal((sc.p, sc.n))
    eps = ed.to_eps(x[None, :] - xhat)
    flow = sla.expm(ed.A_eps * sc.network.period)
    for _ in range(periods):
        x, xhat = observer_period(obs, x, xhat)
        eps = ed.J_eps @ (flow @ eps)
        e = x[None, :] - xhat
        scale = max(1.0, np.linalg.norm(e))
        np.testing.assert_allclose(ed.to_eps(e), eps, atol=1e-8 * scale)


def test_paper_lemma1_matches_observer():
    _lemma1_matches_observer(radius_design())


@pytest.mark.slow  # 40 random scenarios (~2 s)
@given(scenarios())
def test_random_structure_and_lemma1(sc):
    obs = design_or_none(sc)
    assume(obs is not None)  # not detectable: checked by test_decomposition
    ed = error_dynamics(obs)
    check_structure(ed)
    assert ed.structure_residual < 1e-9
    T, a = sc.network.period, obs.targets  # the request resolved at design time
    # eta within the requested bounds (Property 1 + Assumption 1)
    bound = max(math.exp(a.local_abscissa * T), a.consensus_radius, math.exp(-a.rate * T))
    assert ed.eta <= bound * (1 + 1e-6)
    _lemma1_matches_observer(obs, periods=2)
