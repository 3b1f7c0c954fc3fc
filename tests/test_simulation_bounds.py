"""Theorem 1 along simulated runs (UGES, ISS over many seeds) and long-run accuracy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings

from helpers import design_or_none
from multihop import certify
from multihop.simulation import simulate
from strategies import scenarios

SLACK = 1e-10


def _cert(obs, grid=64):
    try:
        return certify(obs, grid=grid)  # a coarser grid gives looser, still valid constants
    except ValueError:  # P not positive definite in double precision: no certificate
        return None


@pytest.fixture(scope="module")
def radius_certificate(paper_radius_design):
    """The certificate of the session's ``paper_radius_design`` (coarse grid)."""
    return _cert(paper_radius_design)


@pytest.mark.slow
def test_paper_uges_bound_from_several_initial_errors(paper_radius_design, radius_certificate):
    obs = paper_radius_design
    sc = obs.scenario
    cert = radius_certificate
    rng = np.random.default_rng(0)
    for _ in range(4):
        xhat0 = rng.standard_normal((4, 4)) * 3
        traj = simulate(sc, obs, duration=5.0, xhat0=xhat0).run(0)
        e = traj.stacked_error_norm
        assert np.all(e <= cert.bound(traj.t, e[0]) * (1 + SLACK))
        assert e[-1] < 1e-1 * e[0]


@settings(max_examples=6)
@given(scenarios(max_agents=4, max_modes=3))
def test_random_uges_bound(sc):
    obs = design_or_none(sc)
    assume(obs is not None)  # not detectable: checked by test_decomposition
    cert = _cert(obs, grid=16)
    assume(cert is not None)  # no certificate for this case (see _cert)
    x0 = np.random.default_rng(1).standard_normal(sc.n)
    traj = simulate(sc, obs, duration=10 * sc.network.period, x0=x0).run(0)
    e = traj.stacked_error_norm
    assert np.all(e <= cert.bound(traj.t, e[0]) * (1 + SLACK) + 1e-12)


@pytest.mark.slow
def test_paper_iss_bound_over_many_seeds(paper_radius_design, radius_certificate):
    obs = paper_radius_design
    sc = obs.scenario
    cert = radius_certificate
    for kind in ("ball", "box", "gaussian"):
        traj = simulate(sc, obs, runs=16, duration=4.0, seed=11, process=0.04, measurement=0.04,
                        communication=0.02, kind=kind, xhat0=np.full((4, 4), 0.5))
        e = traj.stacked_error_norm                      # (runs, K)
        assert traj.d_sup.shape == (16,)
        assert np.all(traj.d_sup > 0)
        assert np.all(traj.d_sup <= np.sqrt(0.04**2 + 4 * 0.04**2))
        assert np.all(traj.w_sup <= np.sqrt(4) * 0.02)
        for r in range(16):
            bound = cert.bound(traj.t, e[r, 0], traj.d_sup[r], traj.w_sup[r])
            assert np.all(e[r] <= bound * (1 + SLACK))
        # the noise keeps the error away from zero
        assert np.all(e[:, -1] > 1e-4)


@pytest.mark.slow
def test_long_run_conserves_oscillator_energy(paper_radius_design):
    """1e5 jumps of the marginally stable plant: no drift from repeated exponentials.

    Measured: relative energy drift 1.1e-11 (oscillator 1) and 2e-13 (oscillator 2)
    after 1e5 periods, i.e. ~1e-16 per step.
    """
    obs = paper_radius_design
    sc = obs.scenario
    checkpoints = np.linspace(0.0, 1e4, 11)
    traj = simulate(sc, obs, duration=1e4, record="samples", sample_times=checkpoints).run(0)
    assert traj.jump_times.size == 100_000
    x = traj.x
    energy = np.stack([x[:, 0] ** 2 + x[:, 1] ** 2, x[:, 2] ** 2 + x[:, 3] ** 2], axis=1)
    assert np.all(np.abs(energy / energy[0] - 1) <= 1e-9)
    # the observers track it to rounding
    assert traj.stacked_error_norm[-1] < 1e-12
    assert traj.discretisations == 1
