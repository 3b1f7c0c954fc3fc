"""The benchmark runner (issue 5): ``python -m benchmarks --quick`` produces well-formed outputs.

No timing is asserted: the machine is shared. The committed
``benchmarks/RESULTS.md`` is never touched (every run writes to ``tmp_path``).
"""

from __future__ import annotations

import doctest
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import baselines as bl  # noqa: E402
from benchmarks import cases, design_cost, machine, report, suite  # noqa: E402
from benchmarks._common import (  # noqa: E402
    engine_states,
    make_noise,
    quiet_design,
    rel_error,
    run_engine,
)
from benchmarks.design_cost import fit_exponent  # noqa: E402
from benchmarks.machine import flow_flops  # noqa: E402
from benchmarks.proposals import MatmulDiscretisation, patched_engine  # noqa: E402

from multihop import decompose, simulate  # noqa: E402
from multihop.simulation import Discretisation, ObserverMatrices  # noqa: E402

SECTIONS = ("meta", "config", "simulation", "design", "montecarlo", "machine", "targets")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--quick", "--quiet", "--output", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "wrote" in proc.stdout
    return out


@pytest.mark.integration
@pytest.mark.slow
def test_quick_writes_both_files(quick_run: Path) -> None:
    res = json.loads((quick_run / "results.json").read_text(encoding="utf-8"))
    assert res["quick"] is True
    for key in SECTIONS:
        assert key in res, key
    assert res["meta"]["cpu"]
    assert res["meta"]["blas"]
    md = (quick_run / "RESULTS.md").read_text(encoding="utf-8")
    for heading in ("# Benchmarks", "## Targets", "## (a)", "## (b)", "## (c)", "## (d)"):
        assert heading in md, heading
    assert "quick mode" in md
    assert "| case | p | n |" in md


@pytest.mark.integration
@pytest.mark.slow
def test_quick_results_are_well_formed(quick_run: Path) -> None:
    res = json.loads((quick_run / "results.json").read_text(encoding="utf-8"))
    rows = res["simulation"]["rows"]
    assert {r["case"] for r in rows} >= {"paper", "ring-10", "regular3-10"}
    for r in rows:
        assert r["engine"]["per_period"] > 0
        assert r["ratios"]["solve_ivp"] > 0
        # accuracy is measured, and the exact engine is far more accurate than Euler
        assert r["engine"]["error"] < 1e-10
        assert r["euler"]["error"] > r["engine"]["error"]
        assert r["solve_ivp"]["error"] < 1e-5
        # issue 15: the fused path with deterministic=True is the event queue, bitwise
        assert r["deterministic"]["bitwise_equal_to_events"]
        assert r["fused_vs_events_deviation"] < 1e-12
    for sweep in res["design"].values():
        assert sweep["points"]
        assert set(sweep["exponents"]) >= {"decompose", "gains", "design_total"}
    mc = res["montecarlo"]
    assert mc["runs_differing_from_loop"] == 0
    assert mc["speedup"] > 0
    for fl in res["machine"]["flows"]:
        assert fl["flow_engine"]["gflops"] > 0
        assert fl["flow_engine"]["fraction_of_matmul"] > 0
    assert res["machine"]["memory_case"]["rss_peak_bytes"] > 0
    for t in res["targets"]:
        assert set(t) == {"key", "target", "value", "threshold", "met", "detail"}
        assert t["met"] in (True, False, None)


@pytest.mark.integration
@pytest.mark.slow
def test_render_from_json(quick_run: Path, tmp_path: Path) -> None:
    from benchmarks.__main__ import main

    assert main(["--render", str(quick_run / "results.json"), "--output", str(tmp_path)]) == 0
    assert (tmp_path / "RESULTS.md").read_text(encoding="utf-8").startswith("# Benchmarks")


@pytest.mark.parametrize("make", [cases.ring, cases.random_regular])
def test_generated_networks_are_deep_and_detectable(make) -> None:
    c = make(12, 8)
    dec = decompose(c.scenario)            # raises NotDetectableError otherwise
    assert max(dec.hops) >= 2               # multi-hop really matters
    assert all(a.m == 1 for a in c.scenario.agents)
    eig = np.linalg.eigvals(c.scenario.plant.A)
    assert np.any(eig.real > 0)                  # unstable modes
    assert np.any(np.abs(eig.real) < 1e-15)      # and undamped oscillators


def test_generators_reject_bad_sizes() -> None:
    with pytest.raises(ValueError, match="even"):
        cases.random_regular(11, 8)
    with pytest.raises(ValueError, match="every mode"):
        cases.ring(3, 10)


def test_baselines_agree_with_the_engine() -> None:
    case = cases.paper()
    obs = quiet_design(case)
    st = bl.Stacked.from_design(obs)
    z0 = st.z0(case.x0, case.xhat0)
    for noise in (None, make_noise(case, 3, 0.01)):
        eng = engine_states(run_engine(case, obs, 3, noise))
        ref = bl.run_stacked_expm(st, z0, 3, noise)
        assert rel_error(eng, ref) < 1e-13
        assert rel_error(bl.run_solve_ivp(st, z0, 3, noise), ref) < 1e-6
        assert rel_error(bl.run_solve_ivp_dense(st, z0, 3, noise), ref) < 1e-6
        assert 1e-6 < rel_error(bl.run_euler(st, z0, 3, noise), ref) < 0.5


def test_proposed_flow_matches_the_engine() -> None:
    case = cases.random_regular(10, 6)
    obs = quiet_design(case)
    mats = ObserverMatrices.from_design(obs)
    rng = np.random.default_rng(3)
    for R in (1, 5):
        x, xh = rng.standard_normal((R, 6)), rng.standard_normal((R, 10, 6))
        d0, dm = rng.standard_normal((R, 6)), rng.standard_normal((R, 10, 1))
        a = Discretisation(mats, True).flow(x, xh, 0.01, d0, dm)
        b = MatmulDiscretisation(mats, True).flow(x, xh, 0.01, d0, dm)
        for u, v in zip(a, b, strict=True):
            assert u.shape == v.shape
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-14)
    from multihop.simulation import plan  # each chunk's RunPlan builds its Discretisation

    with patched_engine():
        assert plan.Discretisation is MatmulDiscretisation
        simulate(case.scenario, obs, duration=0.2, x0=case.x0)
    assert plan.Discretisation is Discretisation


def test_helpers() -> None:
    assert fit_exponent([10, 100], [1.0, 10.0]) == pytest.approx(1.0)
    assert fit_exponent([10], [1.0]) is None
    assert flow_flops(2, 3, 4, 1) == 2 * 2 * 3 * 16 + 4 * 2 * 3 * 16 + 2 * 2 * 3 * 4 + 4 * 2 * 16
    z = np.ones((3, 4))
    assert rel_error(z, z) == 0.0


@pytest.mark.parametrize("module", [cases, design_cost, machine, report, suite])
def test_docstring_examples(module) -> None:
    assert doctest.testmod(module).failed == 0


def test_issue24_section_is_rendered_from_its_json(tmp_path: Path) -> None:
    """The issue 24 section comes from ``issue24.json`` and survives a re-render."""
    from benchmarks.issue24 import END, START, report, write_section

    res = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "issue24.json")
                     .read_text(encoding="utf-8"))
    md = tmp_path / "RESULTS.md"
    md.write_text("# Benchmarks\n\nbody\n", encoding="utf-8")
    write_section(report(res), md)
    write_section(report(res), md)                 # replaced, not appended twice
    text = md.read_text(encoding="utf-8")
    assert text.count(START) == 1
    assert text.count(END) == 1
    assert text.startswith("# Benchmarks")
    assert f"{res['montecarlo']['runs']}" in text


def test_suite_section_replaces_itself_and_keeps_the_rest(tmp_path: Path) -> None:
    """Section (j) is written from a log's summary, replaced in place on a rerun."""
    log = ("....\n1480 passed, 1 skipped in 612.30s (0:10:12)\n\nreal\t11m3.25s\n"
           "user\t20m0.5s\nsys\t0m30.0s\n")
    res = {"date": "d", "cpus": 2, "whole": {**suite.parse_log(log), "source": "log"}}
    assert res["whole"]["wall_s"] == pytest.approx(663.25)
    assert res["whole"]["cpu_s"] == pytest.approx(1230.5)
    md = tmp_path / "RESULTS.md"
    md.write_text("# Benchmarks\n\n## (i) x\nbody\n", encoding="utf-8")
    suite.write_section(suite.report(res), md)
    res["whole"]["wall_s"] = 2000.0
    suite.write_section(suite.report(res), md)
    text = md.read_text(encoding="utf-8")
    assert text.count(suite.HEAD) == 1
    assert "## (i) x\nbody" in text
    assert "| whole | 1480 passed, 1 skipped | 612 | 2000 | 1230 | 900 | **met** |" in text
    res["whole"]["pytest_s"] = 901.0
    suite.write_section(suite.report(res), md)
    assert "| 901 | 2000 | 1230 | 900 | **missed** |" in md.read_text(encoding="utf-8")
    with pytest.raises(ValueError, match="no pytest summary"):
        suite.parse_log("nothing here")
