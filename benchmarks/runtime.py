"""The live runtime (issue 21): on-time exchanges, CPU per agent-second, record-keeping cost.

``python -m benchmarks.runtime [--quick] [--rows live,bare,hour] [--hour-seconds S]
[--output FILE]`` measures, on this machine, with one BLAS thread:

* ``live``: rings of 50 and 200 agents (:func:`multihop.examples.deep_chain`,
  T = 0.1 s, h = T / 100, a fresh key) run by :func:`multihop.runtime.run_live`
  with several agents per process: the share of estimates applied at their jump,
  late and missed ones, and the CPU seconds the agent processes used from GO to
  the end per agent-second (each worker writes its ``cpu-*.json``);
* ``bare``: the floor for that CPU figure: one process, one asyncio task and
  socket per agent, sending the same datagrams (an encoded, tagged estimate of
  ``n`` floats to each out-neighbour every T) and reading and verifying what
  arrives, nothing else;
* ``hour``: the paper's four agents for ``--hour-seconds`` (default 3600) of real
  time, and the cost of each agent's record flushes (the ``flush`` table of
  :mod:`multihop.runtime.record`) per second of run, in ten windows: constant
  if the record keeping is O(duration).

Prints one Markdown table per row kind and writes the numbers as JSON. No
number here is typed by hand: ``benchmarks/RESULTS.md`` quotes this output.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import itertools
import json
import math
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bare_loop", "hour_run", "live_ring", "main"]

KEY = b"benchmark-key-of-the-runtime-0123456789"


def _free_base(p: int) -> int:
    for base in range(30000, 32000 - p, 10):
        ok = True
        for port in range(base, base + p):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free UDP ports")


def live_ring(p: int, duration: float, per_process: int | None = None,
              guard: float | None = None, sample_period: float | None = None
              ) -> dict[str, Any]:
    """One live run of a ``p``-agent ring; on-time share and CPU per agent-second."""
    from multihop import design
    from multihop.examples import deep_chain
    from multihop.runtime import RuntimeConfig, replay, run_live
    from multihop.runtime.launcher import default_agents_per_process

    sc = deep_chain(p)
    obs = design(sc)
    table = {"guard": guard} if guard is not None else None
    cfg = RuntimeConfig.build(sc, table, base_port=_free_base(p), loopback=True,
                              duration=duration, key=KEY, sample_period=sample_period)
    K = per_process or default_agents_per_process(p)
    folder = Path(tempfile.mkdtemp(prefix="mh-bench-"))
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    try:
        live = run_live(sc, obs, cfg, x0=np.ones(sc.n), agents_per_process=K,
                        keep=folder / "run")
        wall = time.perf_counter() - t0
        cpu = sum(json.loads(f.read_text())["cpu_seconds"]
                  for f in (folder / "run").glob("cpu-*.json"))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    t = live.trace
    expected = int(t["count_expected"].sum())
    res = replay(live)
    lat = t["msg_recv_time"] - t["msg_send_time"]
    ex = t["exchange_time"] - t["exchange_round"] * cfg.period
    return {"p": p, "edges": len(sc.network.edges), "duration": duration,
            "agents_per_process": K, "processes": math.ceil(p / K),
            "guard": cfg.guard, "sample_period": cfg.step, "wall": wall, "load_before": load0,
            "load_after": os.getloadavg()[0],
            "on_time": int(t["count_applied"].sum()) / expected, "expected": expected,
            "late": int(t["count_late"].sum()), "missed": int(t["count_missed"].sum()),
            "cpu_seconds": cpu, "cpu_per_agent_second": cpu / (p * duration),
            "latency_p50": float(np.nanquantile(lat, 0.5)),
            "latency_p99": float(np.nanquantile(lat, 0.99)),
            "send_lateness_p50": float(np.quantile(ex, 0.5)),
            "send_lateness_p99": float(np.quantile(ex, 0.99)),
            "replay_error": res.max_rel_error,
            "bits_per_second": 8.0 * float(t["count_estimate_bytes"].sum()) / duration}


async def _bare(p: int, duration: float, n: int, period: float) -> dict[str, int]:
    from multihop.runtime.codec import KIND_ESTIMATE, Message, decode, encode

    loop = asyncio.get_running_loop()
    socks = []
    for _ in range(p):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    addrs = [s.getsockname() for s in socks]
    got = {"sent": 0, "received": 0}

    def drain(s: socket.socket) -> None:
        for _ in range(1000):
            try:
                data = s.recv(65536)
            except BlockingIOError:
                return
            decode(data, KEY)
            got["received"] += 1

    for s in socks:
        loop.add_reader(s.fileno(), drain, s)
    start = math.ceil(time.time() / period + 1) * period
    rounds = round(duration / period)
    x = np.ones(n)

    async def agent(i: int) -> None:
        for k in range(rounds):
            await asyncio.sleep(max(0.0, start + k * period - time.time()))
            data = encode(Message(KIND_ESTIMATE, i, (i + 1) % p, k, time.time(), x), KEY)
            socks[i].sendto(data, addrs[(i + 1) % p])
            got["sent"] += 1

    await asyncio.gather(*(agent(i) for i in range(p)))
    await asyncio.sleep(0.05)
    for s in socks:
        loop.remove_reader(s.fileno())
        s.close()
    return got


def bare_loop(p: int, duration: float, n: int = 6, period: float = 0.1) -> dict[str, Any]:
    """CPU per agent-second of the bare asyncio loop (see the module notes)."""
    c0 = time.process_time()
    w0 = time.perf_counter()
    got = asyncio.run(_bare(p, duration, n, period))
    cpu = time.process_time() - c0
    return {"p": p, "duration": duration, "wall": time.perf_counter() - w0, "cpu_seconds": cpu,
            "cpu_per_agent_second": cpu / (p * duration), **got}


def hour_run(duration: float, windows: int = 10) -> dict[str, Any]:
    """The paper's agents for ``duration`` s; record-flush cost per second in ``windows``."""
    from multihop import design, example_scenario
    from multihop.runtime import RuntimeConfig
    from multihop.runtime.record import read_record, record_path
    from multihop.runtime.worker import build_nodes, run_nodes

    sc = example_scenario("paper")
    obs = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=_free_base(4), loopback=True,
                              duration=duration, key=KEY).with_start(time.time() + 1.0)
    folder = Path(tempfile.mkdtemp(prefix="mh-hour-"))
    try:
        x0 = np.asarray(sc.simulation.x0, dtype=float)
        nodes = build_nodes(sc, obs, cfg, range(4), 0, folder, x0, np.zeros((4, 4)))
        c0 = time.process_time()
        asyncio.run(run_nodes(nodes, 0))
        cpu = time.process_time() - c0
        rows = []
        disk = 0
        for i in range(4):
            rec = read_record(record_path(folder, i, 0))
            rows.append(rec["flush"])
            disk += sum(f.stat().st_size for f in folder.glob(f"agent-{i}-0.*"))
        steps = int(rec["steps"].shape[0])
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    fl = np.concatenate(rows)
    t = fl[:, 0] - fl[:, 0].min()
    edges = np.linspace(0.0, t.max() + 1e-9, windows + 1)
    per_second = [float(fl[(t >= a) & (t < b), 1].sum() / (b - a))
                  for a, b in itertools.pairwise(edges)]
    return {"duration": duration, "agents": 4, "steps_per_agent": steps, "flushes": len(fl),
            "cpu_seconds": cpu, "cpu_per_agent_second": cpu / (4 * duration),
            "flush_ms_per_second": [1e3 * v for v in per_second],
            "flush_ms_mean": 1e3 * float(fl[:, 1].mean()),
            "flush_ms_p99": 1e3 * float(np.quantile(fl[:, 1], 0.99)),
            "disk_bytes": disk}


def main(argv: list[str] | None = None) -> int:
    """Measure the rows asked for; print Markdown, write JSON."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.runtime")
    ap.add_argument("--quick", action="store_true", help="small sizes, seconds")
    ap.add_argument("--rows", default="live,bare", help="live, bare, hour (comma list)")
    ap.add_argument("--hour-seconds", type=float, default=3600.0)
    ap.add_argument("--output", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = a.rows.split(",")
    out: dict[str, Any] = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                           "cpus": os.cpu_count()}
    if "live" in rows:
        sizes = [(8, 3.0, 4, None, None)] if a.quick else [
            (50, 60.0, None, None, None), (50, 60.0, None, 0.025, None),
            (200, 30.0, 50, 0.025, None), (200, 30.0, 25, 0.025, None),
            (200, 30.0, 25, 0.025, 0.01)]
        out["live"] = [live_ring(p, d, k, g, h) for p, d, k, g, h in sizes]
        print("| agents | per process | h | guard | s | on time | late | missed | CPU ms per"
              " agent-s | send lateness p50 / p99 ms | load | replay |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in out["live"]:
            print(f"| {r['p']} | {r['agents_per_process']} | {r['sample_period'] * 1e3:g} ms |"
                  f" {r['guard'] * 1e3:g} ms |"
                  f" {r['duration']:g} | {100 * r['on_time']:.2f} % | {r['late']} |"
                  f" {r['missed']} | {1e3 * r['cpu_per_agent_second']:.2f} |"
                  f" {1e3 * r['send_lateness_p50']:.1f} / {1e3 * r['send_lateness_p99']:.1f} |"
                  f" {r['load_before']:.1f} | {r['replay_error']:.1e} |", flush=True)
    if "bare" in rows:
        sizes = [(8, 3.0)] if a.quick else [(50, 30.0), (200, 30.0)]
        out["bare"] = [bare_loop(p, d) for p, d in sizes]
        for r in out["bare"]:
            print(f"bare loop, {r['p']} agents: {1e3 * r['cpu_per_agent_second']:.3f} ms CPU"
                  f" per agent-second ({r['sent']} sent, {r['received']} received)",
                  flush=True)
    if "hour" in rows:
        h = hour_run(60.0 if a.quick else a.hour_seconds)
        out["hour"] = h
        print(f"{h['duration']:g} s, 4 agents: flush cost per second of run in ten windows"
              f" (ms/s): {', '.join(f'{v:.3f}' for v in h['flush_ms_per_second'])};"
              f" mean flush {h['flush_ms_mean']:.3f} ms, p99 {h['flush_ms_p99']:.3f} ms;"
              f" CPU {1e3 * h['cpu_per_agent_second']:.2f} ms per agent-second;"
              f" {h['disk_bytes'] / 2**20:.0f} MiB on disk", flush=True)
    if a.output is not None:
        a.output.write_text(json.dumps(out, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
