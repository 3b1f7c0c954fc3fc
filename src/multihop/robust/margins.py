"""Largest certifiable imperfections, each with the evidence of the worst-case search.

For every imperfection alone: the largest value whose robust certificate
reaches the *requested* rate (the nominal certified rate) and the largest that
reaches *some positive* rate, by bisection on the rate the block norms allow
(:func:`.certify.robust_rate`); and, from the search (:mod:`.search`), the
smallest value at which a schedule of the declared set violates the requested
rate or diverges: exact Floquet rates of periodic schedules (jitter, losses)
and the exact mean-square rate (Bernoulli loss, small networks). The ratio
evidence / margin measures the conservatism of the margin (``>= 1``).

A delay does not change the diagonal blocks (only the couplings), so every
delay below the period is certified: the delay margins are the supremum ``T``
of the declared set (``supremum = True``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from ..blas import one_blas_thread
from ..certificate import certified_rate
from ..errordyn import error_dynamics
from ..exceptions import CertificateError
from ..gains import ObserverDesign
from .certify import certify_robust, rate_to_certify, robust_rate
from .search import _periodic, ms_rate
from .spec import Imperfections

__all__ = ["Margin", "Margins", "margin", "margins"]

#: bisection steps per margin
STEPS = 14
#: largest M tried for max_consecutive_losses
MAX_M = 12


@dataclass(frozen=True)
class Margin:
    """One margin: certified values and the search's evidence (``None``: none / not found).

    Attributes
    ----------
    requested_rate : float or None
        Largest value whose robust certificate reaches the requested (nominal
        certified) rate.
    any_rate : float or None
        Largest value whose robust certificate reaches some positive rate.
    rate_violated_at : float or None
        Smallest value at which a schedule of the search violates the requested rate.
    diverges_at : float or None
        Smallest value at which a schedule of the search diverges.
    supremum : bool
        The value reached the end of the declared set (``jitter < T/2``,
        ``delay < T``, ``loss < 1``): every smaller value is certified.
    capped : bool
        The scan of ``M`` stopped at :data:`MAX_M` (or at the enumeration limit).
    """

    requested_rate: float | None
    any_rate: float | None
    rate_violated_at: float | None
    diverges_at: float | None
    supremum: bool = False
    capped: bool = False

    @property
    def conservatism(self) -> float | None:
        """``rate_violated_at / requested_rate`` (``>= 1``), when both exist."""
        if self.rate_violated_at is None or not self.requested_rate:
            return None
        return self.rate_violated_at / self.requested_rate


@dataclass(frozen=True)
class Margins:
    """Every margin of a design (JSON keys of ``multihop margins``).

    Attributes
    ----------
    target_rate : float
        The nominal certified rate the margins are measured against.
    jitter, delay, delay_compensated, max_consecutive_losses, loss : Margin
        One :class:`Margin` per imperfection alone.
    """

    target_rate: float
    jitter: Margin
    delay: Margin
    delay_compensated: Margin
    max_consecutive_losses: Margin
    loss: Margin

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        out: dict[str, Any] = {"target_rate": self.target_rate}
        for k in ("jitter", "delay", "delay_compensated", "max_consecutive_losses", "loss"):
            m = getattr(self, k)
            d = asdict(m)
            d["conservatism"] = m.conservatism
            out[k] = d
        return out


def _bisect(pred: Callable[[float], bool], lo: float, up: float) -> tuple[float, float]:
    """``STEPS`` bisections of ``[lo, up]`` keeping ``pred(lo)`` true and ``pred(up)`` false."""
    for _ in range(STEPS):
        mid = (lo + up) / 2
        if pred(mid):
            lo = mid
        else:
            up = mid
    return lo, up


def _largest(pred: Callable[[float], bool], hi: float) -> float | None:
    """Largest ``v`` in ``[0, hi)`` with ``pred(v)`` by bisection (``pred`` monotone)."""
    if not pred(0.0):
        return None
    if pred(hi * (1 - 1e-3)):
        return hi * (1 - 1e-3)
    return _bisect(pred, 0.0, hi)[0]


def _smallest(bad: Callable[[float], bool], lo: float, hi: float) -> float | None:
    """Smallest ``v`` in ``(lo, hi)`` with ``bad(v)`` (``None`` if not at ``hi``)."""
    top = hi * (1 - 1e-3)
    if not bad(top):
        return None
    return _bisect(lambda v: not bad(v), lo, top)[1]


def margin(design: ObserverDesign, which: str, *, evidence: bool = True) -> Margin:
    """The margin of one imperfection: ``"jitter"``, ``"delay"``, ``"delay_compensated"``,
    ``"max_consecutive_losses"`` or ``"loss"``.

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    which : str
        The imperfection.
    evidence : bool
        Also run the worst-case search (``rate_violated_at``, ``diverges_at``);
        without it those stay ``None``.

    Returns
    -------
    Margin

    Examples
    --------
    >>> from multihop import design, example_scenario
    >>> obs = design(example_scenario("paper"))
    >>> m = margin(obs, "loss", evidence=False)
    >>> 0.2 < m.any_rate < 1
    True
    """
    ed = error_dynamics(design)
    T = design.period
    target = certified_rate(design, dynamics=ed)

    def rate_of(**kw: Any) -> float:
        """The rate the robust certificate claims at these values (the certificate's own rule)."""
        try:
            return rate_to_certify(robust_rate(design, dynamics=ed, **kw), target)
        except CertificateError:
            return -math.inf

    def certifies(at_least: float, **kw: Any) -> bool:
        """The full certificate at these values reaches ``at_least``."""
        try:
            # the block certificate: certify keeps it unless the period map is better
            return certify_robust(design, dynamics=ed, period_map=False,
                                  **kw).rate >= at_least * (1 - 1e-12)
        except CertificateError:
            return False

    def confirmed(value: float | None, at_least: float, key: str) -> float | None:
        """``value`` if the full certificate there reaches ``at_least``, else a bisection on it."""
        if value is None or certifies(at_least, **{key: value}):
            return value
        lo, hi = 0.0, value
        if not certifies(at_least, **{key: lo}):
            return None
        for _ in range(8):
            mid = (lo + hi) / 2
            if certifies(at_least, **{key: mid}):
                lo = mid
            else:
                hi = mid
        return lo

    if which in ("delay", "delay_compensated"):
        comp = which == "delay_compensated"
        top = T * (1 - 1e-3)
        r = rate_of(delay=top, compensated=comp)
        req = T if r >= target else _largest(lambda v: rate_of(delay=v, compensated=comp)
                                             >= target, T)
        anyr = T if r > 0 else _largest(lambda v: rate_of(delay=v, compensated=comp) > 0, T)
        return Margin(req, anyr, None, None, supremum=r >= target)
    if which == "jitter":
        key, hi = "jitter", T / 2
    elif which == "loss":
        key, hi = "loss", 1.0
    elif which == "max_consecutive_losses":
        return _m_margin(design, rate_of, target, evidence)
    else:
        raise CertificateError(f"unknown margin {which!r}; use jitter, delay, delay_compensated,"
                               " max_consecutive_losses or loss")
    req = confirmed(_largest(lambda v: rate_of(**{key: v}) >= target, hi), target, key)
    anyr = _largest(lambda v: rate_of(**{key: v}) > 0, hi)
    end = anyr is not None and anyr >= hi * (1 - 1e-3)
    viol = div = None
    if evidence:
        if key == "jitter":
            def found(v: float) -> float:
                return _periodic(design, Imperfections(jitter=v))[0]
        else:
            def found(v: float) -> float:
                return ms_rate(design, v)
        if math.isfinite(found(0.0)):
            viol = _smallest(lambda v: found(v) < target, req or 0.0, hi)
            div = _smallest(lambda v: found(v) <= 0, anyr or 0.0, hi)
    return Margin(req, anyr, viol, div, supremum=end)


def _m_margin(design: ObserverDesign, rate_of: Callable[..., float], target: float,
              evidence: bool) -> Margin:
    req = anyr = None
    capped = False
    for M in range(MAX_M + 1):
        r = rate_of(max_consecutive_losses=M)
        if r == -math.inf and M > 0 and anyr == M - 1:
            try:
                robust_rate(design, max_consecutive_losses=M)
            except CertificateError:
                capped = True
                break
        if r >= target:
            req = M
        if r > 0:
            anyr = M
        else:
            break
    else:
        capped = True
    viol = div = None
    if evidence:
        for M in range(1, MAX_M + 1):
            d = _periodic(design, Imperfections(max_consecutive_losses=M))[0]
            if viol is None and d < target:
                viol = M
            if d <= 0:
                div = M
                break
    return Margin(req, anyr, viol, div, capped=capped)


@one_blas_thread
def margins(design: ObserverDesign, *, evidence: bool = True,
            progress: Callable[[float, str], None] | None = None) -> Margins:
    """All margins of ``design`` (see :func:`margin`).

    Parameters
    ----------
    design : ObserverDesign
        The observer design (:func:`multihop.design`).
    evidence : bool
        Also run the worst-case searches.
    progress : callable, optional
        ``progress(fraction, name)`` before each margin (``fraction`` the share
        done, non-decreasing) and ``progress(1.0, "done")`` at the end.

    Returns
    -------
    Margins
    """
    ed = error_dynamics(design)
    target = certified_rate(design, dynamics=ed)
    names = ("jitter", "delay", "delay_compensated", "max_consecutive_losses", "loss")
    done: list[Margin] = []
    for k, name in enumerate(names):
        if progress is not None:
            progress(k / len(names), name)
        done.append(margin(design, name, evidence=evidence))
    if progress is not None:
        progress(1.0, "done")
    return Margins(target, *done)
