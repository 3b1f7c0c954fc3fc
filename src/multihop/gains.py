"""Observer gains ``L_i`` and ``N_{i,j,r}`` meeting Property 1 (paper Sec. III-C, Thm. 2).

Local gains
-----------
``Abar_{i,0} = (W_{i,0}^T A - L_i C_i) W_{i,0}``. The pair
``(C_i W_{i,0}, W_{i,0}^T A W_{i,0})`` is observable (``O_{i,0}`` is the
observable subspace). Redundant sensor rows are compressed first
(``C_i W_{i,0} = U S V^T``, design on the ``rank`` independent rows, then
``L_i = L_r U_k^T``). The default poles are real and distinct,
``local_abscissa * (1 + 0.2 q / n_{i,0})``, ``q = 0..n_{i,0}-1``, placed with
:func:`scipy.signal.place_poles`, which cannot repeat a pole more than
``rank`` times. Should placement fail or miss the target, a shifted
Riccati design is used instead: the filter ARE of
``(Abar - a I, C)`` gives ``L`` with ``Abar - L C`` of abscissa ``< a``.

Consensus gains
---------------
With ``E = expm(W_{i,r}^T A W_{i,r} T)``, ``Cbar_{i,r} = col_j(W_{j,r-1}^T) W_{i,r}``
and ``Nbar = E [N_{i,j,r}]_j``, Property 1 asks for the spectral radius of
``Abar_{i,r} = E - Nbar Cbar``. The paper's proof of Theorem 2 claims
``Im W_{i,r} ⊆ sum_j Im W_{j,r-1}``, which is false in general. What holds,
and what is checked here (its smallest singular value is recorded), is that
``Cbar_{i,r}`` has full column rank. Proof: let ``Cbar x = 0`` and
``v = W_{i,r} x``. Then ``v ⟂ Im W_{j,r-1}`` for every ``j in N_i``; and
``v ⟂ O_{i,r-1} ⊇ O_{j,r-2}``. As ``O_{j,r-1} = O_{j,r-2} ⊕ Im W_{j,r-1}``,
``v ⟂ O_{j,r-1}`` for all ``j``, so ``v ⟂ O_{i,r-1} + sum_j O_{j,r-1} = O_{i,r}``;
but ``v ∈ O_{i,r}``, hence ``v = 0``.

Given a target matrix ``Gamma`` (default ``consensus_radius * I``; the paper's
choice when the radius is ``exp(-rate T)``), the minimum-norm gains reaching
``Abar_{i,r} = Gamma`` exactly are

    [N_{i,j,r}]_j = (I - E^{-1} Gamma) Cbar^+ .
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from .decomposition import Decomposition, decompose
from .exceptions import DesignError, InvalidInputError
from .model import CONSENSUS_TARGETS, DesignSpec, Scenario

if TYPE_CHECKING:  # pragma: no cover
    from .agent_observer import AgentObserver

__all__ = [
    "NOISE_MARGIN",
    "STRUCTURE_RTOL",
    "ConsensusGain",
    "DesignTargets",
    "ObserverDesign",
    "assemble_design",
    "consensus_target",
    "design",
    "register_objective",
    "resolve_targets",
    "structure_residual",
    "target_from_poles",
]

Array = NDArray[np.float64]

#: relative slack with which achieved abscissae / radii are compared to the request
PROPERTY_RTOL = 1e-6

#: ``objective = "noise"``: relative margin below Property 1's bounds (abscissa, radius)
NOISE_MARGIN = 0.05

#: design objectives other than ``"rate"``, registered by their modules (multihop.design_noise)
_OBJECTIVES: dict[str, Callable[[Scenario, Decomposition | None], ObserverDesign]] = {}


#: the built-in objectives' modules, imported on first use (they register themselves): a
#: plug-in table, so that ``import multihop`` stays light and this module imports none above it
OBJECTIVE_MODULES = {"noise": "multihop.design_noise"}


def _load_objective(name: str) -> None:
    """Import the module of a built-in objective (it calls :func:`register_objective`)."""
    import importlib

    if name in OBJECTIVE_MODULES:
        importlib.import_module(OBJECTIVE_MODULES[name])
    if name not in _OBJECTIVES:
        raise DesignError(f"design objective {name!r} is not registered (known:"
                          f" rate, {', '.join(sorted({*OBJECTIVE_MODULES, *_OBJECTIVES}))})")


def register_objective(name: str,
                       func: Callable[[Scenario, Decomposition | None], ObserverDesign]) -> None:
    """Make :func:`design` call ``func(scenario, decomposition)`` for ``objective = name``.

    The objective's module registers itself (so this module imports none above it).

    Parameters
    ----------
    name : str
        A value of ``design.objective`` other than ``"rate"``
        (:data:`~multihop.model.DESIGN_OBJECTIVES`).
    func : callable
        ``func(scenario, decomposition or None) -> ObserverDesign``.

    Examples
    --------
    >>> register_objective("demo", lambda scenario, decomposition: None)
    >>> "demo" in _OBJECTIVES          # multihop.design_noise registers "noise" this way
    True
    >>> del _OBJECTIVES["demo"]
    """
    _OBJECTIVES[name] = func


@dataclass(frozen=True)
class DesignTargets:
    """What the gains aim at: a :class:`~multihop.model.DesignSpec` resolved against ``T``.

    Attributes
    ----------
    rate : float
        Requested rate alpha.
    local_abscissa : float
        Spectral abscissa asked of each ``Abar_{i,0}`` (default ``-5 rate``).
    consensus_radius : float
        Radius asked of the consensus matrices (default ``exp(-2 rate T)``,
        ``exp(-rate T)`` for the ``"paper"`` family).
    consensus : str
        Family of consensus targets.
    period : float
        Exchange period ``T`` the defaults were resolved with.
    """

    rate: float
    local_abscissa: float
    consensus_radius: float
    consensus: str
    period: float

    @property
    def bound(self) -> float:
        """Largest radius Property 1 allows, ``exp(-rate T)``."""
        return math.exp(-self.rate * self.period)

    @property
    def defective(self) -> bool:
        """Every hop at radius ``exp(-rate T)`` (the paper's choice): defective eigenvalues."""
        at_bound = math.isclose(self.consensus_radius, self.bound)
        return self.consensus == "paper" or (at_bound and self.consensus in ("radius", "min-gain"))

    @property
    def notes(self) -> tuple[str, ...]:
        """Remarks on the request (the paper's defective radius), empty when there are none."""
        if not self.defective:
            return ()
        return ("consensus_radius = exp(-rate*period) on every hop (the paper's choice) makes"
                " the consensus eigenvalues defective along hop chains: the certified rate"
                " will be slightly below the requested rate",)


def resolve_targets(spec: DesignSpec, period: float, consensus: str | None = None
                    ) -> DesignTargets:
    """Fill in the defaults of ``spec`` for the period ``T`` (the user's spec is not changed).

    Parameters
    ----------
    spec : DesignSpec
        The request as the user gave it.
    period : float
        Exchange period ``T``.
    consensus : str, optional
        Family replacing ``spec.consensus`` (see :func:`design`).

    Raises
    ------
    InvalidInputError
        An explicit ``consensus_radius`` above ``exp(-rate T)``, an unknown family.

    Examples
    --------
    >>> from multihop.model import DesignSpec
    >>> t = resolve_targets(DesignSpec(1.0), 0.1)
    >>> t.local_abscissa, round(t.consensus_radius, 6), t.defective
    (-5.0, 0.818731, False)
    >>> resolve_targets(DesignSpec(1.0, consensus="paper"), 0.1).defective
    True
    """
    spec.check_period(period)
    if spec.objective == "noise":   # Property 1 with a margin is the only constraint
        return DesignTargets(spec.rate, -(1.0 + NOISE_MARGIN) * spec.rate,
                             math.exp(-(1.0 + NOISE_MARGIN) * spec.rate * period),
                             spec.consensus, period)
    consensus = spec.consensus if consensus is None else consensus
    if consensus not in CONSENSUS_TARGETS:
        raise InvalidInputError(f"unknown consensus target {consensus!r}; choose one of"
                                f" {', '.join(CONSENSUS_TARGETS)}", "design.consensus")
    a = -5.0 * spec.rate if spec.local_abscissa is None else spec.local_abscissa
    if spec.consensus_radius is not None:
        b = spec.consensus_radius
    elif consensus == "paper":  # the paper's radius, whatever the period
        b = math.exp(-spec.rate * period)
    else:
        b = math.exp(-2.0 * spec.rate * period)
    return DesignTargets(spec.rate, a, b, consensus, period)


@dataclass(frozen=True)
class ConsensusGain:
    """``N_{i,j,r}``: how agent ``i`` corrects hop ``r`` from neighbour ``j``.

    Attributes
    ----------
    agent : int
        Index ``i`` of the receiving agent, in scenario order.
    sender : int
        Index ``j`` of the in-neighbour whose estimate is used.
    hop : int
        Hop ``r >= 1`` that the gain corrects.
    gain : ndarray, shape (n_{i,r}, n_{j,r-1})
        The matrix ``N_{i,j,r}``.
    """

    agent: int
    sender: int
    hop: int
    gain: Array


@dataclass(frozen=True)
class ObserverDesign:
    """Gains of the distributed hybrid observer and their diagnostics.

    Attributes
    ----------
    scenario : Scenario
    decomposition : Decomposition
    L : tuple of ndarray
        ``L_i``, shape ``(n_{i,0}, m_i)``, per agent.
    N : tuple of tuple of ConsensusGain
        Per agent, every ``N_{i,j,r}`` for ``r = 1..l_i`` and ``j in N_i``
        (ordered by hop, then by in-neighbour).
    local_abscissa : tuple of float
        Achieved spectral abscissa of ``Abar_{i,0}`` (``-inf`` if ``n_{i,0}=0``).
    consensus_radius : tuple of tuple of float
        Achieved spectral radius of ``Abar_{i,r}``, ``r = 1..l_i`` (0 for an
        empty hop).
    cbar_min_sv : tuple of tuple of float
        Smallest singular value of ``Cbar_{i,r}`` (``inf`` for an empty hop).
    targets : DesignTargets
        The request resolved against the period: what the gains aim at.
    structure_residual : float
        How far the gains and bases *as stored* are from Lemma 1's hop
        pattern: the largest entry of the closed loop above it, relative to the
        matrices' scale (:func:`structure_residual`). Rounding level for a
        fresh design; a design file with wrong bases shows it here.
    """

    scenario: Scenario
    decomposition: Decomposition
    L: tuple[Array, ...]
    N: tuple[tuple[ConsensusGain, ...], ...]
    local_abscissa: tuple[float, ...]
    consensus_radius: tuple[tuple[float, ...], ...]
    cbar_min_sv: tuple[tuple[float, ...], ...]
    targets: DesignTargets
    structure_residual: float = 0.0

    @property
    def notes(self) -> tuple[str, ...]:
        """Remarks on the design (the paper's defective radius ...); empty when none."""
        return self.targets.notes

    @property
    def rate(self) -> float:
        """Requested rate alpha."""
        return self.decomposition.rate

    @property
    def period(self) -> float:
        """Exchange period T."""
        return self.scenario.network.period

    def gain(self, agent: str, sender: str, hop: int) -> Array:
        """``N_{i,j,r}`` by agent names.

        Raises
        ------
        KeyError
            Unknown agent, ``sender`` not an in-neighbour, or hop outside ``1..l_i``.
        """
        idx = self.scenario.index
        for name in (agent, sender):
            if name not in idx:
                raise KeyError(f"unknown agent {name!r}; known: {', '.join(idx)}")
        for g in self.N[idx[agent]]:
            if g.sender == idx[sender] and g.hop == hop:
                return g.gain
        raise KeyError(f"no gain N[{agent!r}, {sender!r}, hop {hop}]: {sender!r} is not an"
                       f" in-neighbour of {agent!r} or hop is outside 1..l_i")

    def agent(self, name: str) -> AgentObserver:
        """Agent ``name``'s observer in state coordinates, to step in your own loop.

        A view of this design (:mod:`multihop.agent_observer`): flow matrices,
        the jump as a function of the received messages, what to send to whom,
        ``to_statespace()``, and ``flow(y, u, dt)`` / ``jump({sender: msg})``.

        Examples
        --------
        >>> from multihop import example_scenario
        >>> design(example_scenario("paper")).agent("1").L.shape
        (4, 1)
        """
        from .agent_observer import AgentObserver  # a view built on the engine's maps

        return AgentObserver(self, name)

    def property1(self) -> dict[str, bool]:
        """Check Property 1 of the paper and the user's request on the achieved values.

        Returns
        -------
        dict
            ``"local"``: every ``Abar_{i,0}`` has abscissa ``<= -rate``;
            ``"consensus"``: every ``Abar_{i,r}`` has radius ``<= exp(-rate T)``;
            ``"local_request"`` / ``"consensus_request"``: the same against the
            requested ``local_abscissa`` / ``consensus_radius``. All comparisons
            allow a relative slack of ``PROPERTY_RTOL``.
        """
        a, b = self.targets.local_abscissa, self.targets.consensus_radius
        bmax = math.exp(-self.rate * self.period)
        loc = list(self.local_abscissa)
        rad = [x for row in self.consensus_radius for x in row]
        s = PROPERTY_RTOL
        return {
            "local": all(x <= -self.rate + s * self.rate for x in loc),
            "consensus": all(x <= bmax * (1 + s) for x in rad),
            "local_request": all(x <= a + s * abs(a) for x in loc),
            "consensus_request": all(x <= b + s * max(b, 1e-12) + 1e-12 for x in rad),
        }

    @property
    def meets_property1(self) -> bool:
        """True when Property 1 holds (``property1()["local"]`` and ``["consensus"]``)."""
        p = self.property1()
        return p["local"] and p["consensus"]


def target_from_poles(poles: Sequence[complex]) -> Array:
    """Real matrix with the given eigenvalues (complex ones in conjugate pairs).

    Each real pole gives a 1x1 block; each pair ``a ± bj`` gives the block
    ``[[a, b], [-b, a]]`` (a normal matrix, so its norm equals its radius).

    Parameters
    ----------
    poles : sequence of complex
        The eigenvalues; a non-real one must come with its conjugate.

    Returns
    -------
    ndarray, shape (len(poles), len(poles))

    Examples
    --------
    >>> np.sort_complex(np.linalg.eigvals(target_from_poles([0.5, 0.2 + 0.1j, 0.2 - 0.1j])))
    array([0.2-0.1j, 0.2+0.1j, 0.5+0.j ])
    """
    poles = [complex(z) for z in poles]
    blocks: list[Array] = []
    used = [False] * len(poles)
    for k, z in enumerate(poles):
        if used[k]:
            continue
        used[k] = True
        if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
            blocks.append(np.array([[z.real]]))
            continue
        mate = next((q for q in range(k + 1, len(poles)) if not used[q]
                     and abs(poles[q] - z.conjugate()) <= 1e-9 * max(1.0, abs(z))), None)
        if mate is None:
            raise InvalidInputError(f"pole {z} has no complex conjugate in the list", "poles")
        used[mate] = True
        blocks.append(np.array([[z.real, abs(z.imag)], [-abs(z.imag), z.real]]))
    return sla.block_diag(*blocks) if blocks else np.zeros((0, 0))


def _abscissa(M: Array) -> float:
    return float(np.max(np.linalg.eigvals(M).real)) if M.size else -math.inf


def _radius(M: Array) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def _local_gain_hint(Abar: Array, s: Array, target: float) -> str:
    """Why no local gain was found: collinear sensor rows, or a badly scaled plant."""
    scale = float(np.max(np.abs(Abar))) if Abar.size else 0.0
    if s.size and s[-1] < 1e-6 * s[0]:
        return (f"the sensor rows of C_i are nearly collinear on the locally observable modes"
                f" (singular values {', '.join(f'{x:.3g}' for x in s)}): merge or drop the"
                " redundant rows, or ask for a slower local_abscissa")
    if scale > 1e6 * max(1.0, abs(target)):
        return (f"the plant's local dynamics (entries up to {scale:.3g}) are badly scaled"
                f" against the abscissa {target:g}: rescale the time unit or the states so"
                " that the entries of plant.A are moderate")
    return "ask for another local_abscissa or give local_poles"


def _local_gain(
    Abar: Array, Ct: Array, a: float, poles: Sequence[complex] | None, name: str,
    rate_bound: float,
) -> Array:
    """``L`` with ``eig(Abar - L Ct)`` at ``poles`` (default: spread below ``a``)."""
    n0, m = Abar.shape[0], Ct.shape[0]
    if n0 == 0:
        return np.zeros((0, m))
    U, s, _ = sla.svd(Ct, full_matrices=False)
    k = int(np.sum(s > 1e-9 * (s[0] if s.size else 1.0)))
    if k == 0:  # pragma: no cover - O_{i,0} nonempty implies C_i W_{i,0} != 0
        raise DesignError(f"agent {name!r}: C_i W_i0 is zero although n_i0 = {n0}")
    Uk = U[:, :k]
    Cr = Uk.T @ Ct
    target = a if poles is None else max(complex(z).real for z in poles)
    if poles is not None and target > rate_bound:
        raise InvalidInputError(
            f"agent {name!r}: local pole with real part {target:g} is slower than -rate ="
            f" {rate_bound:g}; Property 1 needs every local pole at or left of -rate",
            f"local_poles.{name}")
    if poles is None:
        poles = [a * (1 + 0.2 * q / n0) for q in range(n0)]
    elif len(poles) != n0:
        raise InvalidInputError(
            f"agent {name!r}: {len(poles)} local poles given; the local observer has"
            f" n_i0 = {n0} states", f"local_poles.{name}")
    Lr = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import scipy.signal as ssig  # here: importing it costs ~0.5 s at startup

            res = ssig.place_poles(Abar.T, Cr.T, np.asarray(poles))
        Lr = res.gain_matrix.T
        if _abscissa(Abar - Lr @ Cr) > target + PROPERTY_RTOL * max(1.0, abs(target)):
            Lr = None
    except (ValueError, np.linalg.LinAlgError):
        Lr = None
    if Lr is None:
        # shifted filter Riccati equation: (Abar - a I) - L Cr is Hurwitz
        shift = Abar - (target - 1e-3 * max(1.0, abs(target))) * np.eye(n0)
        try:
            P = sla.solve_continuous_are(shift.T, Cr.T, np.eye(n0), np.eye(k))
        except (ValueError, np.linalg.LinAlgError) as err:
            raise DesignError(
                f"agent {name!r}: no local gain L_i reaches abscissa {target:g} (pole"
                f" placement and the Riccati fallback both failed: {err}); "
                + _local_gain_hint(Abar, s[:k], target)) from err
        Lr = P @ Cr.T
        if not np.all(np.isfinite(Lr)):
            raise DesignError(f"agent {name!r}: the local gain L_i is not finite (nearly"
                              " collinear sensor rows of C_i): merge or drop them")
    return Lr @ Uk.T


def consensus_target(kind: str, E: Array, radius: float, hop: int, rate_bound: float) -> Array:
    """Target ``Abar_{i,r}`` of a named family (see :func:`design`).

    Examples
    --------
    >>> consensus_target("deadbeat", np.eye(2), 0.5, 1, 0.9)
    array([[0., 0.],
           [0., 0.]])
    """
    nr = E.shape[0]
    if kind == "radius":
        return radius * np.eye(nr)
    if kind == "paper":
        return rate_bound * np.eye(nr)
    if kind == "graded":
        return radius * 0.5 ** (hop - 1) * np.eye(nr)
    if kind == "deadbeat":
        return np.zeros((nr, nr))
    if kind == "min-gain":
        # the smallest change of the open-loop block E: none when it already meets the radius
        rho = float(np.max(np.abs(np.linalg.eigvals(E)))) if nr else 0.0
        return E.copy() if rho <= radius else (radius / rho) * E
    raise InvalidInputError(f"unknown consensus target {kind!r}; choose one of"
                            f" {', '.join(CONSENSUS_TARGETS)}", "design.consensus")


def design(
    scenario: Scenario,
    *,
    decomposition: Decomposition | None = None,
    local_poles: Mapping[str, Sequence[complex]] | None = None,
    consensus_targets: Mapping[tuple[str, int], Array] | None = None,
    consensus: str | None = None,
) -> ObserverDesign:
    """Design ``L_i`` and ``N_{i,j,r}`` meeting Property 1 at the requested values.

    Parameters
    ----------
    scenario : Scenario
        Plant, agents, network and the design request (``scenario.design``).
    decomposition : Decomposition, optional
        Reuse an existing decomposition (default: ``decompose(scenario)``).
    local_poles : mapping, optional
        Agent name -> the ``n_{i,0}`` poles of ``Abar_{i,0}``.
    consensus_targets : mapping, optional
        ``(agent name, hop)`` -> target ``Abar_{i,r}`` (``n_{i,r}`` square); use
        :func:`target_from_poles` to give poles instead.
    consensus : str, optional
        Family of targets for the hops not in ``consensus_targets`` (default
        ``scenario.design.consensus``; see :class:`~multihop.model.DesignSpec`).

    Returns
    -------
    ObserverDesign

    Notes
    -----
    With ``scenario.design.objective = "noise"`` the gains are chosen for the
    scenario's declared noise by :func:`multihop.design_noise.noise_design`
    (Property 1 at the requested rate with the margin :data:`NOISE_MARGIN`).

    Raises
    ------
    NotDetectableError
        The network cannot estimate the state at the requested rate.
    DesignError
        ``Cbar_{i,r}`` is numerically rank deficient (should not happen).

    Examples
    --------
    >>> from multihop import example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> obs.meets_property1, obs.notes
    (True, ())
    >>> [round(x, 6) for x in obs.local_abscissa]
    [-5.0, -5.0, -5.0, -5.0]
    >>> design(example_scenario("paper", ["design.consensus=paper"])).targets.defective
    True
    """
    if scenario.design.objective != "rate":
        if local_poles or consensus_targets or consensus:
            raise InvalidInputError.at_field(
                f"= {scenario.design.objective!r} chooses every gain itself;"
                " drop local_poles / consensus_targets / consensus, or set objective = 'rate'",
                "design.objective")
        if scenario.design.objective not in _OBJECTIVES:
            _load_objective(scenario.design.objective)
        return _OBJECTIVES[scenario.design.objective](scenario, decomposition)
    dec = decompose(scenario) if decomposition is None else decomposition
    A, T = scenario.plant.A, scenario.network.period
    spec = resolve_targets(scenario.design, T, consensus)
    local_poles = dict(local_poles or {})
    targets = dict(consensus_targets or {})
    for key in [*local_poles, *(k[0] for k in targets)]:
        if key not in scenario.index:
            raise InvalidInputError(f"gain request names unknown agent {key!r}", "design")
    Ls: list[Array] = []
    Ns: list[tuple[ConsensusGain, ...]] = []
    for i, ag in enumerate(dec.agents):
        W0 = ag.W[0]
        Ls.append(_ro(_local_gain(W0.T @ A @ W0, scenario.agents[i].C @ W0,
                                  spec.local_abscissa, local_poles.get(ag.name), ag.name,
                                  -spec.rate)))
        gains: list[ConsensusGain] = []
        nbrs = scenario.in_neighbours[i]
        for r in range(1, ag.hops + 1):
            Wr = ag.W[r]
            nr = Wr.shape[1]
            blocks = [dec.agents[j].W[r - 1] for j in nbrs]
            widths = [b.shape[1] for b in blocks]
            Cbar = _cbar(blocks, Wr)
            if nr == 0:
                gains += [ConsensusGain(i, j, r, _ro(np.zeros((0, w))))
                          for j, w in zip(nbrs, widths, strict=True)]
                continue
            smin = _min_sv(Cbar, nr)
            if smin <= 1e-9 * max(1.0, float(np.linalg.norm(Cbar, 2))):
                raise DesignError(
                    f"agent {ag.name!r} hop {r}: Cbar has rank below {nr} (smallest singular"
                    f" value {smin:.3g}); the consensus gains cannot be designed")
            E = sla.expm(Wr.T @ A @ Wr * T)
            Gamma = targets.get((ag.name, r))
            if Gamma is None:
                Gamma = consensus_target(spec.consensus, E, spec.consensus_radius, r,
                                         math.exp(-spec.rate * T))
            Gamma = np.asarray(Gamma, dtype=float)
            if Gamma.shape != (nr, nr):
                raise InvalidInputError(
                    f"consensus target for agent {ag.name!r} hop {r} has shape {Gamma.shape};"
                    f" expected ({nr}, {nr})", f"consensus_targets.{ag.name}.{r}")
            try:
                Nstack = (np.eye(nr) - np.linalg.solve(E, Gamma)) @ np.linalg.pinv(Cbar)
            except np.linalg.LinAlgError as err:
                raise DesignError(
                    f"agent {ag.name!r} hop {r}: expm(W^T A W T) is numerically singular"
                    f" ({err}): a fast stable mode over the period T = {T:g} s; shorten the"
                    " period") from err
            if not np.all(np.isfinite(Nstack)):
                raise DesignError(
                    f"agent {ag.name!r} hop {r}: the consensus gains are not finite in double"
                    f" precision (fast modes over the period T = {T:g} s); shorten the period")
            off = np.cumsum([0, *widths])
            for k, j in enumerate(nbrs):
                gains.append(ConsensusGain(i, j, r, _ro(Nstack[:, off[k]:off[k + 1]])))
        Ns.append(tuple(gains))
    return assemble_design(scenario, dec, tuple(Ls), tuple(Ns), targets=spec)


def _cbar(blocks: Sequence[Array], Wr: Array) -> Array:
    """``Cbar_{i,r} = col_j(W_{j,r-1}^T) W_{i,r}``."""
    return np.vstack([b.T @ Wr for b in blocks]) if blocks else np.zeros((0, Wr.shape[1]))


def _min_sv(Cbar: Array, nr: int) -> float:
    s = sla.svdvals(Cbar) if Cbar.size else np.zeros(0)
    return float(s[nr - 1]) if s.size >= nr else 0.0


def assemble_design(
    scenario: Scenario,
    decomposition: Decomposition,
    L: tuple[Array, ...],
    N: tuple[tuple[ConsensusGain, ...], ...],
    *,
    targets: DesignTargets | None = None,
) -> ObserverDesign:
    """Wrap given gains into an :class:`ObserverDesign`, computing its diagnostics.

    ``targets`` default to the scenario's request resolved against its period
    (:func:`resolve_targets`).

    The achieved abscissae, radii and ``Cbar`` singular values are computed
    from the gains themselves (not from the targets), so a design read back
    from a file is checked exactly like a freshly computed one.
    """
    A, T = scenario.plant.A, scenario.network.period
    absc, radii, svs = [], [], []
    for i, ag in enumerate(decomposition.agents):
        W0 = ag.W[0]
        absc.append(_abscissa(W0.T @ A @ W0 - L[i] @ scenario.agents[i].C @ W0))
        rad, sv = [], []
        for r in range(1, ag.hops + 1):
            Wr = ag.W[r]
            nr = Wr.shape[1]
            if nr == 0:
                rad.append(0.0)
                sv.append(math.inf)
                continue
            hop_gains = [g for g in N[i] if g.hop == r]
            blocks = [decomposition.agents[g.sender].W[r - 1] for g in hop_gains]
            Cbar = _cbar(blocks, Wr)
            Nstack = np.hstack([g.gain for g in hop_gains]) if hop_gains else np.zeros((nr, 0))
            E = sla.expm(Wr.T @ A @ Wr * T)
            rad.append(_radius(E @ (np.eye(nr) - Nstack @ Cbar)))
            sv.append(_min_sv(Cbar, nr))
        radii.append(tuple(rad))
        svs.append(tuple(sv))
    if targets is None:
        targets = resolve_targets(scenario.design, T)
    return ObserverDesign(scenario, decomposition, L, N, tuple(absc), tuple(radii), tuple(svs),
                          targets, structure_residual(scenario, decomposition, L, N))


#: largest relative residual of Lemma 1's hop pattern accepted as rounding (see
#: :func:`structure_residual`; above it the stored bases are not a multi-hop decomposition)
STRUCTURE_RTOL = 1e-8


def structure_residual(scenario: Scenario, decomposition: Decomposition,
                       L: Sequence[Array], N: Sequence[Sequence[ConsensusGain]]) -> float:
    """Largest entry of the stored closed loop above Lemma 1's hop pattern, relative.

    The blocks ``W_{i,r}^T (A - W_{i,0} L_i C_i) W_{i,s}`` of the flow and
    ``N_{i,j,r} W_{j,r-1}^T W_{i,s}`` of the jump with ``s > r`` vanish for an
    exact multi-hop decomposition. Their largest absolute entry is divided by
    ``max(1, |F|_1, |G|_inf)`` (the largest column sum of the flows, the largest
    row sum of the jump gains ``G = N_{i,j,r} W_{j,r-1}^T``).

    Returns
    -------
    float
        0 when no block lies above the pattern.
    """
    A = scenario.plant.A
    upper, scale = 0.0, 1.0
    for i, ag in enumerate(decomposition.agents):
        W = ag.W
        Wi = np.hstack(W)
        Acl = A - (W[0] @ L[i] @ scenario.agents[i].C if L[i].size else 0.0)
        F = Wi.T @ Acl @ Wi
        starts = np.cumsum([0, *[w.shape[1] for w in W]])
        lower = np.zeros_like(F)
        for r in range(len(W)):
            rows = slice(starts[r], starts[r + 1])
            lower[rows, :starts[r + 1]] = F[rows, :starts[r + 1]]
            if starts[r + 1] < F.shape[1] and starts[r + 1] > starts[r]:
                upper = max(upper, float(np.abs(F[rows, starts[r + 1]:]).max()))
        scale = max(scale, float(np.abs(lower).sum(axis=0).max(initial=0.0)))
        for g in N[i]:
            if not g.gain.size:
                continue
            G = g.gain @ decomposition.agents[g.sender].W[g.hop - 1].T
            scale = max(scale, float(np.abs(G).sum(axis=1).max()))
            rest = Wi[:, starts[g.hop + 1]:]
            if rest.shape[1]:
                upper = max(upper, float(np.abs(G @ rest).max()))
    return upper / scale


def _ro(a: Array) -> Array:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a
