"""Plain-data summaries of results, shared by the CLI's tables and its JSON output.

JSON has no infinity. An infinite value is written as the string ``"inf"``
(or ``"-inf"``): an unbounded best rate, a margin, a continuous bit rate.
``null`` means missing or undefined (not applicable, not found, NaN). A
reader gets the number back with ``float(v)`` for either string.
"""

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


def _num(x: float) -> float | str | None:
    """A finite float; ``"inf"`` / ``"-inf"`` for an infinite one; ``None`` for NaN."""
    x = float(x)
    if math.isfinite(x):
        return x
    if math.isnan(x):
        return None
    return "inf" if x > 0 else "-inf"


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays made plain, and non-finite floats spelled out.

    JSON has no infinity: an infinite value becomes the string ``"inf"`` (or
    ``"-inf"``), an undefined one (NaN) ``None`` (``null``).

    Examples
    --------
    >>> json_safe({"a": float("inf"), "b": [np.float64(1.5), np.int64(2)], "c": (1,),
    ...            "d": float("nan"), "e": -np.inf})
    {'a': 'inf', 'b': [1.5, 2], 'c': [1], 'd': None, 'e': '-inf'}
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
    >>> dumps_json({"best_rate": float("inf"), "fit": float("nan")})
    '{\\n "best_rate": "inf",\\n "fit": null\\n}'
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
    ``method``, ``kind``, ``covers``, ``details`` ...), JSON-ready.

    An infinite value is ``"inf"`` (:func:`json_safe`), a missing one ``None``;
    ``seconds`` (taken) and ``estimated_seconds`` (the cost model's) sit side
    by side.

    Examples
    --------
    >>> from multihop import certify, design, examples
    >>> rep = certificate_report(certify(design(examples.paper())))
    >>> rep["method"], rep["seconds"] > 0, rep["estimated_seconds"] > 0
    ('direct', True, True)
    """
    out = cert.as_dict()  # infinite values are None there: put them back, spelled "inf"
    for f in dataclasses.fields(cert):
        v = getattr(cert, f.name)
        if isinstance(v, float) and math.isinf(v):
            out[f.name] = _num(v)
    for k, v in dataclasses.asdict(cert.details).items():
        if isinstance(v, float) and math.isinf(v) and k in out["details"]:
            out["details"][k] = _num(v)
    return json_safe(out)

