"""The live runtime (issue 21): on-time exchanges, CPU per agent-second, record-keeping cost.

``python -m benchmarks.runtime [--quick] [--rows live,bare,hour] [--hour-seconds S]
[--output FILE] [--write-results benchmarks/RESULTS.md]`` measures, on this machine,
with one BLAS thread:

* ``live``: rings of 50 and 200 agents (:func:`multihop.examples.deep_chain`,
  T = 0.1 s, h = T / 100, a fresh key) run by :func:`multihop.runtime.run_live`
  with several agents per process: the share of estimates applied at their jump,
  late and missed ones, and the CPU seconds the agent processes used from GO to
  the end per agent-second (each worker writes its ``cpu-*.json``);
* ``bare``: the floor for that CPU figure: one process, one asyncio task and
  socket per agent, sending the same datagrams (an encoded, tagged estimate of
  ``n`` floats to each out-neighbour every T) and reading and verifying what
  arrives, nothing else; with ``live``, measured right after each live row (the
  same load on a shared machine);
* ``hour``: the paper's four agents for ``--hour-seconds`` (default 3600) of real
  time, and the cost of each agent's record flushes (the ``flush`` table of
  :mod:`multihop.runtime.record`) per second of run, in ten windows: constant
  if the record keeping is O(duration).

Prints one Markdown table per row kind and writes the numbers as JSON (rows
not measured in this call are kept from the file, with their date).
``--write-results`` writes section (i) of ``benchmarks/RESULTS.md`` from that
JSON (:func:`section`; ``--from-json`` renders without measuring). No number
there is typed by hand.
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
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bare_loop", "hour_run", "live_ring", "main", "section", "write_section"]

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
    from multihop.runtime.launcher import default_agents_per_process, plan_processes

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
    proc = {i: k for k, grp in enumerate(plan_processes(p, K)) for i in grp}
    index = sc.index
    cross = np.array([proc[index[str(a)]] != proc[index[str(b)]]
                      for a, b in zip(t["msg_sender"], t["msg_receiver"], strict=True)], bool)
    used = ~np.asarray(t["msg_lost"], dtype=bool)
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
            "cross_edges": int(sum(proc[a] != proc[b] for a, b in
                                   ((index[e[0]], index[e[1]]) for e in sc.network.edges))),
            "on_time_cross": float(used[cross].mean()) if cross.any() else math.nan,
            "on_time_within": float(used[~cross].mean()) if (~cross).any() else math.nan,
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


#: the hour row's cost "grows" when its late windows cost more than this times its early ones
GROWTH_FACTOR = 1.5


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
    assert sc.simulation is not None            # the paper example has its [simulation]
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
    return {"scheduler": "group", "duration": duration, "agents": 4, "steps_per_agent": steps,
            "flushes": len(fl),
            "cpu_seconds": cpu, "cpu_per_agent_second": cpu / (4 * duration),
            "flush_ms_per_second": [1e3 * v for v in per_second],
            "flush_ms_mean": 1e3 * float(fl[:, 1].mean()),
            "flush_ms_p99": 1e3 * float(np.quantile(fl[:, 1], 0.99)),
            "disk_bytes": disk}


LIVE_ROWS = [(50, 60.0, None, None, None), (50, 60.0, None, 0.025, None),
             (200, 30.0, 50, None, None), (200, 30.0, 25, None, None),
             (200, 30.0, 50, 0.025, None)]
QUICK_ROWS = [(8, 3.0, 4, None, None)]
SECTION = "## (i) The live runtime (issue 21)"


def _live_table(rows: list[dict[str, Any]]) -> list[str]:
    out = ["| agents | per process | cross-process edges | h | guard | s | on time | within /"
           " across processes | late | missed | CPU ms per agent-s | bare loop | ratio |"
           " send lateness p50 / p99 ms | load | replay |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        bare = r.get("bare_cpu_per_agent_second", math.nan)
        out.append(
            f"| {r['p']} | {r['agents_per_process']} | {r.get('cross_edges', '')} |"
            f" {r['sample_period'] * 1e3:g} ms | {r['guard'] * 1e3:g} ms | {r['duration']:g} |"
            f" {100 * r['on_time']:.2f} % | {100 * r.get('on_time_within', math.nan):.2f} /"
            f" {100 * r.get('on_time_cross', math.nan):.2f} % | {r['late']} | {r['missed']} |"
            f" {1e3 * r['cpu_per_agent_second']:.2f} | {1e3 * bare:.3f} |"
            f" {r['cpu_per_agent_second'] / bare:.1f}x |"
            f" {1e3 * r['send_lateness_p50']:.1f} / {1e3 * r['send_lateness_p99']:.1f} |"
            f" {r['load_before']:.1f} | {r['replay_error']:.1e} |")
    return out


def _pick(rows: list[dict[str, Any]], p: int, guard: float | None = None) -> list[dict[str, Any]]:
    return [r for r in rows if r["p"] == p and (guard is None or abs(r["guard"] - guard) < 1e-12)]


def _span(values: list[float], fmt: str) -> str:
    lo, hi = min(values), max(values)
    return format(lo, fmt) if format(lo, fmt) == format(hi, fmt) else \
        f"{format(lo, fmt)} to {format(hi, fmt)}"


def section(res: dict[str, Any]) -> str:
    """Section (i) of benchmarks/RESULTS.md from the JSON of :func:`main` (no typed numbers)."""
    live = res["live"]
    loads = [r["load_before"] for r in live]
    default_guard = 0.1 / 10
    fifty = _pick(live, 50, default_guard)
    fifty_g = [r for r in _pick(live, 50) if r not in fifty]
    big = _pick(live, 200)
    ratios = [r["cpu_per_agent_second"] / r["bare_cpu_per_agent_second"] for r in live]
    met = lambda ok: "met" if ok else "missed"  # noqa: E731
    L = [SECTION, "",
         "Measured by `python -m benchmarks.runtime` (`benchmarks/runtime.py`; the numbers are its"
         " output, kept in `benchmarks/runtime_results.json`, and this section is written from"
         " that file by `python -m benchmarks.runtime --write-results`), one BLAS thread, on the"
         f" {res['cpus']}-core machine of this project, on {res['date']}. This section is not"
         " rewritten by `python -m benchmarks`. The machine was shared with other sessions"
         " running test suites and benchmarks: the load average (column `load`, at the start of"
         f" each run) was {_span(loads, '.1f')} on {res['cpus']} cores, so every row ran with"
         " less than the machine.",
         "",
         "Rings of `deep_chain(p)` (n = 6, one in-neighbour each), T = 0.1 s, h = T / 100 unless"
         " given, a fresh key (every datagram tagged). Each process runs its agents on one"
         " scheduler task (`multihop.runtime.group.AgentGroup`): it wakes once per event instant"
         " for all of them, reads every agent's socket, takes the agents' steps from the flow"
         " computed ahead, sends (exchange) or applies every agent's jump in one call of the"
         " engine's `ObserverMatrices.jump`, and computes every agent's flow to the next instant"
         " in one batched product of the composed held step maps (`ObserverGroup`, the"
         " operations of `LocalObserver.flow_steps`, so the replay repeats them bit for bit)."
         " Each agent keeps its own socket, random stream, clock anchor, rate limit and record.",
         "", *_live_table(live), "",
         "`on time`: estimates applied at the jump of their round, over those the jumps"
         " expected (`count_applied / count_expected`); `within / across processes`: the same"
         " share over the estimates sent on edges inside one process and between processes"
         " (the ring puts consecutive agents in one process, so only `cross-process edges` of"
         " the edges leave it); `late`: arrived after that jump (recorded with their arrival"
         " time, unused); `missed`: never arrived while the receiver ran. `CPU`: the CPU"
         " seconds of the agent processes from `GO` to their end (each worker's `cpu-*.json`),"
         " per agent and second of run. `bare loop`: the floor, measured right after the live"
         " run of the row (the same load): one process, one asyncio task and socket per agent,"
         " sending the same tagged datagrams to its out-neighbour every T and reading and"
         " verifying what arrives, nothing else (ms CPU per agent-second); `ratio`: CPU over"
         " bare loop. `send lateness`: when the exchange of round `k` left, minus `k T`."
         " `replay`: live against replayed estimates (relative). Every run completed with"
         " every agent's record: the runtime never aborted.",
         "", "Against the targets of the issue:", ""]
    if fifty:
        r = fifty[0]
        L.append("- **50 agents at T = 0.1 s for 60 s, >= 99 % on time:"
                 f" {met(r['on_time'] >= 0.99)} with the default guard T/10"
                 f" ({100 * r['on_time']:.2f} %).**"
                 + (f" With `runtime.guard = {fifty_g[0]['guard']:g}`:"
                    f" {100 * fifty_g[0]['on_time']:.2f} %." if fifty_g else ""))
    if big:
        from multihop.runtime.launcher import default_agents_per_process

        K0 = default_agents_per_process(200)
        base = [r for r in big if r["agents_per_process"] == K0
                and abs(r["guard"] - default_guard) < 1e-12]
        head = (f"{met(base[0]['on_time'] >= 0.99)} at the default {K0} agents per process and"
                f" guard ({100 * base[0]['on_time']:.2f} % on time)") if base else "measured"
        each = "; ".join(f"{r['agents_per_process']} per process, guard {r['guard'] * 1e3:g} ms:"
                         f" {100 * r['on_time']:.2f} %" for r in big)
        L.append(f"- **200 agents at T = 0.1 s with several agents per process: {head}.** {each}."
                 " Every run completed, replay"
                 f" {_span([r['replay_error'] for r in big], '.1e')}; send lateness p50"
                 f" {_span([1e3 * r['send_lateness_p50'] for r in big], '.1f')} ms, p99"
                 f" {_span([1e3 * r['send_lateness_p99'] for r in big], '.1f')} ms: the"
                 " processes keep up with their clocks. "
                 + ("Every estimate within a process was on time: the late ones are those"
                    " between processes (column `within / across processes`), whose sender"
                    " was held up by the loaded machine for longer than the guard."
                    if all(r.get("on_time_within") == 1.0 for r in big) else
                    "Within a process "
                    f"{_span([100 * r['on_time_within'] for r in big], '.2f')} % were on"
                    " time, between processes"
                    f" {_span([100 * r['on_time_cross'] for r in big], '.2f')} %."))
    ok = all(x <= 5.0 for x in ratios)
    L.append(f"- **CPU per agent-second within 5x of the bare loop: {met(ok)}"
             f" ({_span(ratios, '.1f')}x over the rows).** Both sides are CPU time under the"
             " same load; on this shared machine either varies by a factor of about two"
             " between runs, which is why the floor is measured next to each row.")
    h = res.get("hour")
    if h:
        w = ", ".join(f"{v:.1f}" for v in h["flush_ms_per_second"])
        v = h["flush_ms_per_second"]
        half = len(v) // 2
        first, last = float(np.mean(v[:half])), float(np.mean(v[half:]))
        grows = last > GROWTH_FACTOR * first
        code = ("the group scheduler (one task per process)" if h.get("scheduler") == "group"
                else "the code of that time, one task per agent; not rerun with the group"
                     " scheduler")
        L.append(f"- **A 1-hour run whose record-keeping cost per second does not grow with time:"
                 f" {met(not grows)}** (measured on {h.get('date', res['date'])}, with {code};"
                 f" the last {len(v) - half} windows average {last:.1f} ms/s, the first {half}"
                 f" {first:.1f} ms/s; more than {GROWTH_FACTOR:g}x would count as growing)."
                 " The paper's"
                 f" four agents in one process ran {h['duration']:g} s of real time"
                 f" ({h['steps_per_agent']} steps each, {h['disk_bytes'] / 2 ** 20:.0f} MiB of"
                 " records). The time the agents spent in their record flushes, per second of"
                 f" run, in ten windows: {w} ms/s; each flush writes only the rows since the"
                 f" last one (mean {h['flush_ms_mean']:.2f} ms, p99 {h['flush_ms_p99']:.1f} ms).")
    L += ["", "**The guard.** `runtime.guard` (default T/10) is the wait between an exchange"
          " and its jump, and it is the jump delay `D h` the certificates take"
          " (`certify_robust(..., delay=D h)`): it is fixed before the run, the same on every"
          " host, so the certified bound holds for the run that happens. It does not adapt to"
          " the measured lateness: a guard that grew at run time would change the delay after"
          " the certificate was issued. With the scheduler of one task per process, an agent"
          " whose process is held up no longer loses the estimates of its own process (the"
          " overdue exchange is sent before the overdue jump); only estimates across processes"
          " can be late, and each late one is a lost jump contribution, the loss the robust"
          " certificates cover. Where the exchanges leave later than the guard (the trace's"
          " `exchange_time` against `k T`, the send lateness above), a larger `runtime.guard`"
          " trades a longer (certified) jump delay for fewer late estimates.", ""]
    return "\n".join(_wrap(line) for line in L)


def _wrap(line: str, width: int = 92) -> str:
    if line.startswith("|") or len(line) <= width:
        return line
    indent = "  " if line.startswith("- ") else ""
    return textwrap.fill(line, width, subsequent_indent=indent, break_on_hyphens=False,
                         break_long_words=False)


def write_section(res: dict[str, Any], path: Path) -> None:
    """Replace section (i) of ``path`` (to the next ``## `` heading or the end), or append it.

    ``python -m benchmarks`` renders RESULTS.md anew: calling this afterwards with
    ``runtime_results.json`` puts the section back.
    """
    text = path.read_text(encoding="utf-8")
    if SECTION not in text:
        path.write_text(text.rstrip("\n") + "\n\n" + section(res), encoding="utf-8")
        return
    a = text.index(SECTION)
    b = text.find("\n## ", a + len(SECTION))
    tail = "" if b < 0 else text[b + 1:]
    path.write_text(text[:a] + section(res) + ("\n" + tail if tail else ""), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Measure the rows asked for; print Markdown, write JSON (and section (i) if asked)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.runtime")
    ap.add_argument("--quick", action="store_true", help="small sizes, seconds")
    ap.add_argument("--rows", default="live", help="live, bare, hour (comma list)")
    ap.add_argument("--hour-seconds", type=float, default=3600.0)
    ap.add_argument("--output", type=Path, default=None)
    ap.add_argument("--write-results", type=Path, default=None, metavar="RESULTS_MD",
                    help="write section (i) of this file from --output (measure nothing"
                         " unless --rows is given too)")
    ap.add_argument("--from-json", action="store_true",
                    help="with --write-results: only render the JSON of --output")
    a = ap.parse_args(argv)
    if a.from_json:
        if a.output is None or a.write_results is None:
            ap.error("--from-json needs --output and --write-results")
        write_section(json.loads(a.output.read_text(encoding="utf-8")), a.write_results)
        return 0
    rows = a.rows.split(",")
    old: dict[str, Any] = {}
    if a.output is not None and a.output.is_file():
        old = json.loads(a.output.read_text(encoding="utf-8"))
    out: dict[str, Any] = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                           "cpus": os.cpu_count()}
    if "live" in rows:
        out["live"] = []
        out["bare"] = []
        for p, d, k, g, h in (QUICK_ROWS if a.quick else LIVE_ROWS):
            r = live_ring(p, d, k, g, h)
            b = bare_loop(p, d)                     # the floor, now, under the same load
            r["bare_cpu_per_agent_second"] = b["cpu_per_agent_second"]
            out["live"].append(r)
            out["bare"].append(b)
            print(_live_table([r])[-1], flush=True)
    if "bare" in rows and "live" not in rows:
        sizes = [(8, 3.0)] if a.quick else [(50, 30.0), (200, 30.0)]
        out["bare"] = [bare_loop(p, d) for p, d in sizes]
    for r in out.get("bare", []):
        print(f"bare loop, {r['p']} agents: {1e3 * r['cpu_per_agent_second']:.3f} ms CPU"
              f" per agent-second ({r['sent']} sent, {r['received']} received)", flush=True)
    if "hour" in rows:
        h = hour_run(60.0 if a.quick else a.hour_seconds)
        h["date"] = out["date"]
        out["hour"] = h
        print(f"{h['duration']:g} s, 4 agents: flush cost per second of run in ten windows"
              f" (ms/s): {', '.join(f'{v:.3f}' for v in h['flush_ms_per_second'])};"
              f" mean flush {h['flush_ms_mean']:.3f} ms, p99 {h['flush_ms_p99']:.3f} ms;"
              f" CPU {1e3 * h['cpu_per_agent_second']:.2f} ms per agent-second;"
              f" {h['disk_bytes'] / 2**20:.0f} MiB on disk", flush=True)
    for key in ("live", "bare", "hour"):          # rows not measured now: kept, with their date
        if key not in out and key in old:
            out[key] = old[key]
    if a.output is not None:
        a.output.write_text(json.dumps(out, indent=1), encoding="utf-8")
    if a.write_results is not None and "live" in out:
        write_section(out, a.write_results)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
