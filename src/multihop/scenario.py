"""Scenario files (the public face of :mod:`multihop.io.scenario`) and the specs they hold.

Reading and writing live in :mod:`multihop.io.scenario` (TOML, validated once
by the pydantic schema of :mod:`multihop.io.scenario_schema`), the overrides in
:mod:`multihop.io.overrides`, and the specifications in :mod:`multihop.model`;
this module gathers their public names, so ``from multihop.scenario import
load_scenario, SimulationSpec`` keeps working.

Examples
--------
>>> from multihop.scenario import example_scenario
>>> example_scenario("paper").network.period
0.1
"""

from __future__ import annotations

from .io.overrides import apply_overrides
from .io.scenario import (
    dumps_scenario,
    example_scenario,
    example_text,
    list_examples,
    load_scenario,
    parse_scenario,
    scenario_to_dict,
)
from .model import DisturbanceSpec, Dropout, SimulationSpec, TimingSpec

__all__ = [
    "DisturbanceSpec",
    "Dropout",
    "SimulationSpec",
    "TimingSpec",
    "apply_overrides",
    "dumps_scenario",
    "example_scenario",
    "example_text",
    "list_examples",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
]
