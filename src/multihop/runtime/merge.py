"""One live trace from the records of standalone agents (``multihop agent`` on each host).

``multihop agent`` writes its agent's record to an ``.npz`` (the tables of
:mod:`.record`, its head, counts, rejections and measured clock offsets, and
the run's settings without the key, ``runtime_json``). :func:`merge_agents`
reads such files, one per agent of a scenario, checks that they belong to
one run (the same clock grid, start, duration and seed) and assembles them
with :func:`.trace.assemble`, as ``multihop run`` assembles its processes'
records: the result is a :class:`~.trace.LiveTrace` that :func:`.replay.replay`
(``multihop replay``) checks. The ground truth ``x`` is the seeded plant model
of the scenario (:mod:`.plant`); with real sensors it is only the model's.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario
from .config import RuntimeConfig
from .trace import LiveTrace, assemble

__all__ = ["agent_record_arrays", "load_agent_record", "merge_agents"]

#: the settings that must agree between the agents of one run
_SAME = ("period", "sample_period", "guard", "start", "duration", "seed")
_HEAD = ("index", "segment", "n", "m", "q", "start_step", "final_step", "status")


def agent_record_arrays(rec: dict[str, Any], clock: dict[int, tuple[float, float]],
                        config: RuntimeConfig) -> dict[str, Any]:
    """The arrays of one agent's ``.npz`` (``multihop agent -o``): its record and the settings.

    ``rec`` is :func:`.record.read_record`'s answer; ``clock`` the node's
    ``clock_offsets``; ``config`` is written without its key.
    """
    from dataclasses import replace

    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in rec.items()
                              if k not in ("rejections", "counts", "clock")}
    arrays["reject_reason"] = np.array(list(rec["rejections"]), dtype=str)
    arrays["reject_count"] = np.array(list(rec["rejections"].values()), dtype=np.int64)
    for k, v in rec["counts"].items():
        arrays[f"count_{k}"] = np.int64(v)
    arrays["clock_offset"] = np.array([[j, off, rtt] for j, (off, rtt) in sorted(clock.items())],
                                      dtype=float).reshape(-1, 3)
    arrays["runtime_json"] = json.dumps(replace(config, key=None).to_dict())
    return arrays


def load_agent_record(path: str | os.PathLike[str]) -> tuple[dict[str, Any], RuntimeConfig]:
    """An agent's ``.npz`` back as a record (:func:`.record.read_record`'s form) and its settings.

    Raises
    ------
    InvalidInputError
        Not a file of ``multihop agent``, or one written before it kept the settings.
    """
    source = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise InvalidInputError(f"cannot read the agent record {source!r}: {err}",
                                "records") from err
    missing = [k for k in (*_HEAD, "steps", "jumps", "sent", "recv", "exch", "xhat0")
               if k not in data]
    if missing or "runtime_json" not in data:
        what = f"it lacks {', '.join(missing)}" if missing else \
            "it has no run settings (runtime_json): write it with this version"
        raise InvalidInputError(f"{source} is not an agent record of `multihop agent -o`:"
                                f" {what}", "records")
    rec: dict[str, Any] = {k: data[k] for k in ("steps", "jumps", "sent", "recv", "exch")}
    for k in _HEAD:
        rec[k] = str(data[k]) if k == "status" else int(data[k])
    rec["xhat0"] = np.asarray(data["xhat0"], dtype=float)
    rec["final_xhat"] = np.asarray(data.get("final_xhat", rec["xhat0"]), dtype=float)
    rec["rejections"] = {str(r): int(c) for r, c in zip(data["reject_reason"],
                                                        data["reject_count"], strict=True)}
    rec["counts"] = {k[len("count_"):]: int(v) for k, v in data.items()
                     if k.startswith("count_")}
    rec["clock"] = {str(int(j)): [float(off), float(rtt)]
                    for j, off, rtt in np.asarray(data["clock_offset"]).reshape(-1, 3)}
    cfg = RuntimeConfig.from_dict(json.loads(str(data["runtime_json"])))
    return rec, cfg


def merge_agents(scenario: Scenario, design: ObserverDesign,
                 paths: Sequence[str | os.PathLike[str]], x0: Sequence[float] | np.ndarray
                 ) -> LiveTrace:
    """The live trace of a run whose agents ran alone (one ``.npz`` per agent).

    Parameters
    ----------
    scenario, design
        Those the agents ran (the design is stored in the trace for the replay).
    paths : sequence of path
        The agents' records, each agent of ``scenario`` once.
    x0 : array_like, shape (n,)
        The plant model's initial state (the ground truth of the trace).

    Returns
    -------
    LiveTrace
        Status ``"ok"`` when every agent finished, else which did not.

    Raises
    ------
    InvalidInputError
        A file that is not an agent record, two records of one agent, a missing
        agent, or records of different runs (settings that differ).
    """
    if not paths:
        raise InvalidInputError("give the record of each agent (the .npz files of"
                                " `multihop agent -o`)", "records")
    recs, cfgs = [], []
    seen: dict[int, str] = {}
    for path in paths:
        rec, cfg = load_agent_record(path)
        i = rec["index"]
        if not 0 <= i < scenario.p or rec["n"] != scenario.n:
            raise InvalidInputError(f"{os.fspath(path)}: agent index {i} with n = {rec['n']}"
                                    f" does not fit scenario {scenario.name!r}", "records")
        if i in seen:
            raise InvalidInputError(f"{seen[i]} and {os.fspath(path)} are both records of agent"
                                    f" {scenario.names[i]!r}", "records")
        seen[i] = os.fspath(path)
        recs.append(rec)
        cfgs.append((path, cfg))
    missing = [scenario.names[i] for i in range(scenario.p) if i not in seen]
    if missing:
        raise InvalidInputError(f"no record of agent(s) {', '.join(missing)}: give one .npz"
                                " per agent", "records")
    first_path, first = cfgs[0]
    for path, cfg in cfgs[1:]:
        diff = [f"{f} {getattr(cfg, f)!r} vs {getattr(first, f)!r}" for f in _SAME
                if getattr(cfg, f) != getattr(first, f)]
        if diff:
            raise InvalidInputError(
                f"{os.fspath(path)} and {os.fspath(first_path)} are records of different runs"
                f" ({', '.join(diff)}): start every agent with the same --start-at,"
                " --duration, --sample-period and --seed", "records")
    agents = list(first.agents)
    for rec, (_, cfg) in zip(recs, cfgs, strict=True):
        agents[rec["index"]] = cfg.agents[rec["index"]]      # each agent knows its own address
    from dataclasses import replace

    config = replace(first, agents=tuple(agents))
    recs.sort(key=lambda r: (int(r["index"]), int(r["segment"])))
    bad = [f"{scenario.names[r['index']]}: {r['status']}" for r in recs
           if r["status"] != "finished"]
    status = "ok" if not bad else f"agent(s) did not finish ({'; '.join(bad)})"
    return assemble(scenario, design, config, Path("."), np.asarray(x0, dtype=float).reshape(-1),
                    status=status, records=recs)
