"""Does a certificate bound a run with these simulation settings? The one rule.

A certificate covers the network imperfections it declares (``covers``: ``{}``
for the paper's nominal network). A run is covered when its
``[simulation.timing]`` lies in that set: its jitter at most the covered one,
the same delay (and only where the plant-motion term the delay adds is not
needed: a compensated certificate, or no delay), no Bernoulli loss (random
losses have unbounded loss runs: no worst-case bound holds for one run), no
dropout. A mean-square certificate bounds ``E|e|^2``, not a single run.

:meth:`multihop.Certificate.coverage_gaps` and
:meth:`~multihop.Certificate.applies_to` use this; so do the figures
(:mod:`multihop.plotting.errors`), the sweeps' plots and
:func:`multihop.scope.uncertified` (the nominal certificate's gaps).
"""

from __future__ import annotations

from typing import Any

__all__ = ["coverage_gaps"]

#: values closer than this count as equal (seconds, probabilities)
TOL = 1e-12


def coverage_gaps(simulation: Any, covers: dict[str, Any] | None = None,
                  kind: str = "worst-case") -> tuple[str, ...]:
    """Short phrases saying what of ``simulation`` a certificate does not cover (empty: all).

    Parameters
    ----------
    simulation : SimulationSpec or None
        The run's settings (``timing.jitter``, ``timing.delay``, ``timing.loss``,
        ``dropout``); ``None`` counts as the nominal case.
    covers : dict, optional
        The certificate's declared imperfections (``Certificate.covers``; default
        the nominal network).
    kind : str
        ``"worst-case"`` or ``"mean-square"``.

    Returns
    -------
    tuple of str

    Examples
    --------
    >>> from types import SimpleNamespace as NS
    >>> run = NS(timing=NS(jitter=0.01, delay=0.0, loss=0.1), dropout=())
    >>> coverage_gaps(run)
    ('jitter 0.01 s', 'loss 0.1')
    >>> coverage_gaps(run, {"jitter": 0.02})
    ('loss 0.1',)
    >>> coverage_gaps(None)
    ()
    """
    if simulation is None:
        return ()
    if kind == "mean-square":
        return ("a mean-square certificate bounds E|e|^2, not a single run",)
    cov = dict(covers or {})
    tm = simulation.timing
    out: list[str] = []
    jit = float(cov.get("jitter", 0.0))
    if tm.jitter > jit + TOL:
        out.append(f"jitter {tm.jitter:g} s" + (f" (covered: {jit:g} s)" if jit else ""))
    dl = float(cov.get("delay", 0.0))
    if abs(tm.delay - dl) > TOL:
        out.append(f"delay {tm.delay:g} s" + (f" (covered: {dl:g} s)" if dl else ""))
    elif tm.delay > 0:
        out.append(f"delay {tm.delay:g} s: the run's delay is not compensated"
                   if cov.get("compensated") else
                   f"delay {tm.delay:g} s adds the plant-motion term (not drawn)")
    if tm.loss > 0:
        out.append(f"loss {tm.loss:g}" + (" (Bernoulli: unbounded loss runs)"
                                          if cov.get("max_consecutive_losses") else ""))
    if getattr(simulation, "dropout", ()):
        out.append("dropout")
    return tuple(out)
