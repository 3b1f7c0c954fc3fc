"""``certify_robust``: the ISS certificate of Theorem 1 under declared imperfections.

Steps: the diagonal ``(agent, hop)`` blocks of Lemma 1 (block triangular by
hop, so robust stability is robust stability of every diagonal block, whose
dynamics depend only on its own agent's timer and incoming messages); per
block a norm in which it contracts over the declared set
(:mod:`.contraction`); the blocks coupled through a comparison system in
weighted sup norms (:mod:`.comparison`). The certified rate is the requested
one when every block allows it, else a fraction of the largest rate the block
norms allow (said in ``notes``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from ..blas import one_blas_thread
from ..certificate import DEFAULT_BUDGET, Certificate, certified_rate
from ..certificate import certify as certify_nominal
from ..certificate.rate import DEFAULT_SLACK
from ..errordyn import ErrorDynamics, error_dynamics
from ..exceptions import CertificateError, InvalidInputError
from ..gains import ObserverDesign
from .blocks import Block, block_data
from .comparison import comparison
from .contraction import block_limit, block_model
from .framepartition import FramePartition, frame_partition
from .jitterframe import ARGUMENT as _FRAME_ARGUMENT
from .jitterframe import FrameConstants, frame_constants
from .losswords import AUTO_LIMIT as WORDS_LIMIT
from .losswords import loss_word_certificate
from .multirate import multirate_kappa
from .periodmap import AUTO_LIMIT, EXACT_LIMIT, period_constants, period_limit, period_maps
from .spec import Imperfections

__all__ = ["RobustDetails", "certify", "certify_robust", "rate_to_certify", "robust_rate"]

#: below the block norms' largest rate, the certified rate keeps this relative margin
RATE_MARGIN = 0.1
#: two certified rates closer than this (relative) count as one when choosing
RATE_TIE = 1e-6
#: most receiver components chained by the component frames (:mod:`.jittersplit`)
SPLIT_LIMIT = 24

_SPLIT_ARGUMENT = ("per decoupled component of each receiving agent, in that agent's own"
                   " event frame: exact products over its intervals in [T - eps, T + eps],"
                   " the flowing input through its exact image at each jump, components"
                   " chained along their reads (robust.jittersplit, robust.jitterframe)")

_PERIOD_ARGUMENT = ("exact period map of the synchronous exchanges (delay: sampled at kT,"
                    " applied at kT + delay; Bernoulli loss: its second-moment operator),"
                    " kappa the sup of its exact powers with a rigorous tail, gains in"
                    " L2(Omega) norms (robust.periodmap)")

_ARGUMENT = {
    "jitter": "common quadratic Lyapunov function per (agent, hop) block over every interval"
              " in [T - eps, T + eps] (gridded, rigorous between points), blocks coupled"
              " at each receiver's own jump times through weighted sup norms",
    "lossy": "per block: lifting by the renewal at each delivered message (one sender) or"
             " words of M + 1 jumps (several senders), every pattern with at most M"
             " consecutive losses per edge",
    "loss": "mean-square: per block E[F^T P F] <= rho^2 P over the independent losses of a"
            " round, blocks coupled in L2(Omega) norms (Minkowski)",
    "delay": "messages sampled `delay` before the jump: the diagonal blocks are the nominal"
             " ones, the couplings read the sender's error at the sampling time",
}


@dataclass(frozen=True)
class RobustDetails:
    """How the robust certificate was reached.

    Attributes
    ----------
    blocks : int
        Non-empty ``(agent, hop)`` blocks.
    couplings : int
        Non-zero entries of the comparison matrix.
    rate_limit : float
        The largest rate the block norms allow over the declared set.
    contraction : float
        The largest per-window contraction at the certified rate (below 1).
    conversion : float
        Largest ``sqrt(cond P_a)``.
    gamma_motion : float
        Gain of the plant-motion input ``sup_s |x(s + delay) - x(s)|``
        (uncompensated delay) or ``sup_s |x(s + delay) - expm(A delay) x(s)|``
        (compensated, non-zero only with process noise); ``0`` without delay.
    argument : str
        The proof in words.
    source : str
        The argument that gave ``kappa``: ``"blocks"`` (block norms coupled by a
        comparison system), ``"period map"`` (:mod:`multihop.robust.periodmap`;
        then ``couplings`` counts its edges and ``blocks`` is 0), ``"loss words"``
        (:mod:`multihop.robust.losswords`; ``couplings`` counts the edges), ``"event
        frame"`` (:mod:`multihop.robust.jitterframe`; then ``blocks`` counts the receivers
        and ``couplings`` the interval cells) or ``"component frames"`` (the same per
        decoupled component of each receiver, :mod:`multihop.robust.jittersplit`;
        ``blocks`` counts the components).
    sources : dict of str to str
        Per constant, the argument that gave it, where both were computed at one rate.
    """

    blocks: int
    couplings: int
    rate_limit: float
    contraction: float
    conversion: float
    gamma_motion: float
    argument: str
    source: str = "blocks"
    sources: dict[str, str] = dataclasses.field(default_factory=dict)


def _imperfections(design: ObserverDesign, jitter: float, max_consecutive_losses: int | None,
                   delay: float, compensated: bool, loss: float, clock_offset: float = 0.0,
                   start_window: float = 0.0) -> Imperfections:
    imp = Imperfections(jitter=jitter, max_consecutive_losses=max_consecutive_losses,
                        delay=delay, compensated=compensated, loss=loss,
                        clock_offset=clock_offset, start_window=start_window)
    imp.check(design.period)
    if imp.uncovered is not None:
        raise CertificateError(imp.uncovered)
    return imp


def robust_rate(design: ObserverDesign, *, jitter: float = 0.0,
                max_consecutive_losses: int | None = None, delay: float = 0.0,
                compensated: bool = False, loss: float = 0.0,
                dynamics: ErrorDynamics | None = None,
                blocks: list[Block] | None = None) -> float:
    """Largest rate the block norms certify over the declared set (``<= 0``: none).

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    jitter : float
        Every agent's every interval lies in ``[T - jitter, T + jitter]``.
    max_consecutive_losses : int, optional
        At most this many consecutive losses on every edge (worst case).
    delay : float
        Messages are applied ``delay`` after they are sampled.
    compensated : bool
        Time-stamp compensation of the delay (``expm(A delay)`` at the receiver).
    loss : float
        Independent loss probability (mean-square certificate).
    dynamics : ErrorDynamics, optional
        Precomputed Lemma-1 matrices.
    blocks : list of Block, optional
        Precomputed per-``(agent, hop)`` blocks (:func:`multihop.robust.blocks.block_data`).

    Returns
    -------
    float

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> robust_rate(obs, jitter=0.02) > 0.5
    True
    """
    imp = _imperfections(design, jitter, max_consecutive_losses, delay, compensated, loss)
    ed = error_dynamics(design) if dynamics is None else dynamics
    blks = block_data(ed, imp.delay, imp.compensated) if blocks is None else blocks
    target = certified_rate(design, dynamics=ed)
    return min((block_limit(b, imp, design.period, target) for b in blks), default=math.inf)


def rate_to_certify(limit: float, target: float) -> float:
    """The rate the robust certificate claims when its block norms allow rates below ``limit``.

    ``target`` itself when ``limit > target``, else ``limit (1 -
    RATE_MARGIN)`` (norms that barely contract give huge constants), ``-inf``
    when ``limit <= 0``. The one rule shared by :func:`certify_robust` and
    :func:`multihop.robust.margins` (:func:`certify_robust` also falls back to
    ``limit (1 - RATE_MARGIN)`` when the block norms at ``target`` itself fail,
    and the margins confirm their values on the full certificate).

    Examples
    --------
    >>> rate_to_certify(1.2, 1.0), rate_to_certify(1.0, 1.0)
    (1.0, 0.9)
    """
    if not limit > 0:
        return -math.inf
    if limit > target:
        return target
    return limit * (1 - RATE_MARGIN)


@one_blas_thread
def certify_robust(
    design: ObserverDesign,
    *,
    jitter: float = 0.0,
    max_consecutive_losses: int | None = None,
    delay: float = 0.0,
    compensated: bool = False,
    loss: float = 0.0,
    rate: float | None = None,
    grid: int = 64,
    dynamics: ErrorDynamics | None = None,
    clock_offset: float = 0.0,
    start_window: float = 0.0,
    period_map: bool | None = None,
) -> Certificate:
    """ISS certificate valid for every schedule and loss pattern of the declared set.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    jitter : float
        Every agent's every interval lies in ``[T - jitter, T + jitter]``.
    max_consecutive_losses : int, optional
        At most this many consecutive losses on every edge (worst case).
    delay : float
        Messages are applied ``delay`` after they are sampled.
    compensated : bool
        Time-stamp compensation of the delay (``expm(A delay)`` at the receiver).
    loss : float
        Independent loss probability: a mean-square certificate
        ``E|e(t)|^2 <= (kappa e^{-rate t} |e(0)| + ...)^2``.
    rate : float, optional
        Rate to certify; default the nominal certified rate, lowered (with a
        note) when the declared set does not allow it.
    grid : int
        Grid cells for the sups over the time since a jump.
    dynamics : ErrorDynamics, optional
        Precomputed Lemma-1 matrices.
    clock_offset, start_window : float
        Constant clock offsets within ``[-clock_offset, clock_offset]`` and
        timer starts within ``[0, start_window]``: covered by the jitter
        certificate when ``clock_offset + start_window <= jitter``
        (:attr:`Imperfections.uncovered`), refused with one line otherwise.
    period_map : bool, optional
        Also try the exact period-map certificate (:mod:`multihop.robust.periodmap`)
        where it applies (no jitter, no worst-case losses, delay or Bernoulli loss),
        and keep the better one: the higher rate, then the smaller ``kappa``
        (``details.source`` says which). Default (``None``): where the error has at
        most :data:`~multihop.robust.periodmap.AUTO_LIMIT` states (its cost grows like
        the cube of the states; a note says when it was not tried); ``True``: up to
        :data:`~multihop.robust.periodmap.EXACT_LIMIT` states; ``False``: never.
        Worst-case losses alone (no jitter, no delay): the same for the products of
        that map over the loss words (:mod:`multihop.robust.losswords`, up to its
        :data:`~multihop.robust.losswords.AUTO_LIMIT` unasked). Jitter alone is also
        certified in each receiver's event frame (:mod:`multihop.robust.jitterframe`)
        where the firing order cannot matter (also per decoupled component of each
        receiver, :mod:`multihop.robust.jittersplit`, where some receiver splits: the
        smaller ``kappa`` of the two frames), and the better one kept the same way;
        ``period_map=False`` turns that off too (the block certificate alone).

    Returns
    -------
    Certificate
        ``method = "robust"`` (nominal network: :func:`multihop.certify`),
        ``kind`` ``"worst-case"`` or ``"mean-square"``, ``covers`` the declared
        values; with delay, ``details.gamma_motion`` multiplies the plant
        motion (the bound gains ``gamma_motion sup_s |x(s + delay) - x(s)|``).

    Raises
    ------
    CertificateError
        No positive rate (or not ``rate``) can be certified over the declared set.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> c = certify_robust(obs, jitter=0.02)
    >>> c.kind, c.covers, c.rate > 0
    ('worst-case', {'jitter': 0.02}, True)
    >>> certify_robust(obs, loss=0.2).kind
    'mean-square'
    """
    t0 = time.perf_counter()
    imp = _imperfections(design, jitter, max_consecutive_losses, delay, compensated, loss,
                         clock_offset, start_window)
    ed = error_dynamics(design) if dynamics is None else dynamics
    if imp.nominal:
        cert = certify_nominal(design, dynamics=ed)
        return dataclasses.replace(cert, covers=imp.covers) if imp.covers else cert
    frame = None if period_map is False else _frame_certificate(design, imp, ed, rate, t0)
    if isinstance(frame, Certificate):
        try:
            blk = _block_certificate(design, imp, ed, rate, grid, t0)
        except CertificateError:
            return frame
        return _split_note(_choose(blk, _block_limit(frame, blk)), frame)
    block: Certificate | None = None
    use_map = period_map is not False and _period_map_applies(imp, ed, period_map)
    words = period_map is not False and _loss_words_apply(imp, ed, period_map)
    try:
        block = _block_certificate(design, imp, ed, rate, grid, t0)
    except CertificateError as err:
        if not (use_map or words):
            raise
        failed: CertificateError | None = err
    else:
        failed = None
    period = _period_certificate(design, imp, ed, rate, t0) if use_map else (
        _words_certificate(design, imp, ed, rate, block, t0) if words else None)
    if not isinstance(period, Certificate):      # None, or a note: its bounds overflowed
        if block is None:
            assert failed is not None
            raise failed
        if isinstance(period, str):
            return dataclasses.replace(block, notes=(*block.notes, period))
        if period_map is None and _period_map_applies(imp, ed, True) and not use_map:
            note = (f"the exact period map was not tried: {ed.size} error states >"
                    f" {AUTO_LIMIT} (its cost grows like their cube); period_map=True tries"
                    f" it up to {EXACT_LIMIT}")
            return dataclasses.replace(block, notes=(*block.notes, note))
        if period_map is None and _loss_words_apply(imp, ed, True) and not words:
            note = (f"the loss-word certificate was not tried: {ed.size} error states >"
                    f" {WORDS_LIMIT}; period_map=True tries it up to {EXACT_LIMIT}")
            return dataclasses.replace(block, notes=(*block.notes, note))
        if frame is None:
            return block
        # the event frame failed at the requested rate: compared at the block one's
        again = _frame_certificate(design, imp, ed, block.rate, t0) \
            if rate is None and "failed" in frame else frame
        if isinstance(again, Certificate):
            return _choose(block, _block_limit(dataclasses.replace(again, notes=(
                *again.notes, f"compared at the block certificate's rate: {frame}")), block))
        return dataclasses.replace(block, notes=(*block.notes, frame))
    return _choose(block, period)


def _robust(design: ObserverDesign, ed: ErrorDynamics, imp: Imperfections, rate: float,
            kappa: float, gamma_c: float, gamma_d: float, det: RobustDetails,
            notes: Sequence[str], t0: float) -> Certificate:
    """The one constructor of a robust certificate, whichever argument gave its constants:
    ``covers`` is the declared set, ``seconds`` counts from ``t0``."""
    return Certificate(method="robust", rate=rate, requested_rate=design.rate, eta=ed.eta,
                       eta_used=math.exp(-rate * design.period), kappa=kappa,
                       gamma_c=gamma_c, gamma_d=gamma_d,
                       details=det,  # type: ignore[arg-type]
                       notes=tuple(notes), kind=imp.kind, covers=imp.covers,
                       seconds=time.perf_counter() - t0)


def _offset_notes(imp: Imperfections) -> list[str]:
    """The note of a covered clock offset or start window (none without)."""
    if not (imp.clock_offset or imp.start_window):
        return []
    return [f"clock offsets <= {imp.clock_offset:g} and starts within {imp.start_window:g}"
            f" are covered: they only move each agent's first exchange, within the declared"
            f" jitter {imp.jitter:g}"]


def _block_limit(frame: Certificate, block: Certificate) -> Certificate:
    """``details.rate_limit`` keeps its meaning (what the block norms allow) where both ran."""
    fd = cast(RobustDetails, frame.details)
    lim = max(cast(RobustDetails, block.details).rate_limit, fd.rate_limit)
    return dataclasses.replace(frame, details=dataclasses.replace(  # type: ignore[arg-type]
        fd, rate_limit=lim))


def _frame_certificate(design: ObserverDesign, imp: Imperfections, ed: ErrorDynamics,
                       rate: float | None, t0: float) -> Certificate | str | None:
    """Jitter alone in the receivers' event frames (:mod:`.jitterframe`): the certificate,
    a note saying why not (the route refused), or ``None`` (not jitter alone)."""
    if not (imp.jitter > 0 and not imp.lossy and imp.delay == 0 and imp.loss == 0):
        return None
    fp = frame_partition(ed)
    target = certified_rate(design, dynamics=ed) if rate is None else float(rate)
    split = _split_constants(ed, imp, target, fp)
    if not fp.applies and not isinstance(split, FrameConstants):
        return f"the event-frame route (robust.jitterframe) does not apply: {fp.reason}"
    fc: FrameConstants | str = \
        f"the event-frame route (robust.jitterframe) does not apply: {fp.reason}"
    if fp.applies:
        try:
            fc = frame_constants(ed, imp.jitter, target)
        except CertificateError as err:
            fc = f"the event-frame route (robust.jitterframe) failed: {err}"
        except (ArithmeticError, np.linalg.LinAlgError) as err:  # the block one stays
            fc = (f"the event-frame route (robust.jitterframe) failed: its bounds overflowed"
                  f" ({type(err).__name__}: {err})")
    notes, arg, source = [f"robust ({imp.kind}): {_FRAME_ARGUMENT}"], _FRAME_ARGUMENT, \
        "event frame"
    if isinstance(split, FrameConstants) and (isinstance(fc, str) or split.kappa < fc.kappa):
        if isinstance(fc, FrameConstants):   # one rate, one quantity: each gain the smaller
            split = dataclasses.replace(split, gamma_c=min(split.gamma_c, fc.gamma_c),
                                        gamma_d=min(split.gamma_d, fc.gamma_d))
        notes = [f"robust ({imp.kind}): {_SPLIT_ARGUMENT}"]
        if isinstance(fc, str):   # why the agents' own frames gave nothing
            notes.append(fc)
        fc, arg, source = split, _SPLIT_ARGUMENT, "component frames"
    elif isinstance(split, str):
        notes.append(split)
    if isinstance(fc, str):
        return fc
    notes += _offset_notes(imp)
    det = RobustDetails(fc.receivers, fc.cells, fc.limit, fc.contraction, 1.0, 0.0,
                        arg, source=source)
    return _robust(design, ed, imp, fc.rate, fc.kappa, fc.gamma_c, fc.gamma_d, det, notes, t0)


def _split_note(cert: Certificate, frame: Certificate) -> Certificate:
    """Why the component frames did not give the event frame's constants, kept where
    the block certificate won."""
    extra = tuple(n for n in frame.notes if n.startswith("the component frames")
                  and n not in cert.notes)
    return dataclasses.replace(cert, notes=(*cert.notes, *extra)) if extra else cert


def _split_constants(ed: ErrorDynamics, imp: Imperfections, target: float,
                     coarse: FramePartition) -> FrameConstants | str | None:
    """The event frames of the receivers' decoupled components (:mod:`.jittersplit`):
    ``None`` where no receiver splits (the same certificate), a note where the finer
    route fails or is too large (:data:`SPLIT_LIMIT` components)."""
    fp = frame_partition(ed, components=True)
    if len(fp.jumping) == len(coarse.jumping):
        return None
    if not fp.applies:
        return f"the component frames (robust.jittersplit) do not apply: {fp.reason}"
    if len(fp.jumping) > SPLIT_LIMIT:
        return (f"the component frames (robust.jittersplit) were not tried:"
                f" {len(fp.jumping)} components > {SPLIT_LIMIT}")
    try:
        return frame_constants(ed, imp.jitter, target, components=True)
    except CertificateError as err:
        return f"the component frames (robust.jittersplit) failed: {err}"
    except (ArithmeticError, np.linalg.LinAlgError) as err:
        return (f"the component frames (robust.jittersplit) failed: its bounds overflowed"
                f" ({type(err).__name__}: {err})")


def _loss_words_apply(imp: Imperfections, ed: ErrorDynamics, asked: bool | None) -> bool:
    """Worst-case losses alone (synchronous exchanges, no delay), small enough."""
    return imp.lossy and imp.jitter == 0 and imp.delay == 0 and \
        ed.size <= (EXACT_LIMIT if asked else WORDS_LIMIT)


def _words_certificate(design: ObserverDesign, imp: Imperfections, ed: ErrorDynamics,
                       rate: float | None, block: Certificate | None, t0: float
                       ) -> Certificate | str | None:
    """:func:`.losswords.loss_word_certificate` at the rate the rule compares, as details
    (a note where its bounds overflowed, ``None`` where it does not beat the block one)."""
    target = certified_rate(design, dynamics=ed) if rate is None else float(rate)
    try:
        out = loss_word_certificate(ed, imp.max_consecutive_losses or 0, target, rate is None,
                                    None if block is None else block.rate)
    except (ArithmeticError, np.linalg.LinAlgError) as err:  # the block certificate stays
        return (f"the loss-word route (robust.losswords) failed: its bounds overflowed"
                f" ({type(err).__name__}: {err})")
    if out is None:
        return None
    c, notes = out
    # rate_limit stays the block norms' (exact per block): the words are tried at their rate
    lim = c.rate_limit if block is None else cast(RobustDetails, block.details).rate_limit
    det = RobustDetails(c.blocks, c.edges, lim, math.exp(-c.rate * design.period), 1.0, 0.0,
                        notes[0], source="loss words")
    return _robust(design, ed, imp, c.rate, c.kappa, c.gamma_c, c.gamma_d, det,
                   (f"robust ({imp.kind}): {notes[0]}", *notes[1:]), t0)


def _period_map_applies(imp: Imperfections, ed: ErrorDynamics, asked: bool | None) -> bool:
    """Synchronous exchanges (no jitter, no worst-case losses) with delay or loss, small."""
    limit = EXACT_LIMIT if asked else AUTO_LIMIT
    return imp.jitter == 0 and not imp.lossy and (imp.delay > 0 or imp.loss > 0) \
        and ed.size <= limit


def _period_certificate(design: ObserverDesign, imp: Imperfections, ed: ErrorDynamics,
                        rate: float | None, t0: float) -> Certificate | None:
    """The exact period-map certificate (:mod:`.periodmap`), or ``None`` where it fails."""
    target = certified_rate(design, dynamics=ed) if rate is None else float(rate)
    try:
        nominal_gc: float | None = certify_nominal(design, dynamics=ed).gamma_c
    except CertificateError:
        nominal_gc = None
    try:
        pm = period_maps(ed, imp.delay, imp.compensated, imp.loss)
        lim = period_limit(pm)
        if rate is not None and not lim > rate:
            return None
        use = target if rate is not None else rate_to_certify(lim, target)
        if not use > 0:
            return None
        try:
            pc = period_constants(pm, use, nominal_gamma_c=nominal_gc)
        except CertificateError:
            if rate is not None or use < target:
                return None
            use = lim * (1 - RATE_MARGIN)
            pc = period_constants(pm, use, nominal_gamma_c=nominal_gc)
    except CertificateError:
        return None
    notes = [f"robust ({imp.kind}): {_PERIOD_ARGUMENT}"]
    if use < target:
        notes.append(f"rate lowered from {target:.6g} to {use:.6g}: the (mean-square)"
                     f" period map decays at rate {lim:.6g}")
    if imp.delay > 0:
        notes.append(_motion_note(imp))
    det = RobustDetails(0, len(pm.Z), lim, math.exp(-use * design.period), 1.0,
                        pc.gamma_motion if imp.delay > 0 else 0.0, _PERIOD_ARGUMENT,
                        source="period map")
    return _robust(design, ed, imp, use, pc.kappa, pc.gamma_c, pc.gamma_d, det, notes, t0)


def _choose(block: Certificate | None, period: Certificate) -> Certificate:
    """The rule: the higher rate first, then the smaller ``kappa``; at one rate every gain
    is the smaller of the two (each bounds its own part of the linear response)."""
    # rates within RATE_TIE are one rate (the block limit and the exact one differ by
    # rounding where both reach the true limit)
    if block is None or period.rate > block.rate * (1 + RATE_TIE):
        return period
    if block.rate > period.rate * (1 + RATE_TIE):
        return block
    win, other = (period, block) if period.kappa <= block.kappa else (block, period)
    gains = {k: min(getattr(win, k), getattr(other, k)) for k in ("gamma_c", "gamma_d")}
    dw = cast(RobustDetails, win.details)
    do = cast(RobustDetails, other.details)
    src = {"kappa": dw.source}
    src.update({k: dw.source if getattr(win, k) <= getattr(other, k) else do.source
                for k in ("gamma_c", "gamma_d")})
    gm = min(dw.gamma_motion, do.gamma_motion)
    src["gamma_motion"] = dw.source if dw.gamma_motion <= do.gamma_motion else do.source
    det = dataclasses.replace(dw, gamma_motion=gm, sources=src)
    note = ("constants: " + ", ".join(f"{k} from the {v}" for k, v in src.items())
            + " (rule: the higher rate, then the smaller kappa; each gain the smaller)")
    return dataclasses.replace(win, details=det, notes=(*win.notes, note),  # type: ignore
                               seconds=max(win.seconds, other.seconds), **gains)


def _motion_note(imp: Imperfections) -> str:
    return ("with delay, add gamma_motion * sup_s |x(s + delay) - x(s)|"
            + (" (compensated: x(s + delay) - expm(A delay) x(s), zero without"
               " process noise)" if imp.compensated else "") + " to the bound")


def _block_certificate(design: ObserverDesign, imp: Imperfections, ed: ErrorDynamics,
                       rate: float | None, grid: int, t0: float) -> Certificate:
    """The block certificate (:mod:`.contraction`, :mod:`.comparison`, :mod:`.multirate`)."""
    T = design.period
    blks = block_data(ed, imp.delay, imp.compensated)
    target = certified_rate(design, dynamics=ed) if rate is None else float(rate)
    limits = [block_limit(b, imp, T, target) for b in blks]
    lim = min(limits, default=math.inf)
    what = ", ".join(f"{k} = {v}" for k, v in imp.covers.items())
    if not lim > 0:
        worst = blks[limits.index(lim)]
        raise CertificateError(
            f"no positive rate can be certified with {what}: agent {worst.name!r}, hop"
            f" {worst.hop} has no block norm that contracts over the declared set")
    notes = [f"robust ({imp.kind}): {_argument(imp)}"]
    notes += _offset_notes(imp)
    if rate is not None and not lim > rate:
        raise CertificateError(f"rate {rate:g} cannot be certified with {what}: the block"
                               f" norms allow rates below {lim:.6g}")
    use = target if rate is not None else rate_to_certify(lim, target)
    try:
        models, cw, c0 = _comparisons(blks, imp, T, use, grid)
    except CertificateError:
        if rate is not None or use < target:
            raise
        use = lim * (1 - RATE_MARGIN)  # the requested rate is too close to the norms' limit
        models, cw, c0 = _comparisons(blks, imp, T, use, grid)
    if use < target:
        notes.append(f"rate lowered from {target:.6g} to {use:.6g}: over the declared set the"
                     f" block norms allow rates below {lim:.6g}")
    kappa = min(cw.kappa, multirate_kappa(blks, imp, T, use, limits, grid))
    if imp.delay > 0:
        notes.append(_motion_note(imp))
    det = RobustDetails(len(blks), cw.couplings, lim, max(m.rho for m in models),
                        max(m.cond for m in models),
                        c0.gamma_motion if imp.delay > 0 else 0.0, _argument(imp))
    return _robust(design, ed, imp, use, kappa, c0.gamma_c, c0.gamma_d, det, notes, t0)


def _comparisons(blks: list[Block], imp: Imperfections, T: float, use: float, grid: int
                 ) -> tuple[list[Any], Any, Any]:
    """Block norms at ``use`` and their comparison; and at 0 for the disturbance gains."""
    models = [block_model(b, imp, T, use) for b in blks]
    models0 = [block_model(b, imp, T, 0.0, target=use) for b in blks]
    return (models, comparison(blks, models, imp, T, use, grid),
            comparison(blks, models0, imp, T, 0.0, grid))


def _argument(imp: Imperfections) -> str:
    parts = []
    if imp.jitter > 0:
        parts.append(_ARGUMENT["jitter"])
    if imp.lossy:
        parts.append(_ARGUMENT["lossy"])
    if imp.loss > 0:
        parts.append(_ARGUMENT["loss"])
    if imp.delay > 0:
        parts.append(_ARGUMENT["delay"])
    return "; ".join(parts) or "nominal blocks through the comparison system"


def certify(
    design: ObserverDesign,
    *,
    method: str = "auto",
    budget: float = DEFAULT_BUDGET,
    slack: float = DEFAULT_SLACK,
    grid: int | None = None,
    dynamics: ErrorDynamics | None = None,
    progress: bool = False,
    jitter: float = 0.0,
    max_consecutive_losses: int | None = None,
    delay: float = 0.0,
    compensated: bool = False,
    loss: float = 0.0,
    clock_offset: float = 0.0,
    start_window: float = 0.0,
    imperfections: Imperfections | None = None,
) -> Certificate:
    """ISS certificate (Theorem 1) of a designed observer, under declared imperfections.

    Without imperfections: the nominal certificate ladder
    (:func:`multihop.certificate.certify`, which this builds on). With any of
    them: :func:`certify_robust` (``method``, ``budget``, ``slack`` and
    ``progress`` then unused).

    Parameters
    ----------
    design : ObserverDesign
        The observer to certify (:func:`multihop.design`).
    method : {"auto", "direct", "cascade", "lyapunov", "paper"}
        Rung of the nominal ladder (``"auto"``: the tightest that fits ``budget``).
    budget : float
        Seconds allowed to ``"auto"``.
    slack : float
        Relative margin above the spectral radius when it reaches ``exp(-rate T)``.
    grid : int, optional
        Grid cells per period for the sup over the time since a jump.
    dynamics : ErrorDynamics, optional
        Reuse precomputed Lemma-1 matrices.
    progress : bool
        Show a progress bar on stderr (when it is a terminal).
    jitter, max_consecutive_losses, delay, compensated, loss, clock_offset, start_window
        Declared network imperfections, one by one.
    imperfections : Imperfections, optional
        The same as one value (then the keywords above must be left out); it
        becomes the certificate's ``covers``.

    Returns
    -------
    Certificate
        ``covers`` lists the declared imperfections.

    Raises
    ------
    CertificateError
        The rung or the declared set cannot be certified.

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> certify(obs).method, certify(obs, jitter=0.02).method
    ('direct', 'robust')
    >>> certify(obs, imperfections=Imperfections(jitter=0.02)).covers
    {'jitter': 0.02}
    """
    if imperfections is not None:
        if (jitter or max_consecutive_losses is not None or delay or loss or clock_offset
                or start_window or compensated):
            raise InvalidInputError("give the imperfections either as `imperfections=` or as"
                                    " keywords, not both", "imperfections")
        imp = imperfections
        jitter, max_consecutive_losses, delay = imp.jitter, imp.max_consecutive_losses, imp.delay
        compensated, loss = imp.compensated, imp.loss
        clock_offset, start_window = imp.clock_offset, imp.start_window
    if (jitter or max_consecutive_losses is not None or delay or loss or clock_offset
            or start_window):
        return certify_robust(design, jitter=jitter, max_consecutive_losses=max_consecutive_losses,
                              delay=delay, compensated=compensated, loss=loss,
                              grid=grid or 64, dynamics=dynamics, clock_offset=clock_offset,
                              start_window=start_window)
    cert = certify_nominal(design, method=method, budget=budget, slack=slack, grid=grid,
                           dynamics=dynamics, progress=progress)
    return _with_input_gain(design, cert, dynamics)


def _with_input_gain(design: ObserverDesign, cert: Certificate,
                     dynamics: ErrorDynamics | None) -> Certificate:
    """Add ``gamma_u`` where some agent does not know some input (nominal network)."""
    sc = design.scenario
    q = sc.plant.ninputs
    if not q or not np.any(sc.plant.B) or all(a.knows(q).all() for a in sc.agents):
        return cert
    from ..unknown_inputs import input_gain

    try:
        gain = input_gain(design, dynamics=dynamics, rate=cert.rate)
    except CertificateError as err:
        return dataclasses.replace(cert, notes=(*cert.notes, f"gamma_u not certified: {err}"))
    return dataclasses.replace(
        cert, gamma_u=gain.gamma_u,
        notes=(*cert.notes, "gamma_u bounds the inputs some agents do not know"
               f" ({', '.join(f'{k}: {list(v)}' for k, v in gain.unknown.items())}):"
               " add gamma_u ||u||inf to the bound"))
