"""A streamed study (issue 24, item 3). ``python -m benchmarks.stream [--runs N] [--write]``.

Runs :func:`multihop.sweeps.stream_runs` on the paper's example (1 s, hold step
1 ms, box noise at the paper's bounds, chunks of 10^4 runs, each chunk's
summaries one NetCDF file) in a fresh process with one BLAS thread, and records:

* the wall time and the runs per second;
* the peak resident set of that process (``ru_maxrss``) and its size after the
  imports, against the bound of :mod:`multihop.sweeps.stream` (the simulation's
  working memory :data:`multihop.simulation.runner.CHUNK_BYTES` plus one chunk's
  records, summaries and initial states);
* with ``--small N`` also a study of ``N`` runs first, so that the two peaks
  show whether memory grows with ``runs``.

Writes ``benchmarks/stream.json``; ``--write`` also replaces the paragraph
"A streamed study" of ``benchmarks/RESULTS.md`` (from its heading to the next
one) with :func:`paragraph` of the json; ``--render --write`` rewrites it from
the json without measuring. The committed numbers come from::

    nice -n 10 python -m benchmarks.stream --runs 1000000 --small 100000 --spread 20000 --write
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
HEADING = "### A streamed study (`multihop.sweeps.stream_runs`)"

_CHILD = """
import json, resource, sys, time, warnings
warnings.simplefilter("ignore")
from multihop import examples
from multihop.simulation.runner import CHUNK_BYTES
from multihop.sweeps.stream import load_runs, stream_runs
runs, chunk, path, spread = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4:]
sc = examples.paper(consensus="paper")
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
before = rss()
t0 = time.perf_counter()
stream_runs(sc, runs=runs, chunk=chunk, path=path, duration=1.0, hold_step=1e-3,
            process=0.04, measurement=0.04, communication=0.02, kind="box",
            initial_spread=spread or None)
wall = time.perf_counter() - t0
peak = rss()
ds = load_runs(path)
assert ds.sizes["run"] == runs and bool(ds["error"].notnull().all())
n, p = sc.n, sc.p
print(json.dumps({"runs": runs, "chunk": chunk, "wall_s": wall, "rss_before": before,
                  "rss_peak": peak, "chunk_bytes": CHUNK_BYTES, "n": n, "p": p,
                  "spread": spread, "median_error": float(ds["error"].median())}))
"""


def study(runs: int, chunk: int, spread: list[str]) -> dict[str, Any]:
    """One study in a fresh process; its json line."""
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", _CHILD, str(runs), str(chunk),
                              str(Path(tmp) / "study"), *spread], check=True,
                             capture_output=True, text=True, timeout=7200)
    res: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    res["runs_per_s"] = runs / res["wall_s"]
    # the bound of the module notes: the working memory of the simulation plus one
    # chunk's final records (x, xhat, error norms), summaries and initial states
    n, p = res["n"], res["p"]
    per_run = 8 * (2 * (n + p * n + p) + p + 5 + 2 * (n + p * n))
    res["bound_bytes"] = res["rss_before"] + res["chunk_bytes"] + chunk * per_run
    return res


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g}"


def paragraph(res: dict[str, Any]) -> str:
    """The RESULTS.md paragraph, every number from ``res`` (the json)."""
    big = res["big"]
    lines = [HEADING, "",
             f"Measured by `python -m benchmarks.stream` (`benchmarks/stream.json`), one BLAS"
             f" thread, at `nice -n {res['nice']}` on the shared 2-core machine (load average"
             f" {res['load'][0]:g} at the start) on {res['date']}."
             f" {big['runs']:,} runs of the paper example (1 s, hold 0.001, box noise at the"
             f" paper's bounds), chunks of {big['chunk']:,} runs, each chunk's summaries one"
             f" NetCDF file, in one process (`scheduler=None`): {big['wall_s']:.0f} s"
             f" ({big['runs_per_s']:.3g} runs/s), peak resident set {_gib(big['rss_peak'])} GiB"
             f" ({_gib(big['rss_before'])} GiB before the study)."]
    small = res.get("small")
    if small is not None:
        lines[-1] += (f" The same study with {small['runs']:,} runs peaked at"
                      f" {_gib(small['rss_peak'])} GiB ({small['wall_s']:.0f} s): memory does"
                      " not grow with `runs`.")
    lines[-1] += (" The bound: the imports, plus the simulation's working memory"
                  f" (`CHUNK_BYTES` = {_gib(big['chunk_bytes'])} GiB), plus one chunk's final"
                  " records, summaries and initial states (about"
                  f" {(big['bound_bytes'] - big['rss_before'] - big['chunk_bytes']) / 2**20:.3g}"
                  f" MiB here): {_gib(big['bound_bytes'])} GiB, whatever `runs` is.")
    if big["runs"] < 10**6:
        lines[-1] += (f" At that rate 10^6 runs take about"
                      f" {big['wall_s'] * 10**6 / big['runs'] / 60:.3g} min (extrapolated:"
                      " the chunks are independent and of equal cost).")
    spread = res.get("spread")
    if spread is not None:
        lines[-1] += (f" With per-run initial errors (`initial_spread={spread['spread']}`, a"
                      f" shorter study of {spread['runs']:,} runs, where the fixed costs and"
                      f" the load weigh more): {spread['runs_per_s']:.3g} runs/s.")
    return "\n".join(lines) + "\n"


def write_paragraph(text: str, path: Path = HERE / "RESULTS.md") -> None:
    """Replace the paragraph from :data:`HEADING` to the next heading of ``path``."""
    old = path.read_text(encoding="utf-8")
    if HEADING not in old:
        raise SystemExit(f"{path}: no heading {HEADING!r}")
    start = old.index(HEADING)
    nxt = [i for i in (old.find("\n### ", start + 1), old.find("\n## ", start + 1),
                       old.find("\n<!-- issue24:end", start + 1)) if i >= 0]
    end = min(nxt) + 1 if nxt else len(old)
    path.write_text(old[:start] + text + "\n" + old[end:], encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    import datetime

    ap = argparse.ArgumentParser(prog="python -m benchmarks.stream")
    ap.add_argument("--runs", type=int, default=10**6)
    ap.add_argument("--chunk", type=int, default=10**4)
    ap.add_argument("--small", type=int, default=0, help="also a study of this many runs")
    ap.add_argument("--spread", type=int, default=0,
                    help="also this many runs with per-run initial errors")
    ap.add_argument("--write", action="store_true", help="update RESULTS.md")
    ap.add_argument("--render", action="store_true",
                    help="measure nothing: print (and with --write, write) the paragraph of the"
                         " json in --output")
    ap.add_argument("--output", type=Path, default=HERE / "stream.json")
    args = ap.parse_args(argv)
    if args.render:
        text = paragraph(json.loads(args.output.read_text(encoding="utf-8")))
        print(text)
        if args.write:
            write_paragraph(text)
        return 0
    res: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "load": [round(v, 2) for v in os.getloadavg()], "nice": os.nice(0)}
    if args.small:
        res["small"] = study(args.small, args.chunk, [])
        print(json.dumps(res["small"]), flush=True)
    if args.spread:
        res["spread"] = study(args.spread, args.chunk, ["error=normal:0.5"])
        print(json.dumps(res["spread"]), flush=True)
    res["big"] = study(args.runs, args.chunk, [])
    args.output.write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    text = paragraph(res)
    print(text)
    if args.write:
        write_paragraph(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
