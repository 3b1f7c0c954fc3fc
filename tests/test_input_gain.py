"""``gamma_u``: the certified gain of the inputs an agent does not know, against adversaries."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

import multihop as mh
from helpers import robots
from multihop.errordyn import error_dynamics
from multihop.simulation import simulate
from multihop.unknown_inputs import input_gain, unknown_input_matrix


def test_every_input_known_gives_zero_gain():
    g = input_gain(mh.design(robots()))
    assert g.gamma_u == 0.0
    assert g.method == "none"
    assert g.unknown == {}


@pytest.fixture(scope="module")
def partial():
    """Each robot knows only its own acceleration."""
    d = mh.design(robots(inputs=((0,), (1,))))
    return d, input_gain(d)


def test_the_unknown_input_matrix_is_b_of_the_unknown_columns(partial):
    d, g = partial
    assert g.unknown == {"r1": (1,), "r2": (0,)}
    assert g.gamma_u > 0
    ed = error_dynamics(d)
    e = ed.from_eps(unknown_input_matrix(ed).T)            # (q, p, n): per input, per agent
    B = d.scenario.plant.B
    assert np.allclose(e[:, 0, :], np.outer([0, 1], B[:, 1]))
    assert np.allclose(e[:, 1, :], np.outer([1, 0], B[:, 0]))


def _sup_error(traj):
    e = traj.x[0][:, None, :] - traj.xhat[0]
    return float(np.sqrt((e ** 2).sum(axis=(1, 2))).max())


@pytest.mark.slow
def test_gamma_u_bounds_adversarial_inputs_in_the_simulator(partial):
    """Bang-bang inputs of norm 1 at many frequencies and phases, zero initial error."""
    d, g = partial
    sc = d.scenario
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    worst = 0.0
    times = np.arange(0.0, 15.0, 0.005)
    for w in (0.2, 0.5, 1.0, 2.0, 5.0, 15.0):
        for ang in np.linspace(0, np.pi, 5):
            direction = np.array([np.cos(ang), np.sin(ang)])

            def u(t, w=w, direction=direction):
                return direction * np.sign(np.sin(w * t) + 1e-12)

            traj = simulate(sc, d, duration=15.0, x0=x0, xhat0=np.tile(x0, (2, 1)),
                            inputs=u, hold_step=0.005, sample_times=times, record="samples")
            worst = max(worst, _sup_error(traj))
    assert 0 < worst <= g.gamma_u
    print(f"gamma_u = {g.gamma_u:.4g}, worst bang-bang found {worst:.4g},"
          f" ratio {g.gamma_u / worst:.3g}")


def test_gamma_u_bounds_a_greedy_adversary_in_exact_error_coordinates(partial):
    """Steepest-ascent input ``u = R_u^T eps / |R_u^T eps|`` on each hold step, exact maps."""
    d, g = partial
    ed = error_dynamics(d)
    A, J = ed.A_eps, ed.J_eps
    Ru = unknown_input_matrix(ed)
    ne, q = Ru.shape
    h, T = 0.005, d.period
    F = np.zeros((ne + q, ne + q))
    F[:ne, :ne], F[:ne, ne:] = A, Ru
    E = sla.expm(F * h)
    Phi, Gam = E[:ne, :ne], E[:ne, ne:]
    eps = np.zeros(ne)
    worst = 0.0
    per = round(T / h)
    rng = np.random.default_rng(0)
    for step in range(40 * per):
        v = Ru.T @ eps
        u = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-14 else rng.standard_normal(q)
        u = u / np.linalg.norm(u)
        eps = Phi @ eps + Gam @ u
        if (step + 1) % per == 0:
            worst = max(worst, float(np.linalg.norm(eps)))   # just before the jump
            eps = J @ eps
        worst = max(worst, float(np.linalg.norm(eps)))
    assert 0 < worst <= g.gamma_u
