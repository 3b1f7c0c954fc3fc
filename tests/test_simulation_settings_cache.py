"""Resolved settings are kept per scenario object and overrides compared by value."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import paper_at_radius
from multihop.exceptions import InvalidInputError
from multihop.simulation.disturbances import BoxNoise
from multihop.simulation.settings import Overrides, resolve, resolve_settings


def test_same_overrides_same_settings_changed_values_new_settings():
    sc = paper_at_radius()
    x0 = np.array([1.0, 2.0, 3.0, 4.0])
    a = resolve_settings(sc, Overrides(seed=3, x0=x0, process=BoxNoise(0.1)))
    assert resolve_settings(sc, Overrides(seed=3, x0=x0.copy(), process=BoxNoise(0.1))) is a
    x0[0] = 9.0                                   # compared by value, not by identity
    b = resolve_settings(sc, Overrides(seed=3, x0=x0, process=BoxNoise(0.1)))
    assert b is not a
    assert b.spec.x0[0] == 9.0
    assert a.spec.x0[0] == 1.0
    assert resolve_settings(sc, Overrides(seed=4, x0=x0)) is not b
    assert resolve_settings(paper_at_radius(), Overrides(seed=3, x0=x0)).spec.seed == 3


def test_uncached_inputs_resolve_every_time_and_errors_are_not_kept():
    sc = paper_at_radius()
    arr = np.zeros((100, 4))
    assert resolve_settings(sc, Overrides(process=arr)) is not \
        resolve_settings(sc, Overrides(process=arr))
    for _ in range(2):
        with pytest.raises(InvalidInputError, match="jitter"):
            resolve_settings(sc, Overrides(jitter=0.2))
    assert resolve(sc, Overrides(seed=1)).spec.seed == 1
