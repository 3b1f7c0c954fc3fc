"""Section V computed: design, certificates, the four runs and their figures of merit.

See :mod:`multihop.experiments` for what the summary reports.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..certificate import Certificate, certify
from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..gains import design as make_design
from ..io.scenario import example_scenario
from ..io.summaries import certificate_report, json_safe
from ..model import Scenario, SimulationSpec
from ..simulation import Trajectory, simulate
from ..simulation.settings import resolve_settings
from .cases import DURATION, FIGURES, PAPER_OVERRIDES, PaperCase, paper_cases

__all__ = [
    "CERT_GRID",
    "FINAL_WINDOW",
    "FLOOR_FACTOR",
    "QUICK_CERT_GRID",
    "SUMMARY_FORMAT",
    "CaseResult",
    "DecayFit",
    "PaperResult",
    "compute_paper",
    "fit_decay",
]

Array = NDArray[np.float64]

#: final error levels are means over the last FINAL_WINDOW seconds
FINAL_WINDOW = 1.0
#: a fit window ends where the error last exceeds FLOOR_FACTOR times the noise floor
FLOOR_FACTOR = 10.0
#: grid of the direct certificate (quick mode: coarser, still rigorous, a little looser)
CERT_GRID, QUICK_CERT_GRID = 32, 8
SUMMARY_FORMAT = "multihop-paper-summary-1"
#: the warnings the paper's own choices cause (kept as notes, not re-emitted)
_EXPECTED_WARNINGS = ("defective", "is below the requested")


@dataclass(frozen=True)
class DecayFit:
    """Least-squares decay rate of ``log |e(t)|`` on a window.

    Attributes
    ----------
    rate : float
        ``-slope`` of the fit (NaN when the window is too short).
    window : tuple of float
        ``(start, stop)`` in seconds.
    floor : float
        Noise floor used to end the window (0: the error tends to zero).
    points : int
        Records in the window.
    """

    rate: float
    window: tuple[float, float]
    floor: float
    points: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return json_safe({"rate": self.rate, "window": list(self.window), "floor": self.floor,
                          "points": self.points})


def fit_decay(t: Array, e: Array, *, floor: float = 0.0, factor: float = FLOOR_FACTOR,
              min_span: float = 0.5) -> DecayFit:
    """Fit ``|e(t)| ~ c e^{-rate t}`` on the late part of the run above the noise floor.

    Parameters
    ----------
    t, e : ndarray, shape (K,)
        Record times and error norms.
    floor : float
        Noise floor: the window ends at the last time ``e >= factor * floor``
        (at the end of the run when ``floor = 0``).
    factor : float
        The window ends at the last time ``e >= factor * floor``.
    min_span : float
        Shortest window (s); a shorter one gives ``rate = NaN``.

    Returns
    -------
    DecayFit
        Window ``[t_stop / 2, t_stop]``: the late half of the part above the floor.

    Examples
    --------
    >>> t = np.linspace(0.0, 10.0, 101)
    >>> fit = fit_decay(t, 3.0 * np.exp(-0.7 * t))
    >>> round(fit.rate, 9), fit.window
    (0.7, (5.0, 10.0))
    >>> fit_decay(t, np.exp(-t) + 1e-3, floor=1e-3).window    # ends at 10 x the floor
    (2.35, 4.7)
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    stop = float(t[-1])
    if floor > 0:
        above = np.flatnonzero(e >= factor * floor)
        stop = float(t[above[-1]]) if above.size else float(t[0])
    start = float(t[0]) + (stop - float(t[0])) / 2
    m = (t >= start) & (t <= stop) & (e > 0)
    if stop - start < min_span or m.sum() < 3:
        return DecayFit(math.nan, (start, stop), float(floor), int(m.sum()))
    slope = float(np.polyfit(t[m], np.log(e[m]), 1)[0])
    return DecayFit(-slope, (round(start, 12), round(stop, 12)), float(floor), int(m.sum()))


@dataclass(frozen=True)
class CaseResult:
    """A simulated case and its figures of merit.

    Attributes
    ----------
    case : PaperCase
    trajectory : Trajectory
    final_error : Mapping of str to float
        Mean ``|x - xhat_i|`` over the last :data:`FINAL_WINDOW` s, per agent.
    final_stacked : float
        The same for the stacked norm ``|col_i e_i|``.
    fit : DecayFit
    d_sup, w_sup : float
        Realised ``|d|inf``, ``|w|inf`` of the stacked vectors.
    iss_margin : float
        ``min_t (bound(t) - |e(t)|)`` of the certified ISS bound with the
        realised ``d_sup``, ``w_sup`` (>= 0: the bound holds).
    iss_final : float
        The ISS bound at the final time.
    """

    case: PaperCase
    trajectory: Trajectory
    final_error: Mapping[str, float]
    final_stacked: float
    fit: DecayFit
    d_sup: float
    w_sup: float
    iss_margin: float
    iss_final: float

    @property
    def bound_holds(self) -> bool:
        """The ISS bound (realised ``d_sup``, ``w_sup``) holds along the whole run."""
        return self.iss_margin >= 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the trajectory)."""
        tr = self.trajectory
        return {
            "description": self.case.description,
            "settings": dict(self.case.overrides),
            "duration": float(tr.t[-1]),
            "jumps": int(tr.jump_times.size),
            "final_error": {"window": [float(tr.t[-1]) - FINAL_WINDOW, float(tr.t[-1])],
                            "agents": dict(self.final_error), "stacked": self.final_stacked},
            "fit": self.fit.as_dict(),
            "d_sup": self.d_sup, "w_sup": self.w_sup,
            "d_bound": self.case.d_bound, "w_bound": self.case.w_bound,
            "iss_bound_final": self.iss_final, "iss_margin": self.iss_margin,
            "bound_holds": self.bound_holds, "within_theorem": self.case.within_theorem,
        }


@dataclass(frozen=True)
class PaperResult:
    """Everything :func:`reproduce_paper` computed and wrote.

    Attributes
    ----------
    out_dir : Path or None
    files : tuple of Path
        The files written (figures, ``summary.json``, ``summary.md``).
    scenario : Scenario
        The paper example (its ``simulation`` section holds x0 and the seed).
    design : ObserverDesign
    certificate : Certificate
        Default ``"direct"`` certificate of the design.
    paper_certificate : Certificate
        The paper's recipe (``method="paper"``), for reference.
    cases : Mapping of str to CaseResult
        ``"nominal"``, ``"jitter"``, ``"delay"``, ``"noise"``.
    quick : bool
    notes : tuple of str
        Warnings met on the way (the paper's defective radius ...).
    """

    out_dir: Path | None
    files: tuple[Path, ...]
    scenario: Scenario
    design: ObserverDesign
    certificate: Certificate
    paper_certificate: Certificate
    cases: Mapping[str, CaseResult]
    quick: bool
    notes: tuple[str, ...] = field(default=())

    def __getitem__(self, name: str) -> CaseResult:
        """The case called ``name``."""
        try:
            return self.cases[name]
        except KeyError:
            raise KeyError(f"unknown case {name!r}; cases: {', '.join(self.cases)}") from None

    @property
    def spec(self) -> SimulationSpec:
        """The simulation settings as simulated (``hold_step``, ``xhat0`` resolved)."""
        return resolve_settings(self.scenario).spec

    @property
    def x0(self) -> Array:
        """Initial plant state used (the paper gives none)."""
        return np.asarray(self.spec.x0)

    @property
    def seed(self) -> int:
        """Seed used (the paper gives none)."""
        return int(self.spec.seed)

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``: strict JSON data.

        JSON has no infinity and no NaN: an infinite value (an unbounded
        constant or margin) is the string ``"inf"``, and ``null`` stands for an
        undefined one (a decay rate fitted on too short a window), as in every
        JSON output of multihop.
        """
        sc, spec = self.scenario, self.spec
        assert spec.xhat0 is not None  # a resolved spec (SimulationSpec.resolved) has xhat0
        ds = self.design.targets  # the request resolved at design time
        cert = _cert_dict(self.certificate)
        return json_safe({
            "format": SUMMARY_FORMAT,
            "reference": "Bertollo, Millán, Orihuela, Seuret, Zaccarian, Distributed hybrid"
                         " observer with prescribed convergence rate for a linear plant using"
                         " multi-hop decomposition, Sec. V",
            "quick": self.quick,
            "scenario": sc.name,
            "settings": {
                "period": sc.network.period, "rate": ds.rate,
                "local_abscissa": ds.local_abscissa, "consensus_radius": ds.consensus_radius,
                "consensus": ds.consensus, "duration": spec.duration,
                "x0": [float(v) for v in spec.x0],
                "xhat0": np.asarray(spec.xhat0, dtype=float).tolist(),
                "seed": spec.seed, "hold_step": spec.hold_step, "timer0": spec.timer0,
                "hops": list(self.design.decomposition.hops),
                "x0_and_seed_source": "the paper gives neither: taken from the [simulation]"
                                      " section of the packaged paper example",
            },
            "certificate": cert,
            "certificate_paper": _cert_dict(self.paper_certificate),
            "cases": {k: c.as_dict() for k, c in self.cases.items()},
            "figures": {f: {"shows": FIGURES[f][0], "files": [f"{f}.png", f"{f}.pdf"]}
                        for f in FIGURES},
            "notes": list(self.notes),
        })


def _cert_dict(cert: Certificate) -> dict[str, Any]:
    rep = certificate_report(cert)
    return {k: v for k, v in rep.items() if v is not None}


def _case_result(case: PaperCase, tr: Trajectory, cert: Certificate) -> CaseResult:
    one = tr.run(0)                               # each case is one run
    t = one.t
    last = t >= t[-1] - FINAL_WINDOW - 1e-12
    per_agent = one.error_norm[last].mean(axis=0)
    stacked = one.stacked_error_norm
    final = float(stacked[last].mean())
    fit = fit_decay(t, stacked, floor=0.0 if case.converges else final)
    d, w = one.d_sup, one.w_sup
    bound = np.asarray(cert.bound(t, float(stacked[0]), d, w))
    return CaseResult(case, tr, {n: float(v) for n, v in zip(tr.names, per_agent, strict=True)},
                      final, fit, d, w, float(np.min(bound - stacked)), float(bound[-1]))


def compute_paper(quick: bool = False) -> PaperResult:
    """Design, certify and simulate the four cases of Section V (nothing is written).

    Parameters
    ----------
    quick : bool
        A coarser (still rigorous) certificate grid.

    Returns
    -------
    PaperResult
        With ``out_dir = None`` and no files; the expected warnings of the
        paper's defective radius are kept in ``notes``.
    """
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = example_scenario("paper", overrides=PAPER_OVERRIDES)
        if sc.simulation is None:  # pragma: no cover - the packaged example has one
            raise InvalidInputError("the packaged paper example lost its [simulation] section",
                                    "simulation")
        obs = make_design(sc)
        cert = certify(obs, grid=QUICK_CERT_GRID if quick else CERT_GRID, progress=True)
        paper_cert = certify(obs, method="paper")
        duration = DURATION
        cases = {}
        for case in paper_cases(sc):
            tr = simulate(sc, obs, duration=duration, **case.overrides)
            cases[case.name] = _case_result(case, tr, cert)
        sim_sc = cases["nominal"].trajectory.scenario
    for w in caught:
        text = str(w.message)
        if text not in notes:
            notes.append(text)
            if not any(k in text for k in _EXPECTED_WARNINGS):
                warnings.warn(text, w.category, stacklevel=3)
    notes = list(dict.fromkeys([*obs.notes, *notes]))  # the design's own notes first
    return PaperResult(None, (), sim_sc, obs, cert, paper_cert, cases, quick, tuple(notes))
