"""The ``(agent, hop)`` blocks of Lemma 1, split by sender so that losses can be expressed.

For agent ``i`` and hop ``r`` (coordinates ``x_a = eps_{i,r}``, ``a = (i, r)``):

* flow: ``dx_a/dt = Abar_a x_a + sum_{s < r} F_{a,(i,s)} x_{(i,s)} + R_a d``
  (the rows of hop ``r`` of agent ``i``'s flow matrix in hop coordinates);
* jump of agent ``i`` with the messages of the senders ``j`` not in the lost
  set ``L``: ``x_a+ = D_L x_a + sum_{s < r} J_{a,(i,s),L} x_{(i,s)} +
  sum_{j not in L} N_{i,j,r} y_{j} + S_{a,L} w`` with
  ``D_L = I - sum_{j not in L} Z_j^{(r)}``, ``Z_j^{(s)} = N_{i,j,r} W_{j,r-1}^T W_{i,s}``
  and ``y_j`` the hop ``r - 1`` coordinates of the sender's error at the
  sampling instant (with timestamp compensation: of ``expm(A delay)`` times it,
  which reaches the sender's hops ``<= r - 1``).

Every coupling goes to a strictly lower hop: the comparison system built on
these blocks is nilpotent. Only small ``(d_a x d_b)`` matrices are stored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..errordyn import ErrorDynamics

__all__ = ["Block", "block_data"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Block:
    """One non-empty ``(agent, hop)`` block and the pieces of its hybrid dynamics.

    Attributes
    ----------
    agent, hop : int
    Abar : ndarray (d, d)
        Flow generator of the block.
    flow_in : dict
        Block key ``(i, s)`` -> ``F`` (d, d_s): flow coupling from own lower hops.
    senders : tuple of int
        Agents whose messages act on this hop.
    Z : tuple of dict
        Per sender: own hop ``s <= r`` -> ``Z_j^{(s)}`` (d, d_s).
    neighbour_in : tuple of dict
        Per sender: block key ``(j, s)`` -> coupling (d, d_js).
    S : tuple of ndarray
        Per sender: ``-N_{i,j,r} W_{j,r-1}^T`` (d, n), the noise ``w_{ij}`` of the edge.
    R : ndarray (d, k)
        Disturbance columns of the block (non-zero columns of ``R``).
    name : str
        The agent's name (for messages: agents by name, hops as numbers).
    """

    agent: int
    hop: int
    Abar: Array
    flow_in: dict[tuple[int, int], Array]
    senders: tuple[int, ...]
    Z: tuple[dict[int, Array], ...]
    neighbour_in: tuple[dict[tuple[int, int], Array], ...]
    S: tuple[Array, ...]
    R: Array
    name: str = ""

    @property
    def key(self) -> tuple[int, int]:
        """``(agent, hop)``."""
        return (self.agent, self.hop)

    @property
    def dim(self) -> int:
        """``d_a``."""
        return int(self.Abar.shape[0])

    def jump(self, lost: tuple[bool, ...]) -> Array:
        """``D_L`` for the senders flagged lost."""
        D = np.eye(self.dim)
        for k, z in enumerate(self.Z):
            if not lost[k]:
                D -= z[self.hop]
        return D

    def own_jump(self, s: int, lost: tuple[bool, ...]) -> Array:
        """``J_{a,(i,s),L}`` for a lower own hop ``s``."""
        out = np.zeros((self.dim, 0))
        for k, z in enumerate(self.Z):
            if not lost[k] and s in z:
                out = z[s] * -1.0 if out.shape[1] == 0 else out - z[s]
        return out

    def patterns(self) -> list[tuple[bool, ...]]:
        """Every subset of lost senders (``2^k``)."""
        k = len(self.senders)
        return [tuple(bool(m >> b & 1) for b in range(k)) for m in range(2 ** k)]


def block_data(ed: ErrorDynamics, delay: float = 0.0,
               compensated: bool = False) -> list[Block]:
    """The non-empty blocks in level order (hop, then agent).

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> [(b.key, b.dim, b.senders) for b in block_data(ed)][:5]
    [((0, 0), 2, ()), ((1, 0), 2, ()), ((2, 0), 2, ()), ((3, 0), 2, ()), ((0, 1), 2, (3,))]
    """
    obs = ed.design
    dec, sc = obs.decomposition, obs.scenario
    offs = [np.cumsum([0, *ag.dims]) for ag in dec.agents]
    Ahop = []
    if compensated and delay > 0:
        for ag in dec.agents:
            Wh = np.hstack(ag.W)
            Ahop.append(sla.expm(Wh.T @ sc.plant.A @ Wh * delay))
    eps_pos = {(i, r): (a, b) for (i, r, a, b) in ed.blocks}
    R = ed.R_sparse.tocsr()
    out = []
    order = sorted((r, i) for i, ag in enumerate(dec.agents) for r in range(ag.hops + 2)
                   if ag.dims[r] > 0)
    for r, i in order:
        o = offs[i]
        F = ed.agent_flow[i]
        Abar = np.array(F[o[r]:o[r + 1], o[r]:o[r + 1]])
        flow_in = {(i, s): np.array(F[o[r]:o[r + 1], o[s]:o[s + 1]])
                   for s in range(r) if dec.agents[i].dims[s] and np.any(
                       F[o[r]:o[r + 1], o[s]:o[s + 1]])}
        senders, Z, nin, S = [], [], [], []
        Wi = dec.agents[i].W
        for g in obs.N[i]:
            if g.hop != r or not g.gain.size or not np.any(g.gain):
                continue
            j = g.sender
            Wj = dec.agents[j].W[r - 1]
            G = g.gain @ Wj.T
            senders.append(j)
            Z.append({s: G @ Wi[s] for s in range(r + 1) if Wi[s].shape[1]})
            if compensated and delay > 0:
                oj = offs[j]
                rows = Ahop[j][oj[r - 1]:oj[r]]
                nin.append({(j, s): g.gain @ rows[:, oj[s]:oj[s + 1]] for s in range(r)
                            if oj[s + 1] > oj[s] and np.any(rows[:, oj[s]:oj[s + 1]])})
            else:
                nin.append({(j, r - 1): np.array(g.gain)})
            S.append(-G)
        a, b = eps_pos[i, r]
        Ra = R[a:b].toarray()
        Ra = Ra[:, np.any(Ra != 0, axis=0)]
        out.append(Block(i, r, Abar, flow_in, tuple(senders), tuple(Z), tuple(nin),
                         tuple(S) if S else (), Ra, dec.agents[i].name))
    return out
