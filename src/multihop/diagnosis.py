"""Why a network is not collectively alpha-detectable, and what would fix it.

:func:`multihop.decompose` raises :class:`~multihop.exceptions.NotDetectableError`
when some agent never sees a mode that is not faster than ``-rate``. This
module turns the hop iteration's leftovers into that error: every slow mode is
named once (a conjugate pair as ``a±bj``), with the agents that miss it, and is
told apart by its remedy:

* **no sensor sees it** (no agent's own ``(C_i, A)`` observes it): no edge can
  help; add a sensor that measures it, or lower the rate below the mode's decay;
* **an edge can help**: some agent's sensor sees it, but the agents that miss
  it have no path from that agent in the network.

The error also carries the per-agent table (:class:`AgentStatus`) that
``multihop analyze`` prints with the failing agents marked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .exceptions import NotDetectableError

__all__ = ["AgentStatus", "SlowModes", "fmt_modes", "not_detectable"]

Eigs = NDArray[np.complex128]


@dataclass(frozen=True)
class SlowModes:
    """Modes not faster than ``-rate`` that some agents never see.

    Attributes
    ----------
    eigenvalues : tuple of complex
        One per real mode or conjugate pair (the one with ``Im >= 0``).
    sensed_by : tuple of str
        Agents whose own sensor sees these modes; empty: no sensor does.
    missing : tuple of str
        Agents that do not see them at any hop.
    """

    eigenvalues: tuple[complex, ...]
    sensed_by: tuple[str, ...]
    missing: tuple[str, ...]

    @property
    def remedy(self) -> str:
        """``"sensor"`` (no edge can help) or ``"edge"`` (a path from a sensing agent)."""
        return "edge" if self.sensed_by else "sensor"


@dataclass(frozen=True)
class AgentStatus:
    """One agent of a network that is not detectable, as ``analyze`` shows it.

    Attributes
    ----------
    name : str
    observable_dims : tuple of int
        ``dim O_{i,r}`` for ``r = 0, 1, ...`` up to the fixed point of the hops.
    slow_eigenvalues : tuple of complex
        Eigenvalues never observed and not faster than ``-rate`` (empty when
        the agent is detectable).
    hops : int or None
        ``l_i`` if the agent is detectable, else ``None``.
    """

    name: str
    observable_dims: tuple[int, ...]
    slow_eigenvalues: tuple[complex, ...]
    hops: int | None

    @property
    def detectable(self) -> bool:
        """Whether this agent reaches alpha-detectability at some hop."""
        return self.hops is not None


def fmt_modes(eigs: Sequence[complex]) -> str:
    """Eigenvalues as text, a conjugate pair once as ``a±bj``.

    Examples
    --------
    >>> fmt_modes([complex(0, 1), complex(0, -1), -0.5])
    '0±1j, -0.5'
    """
    out = []
    for z in (complex(v) for v in eigs):
        if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
            out.append(f"{z.real:.4g}")
        elif z.imag > 0:
            out.append(f"{z.real:.4g}±{z.imag:.4g}j")
    return ", ".join(out) or "-"


def _count(eigs: Eigs, z: complex, tol: float) -> int:
    return int(np.sum(np.abs(eigs - z) <= tol))


def _names(names: Sequence[str]) -> str:
    quoted = [repr(n) for n in names]
    word = "agent" if len(quoted) == 1 else "agents"
    return f"{word} {', '.join(quoted)}"


def _verb(names: Sequence[str], one: str, many: str) -> str:
    return one if len(names) == 1 else many


def not_detectable(names: Sequence[str], A_eigs: Eigs, local: Sequence[Eigs],
                   final: Sequence[Eigs], dims: Sequence[Sequence[int]],
                   hops: Sequence[int | None], alpha: float, etol: float,
                   best: float) -> NotDetectableError:
    """The error for a network whose agents ``hops[i] is None`` never become detectable.

    Parameters
    ----------
    names : sequence of str
        Agent names, in order.
    A_eigs : ndarray
        Eigenvalues of ``A``.
    local, final : sequence of ndarray
        Per agent, the eigenvalues left unobservable by its own sensor (hop 0)
        and at the fixed point of the hops.
    dims : sequence of sequence of int
        Per agent, ``dim O_{i,r}`` up to the fixed point.
    hops : sequence of int or None
        ``l_i``, or ``None`` for an agent that never becomes detectable.
    alpha, etol, best : float
        The rate, the eigenvalue tolerance and the best achievable rate.

    Examples
    --------
    >>> e = np.array([1j, -1j])
    >>> err = not_detectable(["a", "b"], e, [e, e], [e, e], [[0], [0]], [None, None],
    ...                      1.0, 1e-9, 0.0)
    >>> err.modes[0].remedy, err.modes[0].missing
    ('sensor', ('a', 'b'))
    """
    tol = max(etol, 1e-9)
    groups: dict[tuple[tuple[str, ...], tuple[str, ...]], list[complex]] = {}
    slow_of: list[tuple[complex, ...]] = []
    for i, eigs in enumerate(final):
        slow = tuple(complex(z) for z in eigs[eigs.real >= -alpha - etol]) \
            if hops[i] is None else ()
        slow_of.append(slow)
    seen: list[complex] = []
    for slow in slow_of:
        for z in slow:
            if z.imag < -tol or any(abs(z - s) <= tol for s in seen):
                continue
            seen.append(z)
            missing = tuple(names[k] for k, s in enumerate(slow_of)
                            if any(abs(z - w) <= tol for w in s))
            total = _count(A_eigs, z, tol)
            sensed = tuple(names[k] for k in range(len(names))
                           if _count(local[k], z, tol) < total)
            groups.setdefault((sensed, missing), []).append(z)
    modes = tuple(SlowModes(tuple(eigs), sensed, missing)
                  for (sensed, missing), eigs in groups.items())
    parts = []
    for m in modes:
        many = len(m.eigenvalues) > 1
        what = f"mode{'s' if many else ''} {fmt_modes(m.eigenvalues)}"
        it = "them" if many else "it"
        if m.remedy == "sensor":
            parts.append(f"no agent's sensor sees the {what}, so no edge can help"
                         f" ({_names(m.missing)} {_verb(m.missing, 'misses', 'miss')} {it}):"
                         f" add a sensor that measures {it}")
        else:
            parts.append(f"{_names(m.missing)} cannot see the {what}, which the sensor of"
                         f" {_names(m.sensed_by)} {_verb(m.sensed_by, 'sees', 'see')}: add an"
                         f" edge (a path) from {_names(m.sensed_by)} to {_names(m.missing)}")
    if best > 0:
        hint = (f"The fastest rate this network can certify is {best:.6g} (every rate below it"
                f" works): or lower `design.rate` below {best:.6g}")
    else:
        hint = (f"No positive rate can be certified on this network: a mode with real part"
                f" {-best + 0.0:.6g} >= 0 is never seen")
    message = ("the plant is not collectively alpha-detectable over this network for rate"
               f" {alpha:g} (modes not faster than -rate = {-alpha:g}): " + "; ".join(parts)
               + f". {hint}")
    agents = tuple(AgentStatus(n, tuple(int(d) for d in dims[i]), slow_of[i], hops[i])
                   for i, n in enumerate(names))
    failing = {names[i]: slow_of[i] for i in range(len(names)) if hops[i] is None}
    return NotDetectableError(message, failing, alpha, best, modes=modes, agents=agents)
