"""The one caching policy (multihop.caching): derived values kept on their frozen owner."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from multihop import design, error_dynamics, example_scenario
from multihop.caching import SLOT, kept, table
from multihop.simulation import ObserverMatrices
from multihop.simulation.settings import Overrides, resolve_settings


@pytest.fixture(scope="module")
def obs():
    return design(example_scenario("paper"))


def test_a_design_keeps_its_error_dynamics_and_matrices(obs):
    ed = error_dynamics(obs)
    assert error_dynamics(obs) is ed
    assert ObserverMatrices.cached(obs) is ObserverMatrices.cached(obs)
    assert ed.A_eps is ed.A_eps                              # cached_property on the owner
    assert not ed.A_eps.flags.writeable


def test_a_changed_owner_keeps_nothing(obs):
    ed = error_dynamics(obs)
    other = dataclasses.replace(obs)
    assert SLOT not in other.__dict__
    assert error_dynamics(other) is not ed
    np.testing.assert_array_equal(error_dynamics(other).J_eps, ed.J_eps)


def test_kept_values_are_not_fields_and_not_pickled(obs):
    error_dynamics(obs)
    assert SLOT not in {f.name for f in dataclasses.fields(obs)}
    assert obs.__dict__.get(SLOT)
    back = pickle.loads(pickle.dumps(obs))
    assert not back.__dict__.get(SLOT)
    assert not copy.deepcopy(obs).__dict__.get(SLOT)
    assert error_dynamics(back).eta == error_dynamics(obs).eta


def test_keys_and_tables():
    sc = example_scenario("paper")
    calls = []

    def build(owner, k):
        calls.append(k)
        return {"k": k}

    assert kept(sc, build, 1) is kept(sc, build, 1)
    assert kept(sc, build, 2) == {"k": 2}
    assert calls == [1, 2]
    assert table(sc, "t") is table(sc, "t") is not table(sc, "u")


def test_resolved_settings_are_kept_on_the_scenario_and_bounded():
    from multihop.simulation.settings import SETTINGS_CACHE

    sc = example_scenario("paper")
    first = resolve_settings(sc, Overrides(seed=0))
    for s in range(1, SETTINGS_CACHE + 5):
        resolve_settings(sc, Overrides(seed=s))
    assert len(table(sc, "settings")) == SETTINGS_CACHE
    assert resolve_settings(sc, Overrides(seed=0)) is not first   # the oldest was dropped
    assert resolve_settings(sc, Overrides(seed=0)).spec == first.spec
