"""One agent's observer as a file, for a target outside Python (``multihop export``).

Layout (format ``multihop-agent-1``)
------------------------------------
JSON (``.json``): one object; matrices are lists of rows.

=====================  ==============================================================
key                    content
=====================  ==============================================================
``format``             ``"multihop-agent-1"``
``agent``, ``index``   the agent's name and position in the scenario
``scenario``           the scenario's name; ``fingerprint``: what the design was made
                       for (:func:`multihop.io.design_fingerprint`)
``n, m, q``            states, outputs of this agent, plant inputs
``states``, ``units``  state names (and units, or ``null``)
``period``             exchange period ``T`` (s)
``first_exchange``     time of the first exchange, ``T - timer0`` (s); then every ``T``
``flow``               ``A`` (n x n), ``B`` (n x q: the plant's ``B``, columns of the
                       inputs this agent does not know zero), ``C`` (m x n), ``L``
                       (n x m), ``A_obs = A - L C``:
                       ``dxhat/dt = A_obs xhat + L y + B u``
``discrete``           ``dt`` and ``Ad, By, Bu``: ``xhat <- Ad xhat + By y + Bu u``
                       with ``y, u`` held over ``dt`` (exact zero-order hold)
``receives``           per in-neighbour: ``from``, ``hops``, ``projection`` ``P``
                       (k x n), ``weights`` ``M`` (n x k), ``gain`` ``G = M P``; at each
                       exchange ``xhat <- xhat + sum M (msg - P xhat)`` over the
                       messages received (``msg = P xhat_sender``)
``sends``              per out-neighbour: ``to``, ``hops``, ``projection`` ``P``: send
                       ``P xhat`` (just before the own jump)
=====================  ==============================================================

NPZ (``.npz``): the same content flattened: arrays ``flow_A``, ``flow_B``,
``flow_C``, ``flow_L``, ``flow_A_obs``, ``discrete_Ad``, ``discrete_By``,
``discrete_Bu``, ``receives_{k}_projection`` / ``_weights`` / ``_gain`` /
``_hops`` and ``sends_{k}_projection`` / ``_hops`` (``k`` in the order of
``receives`` / ``sends``), and ``meta``: the JSON text of everything else
(names, scalars, the peers of ``receives`` and ``sends``).
:func:`load_agent` reads either back into the JSON structure with arrays.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..agent_observer import AgentObserver
from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from .design import design_fingerprint
from .files import atomic_write

__all__ = ["AGENT_FORMAT", "EXPORT_FORMATS", "agent_to_dict", "load_agent", "save_agent"]

AGENT_FORMAT = "multihop-agent-1"
EXPORT_FORMATS = ("json", "npz")
_MATS = {"flow": ("A", "B", "C", "L", "A_obs"), "discrete": ("Ad", "By", "Bu")}


def agent_to_dict(design: ObserverDesign, name: str, dt: float | None = None) -> dict[str, Any]:
    """Agent ``name``'s matrices and message schedule (layout in the module notes), arrays kept.

    ``dt`` is the step of the discrete maps; default the scenario's hold step
    (``period / 100`` without one).

    Examples
    --------
    >>> from multihop.gains import design
    >>> from multihop import example_scenario
    >>> d = agent_to_dict(design(example_scenario("paper")), "2")
    >>> d["flow"]["L"].shape, [r["from"] for r in d["receives"]], d["discrete"]["dt"]
    ((4, 1), ['1'], 0.001)
    """
    sc = design.scenario
    obs = AgentObserver(design, name)
    sim = sc.simulation
    T = design.period
    if dt is None:
        dt = sim.hold_step if sim is not None and sim.hold_step is not None else T / 100
    Ad, By, Bu = obs.step_maps(float(dt))
    return {
        "format": AGENT_FORMAT, "agent": name, "index": obs.index, "scenario": sc.name,
        "fingerprint": design_fingerprint(sc, design.targets),
        "n": obs.n, "m": obs.m, "q": obs.q, "states": list(obs.states),
        "units": None if sc.plant.units is None else list(sc.plant.units),
        "period": T, "first_exchange": T - (sim.timer0 if sim is not None else 0.0),
        "flow": {"A": obs.A, "B": obs.B, "C": obs.C, "L": obs.L, "A_obs": obs.A - obs.L @ obs.C},
        "discrete": {"dt": float(dt), "Ad": Ad, "By": By, "Bu": Bu},
        "receives": [{"from": lk.peer, "hops": list(lk.hops), "projection": lk.projection,
                      "weights": lk.weights, "gain": lk.gain} for lk in obs.receives],
        "sends": [{"to": lk.peer, "hops": list(lk.hops), "projection": lk.projection}
                  for lk in obs.sends],
    }


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def save_agent(design: ObserverDesign, name: str, path: str | os.PathLike[str], *,
               fmt: str | None = None, dt: float | None = None, force: bool = False) -> Path:
    """Write :func:`agent_to_dict` as JSON or NPZ (``fmt``; default from the suffix).

    Raises
    ------
    InvalidInputError
        An unknown format, a suffix that does not match it, or an unknown agent.
    ~multihop.exceptions.OutputExistsError
        ``path`` exists and ``force`` is False.
    """
    path = Path(path)
    fmt = fmt or path.suffix.lower().lstrip(".")
    if fmt not in EXPORT_FORMATS:
        raise InvalidInputError(f"unknown export format {fmt!r}; use one of"
                                f" {', '.join(EXPORT_FORMATS)}", "format")
    if path.suffix.lower() != f".{fmt}":
        raise InvalidInputError(f"cannot write the {fmt} format to {str(path)!r}: use a"
                                f" '.{fmt}' file name", "output")
    data = agent_to_dict(design, name, dt)
    if fmt == "json":
        text = json.dumps(_plain(data), indent=1)
        return atomic_write(path, lambda p: p.write_text(text + "\n"), force=force)
    arrays: dict[str, Any] = {}
    for group, keys in _MATS.items():
        for k in keys:
            arrays[f"{group}_{k}"] = data[group][k]
    for side in ("receives", "sends"):
        for pos, link in enumerate(data[side]):
            for key, v in link.items():
                if key not in ("from", "to"):
                    arrays[f"{side}_{pos}_{key}"] = np.asarray(v)
    meta = {k: v for k, v in data.items() if k not in ("flow", "discrete", "receives", "sends")}
    meta["dt"] = data["discrete"]["dt"]
    meta["receives"] = [lk["from"] for lk in data["receives"]]
    meta["sends"] = [lk["to"] for lk in data["sends"]]
    arrays["meta"] = np.array(json.dumps(meta))

    def write(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, **arrays)
    return atomic_write(path, write, force=force)


def load_agent(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a file of :func:`save_agent` back: the :func:`agent_to_dict` structure, arrays.

    Raises
    ------
    InvalidInputError
        A missing file, or not a ``multihop-agent-1`` file.
    """
    path = Path(path)
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                out = {k: v for k, v in meta.items() if k not in ("receives", "sends", "dt")}
                for group, keys in _MATS.items():
                    out[group] = {k: z[f"{group}_{k}"] for k in keys}
                out["discrete"]["dt"] = meta["dt"]
                for side, peer in (("receives", "from"), ("sends", "to")):
                    keys = ("hops", "projection", "weights", "gain") if side == "receives" \
                        else ("hops", "projection")
                    out[side] = [{peer: who} | {k: z[f"{side}_{i}_{k}"] for k in keys}
                                 for i, who in enumerate(meta[side])]
        else:
            out = json.loads(path.read_text())
            for group, keys in _MATS.items():
                for k in keys:
                    out[group][k] = np.array(out[group][k], dtype=float).reshape(
                        _shape(out, group, k))
            n = out["n"]
            for side in ("receives", "sends"):
                for lk in out[side]:
                    lk["projection"] = np.array(lk["projection"], dtype=float).reshape(-1, n)
                    if "weights" in lk:
                        lk["weights"] = np.array(lk["weights"], dtype=float).reshape(n, -1)
                        lk["gain"] = np.array(lk["gain"], dtype=float).reshape(n, n)
    except (OSError, ValueError, KeyError) as err:
        raise InvalidInputError(f"cannot read agent file {str(path)!r}: {err}", "path") from err
    if out.get("format") != AGENT_FORMAT:
        raise InvalidInputError(f"{path}: not a {AGENT_FORMAT} file (format ="
                                f" {out.get('format')!r})", "format")
    return out


def _shape(out: dict[str, Any], group: str, key: str) -> tuple[int, int]:
    """Shapes of the flow and discrete matrices (empty ones lose theirs in JSON)."""
    n, m, q = out["n"], out["m"], out["q"]
    return {"A": (n, n), "B": (n, q), "C": (m, n), "L": (n, m), "A_obs": (n, n),
            "Ad": (n, n), "By": (n, m), "Bu": (n, q)}[key]
