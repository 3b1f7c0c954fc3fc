"""The design JSON: validated once by its schema, errors naming the field path."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from multihop.exceptions import InvalidInputError
from multihop.io import design_from_dict, design_to_dict, load_design, save_design
from multihop.io.design_schema import DesignFile, validate_design_file

#: written by ``save_design`` before the schema existed (commit a359b6a)
OLD_FILE = Path(__file__).parent / "data" / "design_paper_v1.json"


@pytest.fixture(scope="module")
def written(paper_design):
    return json.loads(json.dumps(design_to_dict(paper_design)))


def _same(a, b) -> None:
    assert len(a.L) == len(b.L)
    for x, y in zip(a.L, b.L, strict=True):
        np.testing.assert_array_equal(x, y)
    for ga, gb in zip(a.N, b.N, strict=True):
        assert [(g.hop, g.sender) for g in ga] == [(g.hop, g.sender) for g in gb]
        for x, y in zip(ga, gb, strict=True):
            np.testing.assert_array_equal(x.gain, y.gain)
    for da, db in zip(a.decomposition.agents, b.decomposition.agents, strict=True):
        assert da.hops == db.hops
        for x, y in zip(da.W, db.W, strict=True):
            np.testing.assert_array_equal(x, y)


def test_round_trip_unchanged(paper_design, tmp_path) -> None:
    obs = paper_design
    sc = obs.scenario
    path = save_design(obs, tmp_path / "d.json")
    back = load_design(path, sc)
    _same(back, obs)
    assert back.rate == obs.rate
    assert design_to_dict(back) == design_to_dict(obs)
    # saving what was read writes the same bytes
    again = save_design(back, tmp_path / "e.json")
    assert again.read_text() == path.read_text()


def _full_space(obs):
    """The basis-free maps of eqs. (7)-(8): ``W_i0 L_i C_i`` and ``W_ir N_ijr W_j(r-1)^T``.

    A basis may change sign or rotate within its subspace on another BLAS; these
    n x n operators, which the observer actually applies, do not.
    """
    sc, dec = obs.scenario, obs.decomposition
    local = [dec.agents[i].W[0] @ obs.L[i] @ sc.agents[i].C for i in range(sc.p)]
    coupling = {(i, g.sender, g.hop): dec.agents[i].W[g.hop] @ g.gain
                @ dec.agents[g.sender].W[g.hop - 1].T
                for i in range(sc.p) for g in obs.N[i]}
    return local, coupling


def _close(a, b, rtol=1e-8) -> None:
    """Entrywise close, relative to the size of the matrix (scale-aware)."""
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


def test_old_file_still_loads(paper_design) -> None:
    """A file of an older version loads, meets Property 1 and is today's design to rounding.

    Not bit for bit: the file was written on another machine, and the gains are
    not unique (they differ by ~1e-14 between BLAS builds).
    """
    obs = paper_design
    back = load_design(OLD_FILE, obs.scenario)
    # reading and writing the stored file is exact (a property of the code)
    assert json.loads(OLD_FILE.read_text()) == json.loads(json.dumps(design_to_dict(back)))
    # the invariants: Property 1 at the same spectra, the same multi-hop structure
    assert back.meets_property1
    assert all(back.property1().values())
    assert back.rate == obs.rate
    np.testing.assert_allclose(back.local_abscissa, obs.local_abscissa, rtol=1e-9)
    for ra, rb in zip(back.consensus_radius, obs.consensus_radius, strict=True):
        np.testing.assert_allclose(ra, rb, rtol=0, atol=1e-9)
    assert back.decomposition.hops == obs.decomposition.hops
    for da, db in zip(back.decomposition.agents, obs.decomposition.agents, strict=True):
        assert [w.shape for w in da.W] == [w.shape for w in db.W]
        for x, y in zip(da.W, db.W, strict=True):       # the same subspaces: projectors
            _close(x @ x.T, y @ y.T)
    for ga, gb in zip(back.N, obs.N, strict=True):
        assert [(g.hop, g.sender) for g in ga] == [(g.hop, g.sender) for g in gb]
    # the maps the observer applies agree to rounding, relative to their size
    (la, ca), (lb, cb) = _full_space(back), _full_space(obs)
    for x, y in zip(la, lb, strict=True):
        _close(x, y)
    assert ca.keys() == cb.keys()
    for key in ca:
        _close(ca[key], cb[key])


def test_schema_reads_empty_blocks(written) -> None:
    f = validate_design_file(written)
    assert isinstance(f, DesignFile)
    second = f.agents[1]
    assert second.dims == (2, 0, 2, 0)       # n x 0 bases written as rows of nothing
    assert np.asarray(second.N[0].gain).size == 0   # a 0 x 2 gain written as []
    assert second.N[0].sender == "1"


def _broken(written, edit):
    data = copy.deepcopy(written)
    edit(data)
    return data


def _set(path, value):
    def edit(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


def _delete(path):
    def edit(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return edit


CASES = [
    # (edit, field path, words of the message)
    (_set(["format"], "multihop-design-0"), "format",
     "not a multihop design file (format 'multihop-design-0'; expected 'multihop-design-1')"),
    (_delete(["rate"]), "rate", "`rate` (a number) is required but missing"),
    (_delete(["agents", 1, "hops"]), "agents[1].hops",
     '`agents[1] (agent "2").hops` (an integer) is required but missing'),
    (_set(["agents", 0, "W", 1, 0, 1], "x"), "agents[0].W[1][0][1]",
     '`agents[0] (agent "1").W[1][0][1]` must be a number; got a string \'x\''),
    (_set(["agents", 1, "N", 1, "gain"], [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]),
     "agents[1].N[1].gain", '`agents[1] (agent "2").N[1].gain` has shape (3, 2); expected (2, 2)'),
    (_set(["agents", 2, "L", 0, 0], math.nan), "agents[2].L[0][0]",
     '`agents[2] (agent "3").L[0][0]` = nan is not finite'),
    (_set(["agents", 0, "N", 0, "from"], "9"), "agents[0].N[0].from",
     "`agents[0] (agent \"1\").N[0].from` = '9' is not an agent of the file"),
    (_set(["agents", 0, "W", 0], [[1.0, 0.0], [0.0, 1.0, 2.0]]), "agents[0].W[0]",
     '`agents[0] (agent "1").W[0]` is ragged: row 1 has 3 entries'),
    (_set(["agents", 0, "hops"], 3), "agents[0].W",
     '`agents[0] (agent "1").W` has 3 matrices; expected hops + 2 = 5'),
    (_set(["agents", 1, "N", 0, "hop"], 3), "agents[1].N[0].hop",
     '`agents[1] (agent "2").N[0].hop` = 3 is outside 1..2'),
    (_set(["agents", 3, "extra"], 1), "agents[3].extra",
     'unknown key `agents[3] (agent "4").extra`; allowed keys: name, hops, W, L, N'),
]


@pytest.mark.parametrize(("edit", "field", "words"), CASES,
                         ids=[c[1] for c in CASES])
def test_malformed_file_names_the_field(paper_design, written, edit, field, words) -> None:
    sc = paper_design.scenario
    data = _broken(written, edit)
    with pytest.raises(InvalidInputError) as info:
        design_from_dict(data, sc, source="d.json")
    assert info.value.field == field
    assert str(info.value).startswith("d.json: ")
    assert words in str(info.value), str(info.value)


def test_not_an_object(paper_design) -> None:
    with pytest.raises(InvalidInputError, match=r"^d\.json: not a multihop design file"
                                                r" \(format 'list'"):
        design_from_dict([1, 2], paper_design.scenario, source="d.json")


def test_nan_written_by_json_is_rejected(paper_design, written, tmp_path) -> None:
    data = _broken(written, _set(["agents", 0, "N", 0, "gain", 1, 1], math.nan))
    path = tmp_path / "d.json"
    path.write_text(json.dumps(data))   # json writes NaN, and reads it back
    with pytest.raises(InvalidInputError, match=r'`agents\[0\] \(agent "1"\)\.N\[0\]\.gain\[1\]'
                                                r'\[1\]` = nan is not finite'):
        load_design(path, paper_design.scenario)


@pytest.mark.parametrize(("edit", "field", "words"), [
    (_set(["agents", 0, "W", 1], [[1.0, 0.0], [0.0, 1.0]]), "agents[0].W[1]",
     '`agents[0] (agent "1").W[1]` has 2 rows; expected n = 4'),
    (_set(["agents", 0, "W", 1], [[0.0, 0.0]] * 4), "agents[0].W",
     "do not form an orthogonal n x n matrix"),
    (_set(["agents", 0, "L"], [[1.0, 2.0]]), "agents[0].L",
     '`agents[0] (agent "1").L` has shape (1, 2); expected (2, 1)'),
    (_set(["agents", 0, "N", 0, "from"], "2"), "agents[0].N[0].from",
     "'2' is not an in-neighbour of '1'"),
    (_delete(["agents", 1, "N", 1]), "agents[1].N", "expected one gain per hop 1..2"),
    (_set(["n"], 5), "n", "made for a plant with n = 5 states"),
    (_set(["fingerprint", "plant"], "0" * 16), "fingerprint",
     "made for another scenario (the plant A differs)"),
])
def test_checks_against_the_scenario(paper_design, written, edit, field, words) -> None:
    data = _broken(written, edit)
    with pytest.raises(InvalidInputError) as info:
        design_from_dict(data, paper_design.scenario, source="d.json")
    assert info.value.field == field
    assert words in str(info.value), str(info.value)
