"""The output of a live run: a trajectory plus the message and sample trace.

File layout (``.npz`` or ``.nc``)
---------------------------------
Everything a trajectory file holds (:mod:`multihop.io.trajectory`: ``t``,
``j``, ``x`` (1, K, n), ``xhat`` (1, K, p, n), ``agents`` ...; so ``multihop
plot`` reads a live file), on the grid ``t_m = m h`` of the run (``h`` the sample period),
with the values before and after each jump. ``xhat`` is NaN where an agent
had no process (killed, not yet restarted); ``x`` is the plant of the
agents' seeded model (:mod:`.plant`, with the scenario's disturbances).
Then the trace:

* messages, one row per estimate sent or received: ``msg_sender``,
  ``msg_receiver`` (names), ``msg_round``, ``msg_send_time``,
  ``msg_recv_time`` (its real arrival time, late or not; NaN: never arrived),
  ``msg_lost`` (not used by a jump: dropped, never arrived or late),
  ``msg_late`` (arrived after the jump of its round), ``msg_dropped`` (injected loss),
  ``msg_applied_step`` (-1 if not applied), ``msg_value`` (n values as received);
* samples, one row per agent and step: ``sample_agent`` (index),
  ``sample_step`` ``m``, ``sample_value`` (the measurement held on the step
  ``m - 1 -> m``, zero padded to ``max m_i``), ``sample_time`` (when it was
  read; NaN for a relay), ``sample_input`` (the plant's ``q`` known inputs
  as the agent's observer held them on that step, the inputs it does not
  know 0; only for a plant with ``B``);
* ``segment_agent``, ``segment_step``, ``segment_xhat``: each process's start
  (first process, restarts) and initial estimate;
* ``exchange_agent``, ``exchange_round``, ``exchange_time``: the exchanges as
  they happened on each agent's clock;
* ``jump_agent``, ``jump_step``, ``jump_round``, ``jump_xhat``: each agent's
  jumps and its estimate after them;
* ``reject_agent``, ``reject_reason``, ``reject_count``: rejected datagrams;
* ``edge_sender``, ``edge_receiver``, ``edge_min_latency``: per edge the
  smallest receive time minus the sender's time stamp (latency plus clock offset);
* ``count_agent``, ``count_expected``, ``count_applied``, ``count_late``,
  ``count_missed``, ``count_jumps``: per agent (name), the estimates its jumps
  expected, used, got too late, and never got; ``count_bytes_sent``,
  ``count_estimate_bytes``: the bytes it put on the wire (UDP/IP headers
  included, :func:`.codec.wire_bytes`), all and those of estimates;
* ``clock_agent``, ``clock_peer``, ``clock_offset``, ``clock_rtt``: the
  peer's clock minus the agent's, measured by a timestamp exchange at the
  start (:mod:`.agent`), and its round trip;
* ``fault_agent``, ``fault_start``, ``fault_stop``; ``runtime_json`` (the
  settings, no key) and ``run_status``.

Times are seconds since the run's start.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError
from ..gains import ObserverDesign
from ..model import Scenario
from ..simulation.trajectory import Trajectory
from .config import RuntimeConfig
from .plant import PlantModel
from .record import read_record

__all__ = ["TRACE_PREFIXES", "LiveTrace", "assemble", "build_trajectory", "ground_truth",
           "load_live"]

Array = NDArray[np.float64]
TRACE_PREFIXES = ("msg_", "sample_", "segment_", "exchange_", "jump_", "reject_", "edge_",
                  "count_", "clock_", "fault_", "runtime_json", "run_status", "replay_")
_NOT_TRACE = {"jump_times"}


def _is_trace(key: str) -> bool:
    return key not in _NOT_TRACE and key.startswith(TRACE_PREFIXES)


@dataclass(frozen=True, eq=False)
class LiveTrace:
    """A live run (or its replay): the trajectory and the trace arrays.

    Attributes
    ----------
    trajectory : Trajectory
    trace : dict of str to ndarray
        The arrays listed in this module's documentation.
    config : RuntimeConfig
        The run's settings (without the key).
    status : str
        ``"ok"`` or why the run ended early.
    """

    trajectory: Trajectory
    trace: dict[str, Any]
    config: RuntimeConfig
    status: str

    def save(self, path: str | os.PathLike[str], *, force: bool = True) -> Path:
        """Write ``.npz`` or ``.nc`` atomically (the suffix chooses)."""
        from ..io import atomic_write
        from ..io.trajectory import check_trajectory_suffix

        if check_trajectory_suffix(path) == ".npz":
            return atomic_write(path, self._npz, force=force)
        return atomic_write(path, self._nc, force=force)

    def _extras(self) -> dict[str, Any]:
        out = dict(self.trace)
        out["runtime_json"] = json.dumps(self.config.to_dict())
        out["run_status"] = self.status
        return out

    def _npz(self, tmp: Path) -> None:
        from ..io.trajectory import write_npz

        write_npz(self.trajectory, tmp, self._extras())

    def _nc(self, tmp: Path) -> None:
        from ..io.trajectory import trajectory_to_dataset

        ds = trajectory_to_dataset(self.trajectory)
        n = self.trajectory.scenario.n
        for key, value in self._extras().items():
            a = np.asarray(value)
            if a.ndim == 0:
                ds[key] = ((), a)
                continue
            group = key.split("_")[0]
            dims = (f"{group}_row",) if a.ndim == 1 else \
                (f"{group}_row", "state" if a.shape[1] == n else f"{key}_col")
            ds[key] = (dims, a)
        ds.to_netcdf(tmp, engine="h5netcdf")


def load_live(path: str | os.PathLike[str]) -> LiveTrace:
    """Read a file written by ``multihop run`` (or ``multihop replay``)."""
    from ..io.trajectory import load_trajectory

    traj = load_trajectory(path)
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            trace = {k: z[k] for k in z.files if _is_trace(k)}
    else:
        import xarray as xr

        with xr.open_dataset(path, engine="h5netcdf") as ds:
            trace = {k: ds[k].values for k in ds.data_vars if _is_trace(str(k))}
    if "runtime_json" not in trace:
        raise InvalidInputError(f"{os.fspath(path)}: a trajectory without a live trace (write"
                                " one with `multihop run`)", "trace")
    cfg = RuntimeConfig.from_dict(json.loads(str(trace.pop("runtime_json"))))
    status = str(trace.pop("run_status"))
    for k, v in list(trace.items()):
        if v.dtype.kind in "OU" and v.ndim:
            trace[k] = v.astype(str)
    return LiveTrace(traj, trace, cfg, status)


def build_trajectory(scenario: Scenario, design: ObserverDesign | None, config: RuntimeConfig,
                     X: Array, pre: Array, jumps: dict[int, dict[int, Array]], *,
                     messages: tuple[int, int] = (0, 0), notes: tuple[str, ...] = ()
                     ) -> Trajectory:
    """The hybrid arc of a run: ``pre[m]`` (p, n) at ``t_m``, then the jumps of step ``m``.

    ``X[m]`` (n,) is the plant at ``t_m``; ``jumps[m][i]`` is agent ``i``'s
    estimate after its jump at step ``m``.
    """
    h = config.step
    steps = pre.shape[0]
    rt: list[float] = []
    rj: list[int] = []
    rxh: list[Array] = []
    rm: list[int] = []
    jt: list[float] = []
    j = 0
    for m in range(steps):
        rt.append(m * h)
        rj.append(j)
        rm.append(m)
        rxh.append(pre[m])
        if m in jumps:
            after = pre[m].copy()
            for i, v in jumps[m].items():
                after[i] = v
            j += 1
            jt.append(m * h)
            rt.append(m * h)
            rj.append(j)
            rm.append(m)
            rxh.append(after)
    t = np.array(rt)
    x = np.asarray(X, dtype=float)[np.array(rm, dtype=np.int64)]
    xhat = np.array(rxh).reshape(-1, *pre.shape[1:])
    return Trajectory(t, np.array(rj, dtype=np.int64), x[None], xhat[None], np.array(jt),
                      scenario, design, config.seed, np.zeros(1), np.zeros(1), messages[0],
                      np.array([messages[1]]), 1, "all", notes)


def _records(folder: Path) -> list[dict[str, Any]]:
    out = []
    for path in sorted(folder.glob("agent-*-*.json")):
        try:
            out.append(read_record(path))
        except (OSError, ValueError, KeyError):  # pragma: no cover - a torn head is skipped
            continue
    out.sort(key=lambda r: (int(r["index"]), int(r["segment"])))
    return out


def ground_truth(scenario: Scenario, design: ObserverDesign, config: RuntimeConfig,
                 x0: Array) -> Array:
    """``x(t_m)`` for ``m = 0..M``: the agents' seeded plant model (:mod:`.plant`)."""
    from ..simulation.engine import ObserverMatrices
    from .observer import LocalObserver

    obs = LocalObserver(ObserverMatrices.cached(design), 0)
    model = PlantModel.for_run(scenario, obs.disc.maps(config.step).plant, x0, config.step,
                               config.seed)
    return model.states(0, config.steps + 1)


def assemble(scenario: Scenario, design: ObserverDesign, config: RuntimeConfig,
             folder: str | os.PathLike[str], x0: Array, *, status: str = "ok",
             faults: tuple[tuple[int, float, float], ...] = (),
             records: list[dict[str, Any]] | None = None) -> LiveTrace:
    """Collect the agents' records in ``folder`` into a :class:`LiveTrace`.

    ``records`` (:func:`.record.read_record`'s form, sorted by agent and
    segment) replaces the folder's (:func:`.merge.merge_agents`).
    """
    recs = _records(Path(folder)) if records is None else records
    n, p, names = scenario.n, scenario.p, scenario.names
    width = max((a.m for a in scenario.agents), default=0)
    q = scenario.plant.ninputs
    M = config.steps
    pre = np.full((M + 1, p, n), np.nan)
    jumps: dict[int, dict[int, Array]] = {}
    cols: dict[str, list[Any]] = {k: [] for k in (
        "sample_agent", "sample_step", "sample_value", "sample_time", "sample_input",
        "segment_agent",
        "segment_step", "segment_xhat", "exchange_agent", "exchange_round", "exchange_time",
        "jump_agent", "jump_step", "jump_round", "jump_xhat", "reject_agent", "reject_reason",
        "reject_count")}
    counts = np.zeros((p, 6), dtype=np.int64)  # expected, applied, late, jumps, bytes, est. bytes
    clock: dict[tuple[int, int], tuple[float, float]] = {}
    msgs: dict[tuple[int, int, int], dict[str, Any]] = {}
    for r in recs:
        i = int(r["index"])
        s0 = int(r["start_step"])
        if s0 <= M:
            pre[s0, i] = r["xhat0"]
        cols["segment_agent"].append(i)
        cols["segment_step"].append(s0)
        cols["segment_xhat"].append(r["xhat0"])
        st = r["steps"]
        steps = st[:, 0].astype(np.int64)
        ok = (steps >= 0) & (steps <= M)
        st, steps = st[ok], steps[ok]
        pre[steps, i] = st[:, 2:2 + n]
        mi, qi = int(r["m"]), int(r["q"])
        y = np.zeros((steps.size, width))
        y[:, :mi] = st[:, 2 + n:2 + n + mi]
        u = np.zeros((steps.size, q))
        u[:, :qi] = st[:, 2 + n + mi:2 + n + mi + qi]
        cols["sample_agent"].append(np.full(steps.size, i))
        cols["sample_step"].append(steps)
        cols["sample_value"].append(y)
        cols["sample_input"].append(u)
        cols["sample_time"].append(st[:, 1])
        ex = r["exch"]
        cols["exchange_agent"].append(np.full(ex.shape[0], i))
        cols["exchange_round"].append(ex[:, 0].astype(np.int64))
        cols["exchange_time"].append(ex[:, 1])
        jt = r["jumps"]
        for row in jt:
            jumps.setdefault(int(row[0]), {})[i] = row[2:]
        cols["jump_agent"].append(np.full(jt.shape[0], i))
        cols["jump_step"].append(jt[:, 0].astype(np.int64))
        cols["jump_round"].append(jt[:, 1].astype(np.int64))
        cols["jump_xhat"].append(jt[:, 2:])
        for reason, count in r["rejections"].items():
            cols["reject_agent"].append(np.array([i]))
            cols["reject_reason"].append(np.array([reason]))
            cols["reject_count"].append(np.array([int(count)]))
        c = r["counts"]
        counts[i] += [c.get("expected", 0), c.get("applied", 0), c.get("late", 0),
                      c.get("jumps", 0), c.get("bytes_sent", 0), c.get("estimate_bytes", 0)]
        for j, (off, rtt) in r.get("clock", {}).items():
            if (i, int(j)) not in clock or rtt < clock[i, int(j)][1]:
                clock[i, int(j)] = (float(off), float(rtt))
        for rc, k, t, d in r["sent"]:
            row = msgs.setdefault((i, int(rc), int(k)), {})
            row.update(send_time=float(t), dropped=bool(d))
        for rv in r["recv"]:
            row = msgs.setdefault((int(rv[0]), i, int(rv[1])), {})
            row.update(stamp=float(rv[2]), recv_time=float(rv[3]), applied=int(rv[4]),
                       value=rv[5:])
    keys = sorted(msgs, key=lambda key: (key[2], key[0], key[1]))
    trace: dict[str, Any] = {}
    shapes = {"sample_value": width, "sample_input": q, "segment_xhat": n, "jump_xhat": n}
    for k, v in cols.items():
        dtype: Any = str if k == "reject_reason" else (
            np.int64 if k.endswith(("agent", "step", "round", "count")) else float)
        if k in shapes:
            w = shapes[k]       # never reshape(-1, 0): (rows, 0) blocks keep their rows
            parts = [np.asarray(a, dtype=float).reshape(-1, w) if w else
                     np.asarray(a, dtype=float).reshape(len(a), 0) for a in v]
            a = np.concatenate(parts) if parts else np.zeros((0, shapes[k]))
        else:
            parts = [np.atleast_1d(np.asarray(a, dtype=dtype)) for a in v]
            a = np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)
        trace[k] = a.astype(dtype)
    if not q:
        del trace["sample_input"]          # no known input: no column to keep
    rows = [msgs[k] for k in keys]
    trace["msg_sender"] = np.array([names[k[0]] for k in keys], dtype=str)
    trace["msg_receiver"] = np.array([names[k[1]] for k in keys], dtype=str)
    trace["msg_round"] = np.array([k[2] for k in keys], dtype=np.int64)
    trace["msg_send_time"] = np.array([r.get("send_time", r.get("stamp", np.nan)) for r in rows])
    trace["msg_recv_time"] = np.array([r.get("recv_time", np.nan) for r in rows])
    trace["msg_applied_step"] = np.array([r.get("applied", -1) for r in rows], dtype=np.int64)
    trace["msg_lost"] = trace["msg_applied_step"] < 0
    trace["msg_late"] = trace["msg_lost"] & np.isfinite(trace["msg_recv_time"])
    trace["msg_dropped"] = np.array([r.get("dropped", False) for r in rows], dtype=bool)
    trace["msg_value"] = np.array([r.get("value", np.full(n, np.nan)) for r in rows],
                                  dtype=float).reshape(-1, n)
    lat: dict[tuple[int, int], float] = {}
    for k, r in zip(keys, rows, strict=True):
        if "stamp" in r:
            e = (k[0], k[1])
            lat[e] = min(lat.get(e, np.inf), r["recv_time"] - r["stamp"])
    trace["edge_sender"] = np.array([names[e[0]] for e in lat], dtype=str)
    trace["edge_receiver"] = np.array([names[e[1]] for e in lat], dtype=str)
    trace["edge_min_latency"] = np.array(list(lat.values()), dtype=float)
    trace["count_agent"] = np.array(names, dtype=str)
    trace["count_expected"] = counts[:, 0]
    trace["count_applied"] = counts[:, 1]
    trace["count_late"] = counts[:, 2]
    trace["count_missed"] = np.maximum(0, counts[:, 0] - counts[:, 1] - counts[:, 2])
    trace["count_jumps"] = counts[:, 3]
    trace["count_bytes_sent"] = counts[:, 4]
    trace["count_estimate_bytes"] = counts[:, 5]
    ck = sorted(clock)
    trace["clock_agent"] = np.array([names[a] for a, _ in ck], dtype=str)
    trace["clock_peer"] = np.array([names[b] for _, b in ck], dtype=str)
    trace["clock_offset"] = np.array([clock[c][0] for c in ck], dtype=float)
    trace["clock_rtt"] = np.array([clock[c][1] for c in ck], dtype=float)
    trace["fault_agent"] = np.array([names[f[0]] for f in faults], dtype=str)
    trace["fault_start"] = np.array([f[1] for f in faults], dtype=float)
    trace["fault_stop"] = np.array([f[2] for f in faults], dtype=float)
    sent = len(keys)
    delivered = int(np.sum(~trace["msg_lost"]))
    X = ground_truth(scenario, design, config, x0)
    traj = build_trajectory(scenario, design, config, X, pre, jumps,
                            messages=(sent, delivered))
    return LiveTrace(traj, trace, replace_key(config), status)


def replace_key(config: RuntimeConfig) -> RuntimeConfig:
    """``config`` without its key (never written to a file)."""
    from dataclasses import replace

    return replace(config, key=None)
