"""Where the event-frame route applies: the flowing and the jumping coordinates, the reads.

:func:`frame_partition` splits the error of the observer as stored into the
coordinates that no jump changes (*flowing*) and, per receiving agent, those
its jumps change (*jumping*; with ``components=True`` each receiver's split
further into the parts no flow or jump couples, :mod:`.jittersplit`), and
finds which receivers' jumping coordinates each receiver's messages read.
The event-frame certificate (:mod:`.jitterframe`, whose docstring has the
proofs) applies where no flowing coordinate is driven by a jumping one and
these reads form an acyclic graph; otherwise :attr:`FramePartition.reason`
says why not, naming the agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errordyn import ErrorDynamics
from .jittersplit import components as split_components

__all__ = ["FramePartition", "agents_of", "frame_partition"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True)
class FramePartition:
    """Coordinates that only flow and the jumping ones of each receiver.

    Attributes
    ----------
    flowing : ndarray of int
        Positions in ``eps`` that no jump changes.
    jumping : tuple of ndarray of int
        Per receiver (an agent whose coordinates jump), its jumping positions.
    receivers : tuple of int
        Those agents (0-based positions; :attr:`names` for messages).
    names : tuple of str
        Their names.
    reason : str or None
        Why the route does not apply (``None``: it does).
    reads : tuple of tuple of int
        Per receiver, the receivers (positions in :attr:`receivers`) whose jumping
        coordinates its messages read: an acyclic graph where the route applies.
    order : tuple of int
        The receivers (positions) in an order where every one comes after those it reads.
    """

    flowing: Index
    jumping: tuple[Index, ...]
    receivers: tuple[int, ...]
    names: tuple[str, ...]
    reason: str | None
    reads: tuple[tuple[int, ...], ...] = ()
    order: tuple[int, ...] = ()

    @property
    def applies(self) -> bool:
        """The route applies: flowing hops are not driven by jumping ones, and the reads of
        jumping hops form an acyclic graph of receivers."""
        return self.reason is None


def frame_partition(ed: ErrorDynamics, components: bool = False) -> FramePartition:
    """Split the error of the observer as stored into flowing and jumping coordinates.

    Parameters
    ----------
    ed : ErrorDynamics
        The Lemma-1 matrices (the observer as stored, ``ed.full``).
    components : bool
        Split each receiver's jumping coordinates further into the parts no flow or
        jump couples (:func:`multihop.robust.jittersplit.components`; then
        :attr:`FramePartition.receivers` repeats an agent once per component).

    Returns
    -------
    FramePartition

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> from multihop.errordyn import error_dynamics
    >>> fp = frame_partition(error_dynamics(design(example_scenario("paper"))))
    >>> fp.applies, fp.names, [[fp.names[j] for j in r] for r in fp.reads]
    (True, ('1', '2', '3', '4'), [[], ['1'], [], ['3']])
    """
    ful = ed.full
    A, J = np.asarray(ful.A_eps), np.asarray(ful.J_eps)
    N = ful.size
    names = [ag.name for ag in ed.design.decomposition.agents]
    hop = np.zeros(N, dtype=np.int64)
    for _, r, a, b in ful.blocks:
        hop[a:b] = r
    moved = np.any(np.eye(N) != J, axis=1)
    jumping: list[Index] = []
    receivers: list[int] = []
    for i, idx in enumerate(ful.agent_order):
        rows = np.sort(idx[moved[idx]])
        if rows.size:
            parts = split_components(A, J, rows) if components else [rows]
            jumping += parts
            receivers += [i] * len(parts)
    flowing = np.flatnonzero(~moved)
    reads = tuple(tuple(b for b, cols in enumerate(jumping)
                        if b != a and np.any(J[np.ix_(rows, cols)]))
                  for a, rows in enumerate(jumping))
    order = _topological(reads)
    reason = _why_not(A, flowing, jumping, receivers, names, hop, ful.agent_order)
    if reason is None and order is None:
        cyc = " reads ".join(repr(names[receivers[k]]) for k in _cycle(reads))
        reason = (f"messages read jumping hops around a cycle of agents ({cyc}): each"
                  " one's jumps change what the next one reads, so the firing order within"
                  " a round matters under jitter")
    return FramePartition(flowing, tuple(jumping), tuple(receivers),
                          tuple(names[i] for i in receivers), reason, reads,
                          order or ())


def agents_of(fp: FramePartition) -> tuple[int, ...]:
    """The receiving agents, once each (a partition into components repeats them)."""
    return tuple(dict.fromkeys(fp.receivers))


def _topological(reads: tuple[tuple[int, ...], ...]) -> tuple[int, ...] | None:
    """An order where each receiver follows those it reads; ``None`` on a cycle."""
    done: list[int] = []
    left = set(range(len(reads)))
    while left:
        ready = sorted(k for k in left if all(j in done for j in reads[k]))
        if not ready:
            return None
        done += ready
        left -= set(ready)
    return tuple(done)


def _cycle(reads: tuple[tuple[int, ...], ...]) -> list[int]:
    """One cycle of the read graph (it has one)."""
    k, path = next(k for k in range(len(reads)) if reads[k]), []
    while k not in path:
        path.append(k)
        k = reads[k][0] if reads[k] else path[0]
    return [*path[path.index(k):], k]


def _why_not(A: Array, flowing: Index, jumping: list[Index], receivers: list[int],
             names: list[str], hop: Index, order: NDArray[np.int64]) -> str | None:
    """A flowing hop driven by a jumping one (it would not be a continuous signal)."""
    for i, rows in zip(receivers, jumping, strict=True):
        own = np.intersect1d(order[i], flowing)
        blk = A[np.ix_(own, rows)]
        if np.any(blk):
            f = own[np.flatnonzero(np.any(blk, axis=1))[0]]
            return (f"hop {hop[f]} of agent {names[i]!r} only flows but is driven by its"
                    " jumping hops: it is not a continuous-time signal")
    return None
