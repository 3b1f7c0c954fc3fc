"""Issue 26: certificates hold for the observer as stored, or are refused with one line.

Two audited failures: a hand-edited design file whose bases are not a
multi-hop decomposition (the Lemma-1 matrices dropped the coupling that made
it unstable), and a long period with a fast unstable mode where rounding
alone destroys the hop structure. Both are now refused; random designs,
including wrong bases and long periods, are either refused or their
certificate holds on the project's own simulator from worst-direction
initial errors.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import design_or_none
from multihop import (
    Agent,
    CertificateError,
    DesignSpec,
    Network,
    Plant,
    Scenario,
    certified_rate,
    certify,
    conditioning,
    design,
    error_dynamics,
    simulate,
)
from multihop.cli.entry import main
from multihop.gains import STRUCTURE_RTOL
from multihop.io import design_from_dict, design_to_dict
from strategies import scenarios


def two_agents(period: float = 0.1) -> Scenario:
    """The audit's 2-agent network: A = [[0, 3], [3, -1]], both agents measure x1."""
    return Scenario(Plant([[0.0, 3.0], [3.0, -1.0]]),
                    (Agent("a", [[1.0, 0.0]]), Agent("b", [[1.0, 0.0]])),
                    Network((("a", "b"), ("b", "a")), period), DesignSpec(0.5), name="two")


def hand_edited(sc: Scenario):
    """The audit's legal design file: hops = 0, W_0 = e1, the 'unobservable' rest e2, L = 2.5."""
    data = design_to_dict(design(sc))
    for ag in data["agents"]:
        ag["W"] = [[[1.0], [0.0]], [[0.0], [1.0]]]
        ag["L"] = [[2.5]]
    return design_from_dict(json.loads(json.dumps(data)), sc)


def long_period() -> Scenario:
    """An unstable mode +3 seen by one agent of a directed ring of 4, T = 5 (depth 3)."""
    names = ("1", "2", "3", "4")
    agents = (Agent("1", [[1.0, 1.0]]), *(Agent(k, np.zeros((0, 2))) for k in names[1:]))
    edges = tuple((names[k], names[(k + 1) % 4]) for k in range(4))
    return Scenario(Plant([[3.0, 0.0], [0.0, -1.0]]), agents, Network(edges, 5.0),
                    DesignSpec(0.5), name="long-period")


def stored_radius(obs) -> float:
    """Spectral radius of the stored observer's monodromy (eqs. (7)-(8), state coordinates)."""
    sc, dec = obs.scenario, obs.decomposition
    n, p, T = sc.n, sc.p, obs.period
    E = np.zeros((n * p, n * p))
    J = np.eye(n * p)
    for i, ag in enumerate(dec.agents):
        Acl = sc.plant.A.copy()
        if ag.W[0].shape[1] and sc.agents[i].C.size:
            Acl = Acl - ag.W[0] @ obs.L[i] @ sc.agents[i].C
        E[i * n:(i + 1) * n, i * n:(i + 1) * n] = sla.expm(Acl * T)
        for g in obs.N[i]:
            if g.gain.size:
                G = ag.W[g.hop] @ g.gain @ dec.agents[g.sender].W[g.hop - 1].T
                J[i * n:(i + 1) * n, i * n:(i + 1) * n] -= G
                J[i * n:(i + 1) * n, g.sender * n:(g.sender + 1) * n] += G
    return float(np.max(np.abs(np.linalg.eigvals(J @ E))))


def worst_initial_error(obs, rate: float, periods: int = 12, grid: int = 8) -> np.ndarray:
    """The initial error (p, n) that the stored transition amplifies most over a few periods."""
    ed = error_dynamics(obs).full
    T = obs.period
    M = ed.J_eps @ ed.flow_matrix(T)
    best, vec = -1.0, None
    X = np.eye(ed.size)
    for k in range(periods):
        for s in np.linspace(0.0, T, grid + 1)[:-1]:
            Y = ed.flow_matrix(float(s)) @ X
            _, sv, Vt = np.linalg.svd(Y)
            if sv[0] * math.exp(rate * (k * T + s)) > best:
                best, vec = sv[0] * math.exp(rate * (k * T + s)), Vt[0]
        X = M @ X
    assert vec is not None
    return ed.from_eps(vec)


def assert_certificate_holds(obs, cert, periods: int = 12) -> None:
    """Noise-free simulation from the worst direction stays below kappa e^{-rate t} |e(0)|."""
    sc = obs.scenario
    e0 = worst_initial_error(obs, cert.rate, periods)
    T = obs.period
    traj = simulate(sc, obs, duration=periods * T, x0=np.zeros(sc.n), xhat0=-e0,
                    hold_step=T / 20, record="all")
    err = traj.stacked_error_norm.reshape(-1)
    t = np.asarray(traj.t).reshape(-1)
    bound = cert.kappa * np.exp(-cert.rate * t) * np.linalg.norm(e0)
    assert np.all(err <= bound * (1 + 1e-6) + 1e-12), float(np.max(err / bound))


def test_hand_edited_design_is_refused_naming_agent_and_hop():
    sc = two_agents()
    obs = hand_edited(sc)
    ed = error_dynamics(obs)
    assert ed.structure_residual > STRUCTURE_RTOL
    assert ed.worst_block is not None
    assert ed.worst_block[:4] == (0, 0, 1, "flow")
    assert stored_radius(obs) > 1  # the stored observer really is unstable
    for method in ("auto", "direct", "cascade", "lyapunov", "paper"):
        with pytest.raises(CertificateError, match=r"agent 'a', hop 0.*coupled to hop 1"):
            certify(obs, method=method)
    with pytest.raises(CertificateError, match="not hop-triangular"):
        certified_rate(obs)


def test_hand_edited_design_cli_exit_2(tmp_path, capsys):
    sc = two_agents()
    (tmp_path / "two.toml").write_text(
        'name = "two"\n[plant]\nA = [[0.0, 3.0], [3.0, -1.0]]\n'
        '[[agents]]\nname = "a"\nC = [[1.0, 0.0]]\n[[agents]]\nname = "b"\nC = [[1.0, 0.0]]\n'
        '[network]\nperiod = 0.1\nedges = [["a", "b"], ["b", "a"]]\n[design]\nrate = 0.5\n')
    (tmp_path / "bad.json").write_text(json.dumps(design_to_dict(hand_edited(sc))))
    code = main(["certify", str(tmp_path / "two.toml"), "--design", str(tmp_path / "bad.json")])
    err = capsys.readouterr().err
    assert code == 2
    lines = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(lines) == 1
    assert "agent 'a', hop 0" in lines[0]
    assert "residual 0.545" in lines[0]
    # `check` flags it without computing a certificate
    assert main(["check", str(tmp_path / "two.toml"), "--design", str(tmp_path / "bad.json")]) == 2
    assert "not a multi-hop decomposition" in capsys.readouterr().err
    # simulating it is allowed (it is run as stored), with a warning on stderr
    (tmp_path / "sim.toml").write_text((tmp_path / "two.toml").read_text()
                                      + "[simulation]\nduration = 1.0\nx0 = [1.0, 1.0]\n")
    code = main(["simulate", str(tmp_path / "sim.toml"), "--design", str(tmp_path / "bad.json"),
                 "-o", str(tmp_path / "out.nc")])
    err = capsys.readouterr().err
    assert code == 0
    assert "warning: the stored design is not hop-triangular" in err


def test_the_refused_design_really_violates_the_old_bound():
    obs = hand_edited(two_agents())
    traj = simulate(obs.scenario, obs, duration=5.0, x0=np.zeros(2),
                    xhat0=-np.array([[1.0, 1.0], [1.0, 1.0]]), hold_step=0.01)
    err = traj.stacked_error_norm.reshape(-1)
    assert err[-1] > 100 * err[0]  # grows: the truncated model's kappa 1.18 was wrong


@pytest.mark.slow  # a safe-period search, two certificates (~1.5 s)
def test_long_period_rounding_is_refused_and_design_says_why():
    sc = long_period()
    obs = design(sc)
    with pytest.raises(CertificateError, match="rounding alone defeats the certificate"):
        certify(obs)
    cond = conditioning(obs)
    assert not cond.safe
    assert cond.safe_period is not None
    assert cond.safe_period < 5.0
    assert "period <=" in cond.message
    # at the period design recommends, the requested rate is certified and holds
    short = sc.replace(network=dataclasses.replace(sc.network, period=cond.safe_period))
    obs2 = design(short)
    assert conditioning(obs2, search=False).safe
    cert = certify(obs2)
    assert cert.rate == pytest.approx(0.5, rel=1e-9)
    assert_certificate_holds(obs2, cert, periods=6)


def test_design_cli_warns_with_safe_period(tmp_path, capsys):
    from multihop.io import dumps_scenario

    path = tmp_path / "long.toml"
    path.write_text(dumps_scenario(long_period()))
    assert main(["design", str(path), "--json"]) == 0
    out = capsys.readouterr()
    assert "ill-conditioned for double precision" in out.err
    assert "period <=" in out.err
    report = json.loads(out.out)
    assert report["conditioning"]["safe"] is False
    assert 0 < report["conditioning"]["safe_period"] < 5


def test_fresh_design_keeps_requested_rate_and_constants():
    from multihop import examples

    obs = design(examples.paper())
    cert = certify(obs)
    assert cert.rate == pytest.approx(1.0, rel=1e-12)
    ed = error_dynamics(obs)
    assert ed.structure_residual < 1e-12
    assert conditioning(obs).safe


def _rotate_bases(obs, angle: float, seed: int):
    """The design file with every W_i rotated by one small orthogonal matrix: wrong bases."""
    rng = np.random.default_rng(seed)
    n = obs.scenario.n
    S = rng.standard_normal((n, n))
    Q = sla.expm(angle * (S - S.T) / 2)
    data = json.loads(json.dumps(design_to_dict(obs)))
    for ag in data["agents"]:
        ag["W"] = [(Q @ np.array(w, dtype=float).reshape(n, -1)).tolist() for w in ag["W"]]
    return design_from_dict(data, obs.scenario)


@settings(max_examples=25, deadline=None)
@given(sc=scenarios(max_agents=4, max_modes=3), edit=st.sampled_from([0.0, 0.0, 1e-9, 1e-3, 0.3]),
       period=st.sampled_from([None, None, 1.0, 3.0]), seed=st.integers(0, 2**16))
@pytest.mark.slow  # 25 random designs, each certified and simulated (~3 s)
def test_random_designs_refused_or_hold(sc, edit, period, seed):
    if period is not None:
        sc = sc.replace(network=dataclasses.replace(sc.network, period=period))
    obs = design_or_none(sc)
    if obs is None:
        return
    if edit:
        obs = _rotate_bases(obs, edit, seed)
    try:
        cert = certify(obs, method="direct" if error_dynamics(obs).size <= 40 else "auto")
    except CertificateError:
        return  # refused with a line: allowed
    assert_certificate_holds(obs, cert, periods=8)


@pytest.mark.slow
def test_high_precision_radius_on_ill_conditioned_cases():
    """Whatever certify accepts has a stored monodromy that contracts, checked at 60 digits."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 60

    def mp_radius(obs) -> float:
        sc, dec = obs.scenario, obs.decomposition
        n, p = sc.n, sc.p
        T = mpmath.mpf(obs.period)
        A = mpmath.matrix(sc.plant.A.tolist())
        M = mpmath.zeros(n * p, n * p)
        J = mpmath.eye(n * p)
        for i, ag in enumerate(dec.agents):
            Acl = A
            if ag.W[0].shape[1] and sc.agents[i].C.size:
                Acl = A - (mpmath.matrix(ag.W[0].tolist()) * mpmath.matrix(obs.L[i].tolist())
                           * mpmath.matrix(sc.agents[i].C.tolist()))
            E = mpmath.expm(Acl * T)
            for a in range(n):
                for b in range(n):
                    M[i * n + a, i * n + b] = E[a, b]
            for g in obs.N[i]:
                if g.gain.size:
                    G = (mpmath.matrix(ag.W[g.hop].tolist()) * mpmath.matrix(g.gain.tolist())
                         * mpmath.matrix(dec.agents[g.sender].W[g.hop - 1].T.tolist()))
                    for a in range(n):
                        for b in range(n):
                            J[i * n + a, i * n + b] -= G[a, b]
                            J[i * n + a, g.sender * n + b] += G[a, b]
        ev = mpmath.eig(J * M, left=False, right=False)
        return float(max(abs(x) for x in ev))

    cases = []
    base = long_period()
    for T in (1.0, 1.5, 2.0, 5.0):
        cases.append(design(base.replace(network=dataclasses.replace(base.network, period=T))))
    cases.append(hand_edited(two_agents()))
    decided = 0
    for obs in cases:
        rho = mp_radius(obs)
        assert abs(rho - stored_radius(obs)) <= 1e-6 * max(1.0, rho)
        try:
            cert = certify(obs)
        except CertificateError:
            continue
        decided += 1
        assert rho < math.exp(-cert.rate * obs.period) * (1 + 1e-9)
    assert decided >= 2
