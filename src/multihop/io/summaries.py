"""Plain-data summaries of results, shared by the CLI's tables and its JSON output."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..certificate import Certificate
from ..decomposition import Decomposition
from ..gains import ObserverDesign

__all__ = ["certificate_report", "decomposition_report", "design_report", "dumps_json",
           "fmt_eigs", "json_safe"]


def _num(x: float) -> float | None:
    """A finite float, or ``None`` (JSON ``null``) for an infinite or undefined value."""
    return float(x) if math.isfinite(x) else None


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays made plain, and non-finite floats made ``None``.

    JSON has no infinity: ``null`` stands for an unbounded value (a best rate
    or margin of ``inf``) as well as an undefined one.

    Examples
    --------
    >>> json_safe({"a": float("inf"), "b": [np.float64(1.5), np.int64(2)], "c": (1,)})
    {'a': None, 'b': [1.5, 2], 'c': [1]}
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float):
        return _num(obj)
    return obj


def dumps_json(obj: Any) -> str:
    """Strict JSON text of ``obj`` (:func:`json_safe`; never ``Infinity`` or ``NaN``).

    Examples
    --------
    >>> dumps_json({"best_rate": float("inf")})
    '{\\n "best_rate": null\\n}'
    """
    import json

    return json.dumps(json_safe(obj), indent=1, allow_nan=False, ensure_ascii=False)


def fmt_eigs(eigs: Any) -> str:
    """Eigenvalues as short text, conjugate pairs written once as ``a±bj``."""
    out = []
    for z in eigs:
        z = complex(z)
        if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
            out.append(f"{z.real:.4g}")
        elif z.imag > 0:
            out.append(f"{z.real:.4g}±{z.imag:.4g}j")
    return ", ".join(out) if out else "-"


def decomposition_report(dec: Decomposition) -> dict[str, Any]:
    """Per-agent hops, W dimensions, leftover eigenvalues, margins, best rate."""
    agents = []
    for ag in dec.agents:
        agents.append({
            "name": ag.name,
            "hops": ag.hops,
            "dims": list(ag.dims),
            "observable_dims": list(ag.observable_dims),
            "unobservable_eigenvalues": [[float(z.real), float(z.imag)]
                                         for z in ag.unobservable_eigenvalues],
            "margin": _num(ag.margin),
            "min_gap": _num(min((d.gap for d in ag.decisions), default=math.inf)),
        })
    return {"scenario": dec.scenario.name, "n": dec.scenario.n, "p": dec.scenario.p,
            "rate": dec.rate, "best_rate": _num(dec.best_rate), "agents": agents}


def design_report(obs: ObserverDesign) -> dict[str, Any]:
    """Achieved abscissae / radii and the Property 1 checks."""
    return {
        "local_abscissa": [_num(x) for x in obs.local_abscissa],
        "consensus_radius": [[_num(x) for x in row] for row in obs.consensus_radius],
        "property1": obs.property1(),
        "targets": dataclasses.asdict(obs.targets),
        "notes": list(obs.notes),
        "max_gain_norm": _num(max(
            [float(np.linalg.norm(g.gain, 2)) for row in obs.N for g in row if g.gain.size]
            or [0.0])),
    }


def certificate_report(cert: Certificate) -> dict[str, Any]:
    """The certificate's scalars (``rate``, ``eta``, ``kappa``, ``gamma_c``, ``gamma_d``,
    ``method``, ``kind``, ``covers``, ``details`` ...), JSON-ready."""
    return cert.as_dict()
