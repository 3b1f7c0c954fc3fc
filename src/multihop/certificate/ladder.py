"""``certify``: pick a rung, run it, report what was used and why.

Rungs (one module each, registered in :mod:`.rungs`): ``direct`` (exact
transition matrices, dense, the tightest on small networks), ``cascade``
(block comparison system, sparse, any size), ``lyapunov`` (verified quadratic
Lyapunov function, dense) and ``paper`` (the paper's recipe, reference only).
``"auto"`` (the default) runs the tightest rung whose estimated cost fits
``budget`` seconds; ``"all"``
(:func:`certify_all`) runs every rung that fits and skips, by name, those that
do not.

The budget is enforced, not only estimated
------------------------------------------
A rung's cost is first *estimated* (:func:`estimate_seconds`); a rung whose
estimate exceeds the budget is not started. A rung that is started under
``auto`` / ``all`` also runs against a cooperative deadline: at each of its
progress checkpoints (inside its loops over periods) the time it has used so
far is compared with the budget, and past it the rung is stopped. The time is
the smaller of the process's CPU time and the wall-clock time since the rung
started, so a shared, loaded CPU (where wall-clock time runs ahead of the
work done) does not stop a rung early, and BLAS threads (CPU time ahead of
wall-clock time) do not either. A stopped rung returns nothing: no constant is
ever taken from a rung that did not finish. ``auto`` then falls back to the
``cascade`` rung, which, as the last rung, always runs to its end; ``all``
skips the stopped rung, saying why. Rungs without checkpoints (``lyapunov``,
``paper``) are gated by their estimate only. With one named ``method`` the
budget does not apply. Every certificate records the estimate and the
wall-clock time actually taken
(:attr:`~multihop.certificate.Certificate.estimated_seconds`,
:attr:`~multihop.certificate.Certificate.seconds`); they are kept out of the
notes, so that the notes (stored by sweeps and reports) do not depend on the
machine's load.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..blas import blas_threads
from ..errordyn import ErrorDynamics, error_dynamics
from ..exceptions import CertificateError
from ..gains import ObserverDesign
from .direct import DIRECT_LIMIT
from .perturbation import STRUCTURE_RTOL, absorb, perturbation, structure_problem
from .rate import DEFAULT_SLACK, choose_rate
from .result import Certificate, CombinedDetails
from .rungs import RUNGS, Constants, rung, rungs

__all__ = ["DEFAULT_BUDGET", "METHODS", "Monotone", "OverBudget", "certified_rate", "certify",
           "certify_all", "estimate_seconds"]

#: the built-in rungs, tightest first (``auto`` and ``all`` are selections over them;
#: :func:`multihop.certificate.rungs.register` adds more)
METHODS = tuple(r.name for r in RUNGS)
#: largest ``n p`` for which the stored monodromy's radius is computed densely
RADIUS_CHECK_LIMIT = 800
#: default time budget of ``method="auto"`` / ``"all"``, seconds
DEFAULT_BUDGET = 10.0


def estimate_seconds(ed: ErrorDynamics, method: str, rate: float | None = None) -> float:
    """Cost model of a rung on this machine class (used by ``auto`` / ``all``).

    Dense rungs grow like ``(n p)^3`` per period searched (the direct rung
    also with the grid it will use, :func:`~multihop.certificate.direct.direct_grid`);
    the cascade like the number of ``(agent, hop)`` couplings. The constants
    were fitted on a 2-core machine with one BLAS thread (benchmarks/RESULTS.md).

    Parameters
    ----------
    ed : ErrorDynamics
        Lemma 1's matrices of the design.
    method : str
        A registered rung (:func:`multihop.certificate.rungs.rungs`).
    rate : float, optional
        The rate it will run at (default the design's requested rate).

    Returns
    -------
    float
        Estimated seconds; ``inf`` for a dense rung beyond its size limit.

    Raises
    ------
    CertificateError
        Unknown method.
    """
    return rung(method).estimate(ed, ed.design.rate if rate is None else rate)


class Monotone:
    """A progress sink that only ever moves forward, split into consecutive segments.

    Rungs report their own fraction ``0 .. 1``; the ladder runs several rungs
    (or falls back to a second one) under one bar. Each rung gets a
    :meth:`segment` of what is left, and a fraction that would move the bar
    back is held at the value already shown: the sink sees a non-decreasing
    sequence in ``[0, 1]`` ending with ``1.0``.

    Parameters
    ----------
    sink : callable
        Receives every new fraction.

    Examples
    --------
    >>> seen = []
    >>> bar = Monotone(seen.append)
    >>> first = bar.segment(0.5)       # the first half of the bar
    >>> first(1.0); first(0.35)        # a rung that restarts its count: held at 0.5
    >>> bar.segment(1.0)(0.5)          # half of what is left
    >>> bar.done()
    >>> seen
    [0.5, 0.75, 1.0]
    """

    def __init__(self, sink: Callable[[float], None]) -> None:
        self._sink = sink
        self.value = 0.0

    def __call__(self, fraction: float) -> None:
        f = min(max(float(fraction), 0.0), 1.0)
        if f > self.value:
            self.value = f
            self._sink(f)

    def segment(self, share: float) -> Callable[[float], None]:
        """A sink for one step covering ``share`` of what is left of the bar."""
        lo = self.value
        hi = lo + max(0.0, min(share, 1.0)) * (1.0 - lo)
        return lambda f: self(lo + (hi - lo) * min(max(float(f), 0.0), 1.0))

    def done(self) -> None:
        """Fill the bar."""
        self(1.0)


@contextmanager
def _bar(enabled: bool | Callable[[float], None], label: str) -> Iterator[Monotone]:
    """A monotone rich progress bar on stderr (if enabled and stderr is a terminal).

    ``enabled`` may be a callable instead: it then receives the fractions.
    """
    import sys

    if callable(enabled):
        bar = Monotone(enabled)
        yield bar
        bar.done()
        return
    if not enabled or not sys.stderr.isatty():
        yield Monotone(lambda _f: None)
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as prog:
        task = prog.add_task(label, total=1.0)
        bar = Monotone(lambda f: prog.update(task, completed=f))
        yield bar
        bar.done()


class OverBudget(Exception):
    """A rung ran past its budget at a progress checkpoint and was stopped (no result)."""

    def __init__(self, method: str, used: float, budget: float) -> None:
        super().__init__(f"the {method} rung was stopped after {used:.2g} s, past the budget"
                         f" of {budget:g} s")
        self.method, self.used, self.budget = method, used, budget


@dataclass
class _Clock:
    """Wall-clock and CPU time since a rung started; ``used`` is the smaller of the two."""

    wall0: float = field(default_factory=time.perf_counter)
    cpu0: float = field(default_factory=time.process_time)

    @property
    def wall(self) -> float:
        return time.perf_counter() - self.wall0

    @property
    def cpu(self) -> float:
        return time.process_time() - self.cpu0

    @property
    def used(self) -> float:
        return min(self.wall, self.cpu)


def _deadline(method: str, clock: _Clock, budget: float | None,
              progress: Callable[[float], None]) -> Callable[[float], None]:
    """``progress`` that also stops the rung (:class:`OverBudget`) once past ``budget``."""
    if budget is None:
        return progress

    def check(f: float) -> None:
        progress(f)
        used = clock.used
        if used > budget and f < 1.0:  # a finished rung keeps its (correct) result
            raise OverBudget(method, used, budget)
    return check


def _run(method: str, ed: ErrorDynamics, rate: float, grid: int | None,
         progress: Callable[[float], None]) -> Constants:
    r = rung(method)
    if not r.full_model:
        problem = structure_problem(ed)
        if problem is not None:
            raise CertificateError(f"the {method} rung relies on the hop pattern: {problem}")
    return r.run(ed, rate, grid, progress)


def _one(design: ObserverDesign, ed: ErrorDynamics, method: str, eta_used: float,
         notes: list[str], grid: int | None, progress: Callable[[float], None],
         extra: tuple[str, ...] = (), budget: float | None = None) -> Certificate:
    """Run one rung; with ``budget``, stop it (:class:`OverBudget`) at a checkpoint past it."""
    T = design.period
    rate = -math.log(eta_used) / T
    # run a hair faster than the rate to certify, so that the small-gain step that
    # carries the constants to the observer as stored keeps the rate (perturbation.py)
    margin = -math.log(ed.eta) / T - rate if ed.eta > 0 else math.inf
    rate_run = rate + min(1e-6 * rate, 0.5 * margin)
    full = rung(method).full_model
    model = ed.full if full else ed
    try:
        estimated: float | None = estimate_seconds(ed, method, rate_run)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        estimated = None
    clock = _Clock()
    try:
        with blas_threads(model.size, structured=not full):
            c = _run(method, model, rate_run, grid, _deadline(method, clock, budget, progress))
            kappa, gc, gd, det = c.kappa, c.gamma_c, c.gamma_d, c.details
            if not all(math.isfinite(x) for x in (kappa, gc, gd)):
                raise CertificateError(f"the {method} rung gave a non-finite constant; try"
                                       " another method")
            fit = absorb(ed, perturbation(ed, model, rate_run), rate_run, rate, kappa, gc, gd)
    except (OverflowError, FloatingPointError, ArithmeticError) as err:
        raise CertificateError(f"the {method} rung overflowed ({err}); try another method"
                               ) from err
    except (np.linalg.LinAlgError, ValueError) as err:
        if isinstance(err, CertificateError):
            raise
        raise CertificateError(f"the {method} rung broke down ({err}); try another method"
                               ) from err
    lowered = (fit.note,) if fit.note else ()
    return Certificate(method=method, rate=fit.rate, requested_rate=design.rate, eta=ed.eta,
                       eta_used=eta_used, kappa=fit.kappa, gamma_c=fit.gamma_c,
                       gamma_d=fit.gamma_d, details=det,
                       notes=(rung(method).label, *extra, *notes, *lowered),
                       seconds=clock.wall, estimated_seconds=estimated)


def _stored_radius_check(ed: ErrorDynamics, eta_used: float) -> str | None:
    """Refuse a design that is not hop-triangular unless its stored monodromy contracts.

    Returns the one-line reason to refuse, or ``None`` (structure within
    tolerance, or the stored observer contracts at ``eta_used``: then only the
    rungs that run on the full closed loop are used).
    """
    problem = structure_problem(ed)
    if problem is None:
        return None
    if ed.size > RADIUS_CHECK_LIMIT:
        return problem
    rho = float(np.max(np.abs(np.linalg.eigvals(ed.full.monodromy()))))
    if rho >= eta_used:
        return (f"{problem}; the observer as stored has spectral radius {rho:.6g} >="
                f" {eta_used:.6g} = exp(-rate T)")
    return None


def combine(certs: dict[str, Certificate]) -> Certificate:
    """Best rigorous value per constant over certificates of the same rate.

    Valid because each constant bounds its own part of the linear error
    response (initial error, ``d``, ``w``) separately.

    Parameters
    ----------
    certs : dict of str to Certificate
        Method name -> certificate, all at the same rate; ``"paper"`` ones
        give no constant unless they are the only ones.

    Returns
    -------
    Certificate
        The single best one, or a ``"best"`` certificate with
        :class:`CombinedDetails` naming the source of each constant.

    Raises
    ------
    CertificateError
        No certificate given.
    """
    if not certs:
        raise CertificateError("no certificate to combine")
    first = next(iter(certs.values()))
    src: dict[str, str] = {}
    best: dict[str, float] = {}
    for part in ("kappa", "gamma_c", "gamma_d"):
        m = min((c for c in certs.values() if c.method != "paper"),
                key=lambda c: getattr(c, part), default=first)
        src[part] = m.method
        best[part] = getattr(m, part)
    methods = set(src.values())
    if len(methods) == 1:
        return certs[methods.pop()]
    return Certificate(method="best", rate=first.rate, requested_rate=first.requested_rate,
                       eta=first.eta, eta_used=first.eta_used, details=CombinedDetails(src),
                       notes=("best constant per part over " + ", ".join(sorted(certs)) + ": "
                              + ", ".join(f"{k} from {v}" for k, v in src.items()),
                              *first.notes[1:]),
                       seconds=sum(c.seconds for c in certs.values()), kappa=best["kappa"],
                       gamma_c=best["gamma_c"], gamma_d=best["gamma_d"])


def certify(
    design: ObserverDesign,
    *,
    method: str = "auto",
    budget: float = DEFAULT_BUDGET,
    slack: float = DEFAULT_SLACK,
    grid: int | None = None,
    dynamics: ErrorDynamics | None = None,
    progress: bool | Callable[[float], None] = False,
) -> Certificate:
    """ISS certificate (Theorem 1) for a designed observer on the nominal network.

    :func:`multihop.certify` adds the declared network imperfections (the
    robust certificates, :mod:`multihop.robust`, build on this ladder).

    Parameters
    ----------
    design : ObserverDesign
        The observer to certify (:func:`multihop.design`).
    method : {"auto", "direct", "cascade", "lyapunov", "paper"}
        ``"auto"`` runs the tightest rung whose estimated cost fits ``budget``
        (the exact ``direct`` rung on small networks, ``cascade`` beyond) and
        keeps the best constant per part when several ran.
    budget : float
        Seconds allowed to ``"auto"``'s ``direct`` rung: not started when its
        estimate exceeds it, stopped at a checkpoint past it (then ``cascade``
        runs instead, to its end; the notes say so). Unused with a named method.
    slack : float
        Relative margin above the spectral radius, used only when the radius
        reaches ``exp(-rate T)`` (see :mod:`.rate`).
    grid : int, optional
        Grid cells per period for the sup over the time since a jump (always
        with a rigorous bound between points).
    dynamics : ErrorDynamics, optional
        Reuse precomputed Lemma-1 matrices.
    progress : bool or callable
        Show a progress bar on stderr (when it is a terminal); a callable
        receives the bar's fractions instead (non-decreasing, ending at 1).

    Returns
    -------
    Certificate
        With the estimated and the actual seconds (``estimated_seconds``,
        ``seconds``).

    Raises
    ------
    CertificateError
        Unknown method, unstable design, a rung that breaks down or does not fit.

    Examples
    --------
    >>> from multihop import design, examples
    >>> obs = design(examples.paper())          # default consensus targets
    >>> cert = certify(obs)
    >>> cert.method, round(cert.rate, 4)
    ('direct', 1.0)
    >>> cert.kappa < certify(obs, method="cascade").kappa    # exact rung is tighter
    True
    """
    if not budget > 0:
        raise CertificateError(f"`budget` must be > 0 seconds; got {budget}")
    ed = error_dynamics(design) if dynamics is None else dynamics
    eta_used, notes = choose_rate(ed, design.rate, slack)
    refusal = _stored_radius_check(ed, eta_used)
    if refusal is not None:
        raise CertificateError(refusal)
    with _bar(progress, f"certificate ({method})") as bar:
        if method != "auto":
            return _one(design, ed, method, eta_used, notes, grid, bar.segment(1.0))
        rate = -math.log(eta_used) / design.period
        est = {m: estimate_seconds(ed, m, rate) for m in ("direct", "cascade")}
        why = []
        if est["direct"] <= budget:
            try:
                return _one(design, ed, "direct", eta_used, notes, grid, bar.segment(1.0),
                            (f"auto: direct (estimated {est['direct']:.2g} s, budget"
                             f" {budget:g} s)",), budget=budget)
            except OverBudget as err:
                why.append(f"direct was stopped after {err.used:.2g} s, past the budget of"
                           f" {budget:g} s (estimated {est['direct']:.2g} s)")
            except CertificateError as err:
                why.append(f"direct failed ({err})")
        else:
            why.append(f"direct would take ~{est['direct']:.2g} s > budget {budget:g} s"
                       if math.isfinite(est["direct"]) else
                       f"direct needs n p <= {DIRECT_LIMIT} (here {ed.size})")
        try:  # the last rung: it runs to its end, whatever the budget
            return _one(design, ed, "cascade", eta_used, notes, grid, bar.segment(1.0),
                        ("auto: cascade because " + "; ".join(why),))
        except CertificateError as err:
            if not why or not why[0].startswith("direct failed"):
                raise
            raise CertificateError(f"{why[0]}; the cascade rung failed too ({err})") from err


def certify_all(design: ObserverDesign, *, budget: float = DEFAULT_BUDGET,
                slack: float = DEFAULT_SLACK, grid: int | None = None,
                dynamics: ErrorDynamics | None = None,
                progress: bool | Callable[[float], None] = False,
                ) -> tuple[dict[str, Certificate], dict[str, str]]:
    """Every rung that fits the budget, and the reason each other one was skipped.

    Parameters
    ----------
    design : ObserverDesign
        The observer to certify (:func:`multihop.design`).
    budget : float
        Seconds allowed to each rung: one whose estimate
        (:func:`estimate_seconds`) exceeds it is skipped, one that runs past
        it is stopped at a checkpoint and skipped (no constant taken from it).
    slack : float
        Relative margin above the spectral radius, used only when the radius
        reaches ``exp(-rate T)`` (see :mod:`.rate`).
    grid : int, optional
        Grid cells per period for the sup over the time since a jump.
    dynamics : ErrorDynamics, optional
        Reuse precomputed Lemma-1 matrices.
    progress : bool or callable
        Show a progress bar on stderr (when it is a terminal); a callable
        receives the bar's fractions instead (non-decreasing, ending at 1).

    Returns
    -------
    certs : dict
        Method name -> :class:`Certificate`, tightest first.
    skipped : dict
        Method name -> why it was not run or failed.
    """
    ed = error_dynamics(design) if dynamics is None else dynamics
    eta_used, notes = choose_rate(ed, design.rate, slack)
    refusal = _stored_radius_check(ed, eta_used)
    if refusal is not None:
        raise CertificateError(refusal)
    out: dict[str, Certificate] = {}
    skipped: dict[str, str] = {}
    with _bar(progress, "certificate ladder") as bar:
        rate = -math.log(eta_used) / design.period
        todo = [r.name for r in rungs()]
        for k, m in enumerate(todo):
            step = bar.segment(1.0 / (len(todo) - k))  # an equal share of what is left
            est = estimate_seconds(ed, m, rate)
            if est > budget:
                skipped[m] = (f"estimated {est:.2g} s > budget {budget:g} s"
                              if math.isfinite(est) else
                              f"dense rung limited to n p <= {DIRECT_LIMIT}")
                step(1.0)
                continue
            try:
                out[m] = _one(design, ed, m, eta_used, notes, grid, step, budget=budget)
            except OverBudget as err:
                skipped[m] = (f"stopped after {err.used:.2g} s, past the budget of {budget:g} s"
                              f" (estimated {est:.2g} s); no constant is taken from it")
            except CertificateError as err:
                skipped[m] = str(err)
            step(1.0)
    return out, skipped


def certified_rate(design: ObserverDesign, *, slack: float = DEFAULT_SLACK,
                   dynamics: ErrorDynamics | None = None) -> float:
    """The rate the rungs certify for this design (no constants).

    Parameters
    ----------
    design : ObserverDesign
        The designed observer.
    slack : float
        Relative margin above the spectral radius, used only when the radius
        reaches ``exp(-rate T)`` (see :mod:`.rate`).
    dynamics : ErrorDynamics, optional
        Reuse precomputed Lemma-1 matrices (built only when the design's
        :attr:`~multihop.ObserverDesign.structure_residual` exceeds the
        tolerance; otherwise ``O(p)``).

    Returns
    -------
    float
        The certified rate: the requested ``design.rate`` where the design's
        spectral radius reaches it, less otherwise. :func:`certify` may lower
        it further (by a note) where rounding must be absorbed.

    Raises
    ------
    CertificateError
        The design as stored is not hop-triangular within
        :data:`~multihop.certificate.perturbation.STRUCTURE_RTOL` and its
        monodromy does not contract (or is too large to check), or it is unstable.

    Examples
    --------
    >>> from multihop import design, examples
    >>> round(certified_rate(design(examples.paper(consensus="paper"))), 4)  # defective radius
    0.9005
    """
    if dynamics is None and not design.structure_residual > STRUCTURE_RTOL:
        eta_used, _ = choose_rate(design, design.rate, slack)  # O(p): no matrices needed
        return -math.log(eta_used) / design.period
    ed = error_dynamics(design) if dynamics is None else dynamics
    eta_used, _ = choose_rate(ed, design.rate, slack)
    refusal = _stored_radius_check(ed, eta_used)
    if refusal is not None:
        raise CertificateError(refusal)
    return -math.log(eta_used) / design.period
