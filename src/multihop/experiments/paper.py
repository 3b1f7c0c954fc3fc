"""Section V of the paper ("Numerical simulations"), reproducible from one call.

:func:`reproduce_paper` designs the observer of the packaged ``paper`` example
(T = 0.1 s, alpha = 1, local abscissa -5, every consensus radius
``e^{-alpha T}``, ``consensus = "paper"``), certifies it, simulates the four
cases of the paper for 10 s and writes Figs. 2-5 (PNG and PDF) and a summary
(``summary.json``, ``summary.md``).

The cases (:func:`paper_cases`)
-------------------------------
``nominal``
    Synchronous exchanges every ``T``, no disturbance.
``jitter`` (Fig. 3)
    Every agent's timer fires in ``[T - eps, T + eps]``, ``eps = T/10 = 0.01`` s.
``delay`` (Fig. 4)
    Every update arrives ``delta = 5e-3`` s after it was sent.
``noise`` (Fig. 5, and Fig. 2)
    ``|d|inf = 0.04`` and ``|w|inf = 0.02`` in the paper's convention, the
    norms of the *stacked* vectors ``d = (d_0, ..., d_p)`` and
    ``w = col_i col_j w_ij``. The simulator bounds each block on its own
    (:mod:`multihop.simulation.disturbances`), so the per-block bounds are
    scaled to make the stacked bounds exactly the paper's:
    ``process = measurement = 0.04 / sqrt(1 + p_s)`` (``p_s`` agents with a
    sensor) and ``communication = 0.02 / sqrt(E)`` (``E`` edges). Kind
    ``"gaussian"`` (the paper: "norm-bounded Gaussian"). The paper says that
    Fig. 2 was simulated with these disturbances, so Fig. 2 shows this case.

The paper gives neither ``x0`` nor a seed; both come from the example's
``[simulation]`` section (``x0 = (1, 0.5, -1, 0.5)``, zero initial
estimates, seed 0) and are recorded in the summary.

What the summary reports, per case
----------------------------------
* the final error levels: the mean of ``|x - xhat_i|`` (per agent) and of the
  stacked norm over the last :data:`FINAL_WINDOW` = 1 s;
* the fitted decay rate: minus the least-squares slope of ``log |e(t)|``
  (stacked) over a late window that stays above the noise floor
  (:func:`fit_decay`; the window is reported);
* the realised ``|d|inf`` and ``|w|inf`` (stacked), and the smallest margin
  ``bound(t) - |e(t)|`` of the ISS bound evaluated with them;
* once: the certified rate and constants of the default ``"direct"``
  certificate, the ``"paper"`` method's constants for reference, ``x0`` and
  the seed.

References
----------
Bertollo, Millán, Orihuela, Seuret, Zaccarian, "Distributed hybrid observer
with prescribed convergence rate for a linear plant using multi-hop
decomposition", Sec. V and Figs. 2-5.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._report import certificate_report
from ..certificate import Certificate, certify
from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..gains import design as make_design
from ..io import atomic_write, check_output_path
from ..model import Scenario
from ..scenario import example_scenario
from ..simulation import Trajectory, simulate

if TYPE_CHECKING:  # pragma: no cover - typing only (matplotlib is imported lazily)
    from matplotlib.figure import Figure

__all__ = [
    "DELAY",
    "DURATION",
    "D_INF",
    "FIGURES",
    "FINAL_WINDOW",
    "JITTER",
    "OUTPUTS",
    "PAPER_OVERRIDES",
    "SUMMARY_FORMAT",
    "W_INF",
    "CaseResult",
    "DecayFit",
    "PaperCase",
    "PaperResult",
    "fit_decay",
    "paper_cases",
    "paper_figures",
    "reproduce_paper",
]

Array = NDArray[np.float64]

#: the paper's Section V sets every consensus radius to exp(-alpha T) (``consensus = "paper"``);
#: the packaged template uses the recommended default ("graded"), so the reproduction says so
PAPER_OVERRIDES = ("design.consensus=paper",)
#: simulated time of every case (s), quick mode included: the runs cost well under a second,
#: and a shorter run would leave the nominal error still above the noise case's floor
DURATION = 10.0
#: the paper's timer jitter eps_tau = T/10 (s) and transmission delay delta (s)
JITTER = 0.01
DELAY = 5e-3
#: the paper's |d|inf and |w|inf (stacked vectors)
D_INF = 0.04
W_INF = 0.02
#: final error levels are means over the last FINAL_WINDOW seconds
FINAL_WINDOW = 1.0
#: a fit window ends where the error last exceeds FLOOR_FACTOR times the noise floor
FLOOR_FACTOR = 10.0
#: grid of the direct certificate (quick mode: coarser, still rigorous, a little looser)
CERT_GRID, QUICK_CERT_GRID = 32, 8
#: resolution of the PNG files (quick mode: lower)
PNG_DPI, QUICK_PNG_DPI = 200, 72

SUMMARY_FORMAT = "multihop-paper-summary-1"
#: figure name -> (what it shows, the compared case or None)
FIGURES: dict[str, tuple[str, str | None]] = {
    "fig2": ("estimates of agent 3 against the plant states (noise case)", None),
    "fig3": ("error norms: nominal against timer jitter", "jitter"),
    "fig4": ("error norms: nominal against transmission delay", "delay"),
    "fig5": ("error norms: nominal against disturbances d, w", "noise"),
}
#: every file reproduce_paper writes in its output folder
OUTPUTS: tuple[str, ...] = (*(f"{f}.{ext}" for f in FIGURES for ext in ("png", "pdf")),
                            "summary.json", "summary.md")
#: agent whose estimates Fig. 2 shows, and the time span shown (s)
FIG2_AGENT = "3"
FIG2_SPAN = 6.0
#: the warnings the paper's own choices cause (kept as notes, not re-emitted)
_EXPECTED_WARNINGS = ("defective", "is below the requested")


@dataclass(frozen=True)
class PaperCase:
    """One simulation of Section V.

    Attributes
    ----------
    name : str
        ``"nominal"``, ``"jitter"``, ``"delay"`` or ``"noise"``.
    description : str
    label : str
        Legend text of the case.
    overrides : Mapping
        Keyword overrides of :func:`multihop.simulate`.
    converges : bool
        The error tends to zero (no disturbance; exchanges exact or
        jittered): the fit window then runs to the end of the run. Otherwise
        (delay, noise) the error settles at a floor, measured as the final level.
    within_theorem : bool
        The case satisfies the hypotheses of Theorem 1 (synchronous periodic
        exchanges, disturbances ``d``, ``w`` only), so the ISS bound with the
        realised ``|d|inf``, ``|w|inf`` must hold. Jitter and delay lie
        outside (the paper invokes the intrinsic robustness of well-posed
        hybrid systems and "small delays included in w_ij"); their ISS margin
        is reported but not guaranteed (with d = w = 0 it fails for the delay).
    d_bound, w_bound : float
        Stacked bounds ``|d|inf``, ``|w|inf`` asked for (0 without noise).
    """

    name: str
    description: str
    label: str
    overrides: Mapping[str, Any]
    converges: bool
    within_theorem: bool
    d_bound: float = 0.0
    w_bound: float = 0.0


def paper_cases(scenario: Scenario) -> tuple[PaperCase, ...]:
    """The four cases of Section V for ``scenario``, noise scaled to the stacked bounds.

    Examples
    --------
    >>> import warnings
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     cases = paper_cases(example_scenario("paper", overrides=PAPER_OVERRIDES))
    >>> [c.name for c in cases]
    ['nominal', 'jitter', 'delay', 'noise']
    >>> o = cases[3].overrides              # p_s = 4 sensors, E = 4 edges
    >>> round(o["process"] ** 2 + 4 * o["measurement"] ** 2, 12), o["communication"] * 2
    (0.0016, 0.02)
    """
    p_s = sum(1 for a in scenario.agents if a.m > 0)
    E = len(scenario.network.edges)
    block_d = D_INF / math.sqrt(1 + p_s)
    block_w = W_INF / math.sqrt(E) if E else 0.0
    return (
        PaperCase("nominal", "synchronous exchanges every T, no disturbance", "nominal", {},
                  True, True),
        PaperCase("jitter", f"timer jitter eps = T/10 = {JITTER:g} s (paper Fig. 3)",
                  f"jitter ε = {JITTER:g} s", {"jitter": JITTER}, True, False),
        PaperCase("delay", f"transmission delay delta = {DELAY:g} s (paper Fig. 4)",
                  f"delay δ = {DELAY:g} s", {"delay": DELAY}, False, False),
        PaperCase("noise", f"norm-bounded Gaussian d, w with |d|inf = {D_INF:g}, |w|inf ="
                  f" {W_INF:g} (stacked; paper Figs. 2 and 5)",
                  f"noise ‖d‖∞ = {D_INF:g}, ‖w‖∞ = {W_INF:g}",
                  {"process": block_d, "measurement": block_d, "communication": block_w,
                   "kind": "gaussian"}, False, True, D_INF, W_INF),
    )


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
        return {"rate": _num(self.rate), "window": list(self.window), "floor": self.floor,
                "points": self.points}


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
    def x0(self) -> Array:
        """Initial plant state used (the paper gives none)."""
        return np.asarray(self.scenario.simulation.x0)

    @property
    def seed(self) -> int:
        """Seed used (the paper gives none)."""
        return int(self.scenario.simulation.seed)

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        sc, spec = self.scenario, self.scenario.simulation
        ds = self.design.targets  # the request resolved at design time
        cert = _cert_dict(self.certificate)
        return {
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
                "xhat0": [[float(v) for v in row] for row in spec.xhat0],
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
        }


def _num(x: float) -> float | str | None:
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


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


def _compute(quick: bool) -> PaperResult:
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


def paper_figures(result: PaperResult) -> dict[str, Figure]:
    """Figs. 2-5 of the paper from a :class:`PaperResult` (matplotlib figures, not saved).

    Fig. 2: estimates of agent 3 against the plant states in the noise case
    (the paper simulated Fig. 2 with the disturbances of Fig. 5). Figs. 3-5:
    error norms of every agent, nominal (opaque) against jitter, delay and
    noise (transparent), with the certified decay and, in Fig. 5, the ISS
    bound with the paper's ``|d|inf = 0.04``, ``|w|inf = 0.02``.
    """
    from .. import plotting

    cert = result.certificate
    nominal = result["nominal"].trajectory
    figs: dict[str, Figure] = {}
    noise = result["noise"]
    figs["fig2"] = plotting.plot_estimates(
        noise.trajectory, FIG2_AGENT,
        title=f"agent {FIG2_AGENT}, with disturbances ‖d‖∞ = {noise.case.d_bound:g},"
              f" ‖w‖∞ = {noise.case.w_bound:g} (first {FIG2_SPAN:g} s)")
    for a in figs["fig2"].axes:
        a.set_xlim(0.0, FIG2_SPAN)   # converged by then; the jumps stay visible
    for name, (_, other) in FIGURES.items():
        if other is None:
            continue
        c = result[other]
        iss = c.case.d_bound > 0 or c.case.w_bound > 0
        figs[name] = plotting.plot_error_comparison(
            nominal, c.trajectory, certificate=cert, label=c.case.label,
            d_inf=c.case.d_bound if iss else 0.0, w_inf=c.case.w_bound if iss else 0.0)
    return figs


def _markdown(result: PaperResult) -> str:
    s = result.summary()
    st, cert, pc = s["settings"], result.certificate, result.paper_certificate
    lines = [
        "# Section V of the paper, reproduced by multihop",
        "",
        f"Scenario `{s['scenario']}`: T = {st['period']:g} s, alpha = {st['rate']:g}, local"
        f" abscissa {st['local_abscissa']:g}, consensus radius {st['consensus_radius']:.6g}"
        f" (`consensus = \"{st['consensus']}\"`), hops l_i = {st['hops']}. Duration"
        f" {st['duration']:g} s{' (quick mode)' if result.quick else ''}.",
        f"x0 = {st['x0']}, xhat0 = 0, seed = {st['seed']} (the paper gives neither x0 nor a"
        " seed: both come from the packaged example's [simulation] section).",
        "",
        "## Certificate (Theorem 1)",
        "",
        "|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf"
        " (stacked norms).",
        "",
        "| method | certified rate | kappa | gamma_C | gamma_D |",
        "|---|---|---|---|---|",
        f"| direct (default) | {cert.rate:.6g} | {cert.kappa:.6g} | {cert.gamma_c:.6g} |"
        f" {cert.gamma_d:.6g} |",
        f"| paper (reference) | {pc.rate:.6g} | {pc.kappa:.6g} | {pc.gamma_c:.6g} |"
        f" {pc.gamma_d:.6g} |",
        "",
        f"Requested rate {cert.requested_rate:g}; spectral radius of the monodromy"
        f" {cert.eta:.6g}, eta' = {cert.eta_used:.6g}.",
        "",
        "## Cases",
        "",
        "Final error: mean over the last"
        f" {FINAL_WINDOW:g} s. Fitted rate: least squares of log|e| (stacked) on the window"
        " shown (late half of the part above 10 x the noise floor; floor 0 for the cases"
        " whose error tends to zero). ISS margin: min over t of bound - |e| with the realised"
        " ||d||inf, ||w||inf (>= 0: the bound holds; guaranteed only for the cases within"
        " Theorem 1: jitter and delay lie outside it, the delay acting as an unmodelled"
        " disturbance).",
        "",
        "| case | final |e_i| per agent | final stacked | fitted rate (window s) |"
        " realised d, w | ISS bound at end | ISS margin |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c in s["cases"].items():
        fit = c["fit"]
        rate = "n/a" if fit["rate"] is None else f"{fit['rate']:.3f}"
        agents = ", ".join(f"{v:.2e}" for v in c["final_error"]["agents"].values())
        lines.append(
            f"| {name} | {agents} | {c['final_error']['stacked']:.2e} | {rate}"
            f" ({fit['window'][0]:.2f}-{fit['window'][1]:.2f}) | {c['d_sup']:.3g},"
            f" {c['w_sup']:.3g} | {c['iss_bound_final']:.3g} | {c['iss_margin']:.3g}"
            f"{'' if c['within_theorem'] else ' (outside Thm 1)'} |")
    lines += ["", "## Figures", ""]
    lines += [f"- `{f}.png`, `{f}.pdf`: {v['shows']}" for f, v in s["figures"].items()]
    if s["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in s["notes"]]
    return "\n".join(lines) + "\n"


def _prepare(out_dir: str | os.PathLike[str], force: bool) -> Path:
    out = Path(out_dir)
    parent = out.parent if str(out.parent) else Path(".")
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"output folder {str(out)!r} is a file; give a folder",
                                "output")
    if not out.exists() and not parent.is_dir():
        raise InvalidInputError(
            f"cannot create output folder {str(out)!r}: its parent {str(parent)!r} does not"
            " exist; create it first", "output")
    if out.is_dir():
        for name in OUTPUTS:
            check_output_path(out / name, force=force)
    return out


def reproduce_paper(out_dir: str | os.PathLike[str], *, force: bool = False,
                    quick: bool = False) -> PaperResult:
    """Run Section V of the paper and write Figs. 2-5 and a summary to ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output folder; created if missing (its parent must exist). Receives
        :data:`OUTPUTS`: ``fig2`` ... ``fig5`` as ``.png`` and ``.pdf``,
        ``summary.json`` and ``summary.md``, each written atomically.
    force : bool
        Overwrite existing outputs (otherwise an existing one is an error,
        raised before anything is computed).
    quick : bool
        For tests: a coarser (still rigorous, slightly larger constants)
        certificate grid and low-resolution PNGs. The runs keep their 10 s:
        they cost well under a second, and the late-window checks need them.

    Returns
    -------
    PaperResult
        Trajectories, certificates, per-case figures of merit and the files.

    Raises
    ------
    InvalidInputError
        The parent of ``out_dir`` is missing, ``out_dir`` is a file, or an
        output exists and ``force`` is False.

    Notes
    -----
    See the module notes for the cases, the noise scaling and the figures of
    merit. Known warnings (the paper's defective consensus radius) are kept
    in :attr:`PaperResult.notes` and the summary instead of being emitted.
    Takes about 10 s (about 6 s with ``quick``).

    References
    ----------
    Bertollo et al., Sec. V, Figs. 2-5.
    """
    out = _prepare(out_dir, force)
    result = _compute(quick)
    import matplotlib.pyplot as plt

    from ..plotting import save_figure

    out.mkdir(exist_ok=True)
    files: list[Path] = []
    dpi = QUICK_PNG_DPI if quick else PNG_DPI
    for name, fig in paper_figures(result).items():
        try:
            for ext in ("png", "pdf"):
                files.append(save_figure(fig, out / f"{name}.{ext}", force=True,
                                         dpi=dpi if ext == "png" else None))
        finally:
            plt.close(fig)
    done = PaperResult(out, (), result.scenario, result.design, result.certificate,
                       result.paper_certificate, result.cases, quick, result.notes)
    text = json.dumps(done.summary(), indent=1, ensure_ascii=False)
    files.append(atomic_write(out / "summary.json", lambda p: p.write_text(text + "\n",
                                                                           encoding="utf-8")))
    md = _markdown(done)
    files.append(atomic_write(out / "summary.md", lambda p: p.write_text(md,
                                                                         encoding="utf-8")))
    return PaperResult(out, tuple(files), result.scenario, result.design, result.certificate,
                       result.paper_certificate, result.cases, quick, result.notes)
