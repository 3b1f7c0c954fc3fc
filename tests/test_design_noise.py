"""The noise-aware design (objective = "noise"): Property 1 and the rate kept, never worse."""

from __future__ import annotations

import dataclasses
import math
from importlib.resources import files

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import assume, given, settings

from helpers import design_or_none, run_cli, strict_json
from multihop import certify, design, example_scenario, examples, noise_design
from multihop.certificate.rate import choose_rate
from multihop.exceptions import InvalidInputError
from multihop.model import DesignSpec
from multihop.stationary_covariance import NoiseCovariance, _loop, stationary
from strategies import scenarios

PAPER_NOISE = ["simulation.disturbances.process=0.0179",
               "simulation.disturbances.measurement=0.0179",
               "simulation.disturbances.communication=0.01",
               "simulation.disturbances.kind=gaussian"]


def _full_radius(d) -> float:
    """Spectral radius of the full stored monodromy expm(F T) J (no hop truncation)."""
    loop = _loop(d)
    M = sla.block_diag(*sla.expm(loop.F * d.period)) @ loop.jump()
    return float(np.max(np.abs(np.linalg.eigvals(M))))


@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
@settings(max_examples=6, deadline=None, derandomize=True)
@given(sc=scenarios(max_agents=3, max_modes=3))
def test_random_cases_keep_property1_the_rate_and_never_lose(sc) -> None:
    base = design_or_none(sc)
    assume(base is not None and base.meets_property1)
    nz = NoiseCovariance.held(sc, sc.network.period / 5, 1e-3, 2e-3, 1e-4)
    try:
        ref = stationary(base, nz).rms
    except Exception:  # an unstable default (not the point here)
        assume(False)
    d, rep = noise_design(sc, nz, maxiter=3)
    assert d.meets_property1
    eta, notes = choose_rate(d, d.rate)
    assert notes == []
    assert eta == pytest.approx(math.exp(-d.rate * d.period))
    assert _full_radius(d) < math.exp(-d.rate * d.period)
    assert rep.rms <= rep.rms_default * (1 + 1e-12)
    assert rep.rms_default == pytest.approx(ref, rel=1e-9)
    assert stationary(d, nz).rms == pytest.approx(rep.rms, rel=1e-9)


def test_a_ring_with_one_noisy_sensor_gains_from_the_design() -> None:
    sc = examples.paper()
    nz = NoiseCovariance.held(sc, 0.01, 1e-4, [1e-4, 1e-2, 1e-4, 1e-4], 1e-6)
    d, rep = noise_design(sc, nz, maxiter=4)
    assert d.meets_property1
    assert rep.rms < 0.8 * rep.rms_default


def test_objective_is_validated_and_needs_noise() -> None:
    with pytest.raises(InvalidInputError, match=r"design\.objective"):
        DesignSpec(1.0, objective="accuracy")
    sc = examples.paper()
    quiet = dataclasses.replace(sc, design=dataclasses.replace(sc.design, objective="noise"))
    with pytest.raises(InvalidInputError, match="needs noise to design for"):
        design(quiet)
    with pytest.raises(InvalidInputError, match="chooses every gain itself"):
        design(quiet, consensus="deadbeat")
    with pytest.raises(InvalidInputError, match="margin"):
        noise_design(sc, NoiseCovariance.held(sc, 0.01, 1e-4), margin=1.5)


def test_certify_noise_adds_an_rms_block(capsys, tmp_path) -> None:
    path = tmp_path / "p.toml"
    path.write_text(example_scenario_text())
    sets = [x for s in PAPER_NOISE for x in ("--set", s)]
    code, out, err = run_cli(capsys, "certify", path, "--noise", "--json", *sets)
    assert code == 0, err
    rms = strict_json(out)["rms"]
    d = design(example_scenario("paper", PAPER_NOISE))
    exact = stationary(d, NoiseCovariance.from_scenario(d.scenario)).rms
    assert rms["rms"] == pytest.approx(exact, rel=1e-9)
    assert set(rms["rms_agents"]) == {"1", "2", "3", "4"}
    assert rms["method"] == "exact"
    assert rms["peak"] >= rms["rms"]
    code, _, err = run_cli(capsys, "certify", path, "--noise")
    assert code != 0
    assert "simulation.disturbances" in err


def example_scenario_text() -> str:
    return files("multihop.examples").joinpath("paper.toml").read_text(encoding="utf-8")


@pytest.mark.slow
def test_paper_example_meets_the_targets_at_the_requested_rate(capsys, tmp_path) -> None:
    """Issue 23: RMSE <= 0.0027 (half the default's), certified rate = requested."""
    sc = example_scenario("paper", [*PAPER_NOISE, "design.objective=noise"])
    d = design(sc)
    nz = NoiseCovariance.from_scenario(sc)
    st = stationary(d, nz)
    base = stationary(design(example_scenario("paper", PAPER_NOISE)), nz)
    assert st.rms <= 0.0027
    assert st.rms <= 0.5 * base.rms
    cert = certify(d)
    assert cert.rate == pytest.approx(d.rate, rel=1e-9)
    assert d.meets_property1
    path = tmp_path / "p.toml"
    path.write_text(example_scenario_text())
    sets = [x for s in PAPER_NOISE for x in ("--set", s)]
    code, out, err = run_cli(capsys, "design", path, "--objective", "noise", "--json", *sets)
    assert code == 0, err
    summary = strict_json(out)
    assert summary["targets"]["local_abscissa"] == pytest.approx(-1.05)
    assert summary["rms"]["rms"] == pytest.approx(st.rms, rel=1e-9)


def test_objective_survives_the_scenario_file() -> None:
    from multihop.io.scenario import dumps_scenario, parse_scenario

    sc = example_scenario("paper", ["design.objective=noise"])
    assert sc.design.objective == "noise"
    text = dumps_scenario(sc)
    assert 'objective = "noise"' in text
    assert parse_scenario(text).design.objective == "noise"
    assert 'objective' not in dumps_scenario(example_scenario("paper"))


def _fd_gradient(space, theta, nz, eps=1e-6) -> np.ndarray:
    out = np.zeros(theta.size)
    for k in range(theta.size):
        e = np.zeros(theta.size)
        e[k] = eps
        out[k] = (stationary(space.build(theta + e), nz).rms
                  - stationary(space.build(theta - e), nz).rms) / (2 * eps)
    return out


@pytest.mark.slow
@settings(max_examples=5, deadline=None, derandomize=True)
@given(sc=scenarios(max_agents=3, max_modes=3))
def test_adjoint_gradient_matches_finite_differences_on_random_cases(sc) -> None:
    from multihop.design_noise import _Space

    base = design_or_none(sc)
    assume(base is not None and base.meets_property1)
    T = sc.network.period
    nz = NoiseCovariance.held(sc, T / 5, 1e-3, [2e-3 * (i + 1) for i in range(sc.p)],
                              [1e-4 * (e + 1) for e in range(sum(map(len, sc.in_neighbours)))])
    space = _Space(sc, nz, 0.05)
    assume(space.size > 0)
    rng = np.random.default_rng(7)
    theta = space.start()
    theta[:space.n_local] += rng.uniform(-1.0, 1.0, space.n_local)
    theta[space.n_local:space.n_local + space.n_hops] = rng.uniform(0.2, 0.8, space.n_hops)
    theta[space.n_local + space.n_hops:] += rng.uniform(-1.0, 1.0, space.n_weights)
    try:
        f, g = space.value_and_gradient(theta, nz)
    except Exception:  # an unstable member of the family (no stationary covariance)
        assume(False)
    assert f == pytest.approx(stationary(space.build(theta), nz).rms, rel=1e-9)
    fd = _fd_gradient(space, theta, nz)
    assert np.linalg.norm(g - fd) <= 1e-4 * max(np.linalg.norm(fd), 1e-12 * f)


def test_adjoint_gradient_with_several_senders_per_hop() -> None:
    """The consensus weights matter only with two or more senders: a ring with chords."""
    from multihop.design_noise import _Space
    from multihop.model import Network

    sc = examples.paper()
    edges = (*sc.network.edges, ("1", "3"), ("2", "4"))
    sc = sc.replace(network=Network(edges, sc.network.period))
    nz = NoiseCovariance.held(sc, 0.01, 1e-4, [1e-4, 1e-2, 1e-4, 1e-3],
                              [1e-6 * (e + 1) for e in range(len(edges))])
    space = _Space(sc, nz, 0.05)
    assert any(len(hp.senders) > 1 and hp.E.size for hp in space.hops)
    theta = space.start() + np.random.default_rng(3).uniform(-0.5, 0.5, space.size)
    theta[space.n_local:space.n_local + space.n_hops] = 0.5
    _, g = space.value_and_gradient(theta, nz)
    fd = _fd_gradient(space, theta, nz)
    weights = slice(space.n_local + space.n_hops, None)
    assert np.linalg.norm(fd[weights]) > 1e-3 * np.linalg.norm(fd)
    assert np.linalg.norm(g - fd) <= 1e-4 * np.linalg.norm(fd)


@pytest.mark.slow
def test_adjoint_and_finite_difference_descents_reach_the_same_rms() -> None:
    sc = examples.paper()
    nz = NoiseCovariance.held(sc, 0.01, 1e-4, [1e-4, 1e-2, 1e-4, 1e-4], 1e-6)
    d, rep = noise_design(sc, nz, maxiter=12)
    _, rep2 = noise_design(sc, nz, maxiter=12, gradient="finite-differences")
    assert rep.gradient == "adjoint"
    assert rep2.gradient == "finite-differences"
    assert d.meets_property1
    assert rep.rms <= rep2.rms * (1 + 1e-3)
    assert rep.evaluations < rep2.evaluations
    with pytest.raises(InvalidInputError, match="gradient"):
        noise_design(sc, nz, gradient="exact")


@pytest.mark.slow
def test_white_noise_descends_by_finite_differences() -> None:
    sc = examples.paper()
    nz = NoiseCovariance.white(sc, 1e-3, 1e-3, 1e-6)
    _, rep = noise_design(sc, nz, maxiter=1)
    assert rep.gradient == "finite-differences"
    assert rep.rms <= rep.rms_default * (1 + 1e-12)
