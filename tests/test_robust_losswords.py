"""At most M consecutive losses: the loss-word certificate on the exact period map."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from multihop import certify, design
from multihop.errordyn import error_dynamics
from multihop.exceptions import CertificateError, NumericalWarning
from multihop.robust import Imperfections, certify_robust, search
from multihop.robust.losswords import (
    loss_word_constants,
    periodic_rate,
    row_sups,
    word_constants,
    word_sups,
)
from multihop.robust.periodmap import PeriodMaps, period_maps

from .strategies import scenarios

T = 0.1
W = 3.0  # rotation frequency of the hand-made system


def _switched(shrink: float = 0.5) -> PeriodMaps:
    """A 2x2 switched system whose JSR is known: ``Q_lost = Rot``, ``Q_ok = shrink Rot``.

    ``Rot = expm(A T)`` is orthogonal, so every admissible word of length ``k``
    with ``d`` deliveries has ``|Q_w| = shrink^d`` exactly; the fewest deliveries
    in ``k`` rounds with at most ``M`` losses in a row are ``floor(k / (M + 1))``.
    """
    A = np.array([[0.0, W], [-W, 0.0]])
    E = sla.expm(A * T)
    Bz = (shrink - 1.0) * np.eye(2)
    X = np.array([[1.0], [0.0]])
    return PeriodMaps(T=T, delay=0.0, q=0.0, E_T=E, E_Tm=E, E_d=np.eye(2), Z=[Bz @ E],
                      Bz=[Bz], Dz=[Bz], X=[X], R=np.zeros((2, 0)), flow=A[None],
                      agent_order=np.array([[0, 1]]), J=np.eye(2) + Bz)


def _exact_sup(k: int, M: int, shrink: float = 0.5) -> float:
    return shrink ** (k // (M + 1))


@pytest.mark.parametrize("M", [0, 1, 2])
def test_rows_are_the_exact_sups_of_a_known_switched_system(M):
    pm = _switched()
    rows = row_sups(pm, [np.arange(2)], 0, M, depth=12)
    assert len(rows) == 13
    for k, r in enumerate(rows):
        assert r[0, 0] == pytest.approx(_exact_sup(k, M), rel=1e-9)
        assert r[0, 0] >= _exact_sup(k, M)  # rounded up, never down


@pytest.mark.parametrize("M", [1, 2])
def test_tail_is_rigorous_and_tight_on_the_known_switched_system(M):
    pm = _switched()
    jsr_rate = math.log(2.0) / ((M + 1) * T)
    assert periodic_rate(pm, M) == pytest.approx(jsr_rate, rel=1e-9)
    norms = [(np.eye(2), np.eye(2))]
    rate = 0.8 * jsr_rate
    c = word_constants(pm, [np.arange(2)], norms, M, rate)
    # exact kappa: e^{rate t} |E_s Q_w| = e^{rate (kT + s)} 2^{-floor(k / (M + 1))}, sup over
    # every length (the factor 2 of a delivery beats M + 1 weighted rounds)
    exact = max(math.exp(rate * (k * T + T)) * _exact_sup(k, M) for k in range(400))
    assert exact <= c.kappa <= 1.05 * exact
    assert c.rate_limit <= jsr_rate * (1 + 1e-9)
    # gamma_D: sup_s sum_k |E_s Q_w X| = sum_k 2^{-floor(k / (M + 1))} = 2 (M + 1)
    assert 2 * (M + 1) <= c.gamma_d <= 1.05 * 2 * (M + 1)
    # no rate at or above the joint spectral radius is certified
    with pytest.raises(CertificateError, match="do not contract"):
        word_constants(pm, [np.arange(2)], norms, M, 1.01 * jsr_rate)


@pytest.mark.slow  # a certificate of the own-gain paper design (~2 s)
def test_nominal_network_is_the_nominal_certificate(paper_own_design):
    obs = paper_own_design
    nominal = certify(obs)
    ed = error_dynamics(obs)
    c = loss_word_constants(ed, 0, nominal.rate)
    for name in ("kappa", "gamma_c", "gamma_d"):  # two upper bounds of the same constants
        mine, ref = getattr(c, name), getattr(nominal, name)
        assert ref / 1.1 <= mine <= 1.1 * ref, name
    # never below the exact powers of the monodromy (at s = 0)
    pm = period_maps(ed)
    Q = pm.E_T + sum(pm.Z)
    P, low = np.eye(Q.shape[0]), 1.0
    for k in range(1, 200):
        P = Q @ P
        low = max(low, math.exp(nominal.rate * k * T) * np.linalg.norm(P, 2))
    assert low <= c.kappa


@pytest.mark.slow  # block and loss-word certificates, and the search (~15 s)
def test_paper_example_at_most_two_losses():
    from multihop import example_scenario

    obs = design(example_scenario("paper"))
    imp = Imperfections(max_consecutive_losses=2)
    c = certify_robust(obs, max_consecutive_losses=2)
    block = certify_robust(obs, max_consecutive_losses=2, period_map=False)
    assert c.details.source == "loss words"
    assert c.rate >= block.rate * (1 - 1e-6)
    assert c.kappa <= block.kappa
    lim = periodic_rate(period_maps(error_dynamics(obs)), 2)
    assert c.rate <= lim
    found = search(obs, imp, c.rate, periods=60, starts=3, seed=1)
    assert found.kappa <= c.kappa <= 10 * found.kappa
    assert found.decay >= c.rate * (1 - 1e-9)
    assert c.rate >= 0.8 * found.decay


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(sc=scenarios(max_agents=3, max_modes=2), M=st.integers(1, 2))
def test_search_never_beats_the_loss_word_bound(sc, M):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        try:
            obs = design(sc)
        except ValueError:
            obs = None
    assume(obs is not None)
    ed = error_dynamics(obs)
    lim = periodic_rate(period_maps(ed), M)
    assume(lim > 0)
    try:
        c = loss_word_constants(ed, M, min(0.8 * lim, obs.rate))
    except CertificateError:
        event("no loss-word certificate at this rate")
        return  # nothing to compare
    event("compared with the search")
    found = search(obs, Imperfections(max_consecutive_losses=M), c.rate, periods=40,
                   starts=2)
    assert found.kappa <= c.kappa
    assert found.decay >= c.rate * (1 - 1e-9)


def test_many_edges_are_never_multiplied_out():
    """14 edges into one agent: 2^14 loss patterns per round exceed the caps."""
    base = _switched(0.99)
    E = 14
    Bz = [(0.99 - 1.0) / E * np.eye(2)] * E
    pm = PeriodMaps(T=T, delay=0.0, q=0.0, E_T=base.E_T, E_Tm=base.E_T, E_d=np.eye(2),
                    Z=[b @ base.E_T for b in Bz], Bz=Bz, Dz=Bz, X=[base.X[0]] * E,
                    R=np.zeros((2, 0)), flow=base.flow, agent_order=base.agent_order,
                    J=np.eye(2) + sum(Bz))
    words = word_sups(pm, 1, pm.flows(np.zeros(1)), np.hstack(pm.X), np.zeros((1, 2, 0)),
                      0.1, max_length=5)
    assert words.lengths == 0
    assert len(row_sups(pm, [np.arange(2)], 0, 1, depth=5, node_cap=5000)) == 1


@pytest.mark.slow  # 30 declared edges (~10 s)
def test_complete_graph_holds():
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    names = [str(k) for k in range(6)]
    agents = tuple(Agent(n, [[1.0, 0.0]] if n == "0" else np.zeros((0, 2))) for n in names)
    edges = tuple((a, b) for a in names for b in names if a != b)
    sc = Scenario(Plant(np.array([[0.0, 1.0], [-1.0, 0.0]])), agents, Network(edges, T),
                  DesignSpec(1.0), name="complete-6")
    obs = design(sc)
    c = loss_word_constants(error_dynamics(obs), 1, 0.9)
    found = search(obs, Imperfections(max_consecutive_losses=1), c.rate, periods=40, starts=2)
    assert found.kappa <= c.kappa
    assert found.decay >= c.rate
