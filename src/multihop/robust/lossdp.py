"""Block bounds of loss words by dynamic programming over the loss counters.

The products of :mod:`.losswords` bound ``sup_{|w| = k} |[Q_w]_ab|`` by
splitting a word, ``G(j + l) <= G(j) G(l)``: each half takes its own worst
word, and the two halves together may lose up to ``2 M`` times in a row where
they meet, so the bounds admit words that are not admissible. This module
bounds the same block entries one period at a time while it keeps, per agent,
the state that decides which letters may follow: the run of losses that ends
the word on each of the agent's in-edges (its *counters*, ``{0 .. M}`` per
edge).

Argument
--------
Let agent ``i`` have the in-edges ``E_i``; a letter ``l`` of ``i`` is the set
of its lost in-edges, and ``c_i(w)`` the counters of a word ``w`` on
``E_i``. The row blocks ``a`` of agent ``i`` in ``Q_L`` depend on ``L`` only
through ``l`` (agent ``i``'s rows read only its own deliveries), so for an
admissible word ``wL``

    [Q_{wL}]_{a b0} = sum_b [Q_l]_{ab} [Q_w]_{b b0},

and, with block norms ``S_a`` (Euclidean or ``P_a^{1/2}``) and any column
norm ``T_b0``,

    |S_a [Q_{wL}]_{a b0} T| <= sum_b |S_a [Q_l]_{ab} S'_b^{-1}| |S'_b [Q_w]_{b b0} T|

for every choice of the inner norms ``S'`` (Euclidean or ``P``). ``l`` is a
letter allowed after ``c_i(w)`` (no counter of a lost edge at ``M``) and
``c_i(wL)`` follows from ``c_i(w)`` and ``l``. So, by induction over the
length ``k``, the arrays

    Y_i(0, 0)[a, b0] = |S_a T_a| (a = b0; 0 elsewhere),
    Y_i(k + 1, c')   = max_{(c, l) -> c'} min_{S'} [ H_own(l) Y_i(k, c) + H_other(l) u(k) ],

``H(l)_ab = |S_a [Q_l]_{ab} S'_b^{-1}|`` split into agent ``i``'s own blocks
(which share its counters) and the others, ``u_b(k) >= max_c Y_j(k, c)[b]``
(``b`` of agent ``j``), bound ``|S_a [Q_w]_{a b0} T_b0|`` entrywise for every
admissible ``w`` of length ``k`` with ``c_i(w) = c``. Every bound of these
entries that holds for all words (the exact rows, the split products) may
replace an entry by the smaller value before the next step: the minimum of two
entrywise bounds is one. ``G(k)_{a b0} = max_c Y_i(k, c)[a, b0]`` is then an
entrywise bound of ``sup_{|w| = k}``, which is all the block bounds of
:mod:`.losswords` ask of ``G``. The counters start at ``0`` (the losses before
``t = 0`` do not matter), and only reachable counter states are kept.

Where an agent has so many in-edges that its states and letters exceed
:data:`DP_CAP`, its counters are dropped (one state, every letter allowed: a
larger set of words, still a bound); beyond :data:`LETTER_CAP` letters its
rows are left to the other bounds alone (they enter the others' steps as
``u``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..blockflow import spectral_norms
from .periodmap import PeriodMaps

__all__ = ["DP_CAP", "LETTER_CAP", "CounterDP"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: counter states times letters per agent above which its counters are dropped
DP_CAP = 4096
#: letters (loss sets of its in-edges) per agent above which the agent is left to the other
#: bounds (its block norms are tabulated once per letter)
LETTER_CAP = 256
#: the two block norms: Euclidean (``e``) and ``P_a^{1/2}`` (``p``)
NORMS = ("e", "p")
#: stands for an unknown bound in products (0 times it stays 0)
_HUGE = 1e300


@dataclass(frozen=True)
class _Agent:
    """One agent's rows: its blocks, the others, its letters and counter transitions.

    ``H[out + in][l]``: ``(own + other)`` block norms of the letter ``l``
    (``own``: ``(nb_i, nb_i)``, ``other``: ``(nb_i, nb)`` with the own columns 0);
    ``moves``: ``(letter, source state, target state)`` of every allowed move.
    """

    blocks: Index
    H_own: dict[str, Array]
    H_other: dict[str, Array]
    moves: tuple[Index, Index, Index]
    states: int


def _letter_rows(pm: PeriodMaps, rows: Index, edges: list[int], lost: tuple[bool, ...],
                 Qall: Array) -> Array:
    R = Qall[rows].copy()
    for e, lo in zip(edges, lost, strict=True):
        if lo:
            R -= pm.Z[e][rows]
    return R


def _block_norm_table(R: Array, own: list[Index], cols: list[Index], left: list[Array],
                      right: list[Array]) -> Array:
    """``[|left_a R[a-rows, cols_b] right_b|_2]_{ab}``: ``(len(own), len(cols))``."""
    out = np.zeros((len(own), len(cols)))
    off = 0
    for k, ra in enumerate(own):
        d = len(ra)
        blk = R[off:off + d]
        off += d
        live = [b for b, c in enumerate(cols) if np.any(blk[:, c])]
        if not live:
            continue
        stack = [left[k] @ blk[:, cols[b]] @ right[b] for b in live]
        dm = max(max(x.shape) for x in stack)
        pad = np.zeros((len(stack), dm, dm))
        for s, x in enumerate(stack):
            pad[s, :x.shape[0], :x.shape[1]] = x
        out[k, live] = spectral_norms(pad)
    return out


class CounterDP:
    """Entrywise block bounds ``G(k)`` of ``sup_{|w| = k} |S_a [Q_w]_{a b0} T_b0|`` for the
    four norm pairs ``ee, ep, pe, pp`` (row norm, column norm), one period at a time
    (module docstring).

    Parameters
    ----------
    pm : PeriodMaps
        Delay-free period maps.
    cols : list of ndarray
        Positions of each block.
    norms : list of (ndarray, ndarray)
        ``(P_a^{1/2}, P_a^{-1/2})`` per block.
    M : int
        At most ``M`` consecutive losses per edge.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> from multihop.robust.wordsups import blocks_of
    >>> from multihop.robust.periodmap import period_maps
    >>> ed = error_dynamics(design(example_scenario("paper")))
    >>> pm, cols = period_maps(ed), blocks_of(ed)
    >>> eye = [(np.eye(len(c)), np.eye(len(c))) for c in cols]
    >>> dp = CounterDP(pm, cols, eye, M=0)
    >>> G = dp.step({})
    >>> G = dp.step({})   # two periods (no losses): never below the exact block norm
    >>> Q = pm.E_T + sum(pm.Z)
    >>> bool(G["ee"][4, 0] >= np.linalg.norm((Q @ Q)[cols[4]][:, cols[0]], 2))
    True
    """

    def __init__(self, pm: PeriodMaps, cols: list[Index], norms: list[tuple[Array, Array]],
                 M: int) -> None:
        N = pm.E_T.shape[0]
        nb = len(cols)
        self.nb = nb
        Qall = pm.E_T + sum(pm.Z, np.zeros((N, N)))
        owner = np.full(N, -1)
        for i, idx in enumerate(pm.agent_order):
            owner[idx] = i
        blk_agent = np.array([owner[c[0]] for c in cols])
        recv = [set(owner[np.flatnonzero(np.any(Z != 0, axis=1))].tolist()) for Z in pm.Z]
        side = {"e": [np.eye(len(c)) for c in cols], "p": [n[0] for n in norms]}
        inv = {"e": side["e"], "p": [n[1] for n in norms]}
        self.agents: list[_Agent] = []
        self.passive: list[Index] = []
        for i in range(len(pm.agent_order)):
            own = np.flatnonzero(blk_agent == i)
            if not own.size:
                continue
            edges = [e for e, r in enumerate(recv) if i in r] if M else []
            d = len(edges)
            if 2 ** d > LETTER_CAP:  # too many letters: its rows come from the other bounds
                self.passive.append(own)
                continue
            self.agents.append(_agent(pm, cols, own, edges, M, side, inv, Qall))
        # Y[s]: per agent (states, nb_i, 2 nb): columns in the E norm, then in the P norm
        self.Y: dict[str, list[Array]] = {}
        self.reach: list[NDArray[np.bool_]] = []
        for ag in self.agents:
            r = np.zeros(ag.states, dtype=bool)
            r[0] = True
            self.reach.append(r)
        for so in NORMS:
            ys = []
            for ag in self.agents:
                y = np.zeros((ag.states, len(ag.blocks), 2 * nb))
                for k, a in enumerate(ag.blocks):
                    for v, right in enumerate((inv["e"][a], inv["p"][a])):
                        y[0, k, v * nb + a] = float(spectral_norms(side[so][a] @ right))
                ys.append(y)
            self.Y[so] = ys

    def current(self) -> dict[str, Array]:
        """``G`` of the current length for the four pairs (max over the reachable states)."""
        out = {}
        for so in NORMS:
            full = np.zeros((self.nb, 2 * self.nb))
            for ag, y, r in zip(self.agents, self.Y[so], self.reach, strict=True):
                full[ag.blocks] = y[r].max(axis=0)
            for own in self.passive:
                full[own] = np.inf
            out[so + "e"] = full[:, :self.nb]
            out[so + "p"] = full[:, self.nb:]
        return out

    def step(self, bounds: dict[str, Array]) -> dict[str, Array]:
        """Tighten the current entries by ``bounds`` (entrywise bounds of the same length,
        valid for every word; missing pairs are skipped), advance one period, and return
        the new ``G`` for the four pairs."""
        nb = self.nb
        u: dict[str, Array] = {}
        for so in NORMS:
            lim = None
            if so + "e" in bounds and so + "p" in bounds:
                lim = np.hstack([bounds[so + "e"], bounds[so + "p"]])
            full = np.zeros((nb, 2 * nb))
            for ag, y, r in zip(self.agents, self.Y[so], self.reach, strict=True):
                if lim is not None:
                    np.minimum(y, lim[ag.blocks][None], out=y)
                full[ag.blocks] = y[r].max(axis=0)
            for own in self.passive:
                full[own] = _HUGE if lim is None else np.minimum(lim[own], _HUGE)
            u[so] = full
        newY: dict[str, list[Array]] = {so: [] for so in NORMS}
        newR = []
        for n, ag in enumerate(self.agents):
            r = self.reach[n]
            nr = np.zeros_like(r)
            outs = {so: np.zeros_like(self.Y[so][n]) for so in NORMS}
            ml, ms, mt = ag.moves
            ok = r[ms]
            ml, ms, mt = ml[ok], ms[ok], mt[ok]
            nr[mt] = True
            for so in NORMS:
                best = None
                for si in NORMS:
                    val = ag.H_own[so + si][ml] @ self.Y[si][n][ms] \
                        + (ag.H_other[so + si] @ u[si])[ml]
                    best = val if best is None else np.minimum(best, val)
                assert best is not None
                # 0 times an overflowed bound: the term is 0, inf is still a bound
                best[np.isnan(best)] = np.inf
                np.maximum.at(outs[so], mt, best)
            newR.append(nr)
            for so in NORMS:
                newY[so].append(outs[so])
        self.Y, self.reach = newY, newR
        return self.current()


def _agent(pm: PeriodMaps, cols: list[Index], own: Index, edges: list[int], M: int,
           side: dict[str, list[Array]], inv: dict[str, list[Array]], Qall: Array) -> _Agent:
    """The block norms of every letter of one agent (blocks ``own``, in-edges ``edges``)
    and its allowed moves (one state and every letter where they exceed :data:`DP_CAP`)."""
    d = len(edges)
    counted = (M + 1) ** d * 2 ** d <= DP_CAP
    letters = list(itertools.product((False, True), repeat=d)) if M else [(False,) * d]
    rows = np.concatenate([cols[a] for a in own])
    H_own: dict[str, list[Array]] = {}
    H_other: dict[str, list[Array]] = {}
    for lost in letters:
        R = _letter_rows(pm, rows, edges, lost, Qall)
        for so in NORMS:
            left = [side[so][a] for a in own]
            for si in NORMS:
                tab = _block_norm_table(R, [cols[a] for a in own], cols, left, inv[si])
                H_own.setdefault(so + si, []).append(tab[:, own])
                oth = tab.copy()
                oth[:, own] = 0.0
                H_other.setdefault(so + si, []).append(oth)
    ml, ms, mt = [], [], []
    for li, lost in enumerate(letters):
        if not counted:
            ml.append(li)
            ms.append(0)
            mt.append(0)
            continue
        for c in itertools.product(range(M + 1), repeat=d):
            if any(lo and ce >= M for lo, ce in zip(lost, c, strict=True)):
                continue
            ml.append(li)
            ms.append(_code(c, M))
            mt.append(_code([ce + 1 if lo else 0 for lo, ce in zip(lost, c, strict=True)], M))
    moves = (np.array(ml, dtype=np.int64), np.array(ms, dtype=np.int64),
             np.array(mt, dtype=np.int64))
    return _Agent(own, {k: np.stack(v) for k, v in H_own.items()},
                  {k: np.stack(v) for k, v in H_other.items()}, moves,
                  (M + 1) ** d if counted else 1)


def _code(c: tuple[int, ...] | list[int], M: int) -> int:
    out = 0
    for x in c:
        out = out * (M + 1) + int(x)
    return out
