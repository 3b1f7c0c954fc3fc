"""One path for the settings of a run: ``simulate(overrides=...)`` and the rules they meet."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from multihop import design, example_scenario, simulate
from multihop.exceptions import InvalidInputError, MultihopError
from multihop.simulation import Overrides
from multihop.simulation.settings import resolve_settings


@pytest.fixture(scope="module")
def case():
    sc = example_scenario("paper")
    return sc, design(sc)


def test_an_overrides_value_is_the_keywords(case):
    sc, obs = case
    over = Overrides(duration=0.5, seed=4, jitter=0.01, process=0.1, timer0=0.02)
    a = simulate(sc, obs, overrides=over, deterministic=True)
    b = simulate(sc, obs, deterministic=True, **over.keywords())
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.jump_times, b.jump_times)
    assert np.array_equal(a.xhat, b.xhat)          # bitwise: one path inside
    assert a.scenario.simulation == b.scenario.simulation


def test_keywords_add_to_an_overrides_value(case):
    sc, obs = case
    a = simulate(sc, obs, overrides=Overrides(duration=0.5), seed=2, process=0.1,
                 record="final")
    b = simulate(sc, obs, duration=0.5, seed=2, process=0.1, record="final")
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.xhat, b.xhat)
    assert a.scenario.simulation.seed == 2


def test_per_run_initial_states_pass_through_overrides(case):
    sc, obs = case
    x0 = np.random.default_rng(0).normal(size=(2, sc.n))
    a = simulate(sc, obs, runs=2, overrides=Overrides(duration=0.3, x0=x0), record="final")
    assert np.array_equal(a.x[:, 0], simulate(sc, obs, runs=2, duration=0.3, x0=x0,
                                              record="final").x[:, 0])


def test_a_setting_given_twice_is_named(case):
    sc, obs = case
    with pytest.raises(InvalidInputError, match="`jitter` is given twice") as err:
        simulate(sc, obs, overrides=Overrides(jitter=0.01), jitter=0.02)
    assert err.value.field == "jitter"
    with pytest.raises(InvalidInputError, match=r"must be a multihop\.simulation\.Overrides"):
        simulate(sc, obs, overrides={"jitter": 0.01})  # type: ignore[arg-type]


def test_timer0_plus_jitter_below_the_period_is_one_rule(case):
    """Every path resolves the spec the same way: the rule is in SimulationSpec.resolved."""
    from multihop import dumps_scenario, parse_scenario

    sc, obs = case
    bad = dataclasses.replace(sc.simulation, timer0=0.07,
                              timing=dataclasses.replace(sc.simulation.timing, jitter=0.04))
    unresolved = sc.replace(simulation=bad)        # kept as given: checked when resolved
    text = dumps_scenario(unresolved)
    rule = r"timer0.*plus.*jitter.*must be < period"
    with pytest.raises(InvalidInputError, match=rule):
        simulate(sc, obs, jitter=0.04, timer0=0.07)
    with pytest.raises(InvalidInputError, match=rule):
        resolve_settings(unresolved)
    with pytest.raises(InvalidInputError, match=rule):   # what the runtime and the sweeps call
        bad.resolved(period=sc.network.period, n=sc.n, names=sc.names)
    with pytest.raises(MultihopError, match=rule):
        parse_scenario(text)
