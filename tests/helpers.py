"""Independent reference computations used by several test modules."""

from __future__ import annotations

import json
import warnings

import numpy as np
import scipy.linalg as sla

from multihop import NotDetectableError, design, examples
from multihop.cli.entry import main
from multihop.exceptions import NumericalWarning

#: the paper's Section V example (variations: edges, A, C, design keywords) and its data
paper_scenario = examples.paper
PAPER_A = examples.PAPER_A
RING = examples.PAPER_EDGES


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
