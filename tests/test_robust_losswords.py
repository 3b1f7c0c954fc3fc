"""At most M consecutive losses: the loss-word certificate on the exact period map."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from multihop import certify, design, example_scenario
from multihop.errordyn import error_dynamics
from multihop.exceptions import CertificateError
from multihop.robust import Imperfections, certify_robust, search
from multihop.robust.lossdp import CounterDP
from multihop.robust.losswords import loss_word_constants, word_constants
from multihop.robust.periodmap import PeriodMaps, period_maps
from multihop.robust.wordsups import blocks_of, periodic_rate, row_sups, word_sups

from .helpers import designed_or_skip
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


@pytest.mark.parametrize("M", [0, 1, 2])
def test_counter_dp_is_exact_on_the_known_switched_system(M):
    """One edge, orthogonal letters: the counters give the fewest deliveries exactly."""
    pm = _switched()
    dp = CounterDP(pm, [np.arange(2)], [(np.eye(2), np.eye(2))], M)
    assert dp.current()["ee"][0, 0] == pytest.approx(1.0)
    for k in range(1, 13):
        G = dp.step({})
        for name in ("ee", "ep", "pe", "pp"):
            assert G[name][0, 0] == pytest.approx(_exact_sup(k, M), rel=1e-8)  # rounded up
            assert G[name][0, 0] >= _exact_sup(k, M)


def _many_edges(E: int, shrink: float = 0.5) -> PeriodMaps:
    """``E`` edges into one agent, each delivery shrinking by ``(1 - shrink) / E``: a word's
    norm is the product of ``1 - (1 - shrink) n_k / E`` (``n_k`` deliveries in round ``k``)."""
    base = _switched(shrink)
    Bz = [(shrink - 1.0) / E * np.eye(2)] * E
    return PeriodMaps(T=T, delay=0.0, q=0.0, E_T=base.E_T, E_Tm=base.E_T, E_d=np.eye(2),
                      Z=[b @ base.E_T for b in Bz], Bz=Bz, Dz=Bz, X=[base.X[0]] * E,
                      R=np.zeros((2, 0)), flow=base.flow, agent_order=base.agent_order,
                      J=np.eye(2) + sum(Bz))


def test_counter_dp_with_many_in_edges():
    eye = [(np.eye(2), np.eye(2))]
    pm = _many_edges(5)
    # five in-edges, M = 1: 32 letters, 32 counter states: counted; the norms multiply
    # (scalar times rotation), so the DP is the exact sup (against every admissible word)
    dp = CounterDP(pm, [np.arange(2)], eye, 1)
    for ex in _brute_block_sups(pm, [np.arange(2)], eye, 1, depth=3):
        assert dp.step({})["ee"][0, 0] == pytest.approx(ex["ee"][0, 0], rel=1e-8)
    # M = 2: 243 states times 32 letters exceed DP_CAP: no counters, every word (a bound)
    dp = CounterDP(pm, [np.arange(2)], eye, 2)
    for k in range(1, 7):
        assert _exact_sup(k, 2) <= dp.step({})["ee"][0, 0] <= 1 + 1e-8
    # nine in-edges: 512 letters exceed LETTER_CAP: the rows come from the other bounds
    dp = CounterDP(_many_edges(9), [np.arange(2)], eye, 1)
    assert np.isinf(dp.current()["pp"][0, 0])
    bound = {name: np.full((1, 1), 0.7) for name in ("ee", "ep", "pe", "pp")}
    assert np.isinf(dp.step(bound)["pp"][0, 0])


def _brute_block_sups(pm, cols, norms, M, depth):
    """``max_w |S_a [Q_w]_ab T_b|`` per length over every admissible word (brute force)."""
    from multihop.blockflow import spectral_norms

    N, E = pm.E_T.shape[0], len(pm.Z)
    Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))
    letters = [np.array(b, dtype=bool) for b in np.ndindex(*(2,) * E)]
    P, cnt = np.eye(N)[None], np.zeros((1, E), dtype=int)
    side = {"e": [np.eye(len(c)) for c in cols], "p": [n[0] for n in norms]}
    inv = {"e": side["e"], "p": [n[1] for n in norms]}
    out = []
    for _ in range(depth):
        kids, kc = [], []
        for lost in letters:
            ok = np.all(cnt[:, lost] < M, axis=1)
            if not ok.any():
                continue
            Q = Qall - sum((pm.Z[e] for e in np.flatnonzero(lost)), np.zeros((N, N)))
            kids.append(Q @ P[ok])
            kc.append(np.where(lost, cnt[ok] + 1, 0))
        P, cnt = np.concatenate(kids), np.concatenate(kc)
        sup = {}
        for so in "ep":
            for si in "ep":
                sup[so + si] = np.array([[float(spectral_norms(
                    side[so][a] @ P[:, ca][:, :, cb] @ inv[si][b]).max())
                    for b, cb in enumerate(cols)] for a, ca in enumerate(cols)])
        out.append(sup)
    return out


def _random_norms(cols, seed):
    rng = np.random.default_rng(seed)
    norms = []
    for c in cols:
        A = rng.standard_normal((len(c), len(c)))
        w, V = np.linalg.eigh(np.eye(len(c)) + A @ A.T)
        norms.append((V * np.sqrt(w) @ V.T, V / np.sqrt(w) @ V.T))
    return norms


def test_counter_dp_bounds_every_block_entry():
    """Against every admissible word of the relay path (three edges), in random block norms
    (the argument holds for any norms ``P_a``)."""
    from multihop.examples import relay_path

    ed = error_dynamics(design(relay_path(3, period=0.1, rate=1.0)))
    pm, cols = period_maps(ed), blocks_of(ed)
    norms = _random_norms(cols, 7)
    dp = CounterDP(pm, cols, norms, 1)
    exact = _brute_block_sups(pm, cols, norms, 1, depth=4)
    for k in range(4):
        G = dp.step({})
        for name, ref in exact[k].items():
            assert np.all(G[name] >= ref * (1 - 1e-9) - 1e-12), (k, name)


@pytest.mark.slow  # brute force over every admissible word of random networks (~1-3 s)
@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(sc=scenarios(max_agents=3, max_modes=2), M=st.integers(1, 2))
def test_property_counter_dp_never_below_an_admissible_word(sc, M):
    obs = designed_or_skip(sc)
    ed = error_dynamics(obs)
    pm, cols = period_maps(ed), blocks_of(ed)
    assume(1 <= len(pm.Z) <= 4 and cols)
    norms = _random_norms(cols, len(pm.Z))
    event(f"{len(pm.Z)} edges")
    dp = CounterDP(pm, cols, norms, M)
    for k, ref in enumerate(_brute_block_sups(pm, cols, norms, M, depth=3)):
        G = dp.step({})
        for name, r in ref.items():
            assert np.all(G[name] >= r * (1 - 1e-9) - 1e-12), (k, name)


@pytest.mark.slow  # the loss-word certificate of 60 error states (~7 s, 25 s loaded)
def test_ring_of_ten_at_two_losses_is_within_ten_times_an_exact_product():
    """Issue 20's 10-agent ring at M = 2: the deep hops through the counter bounds."""
    from benchmarks.robust import scenario

    obs = design(scenario("ring10"))
    pm = period_maps(error_dynamics(obs))
    lim = periodic_rate(pm, 2)
    rate = 0.9 * lim  # the rate the certificate rule claims here
    c = loss_word_constants(error_dynamics(obs), 2, rate)
    # exact products of admissible periodic words (bursts of two losses in phase)
    Qall = pm.E_T + sum(pm.Z)
    low = 1.0
    for shift in range(3):
        P = np.eye(Qall.shape[0])
        for k in range(1, 300):
            lost = (k + shift) % 3 != 2
            P = (Qall - sum(pm.Z) if lost else Qall) @ P
            low = max(low, math.exp(rate * k * T) * np.linalg.norm(P, 2))
    assert low <= c.kappa <= 10 * low
    assert c.rate_limit <= lim * (1 + 1e-9)
    assert c.rate >= 0.8 * lim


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
    obs = designed_or_skip(sc)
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
