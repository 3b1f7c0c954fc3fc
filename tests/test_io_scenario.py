"""The scenario file layer: one pydantic validation builds the model; messages from ``loc``."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from pydantic import ValidationError

from multihop.exceptions import InvalidInputError
from multihop.io.scenario import example_text, parse_scenario, scenario_to_dict
from multihop.io.scenario_errors import display_loc, join_loc, parse_loc
from multihop.io.scenario_schema import (
    AgentModel,
    DropoutModel,
    PlantModel,
    ScenarioModel,
    validate_scenario,
)
from multihop.model import Agent, Dropout, Plant, Scenario, SimulationSpec

DATA = tomllib.loads(example_text("paper"))


def test_validation_builds_the_dataclasses() -> None:
    assert isinstance(PlantModel.model_validate({"A": [[0.0, 1.0], [-1.0, 0.0]]}), Plant)
    agent = AgentModel.model_validate({"name": "a", "C": [[1, 0]]})
    assert isinstance(agent, Agent)
    assert agent.C.dtype == np.float64
    assert not agent.C.flags.writeable
    assert DropoutModel.model_validate({"agent": "a", "start": 1, "stop": 2}) == \
        Dropout("a", 1.0, 2.0)
    sc = ScenarioModel.model_validate(DATA)
    assert isinstance(sc, Scenario)
    assert isinstance(sc.simulation, SimulationSpec)
    assert validate_scenario(DATA).names == sc.names


def test_numpy_arrays_are_accepted_in_a_parsed_dict() -> None:
    data = scenario_to_dict(parse_scenario(DATA))
    data["plant"]["A"] = np.asarray(data["plant"]["A"])
    data["agents"][0]["C"] = np.asarray(data["agents"][0]["C"])
    data["simulation"]["x0"] = np.asarray(data["simulation"]["x0"])
    sc = parse_scenario(data)
    assert scenario_to_dict(sc) == scenario_to_dict(parse_scenario(DATA))


def test_format_errors_keep_pydantic_as_cause_model_errors_their_own() -> None:
    with pytest.raises(InvalidInputError) as info:
        parse_scenario(DATA, overrides=["network.period=fast"])
    assert isinstance(info.value.__cause__, ValidationError)
    with pytest.raises(InvalidInputError) as info:
        parse_scenario(DATA, overrides=["network.period=-1"])
    assert isinstance(info.value.__cause__, InvalidInputError)
    assert info.value.__cause__.field == "network.period"


def test_model_error_in_a_list_entry_is_placed_by_loc() -> None:
    data = {**DATA, "simulation": {**DATA["simulation"], "dropout": [
        {"agent": "2", "start": 1.0, "stop": 2.0}, {"agent": "3", "start": 5.0, "stop": 4.0}]}}
    with pytest.raises(InvalidInputError, match=r"^f\.toml: `simulation\.dropout\[1\]\.stop` ="
                                                r" 4\.0 must be > start = 5\.0$") as info:
        parse_scenario(data, "f.toml")
    assert info.value.field == "simulation.dropout[1].stop"


def test_agents_are_named_in_format_and_model_errors() -> None:
    with pytest.raises(InvalidInputError, match=r'`agents\[1\] \(agent "2"\)\.C` is ragged'):
        parse_scenario(DATA, overrides=["agents[1].C=[[1, 0, 0, 0], [1]]"])
    with pytest.raises(InvalidInputError,
                       match=r'`agents\[3\] \(agent "4"\)\.C` has 2 columns; expected 4'):
        parse_scenario(DATA, overrides=["agents[3].C=[[1, 0]]"])
    with pytest.raises(InvalidInputError, match=r'unknown key `agents\[0\] \(agent "1"\)\.D`'):
        parse_scenario({**DATA, "agents": [{**DATA["agents"][0], "D": 1}, *DATA["agents"][1:]]})


def test_format_problems_come_before_meaning_problems() -> None:
    with pytest.raises(InvalidInputError, match=r"`network\.period` must be a number.*"
                                                r"\(and 1 more problem\)") as info:
        parse_scenario(DATA, overrides=["network.period=fast", "design.rate=-1"])
    assert info.value.field == "network.period"


def test_loc_helpers() -> None:
    assert parse_loc("agents[2].C") == ("agents", 2, "C")
    assert join_loc(("simulation", "timing"), "simulation.timing.jitter") == \
        ("simulation", "timing", "jitter")
    assert join_loc(("agents", 0), "agents.name") == ("agents", 0, "name")
    assert display_loc(("agents", 5, "C"), DATA) == "agents[5].C"  # no such agent: no name
    assert display_loc(("network", "period"), DATA) == "network.period"
