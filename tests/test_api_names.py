"""The flat API: no public function shadows a submodule of the same name."""

from __future__ import annotations

import importlib
import importlib.util
import types

import multihop


def test_no_public_name_shadows_a_submodule():
    shadowed = []
    for name in multihop.__all__:
        obj = getattr(multihop, name)
        if isinstance(obj, types.ModuleType):
            continue
        if importlib.util.find_spec(f"multihop.{name}") is not None:
            shadowed.append(name)
    assert shadowed == []


def test_design_and_compare_are_functions_their_modules_have_other_names():
    gains = importlib.import_module("multihop.gains")
    comparison = importlib.import_module("multihop.baselines.comparison")
    assert isinstance(gains, types.ModuleType)
    assert isinstance(comparison, types.ModuleType)
    assert multihop.design is gains.design
    assert multihop.compare is comparison.compare
    assert callable(multihop.design)
    assert callable(multihop.compare)
