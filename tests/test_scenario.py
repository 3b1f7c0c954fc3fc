"""Scenario files: reading, validation messages, overrides, writing, examples.

The paper example is Section V of Bertollo et al., "Distributed hybrid observer
with prescribed convergence rate for a linear plant using multi-hop
decomposition".
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from multihop.exceptions import InvalidInputError
from multihop.gains import resolve_targets
from multihop.io.overrides import apply_overrides
from multihop.io.scenario import (
    dumps_scenario,
    example_scenario,
    example_text,
    list_examples,
    load_scenario,
    parse_scenario,
    scenario_to_dict,
)
from multihop.model import (
    Agent,
    DesignSpec,
    DisturbanceSpec,
    Dropout,
    Network,
    Plant,
    Scenario,
    SimulationSpec,
    TimingSpec,
)
from multihop.simulation.settings import resolve_settings

PAPER = example_text("paper")
# the same without comments, so that `edit` finds each setting exactly once
PLAIN = "\n".join(ln for ln in PAPER.splitlines() if not ln.lstrip().startswith("#")) + "\n"

SMALL = """
[plant]
A = [[0.0, 1.0], [-1.0, 0.0]]
[[agents]]
name = "a"
C = [[1.0, 0.0]]
[[agents]]
name = "b"
C = []
[network]
period = 0.1
edges = [["a", "b"]]
[design]
rate = 1.0
"""


def same(s1: Scenario, s2: Scenario) -> bool:
    """Scenarios are equal (the dataclass ``==`` cannot compare the numpy fields)."""
    return scenario_to_dict(s1) == scenario_to_dict(s2) and s1.simulation == s2.simulation


def edit(old: str, new: str, text: str = PLAIN) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


# ---------------------------------------------------------------------------
# The paper example
# ---------------------------------------------------------------------------


def test_paper_example_values() -> None:
    s = example_scenario("paper")  # the template: the recommended default
    assert s.design == DesignSpec(1.0, -5.0, None, consensus="graded")  # kept as written
    assert resolve_targets(s.design, 0.1).consensus_radius == math.exp(-0.2)
    s = example_scenario("paper", overrides=["design.consensus=paper"])  # no warning here
    A = np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 2], [0, 0, -2, 0]], dtype=float)
    np.testing.assert_array_equal(s.plant.A, A)
    assert s.names == ("1", "2", "3", "4")
    for i, agent in enumerate(s.agents):
        np.testing.assert_array_equal(agent.C, np.eye(4)[[i]])
    assert s.network.edges == (("1", "2"), ("2", "3"), ("3", "4"), ("4", "1"))
    assert s.in_neighbours == ((3,), (0,), (1,), (2,))
    assert s.network.period == 0.1
    assert s.design == DesignSpec(1.0, -5.0, None, consensus="paper")
    assert resolve_targets(s.design, 0.1).consensus_radius == math.exp(-0.1)
    sim = s.simulation
    assert isinstance(sim, SimulationSpec)
    assert sim.duration == 10.0
    np.testing.assert_array_equal(sim.x0, [1.0, 0.5, -1.0, 0.5])
    assert sim.xhat0 is None   # not in the file: zeros at run time
    assert (sim.hold_step, sim.seed, sim.timer0) == (0.001, 0, 0.0)
    assert sim.disturbances == DisturbanceSpec()
    assert sim.timing == TimingSpec()
    assert sim.dropout == ()


def test_list_and_unknown_examples() -> None:
    assert "paper" in list_examples()
    with pytest.raises(InvalidInputError, match="unknown example 'nope'; available examples: "):
        example_text("nope")


def test_round_trip_paper() -> None:
    s = example_scenario("paper")
    text = dumps_scenario(s)
    back = parse_scenario(text, "dumped.toml")
    assert same(back, s)
    assert dumps_scenario(back) == text


def test_round_trip_everything() -> None:
    text = edit("[simulation.disturbances]", """
xhat0 = [[1, 2, 3, 4], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, -1e-300]]
[simulation.disturbances]""")
    text = edit('name = "paper-example"', 'name = "say \\"hi\\"\\\\ \\t é"', text)
    text = edit('C = [[0.0, 0.0, 0.0, 1.0]]', "C = []", text)
    text += '[[simulation.dropout]]\nagent = "2"\nstart = 2.0\nstop = 4.0\n'
    s = parse_scenario(text, overrides=[
        "simulation.disturbances.process=0.04", "simulation.disturbances.kind=gaussian",
        "simulation.timing.jitter=0.01", "simulation.timing.loss=0.1", "simulation.seed=7",
        "simulation.timer0=0.05", "design.consensus_radius=0.5",
    ])
    assert s.name == 'say "hi"\\ \t é'
    assert s.agents[3].C.shape == (0, 4)
    assert s.simulation.dropout == (Dropout("2", 2.0, 4.0),)
    back = parse_scenario(dumps_scenario(s))
    assert same(back, s)
    assert back.simulation.xhat0[3, 3] == -1e-300


def test_round_trip_without_simulation() -> None:
    s = parse_scenario(SMALL)
    assert s.simulation is None
    assert "simulation" not in scenario_to_dict(s)
    assert same(parse_scenario(dumps_scenario(s)), s)


def test_parse_accepts_a_dict() -> None:
    import tomllib

    assert same(parse_scenario(tomllib.loads(SMALL)), parse_scenario(SMALL))


# ---------------------------------------------------------------------------
# Defaults
# ---------------------------------------------------------------------------


def test_defaults() -> None:
    s = parse_scenario(SMALL + "[simulation]\nduration = 1.0\nx0 = [1, 2]\n")
    sim = s.simulation
    assert sim.hold_step is None
    assert sim.xhat0 is None
    run = resolve_settings(s).spec                       # resolved at run time
    assert run.hold_step == pytest.approx(0.1 / 100)
    assert sim.seed == 0
    assert sim.timer0 == 0.0
    np.testing.assert_array_equal(run.xhat0, np.zeros((2, 2)))
    assert sim.disturbances == DisturbanceSpec(0.0, 0.0, 0.0, "ball")
    assert sim.timing == TimingSpec(0.0, 0.0, 0.0)
    assert sim.dropout == ()
    assert s.name == "scenario"
    assert s.design == DesignSpec(1.0)  # the request as written: defaults left to the design
    targets = resolve_targets(s.design, s.network.period)
    assert targets.local_abscissa == -5.0
    assert targets.consensus_radius == pytest.approx(math.exp(-2 * 1.0 * 0.1))
    with pytest.raises(ValueError, match="read-only"):
        sim.x0[0] = 3.0


def test_hold_step_dividing_within_tolerance() -> None:
    s = parse_scenario(edit("hold_step = 0.001", f"hold_step = {0.1 / 3!r}"))
    assert s.simulation.hold_step == pytest.approx(0.1 / 3)


# ---------------------------------------------------------------------------
# Error paths: each names the file and the field
# ---------------------------------------------------------------------------

ERRORS = [
    # (old text, new text, field, regex the message must match)
    ('name = "paper-example"', 'name = "x"\nfoo = 1', "foo",
     r"unknown key `foo`; allowed keys at the top level of the file: name, plant, agents"),
    ("[plant]", "[plant]\nE = 1", "plant.E",
     r"unknown key `plant.E`; allowed keys at `plant`: A, B, states, units"),
    ("[plant]", "[plant]\nB = 1", "plant.B", r"`plant.B` must be a matrix"),
    ("delay = 0.0", "delay = 0.0\ndelai = 0.0", "simulation.timing.delai",
     r"allowed keys at `simulation.timing`: jitter, delay, loss"),
    ("rate = 1.0", "", "design.rate", r"`design.rate` is required but missing: add `rate = "),
    ('[[agents]]\nname = "1"', '[[agentz]]\nname = "1"', "agentz", r"unknown key `agentz`"),
    ("period = 0.1", 'period = "0.1"', "network.period",
     r"`network.period` must be a number; got a string '0.1' \(remove the quotes\)"),
    ("seed = 0", "seed = 1.5", "simulation.seed", r"`simulation.seed` must be an integer"),
    ("seed = 0", "seed = true", "simulation.seed", r"must be an integer; got a boolean"),
    ('name = "3"', "name = 3", "agents[2].name", r"`agents\[2\].name` must be a string"),
    ("[ 0.0, 0.0, -2.0, 0.0],", "", "plant.A", r"`plant.A` must be square; got shape 3x4"),
    ("[ 0.0, 0.0, -2.0, 0.0],", "[0.0, -2.0, 0.0],", "plant.A",
     r"`plant.A` is ragged: row 3 has 3 entries but row 0 has 4"),
    ("C = [[0.0, 0.0, 1.0, 0.0]]", "C = [[0.0, 1.0, 0.0]]", "agents[2].C",
     r"`agents\[2\].C` has 3 columns; expected 4"),
    ("C = [[0.0, 0.0, 1.0, 0.0]]", "C = [[0.0, 0.0, 1.0, 0.0], [1.0]]", "agents[2].C",
     r"`agents\[2\].C` is ragged"),
    ("C = [[0.0, 0.0, 1.0, 0.0]]", "C = [[0.0, 0.0, nan, 0.0]]", "agents[2].C[0][2]",
     r"= nan is not finite.*nan and inf are not accepted"),
    ("period = 0.1", "period = inf", "network.period", r"`network.period` = inf is not finite"),
    ('name = "3"', 'name = "2"', "agents[2].name", r"`agents\[2\].name` = '2' is a duplicate"),
    ('name = "3"', 'name = ""', "agents[2].name", r"`agents\[2\].name`: agent names must be"),
    ('["4", "1"]]', '["4", "5"]]', "network.edges[3]",
     r"`network.edges\[3\]` names unknown receiver '5'; known agents: '1', '2', '3', '4'"),
    ('["4", "1"]]', '["4", "4"]]', "network.edges[3]", r"is a self-loop"),
    ('["4", "1"]]', '["4", "1"], ["1", "2"]]', "network.edges[4]", r"appears twice"),
    ('["4", "1"]]', '["4", 1]]', "network.edges[3][1]", r"must be a string; got an integer 1"),
    ('["4", "1"]]', '["4", "1", "2"]]', "network.edges[3]", r"must be a pair \[sender, receiver\]"),
    ("period = 0.1", "period = 0.0", "network.period", r"`network.period` must be > 0; got 0.0"),
    ("period = 0.1", "period = -1", "network.period", r"`network.period` must be > 0"),
    ("rate = 1.0", "rate = -1.0", "design.rate", r"`design.rate` must be > 0"),
    ("local_abscissa = -5.0", "local_abscissa = -0.5", "design.local_abscissa",
     r"`design.local_abscissa` = -0.5 must be <= -rate = -1.0"),
    ("local_abscissa = -5.0\n", "local_abscissa = -5.0\nconsensus_radius = 0.95\n",
     "design.consensus_radius", r"must lie in \[0, exp\(-rate\*period\)\]"),
    ("local_abscissa = -5.0\n", "local_abscissa = -5.0\nconsensus_radius = -0.1\n",
     "design.consensus_radius", r"`design.consensus_radius` = -0.1 must be >= 0"),
    ("duration = 10.0", "", "simulation.duration",
     r"`simulation.duration` is required but missing: add `duration = \.\.\.` \(a number\)"),
    ("duration = 10.0", "duration = 0", "simulation.duration", r"must be > 0"),
    ("hold_step = 0.001", "hold_step = 0.003", "simulation.hold_step",
     r"`simulation.hold_step` = 0.003 does not divide the period 0.1.*integer N"),
    ("hold_step = 0.001", "hold_step = 0.2", "simulation.hold_step", r"does not divide"),
    ("hold_step = 0.001", "hold_step = 0", "simulation.hold_step", r"must be > 0"),
    ("hold_step = 0.001", "hold_step = -0.001", "simulation.hold_step", r"must be > 0"),
    ("x0 = [1.0, 0.5, -1.0, 0.5]", "x0 = [1.0, 0.5, -1.0]", "simulation.x0",
     r"`simulation.x0` has length 3; expected n = 4"),
    ("x0 = [1.0, 0.5, -1.0, 0.5]", "x0 = [[1.0, 0.5, -1.0, 0.5]]", "simulation.x0[0]",
     r"must be a number; got a list"),
    ("seed = 0", "seed = 0\nxhat0 = [[0, 0, 0, 0]]", "simulation.xhat0",
     r"`simulation.xhat0` has shape 1x4; expected 4x4 \(one row"),
    ("seed = 0", "seed = 0\nxhat0 = [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]",
     "simulation.xhat0", r"has shape 4x3; expected 4x4"),
    ("seed = 0", "seed = -1", "simulation.seed", r"must be an integer >= 0; got -1"),
    ("timer0 = 0.0", "timer0 = 0.1", "simulation.timer0", r"must lie in \[0, period\)"),
    ("timer0 = 0.0", "timer0 = -0.01", "simulation.timer0", r"must be >= 0"),
    ("process = 0.0", "process = -0.04", "simulation.disturbances.process", r"must be >= 0"),
    ("measurement = 0.0", "measurement = -1", "simulation.disturbances.measurement",
     r"must be >= 0"),
    ("communication = 0.0", "communication = -1", "simulation.disturbances.communication",
     r"must be >= 0"),
    ('kind = "ball"', 'kind = "uniform"', "simulation.disturbances.kind",
     r"= 'uniform' is not allowed; expected one of 'ball', 'box', 'gaussian'"),
    ("jitter = 0.0", "jitter = 0.05", "simulation.timing.jitter", r"must be < period/2 = 0.05"),
    ("jitter = 0.0", "jitter = -0.01", "simulation.timing.jitter", r"must be >= 0"),
    ("delay = 0.0", "delay = 0.1", "simulation.timing.delay", r"must be < period = 0.1"),
    ("delay = 0.0", "delay = -0.005", "simulation.timing.delay", r"must be >= 0"),
    ("loss = 0.0", "loss = 1.0", "simulation.timing.loss", r"must lie in \[0, 1\)"),
    ("loss = 0.0", "loss = -0.1", "simulation.timing.loss", r"must be >= 0"),
    ("loss = 0.0", 'loss = 0.0\n[[simulation.dropout]]\nagent = "9"\nstart = 1.0\nstop = 2.0',
     "simulation.dropout[0].agent", r"= '9' is not an agent; known agents: '1', '2'"),
    ("loss = 0.0", 'loss = 0.0\n[[simulation.dropout]]\nagent = "2"\nstart = 3.0\nstop = 3.0',
     "simulation.dropout[0].stop", r"`simulation.dropout\[0\].stop` = 3.0 must be > start"),
    ("loss = 0.0", 'loss = 0.0\n[[simulation.dropout]]\nagent = "2"\nstart = 3.0',
     "simulation.dropout[0].stop", r"is required but missing"),
]


@pytest.mark.parametrize(("old", "new", "field", "match"), ERRORS,
                         ids=[f"{e[2]}-{k}" for k, e in enumerate(ERRORS)])
def test_error_names_file_and_field(old: str, new: str, field: str, match: str) -> None:
    # messages name the agent, agents[2] (agent "3"), when its name is a string
    named = r'agents\[\1\](?: \(agent "[^"]*"\))?'
    with pytest.raises(InvalidInputError, match=r"^paper\.toml: .*"
                       + re.sub(r"agents\\\[(\d+)\\\]", named, match)) as info:
        parse_scenario(edit(old, new), "paper.toml")
    assert info.value.field == field
    shown = re.sub(r"agents\\\[(\d+)\\\]", named, re.escape(field))
    assert re.search(f"`{shown}`", str(info.value)), str(info.value)


def test_messages_name_agents_by_name() -> None:
    with pytest.raises(InvalidInputError) as info:
        parse_scenario(edit("C = [[0.0, 0.0, 1.0, 0.0]]", "C = [[0.0, 0.0, 1.0]]"), "p.toml")
    assert '`agents[2] (agent "3").C` has 3 columns' in str(info.value)
    assert info.value.field == "agents[2].C"


def test_empty_agent_list() -> None:
    text = re.sub(r"\[\[agents\]\]\nname = \"\d\"\nC = .*\n", "", PLAIN)
    text = edit('name = "paper-example"', "agents = []", text)
    text = edit('edges = [["1", "2"], ["2", "3"], ["3", "4"], ["4", "1"]]', "edges = []", text)
    with pytest.raises(InvalidInputError, match=r"^f.toml: `agents` is empty") as info:
        parse_scenario(text, "f.toml")
    assert info.value.field == "agents"


def test_missing_section() -> None:
    # without its header, [design]'s keys land in [network]: the unknown key is reported first
    with pytest.raises(InvalidInputError, match=r"^f.toml: unknown key `network.rate`; allowed"
                                                r" keys at `network`: period, edges, graph\. .*"
                                                r"\(and 2 more problems\)") as info:
        parse_scenario(edit("[design]\n", ""), "f.toml")
    assert info.value.field == "network.rate"
    with pytest.raises(InvalidInputError, match=r"`design` is required but missing: add a"
                                                r" \[design\] table"):
        parse_scenario(SMALL.replace("[design]\nrate = 1.0", ""), "f.toml")


def test_missing_file(tmp_path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(InvalidInputError, match=re.escape(str(path)) + ": no such file"):
        load_scenario(path)


def test_invalid_toml_has_line_and_column(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(edit("period = 0.1", "period = 0.1 0.2"))
    with pytest.raises(InvalidInputError, match=r"bad\.toml: invalid TOML: .*line \d+, column \d+"):
        load_scenario(path)


def test_not_text_or_dict() -> None:
    with pytest.raises(InvalidInputError, match="expected TOML text or a dict; got int"):
        parse_scenario(3)  # type: ignore[arg-type]


def test_model_errors_keep_their_field() -> None:
    with pytest.raises(InvalidInputError, match=r"^<string>: `network.period`") as info:
        parse_scenario(edit("period = 0.1", "period = -0.1", SMALL))
    assert info.value.field == "network.period"


def test_spec_constructors_validate() -> None:
    with pytest.raises(InvalidInputError, match=r"`simulation.seed` must be an integer >= 0"):
        SimulationSpec(1.0, [0.0], seed=True)
    with pytest.raises(InvalidInputError, match=r"`simulation.disturbances.kind` = 'x'"):
        DisturbanceSpec(kind="x")
    with pytest.raises(InvalidInputError, match=r"`simulation.dropout.stop`"):
        Dropout("a", 1.0, 0.5)
    with pytest.raises(InvalidInputError, match=r"`simulation.timing` must be a TimingSpec"):
        SimulationSpec(1.0, [0.0], timing=0.1)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# Overrides
# ---------------------------------------------------------------------------


def test_overrides_valid(tmp_path) -> None:
    path = tmp_path / "paper.toml"
    path.write_text(PAPER)
    s = load_scenario(path, overrides=[
        "simulation.timing.jitter=0.01",
        "simulation.disturbances.kind=box",      # bare string
        'name="quoted"',                        # TOML string
        "agents[0].name=7",                     # string field: kept as written
        'network.edges[0]=["7", "2"]',
        'network.edges[3]=["4", "7"]',

        "agents[1].C=[[0, 1, 1, 0]]",
        "network.period = 0.05",
    ])
    assert s.simulation.timing.jitter == 0.01
    assert s.simulation.disturbances.kind == "box"
    assert s.name == "quoted"
    assert s.names[0] == "7"
    assert s.network.edges[3] == ("4", "7")
    np.testing.assert_array_equal(s.agents[1].C, [[0, 1, 1, 0]])
    assert s.network.period == 0.05


def test_apply_overrides_copies() -> None:
    data = {"network": {"period": 0.1, "edges": [["a", "b"]]}}
    out = apply_overrides(data, ["network.period=0.2", "network.edges[0][1]=c"])
    assert out == {"network": {"period": 0.2, "edges": [["a", "c"]]}}
    assert data == {"network": {"period": 0.1, "edges": [["a", "b"]]}}


@pytest.mark.parametrize(("assignment", "field", "match"), [
    ("simulation.timng.loss=0.1", "simulation.timng",
     r"unknown key `timng` at `simulation`; allowed keys there: duration, x0, xhat0"),
    ("nam=x", "nam", r"unknown key `nam` at the top level of the file; allowed keys there: name"),
    ("agents[0].D=[]", "agents[0].D", r"unknown key `D` at `agents\[0\]`; allowed keys there:"
                                      r" name, C"),
    ("network.period.x=1", "network.period.x", r"`network.period` is a number; it cannot be"),
    ("network[0]=1", "network[0]", r"`network` is a table; it cannot be indexed"),
    ("agents[9].C=[]", "agents[9]", r"index 9 is out of range: `agents` has 4 entries"),
    ("simulation.dropout[0].agent=1", "simulation.dropout",
     r"`simulation.dropout` is absent; overrides can change existing list entries only"),
    ("simulation", "simulation", r"expected `dotted.path=value`"),
    ("=3", None, r"expected `dotted.path=value`"),
    ("a..b=1", "a..b", r"cannot read the path `a..b`"),
    ("agents[-1].C=[]", "agents[-1].C", r"cannot read the path"),
])
def test_overrides_bad_path(assignment: str, field: str | None, match: str) -> None:
    with pytest.raises(InvalidInputError, match=r"^override `" + re.escape(assignment)) as info:
        apply_overrides({"agents": [{}, {}, {}, {}]}, [assignment])
    assert re.search(match, str(info.value))
    assert info.value.field == field


def test_override_error_names_the_file() -> None:
    with pytest.raises(InvalidInputError, match=r"^paper\.toml: override `design.rat=2`:"):
        parse_scenario(PAPER, "paper.toml", overrides=["design.rat=2"])


def test_override_value_is_validated() -> None:
    with pytest.raises(InvalidInputError, match=r"`simulation.timing.jitter` = 0.06 must be <"):
        parse_scenario(PAPER, overrides=["simulation.timing.jitter=0.06"])
    with pytest.raises(InvalidInputError, match=r"`network.period` must be a number; got a"
                                                r" string 'fast'$"):
        parse_scenario(PAPER, overrides=["network.period=fast"])


def test_override_section_absent_from_file() -> None:
    # the schema has [simulation.timing], the file has no [simulation] at all
    with pytest.raises(InvalidInputError, match=r"`simulation.duration` is required but missing") \
            as info:
        parse_scenario(SMALL, "small.toml", overrides=["simulation.timing.loss=0.1"])
    assert info.value.field == "simulation.duration"
    s = parse_scenario(SMALL, overrides=[
        "simulation.timing.loss=0.1", "simulation.duration=2", "simulation.x0=[1, 0]",
    ])
    assert s.simulation.timing.loss == 0.1
    assert s.simulation.duration == 2.0
    # ... and the paper file has no [[simulation.dropout]] nor xhat0
    s = parse_scenario(PAPER, overrides=["simulation.xhat0=[[1,1,1,1],[0,0,0,0],[0,0,0,0],"
                                         "[0,0,0,0]]"])
    np.testing.assert_array_equal(s.simulation.xhat0[0], [1, 1, 1, 1])


def test_scenario_rejects_foreign_simulation() -> None:
    with pytest.raises(InvalidInputError, match="`simulation` must be a SimulationSpec"):
        Scenario(Plant([[0.0]]), (Agent("a", [[1.0]]),), Network((), 0.1), DesignSpec(1.0),
                 simulation={"duration": 1})  # type: ignore[arg-type]
