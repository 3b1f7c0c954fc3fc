"""Shared builders and an independent solve_ivp reference for the simulation tests.

(No tests here; the file name keeps it among the simulation test files.)
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from multihop import design
from multihop.examples import PAPER_X0, paper
from multihop.model import Scenario

X0 = PAPER_X0


def paper_scenario(radius: float | None = math.exp(-0.1), duration: float = 10.0,
                   hold_step: float = 0.001) -> Scenario:
    """Section V (:func:`multihop.examples.paper`) at the consensus radius ``radius``."""
    sc = paper(consensus_radius=radius, duration=duration, hold_step=hold_step)
    return sc.replace(name="paper")   # the name the trajectory files of these tests carry


def paper_design(**kw):
    sc = paper_scenario(**kw)
    return sc, design(sc)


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
