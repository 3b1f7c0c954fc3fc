"""What the commands print for a reader: every quantity explained, infinity spelled out.

* the certify table says what ``eta`` and ``eta' used`` are, and how long the
  certificate took against its estimate;
* the robust certificate's title names the declared set in words, and each
  kind prints the bound its constants enter (mean square for Bernoulli loss);
* ``margins`` explains "end of set" and "scan capped" when it shows them, and
  reports its progress monotonically;
* JSON writes an infinite value as ``"inf"`` and a missing one as ``null``;
* no progress is drawn when stdout is not a terminal or with ``--json``.
"""

from __future__ import annotations

import importlib
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import multihop.robust
from helpers import run_cli, strict_json
from multihop.cli.design import MEANING, certificate_table
from multihop.cli.progress import progress_shown
from multihop.cli.robust import END_OF_SET, SCAN_CAPPED, bound_formula, covered
from multihop.io.summaries import dumps_json, json_safe
from multihop.robust import Margin, Margins

margins_module = importlib.import_module("multihop.robust.margins")


@pytest.fixture(autouse=True)
def wide(monkeypatch):
    """Tables as wide as their rows (no wrapping inside the cells)."""
    monkeypatch.setenv("COLUMNS", "240")


@pytest.fixture(scope="module")
def cert():
    from multihop import certify, design, examples

    return certify(design(examples.paper()))


def _render(renderable) -> str:
    import io

    from rich.console import Console

    con = Console(width=240, file=io.StringIO())
    con.print(renderable)
    return con.file.getvalue()


def test_the_certificate_table_says_what_each_quantity_is(cert) -> None:
    text = _render(certificate_table("paper-example", cert))
    for row, meaning in MEANING.items():
        if row != "gamma_u":
            assert row in text
            assert meaning in text
    assert "spectral radius" in MEANING["eta (spectral radius)"]
    assert "exp(-rate T)" in MEANING["eta' used"]
    assert "took" in text
    assert "estimated" in text


def test_certify_prints_the_table_and_the_bound(capsys, paper_file) -> None:
    code, out, err = run_cli(capsys, "certify", paper_file)
    assert code == 0, err
    assert "meaning" in out
    assert MEANING["eta' used"] in out
    assert "|e(t)| <= kappa exp(-rate t) |e(0)|" in out
    assert "took" in out
    assert "estimated" in out      # the title: the time against its estimate


def test_the_robust_title_names_the_set_in_words() -> None:
    assert covered({}) == "the nominal network"
    assert covered({"jitter": 0.02}) == "jitter = 0.02"
    text = covered({"delay": 0.005, "compensated": True, "max_consecutive_losses": 2})
    assert text == "delay = 0.005, compensated, max_consecutive_losses = 2"
    assert "{" not in text


def test_each_kind_prints_its_bound(cert) -> None:
    import dataclasses

    worst = bound_formula(dataclasses.replace(cert, kind="worst-case", covers={"jitter": 0.01}))
    assert worst.startswith("|e(t)| <= kappa exp(-rate t) |e(0)|")
    ms = bound_formula(dataclasses.replace(cert, kind="mean-square", covers={"loss": 0.1}))
    assert ms.startswith("sqrt(E |e(t)|^2) <= kappa exp(-rate t) |e(0)|")
    assert "mean square" in ms
    delayed = bound_formula(dataclasses.replace(cert, covers={"delay": 0.005}))
    assert "gamma_motion sup_s |x(s + delay) - x(s)|" in delayed


@pytest.mark.slow
def test_robust_certify_prints_a_readable_title_and_the_bound(capsys, paper_file) -> None:
    code, out, err = run_cli(capsys, "certify", paper_file, "--loss", "0.1")
    assert code == 0, err
    title = " ".join(out[:out.index("┏")].split())  # the title, however the table wraps it
    assert title == "mean-square certificate of 'paper-example' covering loss = 0.1"
    assert "sqrt(E |e(t)|^2) <=" in out


def _fake_margins(flags: dict[str, dict[str, bool]]):
    def fake(design, *, evidence=True, progress=None):
        if progress is not None:
            progress(0.0, "jitter")
            progress(1.0, "done")
        ms = {k: Margin(0.01, 0.02, 0.03, None, **flags.get(k, {}))
              for k in ("jitter", "delay", "delay_compensated", "max_consecutive_losses",
                        "loss")}
        return Margins(1.0, **ms)
    return fake


@pytest.mark.parametrize(("flags", "shown"), [
    ({"delay": {"supremum": True}}, (END_OF_SET,)),
    ({"max_consecutive_losses": {"capped": True}}, (SCAN_CAPPED,)),
    ({"delay": {"supremum": True}, "max_consecutive_losses": {"capped": True}},
     (END_OF_SET, SCAN_CAPPED)),
    ({}, ()),
])
def test_margins_explains_its_marks(capsys, paper_file, monkeypatch, flags, shown) -> None:
    monkeypatch.setattr(multihop.robust, "margins", _fake_margins(flags))
    code, out, err = run_cli(capsys, "margins", paper_file, "--no-evidence")
    assert code == 0, err
    for line in (END_OF_SET, SCAN_CAPPED):
        assert (line in out) == (line in shown)
        mark = f"({line.split(':')[0]})"
        assert (mark in out) == (line in shown)
    assert "ratio = search: rate violated at / at requested rate" in out


def test_margins_json_writes_missing_as_null(capsys, paper_file, monkeypatch) -> None:
    monkeypatch.setattr(multihop.robust, "margins", _fake_margins({}))
    code, out, err = run_cli(capsys, "margins", paper_file, "--json")
    assert code == 0, err
    rep = strict_json(out)
    assert rep["jitter"]["diverges_at"] is None
    assert rep["jitter"]["conservatism"] == pytest.approx(3.0)  # 0.03 / 0.01


def test_the_margins_progress_is_monotone(monkeypatch) -> None:
    from multihop import design, examples

    monkeypatch.setattr(margins_module, "margin",
                        lambda d, which, evidence=True: Margin(0.1, 0.2, None, None))
    seen: list[tuple[float, str]] = []
    res = margins_module.margins(design(examples.paper()), evidence=False,
                                 progress=lambda f, what: seen.append((f, what)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions)
    assert fractions[0] == 0.0
    assert fractions[-1] == 1.0
    assert [w for _, w in seen][:-1] == ["jitter", "delay", "delay_compensated",
                                         "max_consecutive_losses", "loss"]
    assert res.jitter.any_rate == 0.2


@pytest.mark.slow
def test_the_compare_progress_is_monotone() -> None:
    from multihop import example_scenario
    from multihop.baselines.comparison import compare_periods
    from multihop.simulation import Overrides

    seen: list[float] = []
    compare_periods(example_scenario("paper"), [0.1, 0.2], "hybrid,kalman", runs=1,
                    min_periods=3, overrides=Overrides(duration=0.3),
                    progress=lambda f, what: seen.append(f))
    assert seen == sorted(seen)
    assert seen[0] == 0.0
    assert seen[-1] == 1.0
    assert len(seen) >= 6  # every method of every period


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.recursive(st.floats(allow_nan=True, allow_infinity=True) | st.integers()
                    | st.text(max_size=3) | st.none(),
                    lambda kids: st.lists(kids, max_size=3)
                    | st.dictionaries(st.text(max_size=3), kids, max_size=3), max_leaves=10))
def test_json_spells_infinity_and_keeps_null_for_missing(obj) -> None:
    back = strict_json(dumps_json(obj))

    def same(a, b) -> bool:
        if isinstance(a, float):
            if math.isnan(a):
                return b is None
            if math.isinf(a):
                return b == ("inf" if a > 0 else "-inf")
            return b == a
        if isinstance(a, list):
            return isinstance(b, list) and all(same(x, y) for x, y in zip(a, b, strict=True))
        if isinstance(a, dict):
            return set(map(str, a)) == set(b) and all(same(v, b[str(k)]) for k, v in a.items())
        return a == b
    assert same(obj, back)


def test_json_strings_read_back_as_floats() -> None:
    rep = json_safe({"best_rate": math.inf, "floor": -math.inf, "fit": math.nan})
    assert rep == {"best_rate": "inf", "floor": "-inf", "fit": None}
    assert float(rep["best_rate"]) == math.inf
    assert float(rep["floor"]) == -math.inf
    assert json.loads(json.dumps(rep)) == rep


def test_certificate_json_spells_infinity(cert) -> None:
    import dataclasses

    from multihop.io.summaries import certificate_report

    rep = certificate_report(dataclasses.replace(cert, gamma_d=math.inf))
    assert rep["gamma_d"] == "inf"
    assert rep["gamma_u"] is None        # missing: null
    strict_json(dumps_json(rep))


def test_analyze_json_writes_an_unbounded_best_rate_as_inf(capsys, paper_file) -> None:
    code, out, err = run_cli(capsys, "analyze", paper_file, "--json")
    assert code == 0, err
    assert strict_json(out)["best_rate"] == "inf"


def test_no_progress_without_a_terminal_or_with_json(capsys) -> None:
    assert progress_shown(json_out=False) is False  # captured: not a terminal
    assert progress_shown(json_out=True) is False


def test_the_worst_case_search_is_sized_to_the_budget() -> None:
    from types import SimpleNamespace

    from multihop.cli.design import SEARCH_COST, search_plan

    small = SimpleNamespace(size=16)
    assert search_plan(small, {}, 10.0) == (64, None, None)         # the full search fits
    big = SimpleNamespace(size=160)
    direct = SimpleNamespace(details=SimpleNamespace(periods_kappa=42, periods_d=77,
                                                     periods_w=67))
    grid, horizon, note = search_plan(big, {"direct": direct}, 60.0)
    assert (grid, horizon) == (16, None)
    assert "lower bounds" in note
    grid, horizon, note = search_plan(big, {"direct": direct}, 10.0)
    assert grid == 8
    assert horizon is not None
    assert 4 <= horizon < 78
    assert SEARCH_COST * horizon * 9 * 160**3 <= 10.0                # within the budget
    assert f"over {horizon} periods (not 78)" in note
