"""Builders and independent reference computations shared by the test modules.

The one place for code that several test files use (tests/README.md lists it);
test files import from here, never from each other. Fixtures live in conftest.py.

- scenarios: :func:`paper_at_radius`, :func:`shared_sensor`, :func:`robots`,
  :func:`osc_toml`, :func:`design_or_none`;
- references written from the paper, independent of the package's own maps:
  :func:`observer_period`, :func:`propagate`, :func:`reference` (solve_ivp),
  :func:`edge_list`, :func:`held_samples`;
- the CLI and its output: :func:`run_cli`, :func:`strict_json`;
- the live runtime: :data:`KEY`, :func:`free_base`.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import socket
import warnings

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from multihop import NotDetectableError, design
from multihop.cli.entry import main
from multihop.examples import PAPER_A, PAPER_EDGES, PAPER_X0, paper
from multihop.exceptions import NumericalWarning
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

#: the paper's initial plant state (Sec. V)
X0 = PAPER_X0


# -- scenarios ------------------------------------------------------------------------------------
def paper_at_radius(radius: float | None = math.exp(-0.1), duration: float = 10.0,
                    hold_step: float = 0.001) -> Scenario:
    """Section V (:func:`multihop.examples.paper`) at the consensus radius ``radius``.

    Named ``"paper"``, the name the trajectory files of the simulation tests carry;
    the session fixture ``paper_radius_design`` is its design with the defaults.
    """
    sc = paper(consensus_radius=radius, duration=duration, hold_step=hold_step)
    return sc.replace(name="paper")


def shared_sensor(period: float) -> Scenario:
    """Paper plant, one sensor seeing x1 + x3 (observable in continuous time), ring of 4."""
    blind = np.zeros((0, 4))
    ags = (Agent("1", np.array([[1.0, 0.0, 1.0, 0.0]])), Agent("2", blind), Agent("3", blind),
           Agent("4", blind))
    return Scenario(Plant(np.asarray(PAPER_A)), ags, Network(PAPER_EDGES, period), DesignSpec(1.0))


def oscillator_ring(p: int = 3) -> Scenario:
    """A directed ring of ``p`` agents, agent ``k`` seeing the first coordinate of oscillator
    ``k`` (frequency ``k`` rad/s), T = 0.1: every hop 2 reads the sender's hop 1, around the
    ring (a cycle of reads between agents, none between an agent's hops)."""
    names = [str(k + 1) for k in range(p)]
    A = np.zeros((2 * p, 2 * p))
    for k in range(p):
        A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[0.0, k + 1.0], [-(k + 1.0), 0.0]]
    agents = tuple(Agent(n, np.eye(2 * p)[[2 * k]]) for k, n in enumerate(names))
    edges = tuple((names[k], names[(k + 1) % p]) for k in range(p))
    return Scenario(Plant(A), agents, Network(edges, 0.1), DesignSpec(1.0), name="ring")


def robots(inputs=(None, None), period: float = 0.1) -> Scenario:
    """Two double integrators (x, v per robot), position sensors, a two-way link."""
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    B = np.zeros((4, 2))
    B[1, 0] = B[3, 1] = 1.0
    plant = Plant(A, B, states=("p1", "v1", "p2", "v2"), units=("m", "m/s", "m", "m/s"))
    agents = (Agent("r1", np.array([[1.0, 0, 0, 0]]), inputs[0]),
              Agent("r2", np.array([[0.0, 0, 1, 0]]), inputs[1]))
    return Scenario(plant, agents, Network((("r1", "r2"), ("r2", "r1")), period),
                    DesignSpec(1.0))


def design_or_none(sc):
    """Design for a random scenario, or None when it is not detectable."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)  # random cases: close rank calls
            return design(sc)
    except NotDetectableError:
        return None


def observer_period(obs, x, xhat):
    """Advance plant and observers by one noise-free period, then apply the jump.

    Written straight from eqs. (7)-(8) of the paper with the 2n-state
    [x; xhat_i] flow of each agent: independent of multihop.errordyn.
    """
    sc = obs.scenario
    A, T = sc.plant.A, sc.network.period
    n = sc.n
    new = np.empty_like(xhat)
    for i, ag in enumerate(obs.decomposition.agents):
        K = ag.W[0] @ obs.L[i] @ sc.agents[i].C
        F = np.block([[A, np.zeros((n, n))], [K, A - K]])
        z = sla.expm(F * T) @ np.concatenate([x, xhat[i]])
        new[i] = z[n:]
        x_next = z[:n]
    out = new.copy()
    for i, ag in enumerate(obs.decomposition.agents):
        for g in obs.N[i]:
            Wj = obs.decomposition.agents[g.sender].W[g.hop - 1]
            out[i] += ag.W[g.hop] @ g.gain @ Wj.T @ (new[g.sender] - new[i])
    return x_next, out


def propagate(ed, eps0, periods, substeps, d_draw=None, w_draw=None):
    """Exact hybrid propagation with Lemma 1's matrices; disturbances held per substep.

    Returns the times and |eps| at every substep, both just before and after jumps.
    """
    T = ed.design.period
    h = T / substeps
    ne, nd = ed.R.shape
    aug = np.zeros((ne + nd, ne + nd))
    aug[:ne, :ne] = ed.A_eps
    aug[:ne, ne:] = ed.R
    F = sla.expm(aug * h)
    Ad, Bd = F[:ne, :ne], F[:ne, ne:]
    eps = eps0.copy()
    ts, norms = [0.0], [np.linalg.norm(eps)]
    t = 0.0
    for _ in range(periods):
        for _ in range(substeps):
            d = d_draw() if d_draw is not None else np.zeros(nd)
            eps = Ad @ eps + Bd @ d
            t += h
            ts.append(t)
            norms.append(np.linalg.norm(eps))
        w = w_draw() if w_draw is not None else np.zeros(ed.S.shape[1])
        eps = ed.J_eps @ eps + ed.S @ w
        ts.append(t)
        norms.append(np.linalg.norm(eps))
    return np.array(ts), np.array(norms)


def run_cli(capsys, *args):
    """``multihop.cli.main`` on ``args`` (made strings): exit code, stdout, stderr."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def strict_json(text: str):
    """``json.loads`` refusing ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON)."""
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def osc_toml(duration: float, simulation: str = "") -> str:
    """:func:`multihop.examples.oscillators` with edges both ways, as a scenario file.

    ``simulation``: more lines of the ``[simulation]`` section (and sub-tables).
    """
    return f"""
name = "osc"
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
edges = [["a", "b"], ["b", "a"]]
[design]
rate = 1.0
[simulation]
duration = {duration!r}
x0 = [1.0, 0.0]
{simulation}"""


# -- the simulator's independent reference ----------------------------------------------------
def edge_list(sc):
    """Edges in the order of w (receivers in agent order, in-neighbours in edge order)."""
    return [(i, j) for i in range(sc.p) for j in sc.in_neighbours[i]]


def reference(obs, x0, xhat0, duration, *, timer0=0.0, h=None, d0=None, dm=None, w=None,
              rtol=1e-11, atol=1e-12):
    """Integrate eqs. (1), (7), (8) with solve_ivp interval by interval, then jump.

    ``d0`` (steps, n) and ``dm`` (steps, sum m_i) are held on ``h``; ``w``
    (rounds, E, n). Returns a list of (t, (x, xhat) before, (x, xhat) after)
    at every jump ``(k + 1) T - timer0 <= duration``.
    """
    sc = obs.scenario
    A, T, n, p = sc.plant.A, sc.network.period, sc.n, sc.p
    dec = obs.decomposition
    B = [dec.agents[i].W[0] @ obs.L[i] for i in range(p)]
    C = [a.C for a in sc.agents]
    ms = np.cumsum([0, *[a.m for a in sc.agents]])
    edges = edge_list(sc)
    G = {}
    for i in range(p):
        for g in obs.N[i]:
            Gi = dec.agents[i].W[g.hop] @ g.gain @ dec.agents[g.sender].W[g.hop - 1].T
            G[i, g.sender] = G.get((i, g.sender), 0) + Gi
    jumps = []
    k = 0
    while (k + 1) * T - timer0 <= duration + 1e-12:
        jumps.append((k + 1) * T - timer0)
        k += 1
    pts = set(jumps) | {duration}
    if h is not None:
        g = 1
        while g * h < duration - 1e-12:
            pts.add(g * h)
            g += 1
    pts = sorted(pts)
    merged = [pts[0]]
    for t in pts[1:]:
        if t - merged[-1] > 1e-12:
            merged.append(t)
    z = np.concatenate([np.asarray(x0, float), np.asarray(xhat0, float).ravel()])
    out = []
    a = 0.0
    for b in merged:
        if h is not None and d0 is not None:
            gi = math.floor(a / h + 1e-9)
            dd0, ddm = d0[gi], dm[gi]
        else:
            dd0, ddm = np.zeros(n), np.zeros(ms[-1])

        def f(_t, z, dd0=dd0, ddm=ddm):
            x, xh = z[:n], z[n:].reshape(p, n)
            dx = A @ x + dd0
            dxh = [A @ xh[i] + B[i] @ (C[i] @ x + ddm[ms[i]:ms[i + 1]] - C[i] @ xh[i])
                   for i in range(p)]
            return np.concatenate([dx, *dxh])

        if b > a:
            z = solve_ivp(f, (a, b), z, method="DOP853", rtol=rtol, atol=atol).y[:, -1]
        a = b
        hit = [kk for kk, tj in enumerate(jumps) if abs(tj - b) <= 1e-12]
        if hit:
            kk = hit[0]
            x, xh = z[:n].copy(), z[n:].reshape(p, n).copy()
            new = xh.copy()
            for e, (i, j) in enumerate(edges):
                msg = xh[j] + (w[kk][e] if w is not None else 0.0)
                if (i, j) in G:
                    new[i] += G[i, j] @ (msg - xh[i])
            out.append((b, (x, xh), (x, new)))
            z = np.concatenate([x, new.ravel()])
    return out


def held_samples(sc, duration, h, rounds, seed, scale=0.05):
    """Random process / measurement / communication arrays for the user-array path."""
    rng = np.random.default_rng(seed)
    steps = math.floor(duration / h - 1e-9) + 1
    M = sum(a.m for a in sc.agents)
    E = len(edge_list(sc))
    return (scale * rng.standard_normal((steps, sc.n)), scale * rng.standard_normal((steps, M)),
            scale * rng.standard_normal((rounds, E, sc.n)))


# -- the live runtime ---------------------------------------------------------------------------
#: the shared key of the test deployments
KEY = b"a-shared-key-of-the-test-deployment"
_bases = itertools.count(0)


def free_base(p=4):
    """A base port with p + 1 free UDP ports above it (each call a new range).

    Below the ephemeral range (32768-60999 on Linux): a port found free there could
    be handed to an outgoing socket (the fuzzer's, Dask's) before the agents bind it.
    """
    start = 20000 + (os.getpid() * 37) % 10000
    for _ in range(200):
        base = start + 10 * next(_bases)
        ok = True
        for port in range(base, base + p + 1):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free UDP ports")  # pragma: no cover


def designed_or_skip(sc):
    """``design(sc)`` of a random scenario, or a hypothesis ``assume`` failure where the
    network cannot be designed (not applicable to the property under test)."""
    from hypothesis import assume

    from multihop.exceptions import MultihopError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)  # random cases: close rank calls
        try:
            obs = design(sc)
        except MultihopError:
            obs = None
    assume(obs is not None)
    return obs
