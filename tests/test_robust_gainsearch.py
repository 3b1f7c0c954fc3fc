"""The gains search (`multihop.robust.gainsearch`): exact where the answer is known, and never
above a certified gamma_C / gamma_D (nominal and jitter certificates)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import multihop
from multihop.exceptions import MultihopError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.robust import Imperfections
from multihop.robust.gainsearch import (
    ORDER_GAP,
    drift_schedules,
    gain_search,
    phased_gains,
    phased_norm_sums,
)
from multihop.simulation.engine import ObserverMatrices

from .helpers import designed_or_skip
from .strategies import scenarios

REL = 1 + 1e-9   # a certified gain may equal a reached one to rounding


@pytest.fixture(scope="module")
def paper():
    return multihop.design(multihop.example_scenario("paper"))


def test_one_agent_reaches_the_closed_form_gain():
    """e' = (a - l) e + d_0 - l d_1: the worst |(d_0, d_1)| <= 1 is constant, and the gain
    sqrt(1 + l^2) / (l - a) (times 1 - e^{-(l - a) t} at a finite horizon t)."""
    a = 0.3
    sc = Scenario(Plant(np.array([[a]])), (Agent("a", [[1.0]]),), Network((), 0.1),
                  DesignSpec(1.0), name="one")
    obs = multihop.design(sc)
    ell = float(np.ravel(obs.L[0])[0])
    gc, gd = phased_gains(obs, [0.0], periods=100, steps=10, outputs=1, iterations=3)
    exact = np.sqrt(1 + ell * ell) / (ell - a) * (1 - np.exp(-(ell - a) * 100 * 0.1))
    assert gc == pytest.approx(exact, rel=1e-6)
    assert gd == 0.0                                       # no edges, no noise
    assert multihop.certify(obs).gamma_c * REL >= gc


def test_one_round_of_noise_reaches_the_largest_singular_value(paper):
    """From zero, one synchronous jump: e_i = -sum_e G_e w_e, so the gain is sigma_max."""
    mats = ObserverMatrices.from_design(paper)
    p, n, E = mats.p, mats.n, mats.G.shape[0]
    M = np.zeros((p * n, E * n))
    for e in range(E):
        i = int(mats.receivers[e])
        M[i * n:(i + 1) * n, e * n:(e + 1) * n] = -mats.G[e]
    _, gd = phased_gains(paper, [0.0] * p, periods=1, steps=4, outputs=1, iterations=300)
    assert gd == pytest.approx(np.linalg.norm(M, 2), rel=1e-8)   # (a double top: slow ascent)


def test_the_nominal_certificate_is_never_beaten(paper):
    res = gain_search(paper, periods=40, steps=10)
    cert = multihop.certify(paper)
    assert res.tried == 1
    assert res.schedule_c == "synchronous"
    assert 0 < res.gamma_c <= cert.gamma_c * REL
    assert 0 < res.gamma_d <= cert.gamma_d * REL


@pytest.mark.slow  # ~2 s: four schedules on a fine grid (the fast tier stays under a minute)
def test_the_norm_sums_bound_the_reached_gains_and_stay_below_the_nominal_rung(paper):
    """Triangle inequality on the same grid; the exact rung sums integrals of the same norms."""
    for ph in ([0.0] * 4, [0.0, 0.3, 0.6, 0.9]):
        gc, gd = phased_gains(paper, ph, periods=30, steps=10, outputs=2)
        nc, nd = phased_norm_sums(paper, ph, periods=30, steps=10, outputs=40)  # every point
        assert gc <= nc * REL
        assert gd <= nd * REL
    cert = multihop.certify(paper)
    assert nc > 0
    nc, nd = phased_norm_sums(paper, [0.0] * 4, periods=30, steps=10)
    assert nc <= cert.gamma_c * REL
    assert nd <= cert.gamma_d * REL


def test_bad_input_is_refused_with_the_field(paper):
    with pytest.raises(MultihopError, match="phases: expected 4 values in"):
        phased_gains(paper, [0.0, 0.5])
    with pytest.raises(MultihopError, match="phases"):
        phased_gains(paper, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(MultihopError, match="jitter only"):
        gain_search(paper, Imperfections(max_consecutive_losses=1))
    with pytest.raises(MultihopError, match="only the synchronous schedule"):
        gain_search(paper, schedules={"late": (0.0, 0.5, 0.0, 0.0)})


def test_drift_schedules_cover_the_firing_orders():
    s = drift_schedules(3, orders=24, phases=2)
    orders = [v for k, v in s.items() if k.startswith("order")]
    assert len(orders) == 6                                 # 3! orders
    assert len({tuple(np.argsort(v, kind="stable")) for v in orders}) == 6
    assert all(0 <= x < 1 for v in s.values() for x in v)


@pytest.mark.slow
@pytest.mark.parametrize("jitter", [1e-6, 0.02])
def test_jitter_certificates_are_never_beaten_by_drifted_phases(paper, jitter):
    """Every phased schedule is admissible under jitter (drift), so it bounds gamma from below."""
    cert = multihop.certify(paper, jitter=jitter)
    res = gain_search(paper, Imperfections(jitter=jitter),
                      schedules=drift_schedules(4, orders=12, phases=4), periods=40, steps=10)
    assert res.gamma_c <= cert.gamma_c * REL
    assert res.gamma_d <= cert.gamma_d * REL
    # the drifted phases do worse than synchronous timers somewhere: the limit eps -> 0 of a
    # sound gamma is not the synchronous gain (docs/imperfect.md, "The limit")
    assert max(res.gamma_c / res.synchronous_c, res.gamma_d / res.synchronous_d) > 1.001


@pytest.mark.slow
@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenarios(max_agents=3, max_modes=3))
def test_property_certified_gains_are_never_beaten(sc):
    """Random plants and graphs: the nominal gains against the synchronous schedule, and the
    jitter certificate's against drifted phases."""
    obs = designed_or_skip(sc)
    try:
        nom = multihop.certify(obs)
    except MultihopError:
        pytest.skip("no nominal certificate")
    res = gain_search(obs, periods=30, steps=8, outputs=2, iterations=4)
    assert res.gamma_c <= nom.gamma_c * REL
    assert res.gamma_d <= nom.gamma_d * REL
    # a large jitter (the block certificate, coarse frames) and a small one (the receivers'
    # one-timer gains have few cells there); the search's noise with the rounds unpaired
    for eps in (0.05 * obs.period, 1e-3 * obs.period):
        try:
            rob = multihop.certify(obs, jitter=eps)
        except MultihopError:
            continue
        res = gain_search(obs, Imperfections(jitter=eps),
                          schedules=drift_schedules(sc.p, orders=6, phases=2), periods=30,
                          steps=8, outputs=2, iterations=4)
        assert res.gamma_c <= rob.gamma_c * REL
        assert res.gamma_d <= rob.gamma_d * REL


@pytest.mark.slow  # ~6 s: the synchronous phases, the noise paired and unpaired
def test_unpaired_rounds_put_every_sound_gamma_d_above_the_nominal_one(paper):
    """docs/imperfect.md, "the limit": under jitter the drift unpairs the rounds (module
    docstring), so each agent's noise of norm 1 per exchange is admissible; on the
    synchronous phases the simulator driven by it reaches more than 1.3x the nominal gamma_D, so no
    sound certificate at jitter 1e-6 is within 1.1x of the nominal gamma_D, and the chain of
    reads' gamma_D is within 1% of what it reaches. Paired per round, the same ascent stays
    below the nominal certificate."""
    nom = multihop.certify(paper)
    cert = multihop.certify(paper, jitter=1e-6)
    _, paired = phased_gains(paper, [0.0] * 4, periods=40, steps=10)
    _, unpaired = phased_gains(paper, [0.0] * 4, periods=40, steps=10, paired=False)
    assert paired <= nom.gamma_d * REL
    assert unpaired > 1.3 * nom.gamma_d
    assert unpaired <= cert.gamma_d * REL
    assert cert.gamma_d <= 1.01 * unpaired
    res = gain_search(paper, Imperfections(jitter=1e-6), schedules={}, periods=40, steps=10)
    assert res.gamma_d == pytest.approx(unpaired)
    assert res.schedule_d == "synchronous, rounds unpaired"
    assert res.paired_d == pytest.approx(paired)
    assert res.synchronous_d == pytest.approx(paired)
    # without jitter the rounds stay paired: gamma_d is the per-round one
    nominal = gain_search(paper, periods=40, steps=10)
    assert nominal.gamma_d == pytest.approx(paired)
    assert nominal.schedule_d == "synchronous"


@pytest.mark.slow  # ~3 s: one firing order, the norm sums and the ascent
def test_on_one_firing_order_no_norm_sum_bound_meets_the_paired_gamma_d(paper):
    """Firing order 4, 2, 1, 3 (each a moment after the last) puts the nominal rung's kind
    of bound above 1.1x the nominal gamma_D even with the noise paired per round, while the
    noise it takes to get there stays below it."""
    gap = ORDER_GAP
    ph = [2 * gap, gap, 3 * gap, 0.0]
    nom = multihop.certify(paper)
    _, nd = phased_norm_sums(paper, ph)
    _, gd = phased_gains(paper, ph)
    assert nd > 1.1 * nom.gamma_d
    assert gd < 1.1 * nom.gamma_d
