"""Known inputs ``dx/dt = A x + B u``: the exact held flow, the error's independence of u, files."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.integrate as si
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import multihop as mh
from helpers import design_or_none, robots
from multihop.exceptions import InvalidInputError
from multihop.io.scenario import dumps_scenario, load_scenario, parse_scenario
from multihop.model import InputSignal, Plant, Scenario
from multihop.simulation import ObserverMatrices, simulate
from strategies import scenarios


def steps_table(rng, q, duration, dt):
    t = np.arange(0.0, duration, dt)
    return InputSignal(t, rng.uniform(-1, 1, (t.size, q)))


def test_held_flow_with_inputs_matches_a_tight_ode_solve():
    """Plant and observers, flow by solve_ivp (rtol 1e-12) between jumps, the engine's jump."""
    sc = robots(inputs=((0,), None))            # r1 knows only its own acceleration
    d = mh.design(sc)
    rng = np.random.default_rng(3)
    sig = steps_table(rng, 2, 1.0, 0.05)        # breaks on multiples of the hold step
    x0, xh0 = np.array([1.0, 0.5, -1.0, 0.2]), rng.standard_normal((2, 4))
    traj = simulate(sc, d, duration=1.0, x0=x0, xhat0=xh0, inputs=sig, record="jumps",
                    hold_step=0.01)
    mats = ObserverMatrices.from_design(d)
    A, B, K, _Bi, Bk = mats.A, mats.Bplant, mats.K, mats.B, mats.Bknown

    def rhs(_t, z, u):
        x, xh = z[:4], z[4:].reshape(2, 4)
        dx = A @ x + B @ u
        dxh = [A @ xh[i] + Bk[i] @ u + K[i] @ (x - xh[i]) for i in range(2)]
        return np.concatenate([dx, *dxh])

    z = np.concatenate([x0, xh0.ravel()])
    T, got = 0.1, []
    for k in range(10):
        for a in np.arange(k * T, (k + 1) * T - 1e-12, 0.05):   # u constant on each piece
            sol = si.solve_ivp(rhs, (a, a + 0.05), z, rtol=1e-12, atol=1e-13,
                               args=(sig.at(a + 1e-9),), method="DOP853")
            z = sol.y[:, -1]
        got.append(z.copy())
        xh = mats.jump(z[4:].reshape(1, 2, 4), np.arange(mats.edges),
                       z[4:].reshape(1, 2, 4)[:, mats.senders])[0]
        z = np.concatenate([z[:4], xh.ravel()])
    before = traj.j[1::2] == np.arange(10)      # the records just before each jump
    assert np.all(before)
    ref = np.array(got)
    assert np.allclose(traj.x[0, 1::2], ref[:, :4], rtol=1e-9, atol=1e-10)
    assert np.allclose(traj.xhat[0, 1::2].reshape(10, -1), ref[:, 4:], rtol=1e-9, atol=1e-10)


@settings(max_examples=12)
@given(sc=scenarios(max_agents=4, max_modes=3), q=st.integers(1, 3), seed=st.integers(0, 99))
def test_the_error_does_not_depend_on_a_known_input(sc, q, seed):
    rng = np.random.default_rng(seed)
    sc = sc.replace(plant=Plant(sc.plant.A, rng.standard_normal((sc.n, q))))
    d = design_or_none(sc)
    assume(d is not None)
    x0 = rng.standard_normal(sc.n)
    sig = steps_table(rng, q, 1.0, sc.network.period / 2)
    kw = dict(duration=1.0, x0=x0, hold_step=sc.network.period / 10, record="jumps")
    with_u = simulate(sc, d, inputs=sig, **kw)
    without = simulate(sc, d, **kw)
    e1 = with_u.x[:, :, None, :] - with_u.xhat
    e0 = without.x[:, :, None, :] - without.xhat
    scale = 1.0 + np.abs(with_u.x).max() + np.abs(with_u.xhat).max()
    assert np.abs(e1 - e0).max() <= 1e-10 * scale
    assert np.abs(with_u.x - without.x).max() > 0 or not np.any(sc.plant.B)


def test_engines_and_kernels_agree_with_inputs():
    sc = robots(inputs=((0,), (1,)))
    rng = np.random.default_rng(0)
    sig = steps_table(rng, 2, 2.0, 0.1)
    kw = dict(duration=2.0, x0=[1.0, 0, 0, 0], inputs=sig, process=0.1, measurement=0.05,
              seed=4)
    ref = simulate(sc, engine="events", **kw)
    for engine, det in (("fused", True), ("fused", False)):
        got = simulate(sc, engine=engine, deterministic=det, **kw)
        assert np.allclose(got.xhat, ref.xhat, rtol=0, atol=1e-11)
    # the realised disturbance sup-norm leaves the known input out
    assert ref.d_sup[0] <= np.sqrt(0.1**2 + 2 * 0.05**2) * (1 + 1e-12)


def test_table_callable_and_samples_give_the_same_run():
    sc = robots()
    sig = InputSignal([0.0, 0.5, 1.0], [[1.0, 0.0], [0.0, -1.0], [0.5, 0.5]])
    kw = dict(duration=1.5, x0=[0.0, 0, 1, 0], hold_step=0.01, deterministic=True)
    a = simulate(sc, inputs=sig, **kw)
    b = simulate(sc, inputs=sig.at, **kw)
    c = simulate(sc, inputs=sig.at(np.arange(151) * 0.01), **kw)
    assert np.array_equal(a.xhat, b.xhat)
    assert np.array_equal(a.xhat, c.xhat)
    # the plant integrates the steps exactly: v1 = 0.5 * 1 + 0.5 * 0.5, p2 = 1 - 0.5*0.5^2 ...
    x = a.run(0).x[-1]
    assert x[1] == pytest.approx(0.5 + 0.5 * 0.5, abs=1e-12)
    assert x[3] == pytest.approx(-0.5 + 0.5 * 0.5, abs=1e-12)


def test_a_linear_table_is_held_at_each_hold_step_start():
    sig = InputSignal([0.0, 1.0], [[0.0, 0.0], [1.0, 2.0]], "linear")
    sc = robots()
    h = 0.001
    x = simulate(sc, duration=1.0, x0=[0.0] * 4, inputs=sig, hold_step=h,
                 record="final").run(0).x[-1]
    # v1 = sum_g h * (g h) = h^2 N (N - 1) / 2 with N = 1000 steps; exact for the held signal
    assert x[1] == pytest.approx(h * h * 1000 * 999 / 2, rel=1e-12)
    assert x[3] == pytest.approx(2 * h * h * 1000 * 999 / 2, rel=1e-12)


def test_statespace_with_B_and_a_nonzero_D_is_rejected():
    sys = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)
    pl = Plant.from_statespace(sys)
    assert pl.ninputs == 1
    assert np.array_equal(pl.B, [[0.0], [1.0]])
    sc = Scenario.from_statespace(sys, {"a": [0], "b": []}, [("a", "b")], 0.1, 1.0,
                                  inputs={"b": []})
    assert sc.plant.ninputs == 1
    assert [a.inputs for a in sc.agents] == [None, ()]
    with pytest.raises(InvalidInputError, match=r"non-zero D .*subtract D u"):
        Plant.from_statespace(control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], [[2.0]]))
    named = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0, states=["p", "v"])
    assert Plant.from_statespace(named).states == ("p", "v")


TOML = """
name = "robots"
[plant]
A = [[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]]
B = [[0, 0], [1, 0], [0, 0], [0, 1]]
states = ["p1", "v1", "p2", "v2"]
units = ["m", "m/s", "m", "m/s"]
[[agents]]
name = "r1"
C = [[1, 0, 0, 0]]
inputs = [0]
[[agents]]
name = "r2"
C = [[0, 0, 1, 0]]
[network]
period = 0.1
edges = [["r1", "r2"], ["r2", "r1"]]
[design]
rate = 1.0
[simulation]
duration = 1.0
x0 = [0, 0, 0, 0]
[simulation.inputs]
t = [0.0, 0.5]
u = [[1.0, 0.0], [0.0, 1.0]]
"""


def test_toml_inputs_round_trip_and_run():
    sc = parse_scenario(TOML)
    assert sc.plant.ninputs == 2
    assert sc.agents[0].inputs == (0,)
    assert sc.agents[1].inputs is None
    assert sc.plant.labels[1] == "v1 [m/s]"
    assert parse_scenario(dumps_scenario(sc)) == sc
    x = simulate(sc, record="final").run(0).x[-1]
    assert x[1] == pytest.approx(0.5, abs=1e-12)
    assert x[3] == pytest.approx(0.5, abs=1e-12)


def test_inputs_from_csv_and_netcdf_files(tmp_path):
    import xarray as xr

    (tmp_path / "u.csv").write_text("t,a1,a2\n0.0,1.0,0.0\n0.5,0.0,1.0\n")
    xr.Dataset({"u": (("time", "input"), [[1.0, 0.0], [0.0, 1.0]])},
               coords={"time": [0.0, 0.5]}).to_netcdf(tmp_path / "u.nc", engine="h5netcdf")
    ref = parse_scenario(TOML)
    for name in ("u.csv", "u.nc"):
        text = TOML.replace('t = [0.0, 0.5]\nu = [[1.0, 0.0], [0.0, 1.0]]', f'file = "{name}"')
        (tmp_path / "s.toml").write_text(text)
        sc = load_scenario(tmp_path / "s.toml")     # relative to the scenario's folder
        assert sc.simulation.inputs == ref.simulation.inputs, name


@pytest.mark.parametrize(("old", "new", "match"), [
    ("B = [[0, 0], [1, 0], [0, 0], [0, 1]]", "B = [[0, 0], [1, 0]]",
     r"`plant.B` has 2 rows; expected n = 4"),
    ("inputs = [0]", "inputs = [2]", r"agents\[0\] \(agent \"r1\"\)\.inputs` names inputs \[2\]"),
    ("u = [[1.0, 0.0], [0.0, 1.0]]", "u = [[1.0], [0.0]]",
     r"`simulation.inputs.u` has 1 column\(s\); the plant has 2 input\(s\)"),
    ("t = [0.0, 0.5]", "t = [0.5, 0.0]", r"`simulation.inputs.t` must be increasing"),
    ('t = [0.0, 0.5]\nu = [[1.0, 0.0], [0.0, 1.0]]', 'file = "missing.csv"',
     r"`simulation.inputs.file` = 'missing.csv': no such file"),
    ('states = ["p1", "v1", "p2", "v2"]', 'states = ["p1", "v1"]',
     r"`plant.states` has 2 entries; expected n = 4"),
])
def test_input_errors_name_the_field(old, new, match):
    with pytest.raises(InvalidInputError, match=match):
        parse_scenario(TOML.replace(old, new), "robots.toml")


def test_a_plant_with_b_and_no_signal_runs_with_u_zero():
    sc = robots()
    plain = sc.replace(plant=Plant(sc.plant.A))
    kw = dict(duration=1.0, x0=[1.0, 0, 0, 0], process=0.1, measurement=0.05, seed=2,
              deterministic=True)
    a, b = simulate(sc, **kw), simulate(plain, **kw)
    assert np.allclose(a.xhat, b.xhat, rtol=0, atol=1e-12)
    zero_b = control.ss(sc.plant.A, np.zeros((4, 1)), np.eye(4), 0)
    assert Plant.from_statespace(zero_b).ninputs == 0      # python-control's "no input"


def test_simulate_rejects_bad_inputs():
    sc = robots()
    with pytest.raises(InvalidInputError, match=r"returned 1 value\(s\) at t = 0; expected q = 2"):
        simulate(sc, duration=0.5, x0=[0.0] * 4, inputs=lambda t: [1.0])
    with pytest.raises(InvalidInputError, match=r"array has 3 rows; .* needs one per hold step"):
        simulate(sc, duration=0.5, x0=[0.0] * 4, inputs=np.zeros((3, 2)))
    no_b = sc.replace(plant=Plant(sc.plant.A))
    with pytest.raises(InvalidInputError, match=r"the plant has no inputs: give plant.B"):
        simulate(no_b, duration=0.5, x0=[0.0] * 4, inputs=np.zeros((100, 2)))


def test_decomposition_design_and_certificate_ignore_known_inputs():
    sc = robots()
    plain = sc.replace(plant=Plant(sc.plant.A))
    d1, d0 = mh.design(sc), mh.design(plain)
    assert all(np.array_equal(a, b) for a, b in zip(d1.L, d0.L, strict=True))
    assert d1.decomposition.hops == d0.decomposition.hops
    c1, c0 = mh.certify(d1, method="direct"), mh.certify(d0, method="direct")
    assert (c1.rate, c1.kappa, c1.gamma_c, c1.gamma_d) == (c0.rate, c0.kappa, c0.gamma_c,
                                                           c0.gamma_d)
