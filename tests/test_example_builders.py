"""The Python example builders of :mod:`multihop.examples`: the paper's twin and the chains."""

from __future__ import annotations

import numpy as np
import pytest

from multihop import decompose, design, examples
from multihop.io.scenario import example_scenario, list_examples
from multihop.simulation.settings import resolve_settings


def _same(a, b):
    return (np.array_equal(a.plant.A, b.plant.A) and a.names == b.names
            and all(np.array_equal(x.C, y.C) for x, y in zip(a.agents, b.agents, strict=True))
            and a.network == b.network and a.design == b.design
            and resolve_settings(a).spec == resolve_settings(b).spec)  # the same run


@pytest.mark.parametrize("consensus", ["graded", "paper"])
def test_paper_builder_is_the_packaged_file(consensus):
    toml = example_scenario("paper", overrides=[f"design.consensus={consensus}"])
    assert _same(examples.paper(consensus=consensus), toml)
    assert toml.name == examples.paper().name


def test_packaged_files_survive_the_package():
    # examples/ is a package now: its TOML files are still listed and read
    assert {"paper", "ring20", "no-spanning-tree", "not-detectable"} <= set(list_examples())


def test_paper_variations():
    path = examples.paper(edges=examples.PAPER_EDGES[:3])
    assert path.network.edges == examples.PAPER_EDGES[:3]
    slow = examples.paper(rate=0.5, period=0.2)
    assert slow.design.local_abscissa == -2.5
    assert slow.simulation.hold_step is None   # as given: period / 100 at run time
    assert resolve_settings(slow).spec.hold_step == pytest.approx(0.002)


def test_oscillators_and_chains_have_their_hop_depths():
    assert decompose(examples.oscillators()).hops == (0, 1)
    assert decompose(examples.relay_path(6)).hops == (0, 1, 2, 3, 4, 5)
    assert max(decompose(examples.deep_chain(12, 3)).hops) == 8
    assert design(examples.oscillators([1.0, 2.0, 3.0])).meets_property1
    assert examples.deep_chain(5, 2, path=True).network.edges[-1] == ("3", "4")
