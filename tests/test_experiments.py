"""Section V of the paper end to end (``multihop.reproduce_paper``, quick mode).

Bertollo, Millán, Orihuela, Seuret, Zaccarian, "Distributed hybrid observer with
prescribed convergence rate for a linear plant using multi-hop decomposition",
Sec. V and Figs. 2-5: T = 0.1 s, alpha = 1, local abscissa -5, consensus radius
e^{-0.1}; jitter T/10, delay 5 ms, |d|inf = 0.04, |w|inf = 0.02.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import strict_json
from multihop import example_scenario, reproduce_paper
from multihop.exceptions import InvalidInputError
from multihop.experiments import (
    D_INF,
    FIGURES,
    OUTPUTS,
    SUMMARY_FORMAT,
    W_INF,
    fit_decay,
    paper_cases,
)
from multihop.io.summaries import dumps_json


@pytest.fixture(scope="module")
def paper_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    (out / "fig2.png").write_bytes(b"stale")  # replaced: force=True
    result = reproduce_paper(out, force=True, quick=True)
    return out, result


@pytest.fixture(scope="module")
def summary(paper_dir):
    text = (paper_dir[0] / "summary.json").read_text(encoding="utf-8")
    return strict_json(text)  # strict: "inf" strings for infinite values, never Infinity


def test_summary_values_are_strict_json():
    # an undefined fit (too short a window) is null; an unbounded value is the string "inf"
    fit = fit_decay(np.array([0.0, 0.1, 0.2]), np.array([1.0, 0.5, 0.25]))
    assert math.isnan(fit.rate)
    assert fit.as_dict()["rate"] is None
    text = dumps_json({"margin": math.inf, "fit": fit.as_dict()})
    assert strict_json(text) == {
        "margin": "inf", "fit": {"rate": None, "window": [0.1, 0.2], "floor": 0.0, "points": 2}}


@pytest.mark.integration
@pytest.mark.slow
def test_every_output_is_written_and_non_empty(paper_dir):
    out, result = paper_dir
    assert sorted(p.name for p in result.files) == sorted(OUTPUTS)
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 1000 or name.endswith(".md")
    for fig in FIGURES:
        assert (out / f"{fig}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / f"{fig}.pdf").read_bytes()[:5] == b"%PDF-"
    assert "| nominal |" in (out / "summary.md").read_text(encoding="utf-8")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary leftovers


@pytest.mark.integration
@pytest.mark.slow
def test_summary_records_the_setting_and_certificates(summary):
    assert summary["format"] == SUMMARY_FORMAT
    st = summary["settings"]
    assert (st["period"], st["rate"], st["local_abscissa"], st["consensus"]) == \
        (0.1, 1.0, -5.0, "paper")
    assert st["consensus_radius"] == pytest.approx(math.exp(-0.1), rel=1e-15)
    assert st["x0"] == [1.0, 0.5, -1.0, 0.5]
    assert st["seed"] == 0
    assert st["duration"] == 10.0
    assert st["hops"] == [1, 2, 1, 2]
    cert, ref = summary["certificate"], summary["certificate_paper"]
    assert cert["method"] == "direct"
    assert ref["method"] == "paper"
    # the paper's radius is defective: the certified rate is 0.9005, not 1
    assert cert["rate"] == pytest.approx(0.9005, abs=1e-4) == ref["rate"]
    assert cert["kappa"] < ref["kappa"] / 100
    assert any("defective" in n for n in summary["notes"])
    assert set(summary["cases"]) == {"nominal", "jitter", "delay", "noise"}


@pytest.mark.integration
@pytest.mark.slow
def test_nominal_error_is_tiny_and_decays_at_the_certified_rate(summary, paper_dir):
    cases = summary["cases"]
    nominal, noise = cases["nominal"], cases["noise"]
    assert nominal["final_error"]["stacked"] < 1e-2
    assert nominal["final_error"]["stacked"] < noise["final_error"]["stacked"] / 2
    # agents with l_i = 1 ("1", "3") are one hop from every mode: far below the noise floor
    for a in ("1", "3"):
        assert nominal["final_error"]["agents"][a] < noise["final_error"]["agents"][a] / 10
    cert_rate = summary["certificate"]["rate"]
    for name in ("nominal", "jitter"):
        fit = cases[name]["fit"]
        assert fit["rate"] >= 0.9 * cert_rate
        assert fit["window"] == [5.0, 10.0]
        assert fit["floor"] == 0.0
    assert nominal["bound_holds"]
    assert nominal["within_theorem"]
    result = paper_dir[1]
    tr = result["nominal"].trajectory.run(0)
    assert tr.jump_times.size == 100
    assert np.all(tr.stacked_error_norm
                  <= result.certificate.bound(tr.t, tr.stacked_error_norm[0]))


@pytest.mark.integration
@pytest.mark.slow
def test_noise_case_meets_the_paper_bounds_and_the_iss_bound(summary, paper_dir):
    noise = summary["cases"]["noise"]
    assert noise["d_bound"] == D_INF
    assert noise["w_bound"] == W_INF
    assert 0.5 * D_INF < noise["d_sup"] <= D_INF * (1 + 1e-12)
    assert 0.5 * W_INF < noise["w_sup"] <= W_INF * (1 + 1e-12)
    assert noise["settings"]["kind"] == "gaussian"
    assert noise["bound_holds"]
    assert noise["iss_margin"] > 0
    assert noise["final_error"]["stacked"] <= noise["iss_bound_final"]
    fit = noise["fit"]
    assert 0 < fit["window"][0] < fit["window"][1] < 10.0
    assert fit["floor"] == pytest.approx(noise["final_error"]["stacked"])
    c = paper_dir[1]["noise"]
    t, e = c.trajectory.t, c.trajectory.run(0).stacked_error_norm
    bound = paper_dir[1].certificate.bound(t, e[0], c.d_sup, c.w_sup)
    assert np.all(e <= bound)


@pytest.mark.integration
@pytest.mark.slow
def test_delay_settles_at_a_floor_above_the_nominal_error(summary):
    cases = summary["cases"]
    delay = cases["delay"]
    assert delay["settings"] == {"delay": 0.005}
    assert not delay["within_theorem"]
    assert delay["final_error"]["stacked"] > 3 * cases["nominal"]["final_error"]["stacked"]
    assert delay["fit"]["window"][1] < 10.0
    assert cases["jitter"]["settings"] == {"jitter": 0.01}
    assert cases["jitter"]["jumps"] > cases["nominal"]["jumps"]  # each agent has its timer


@pytest.mark.integration
@pytest.mark.slow
def test_result_object(paper_dir):
    out, result = paper_dir
    assert result.out_dir == out
    assert result.seed == 0
    assert result.x0.tolist() == [1.0, 0.5, -1.0, 0.5]
    assert result.quick
    assert result.summary()["cases"]["noise"]["jumps"] == 100
    with pytest.raises(KeyError, match="unknown case 'nope'; cases: nominal"):
        result["nope"]


@pytest.mark.integration
@pytest.mark.slow
def test_refuses_to_overwrite_without_force(paper_dir):
    out, _ = paper_dir
    with pytest.raises(InvalidInputError, match=r"fig2\.png' exists; pass force=True"):
        reproduce_paper(out)


def test_output_folder_errors(tmp_path):
    with pytest.raises(InvalidInputError, match=r"parent .* does not exist"):
        reproduce_paper(tmp_path / "missing" / "out")
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InvalidInputError, match="is a file"):
        reproduce_paper(f)


def test_noise_is_scaled_to_the_stacked_bounds():
    sc = example_scenario("paper")
    noise = {c.name: c for c in paper_cases(sc)}["noise"]
    o = noise.overrides
    p_s, E = 4, 4
    assert math.hypot(o["process"], math.sqrt(p_s) * o["measurement"]) == \
        pytest.approx(D_INF, rel=1e-14)
    assert math.sqrt(E) * o["communication"] == pytest.approx(W_INF, rel=1e-14)


def test_fit_decay():
    t = np.linspace(0.0, 10.0, 1001)
    fit = fit_decay(t, 2.0 * np.exp(-0.9 * t))
    assert fit.rate == pytest.approx(0.9, rel=1e-12)
    assert fit.window == (5.0, 10.0)
    assert fit.points == 501
    fit = fit_decay(t, np.exp(-t) + 1e-3, floor=1e-3)
    assert fit.window[1] == pytest.approx(-math.log(9e-3), abs=0.01)  # e = 10 x floor
    assert fit.rate == pytest.approx(1.0, abs=0.1)
    short = fit_decay(t, np.exp(-t), floor=0.5)
    assert math.isnan(short.rate)
    assert short.as_dict()["rate"] is None
