"""TOML written by tomli-w reads back to the same data; byte sizes come from dask."""

from __future__ import annotations

import tomllib

import pytest

from multihop.exceptions import InvalidInputError
from multihop.io.scenario import (
    dumps_scenario,
    example_scenario,
    list_examples,
    parse_scenario,
    scenario_to_dict,
)
from multihop.sweeps.values import format_bytes, parse_bytes, parse_values, toml_text


@pytest.mark.parametrize("name", list_examples())
def test_template_load_emit_load(name: str) -> None:
    s = example_scenario(name)
    text = dumps_scenario(s)
    back = parse_scenario(text, "dumped.toml")
    assert scenario_to_dict(back) == scenario_to_dict(s)
    assert back.simulation == s.simulation
    assert tomllib.loads(text) == scenario_to_dict(s)
    assert dumps_scenario(back) == text


@pytest.mark.parametrize("value", [0.1, -3, "graded", 'a"b\\c é', True, [[1.0, 0.0], [0, 2]],
                                   float("inf")])
def test_override_text_reads_back(value: object) -> None:
    text = toml_text(value)
    assert "\n" not in text
    assert tomllib.loads(f"v = {text}")["v"] == value


def test_vary_texts_of_lists_are_one_line() -> None:
    assert parse_values("simulation.x0", [[1, 0], [0, 1]])[1] == ["[1, 0]", "[0, 1]"]


def test_byte_sizes_use_dask_units() -> None:
    assert parse_bytes("2GB") == 2 * 10**9
    assert parse_bytes("1 GiB") == 2**30
    assert format_bytes(2**30) == "1.00 GiB"
    for bad in ("lots", "0", -1, True):
        with pytest.raises(InvalidInputError, match="cannot read the memory budget") as info:
            parse_bytes(bad)
        assert info.value.field == "max_memory"
