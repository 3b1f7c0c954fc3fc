"""Robust certificates against the worst case a search finds (issue 20).

``python -m benchmarks.robust`` certifies each scenario of :data:`CASES` under
its declared imperfection (:func:`multihop.certify`), with one BLAS thread and
with the library's default thread count, and runs the exact-simulation search
of :func:`multihop.robust.search` (per-agent jitter schedules, loss patterns,
the worst over every initial error, and a local search of :data:`REFINE` more
schedules) at the certified rate. It writes ``results.json`` key
``robust`` and prints the Markdown table; ``--markdown`` splices it into
RESULTS.md as section (g).

Ratios: ``kappa`` certified / largest transient found (target <= 10), and the
certified rate / slowest decay found (target >= 0.8).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent

#: schedules the search's local search adds per case (``search(..., refine=REFINE)``)
REFINE = 100

#: (label, builder, declared imperfections)
CASES: list[tuple[str, str, dict[str, Any]]] = [
    ("paper example, jitter 0.02", "paper", {"jitter": 0.02}),
    ("paper plant, T = 1, jitter 0.3", "paper_T1", {"jitter": 0.3}),
    ("relay path (one sensor), jitter 0.03", "relay", {"jitter": 0.03}),
    ("unstable plant (0.4 +- 1.5j, 0.2), T = 0.25, jitter 0.12", "unstable", {"jitter": 0.12}),
    ("triple integrator, two senders per block, jitter 0.02", "triple", {"jitter": 0.02}),
    ("10-agent directed ring, M = 2", "ring10", {"max_consecutive_losses": 2}),
    ("paper example, at most 2 consecutive losses", "paper", {"max_consecutive_losses": 2}),
    ("paper example, delay 0.05", "paper", {"delay": 0.05}),
    ("paper example, Bernoulli loss 0.2 (mean square)", "paper", {"loss": 0.2}),
    ("packaged ring20, nominal (direct rung, 160 states)", "ring20", {}),
]


def scenario(kind: str) -> Any:
    """The scenario of one case."""
    import multihop
    from multihop.examples import relay_path, triple_integrator, unstable_ring
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    paper = multihop.example_scenario("paper")
    if kind == "paper":
        return paper
    if kind == "ring20":
        return multihop.example_scenario("ring20")
    if kind == "paper_T1":
        return multihop.example_scenario("paper", ["network.period=1.0", "design.rate=0.4"])
    if kind == "relay":
        return relay_path(4, period=0.1, rate=1.0)
    if kind == "unstable":
        return unstable_ring(period=0.25, rate=0.5)
    if kind == "triple":
        return triple_integrator(period=0.1, rate=1.0)
    if kind == "ring10":
        p = 10
        names = [str(k + 1) for k in range(p)]
        blocks = [np.array([[0.0, w], [-w, 0.0]]) for w in (1.0, 2.0, 3.0)]
        A = np.zeros((6, 6))
        for k, b in enumerate(blocks):
            A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = b
        rows = [np.eye(6)[[2 * (k % 3)]] if k % 3 == 0 else np.zeros((0, 6)) for k in range(p)]
        rows[3] = np.eye(6)[[2]]
        rows[6] = np.eye(6)[[4]]
        agents = tuple(Agent(n, r) for n, r in zip(names, rows, strict=True))
        edges = tuple((names[k], names[(k + 1) % p]) for k in range(p))
        return Scenario(Plant(A), agents, Network(edges, 0.1), DesignSpec(1.0), name="ring10")
    raise ValueError(kind)


def _certify(obs: Any, imp: dict[str, Any], threads: int | None) -> tuple[Any, float]:
    """``threads=1``: the library's policy (one BLAS thread inside certificates);
    ``None``: the policy off (``MULTIHOP_BLAS_LIMIT=0``) and every core for BLAS."""
    from threadpoolctl import threadpool_limits

    import multihop

    old = os.environ.get("MULTIHOP_BLAS_LIMIT")
    if threads is None:
        os.environ["MULTIHOP_BLAS_LIMIT"] = "0"
    try:
        t0 = time.perf_counter()
        with threadpool_limits(limits=threads or os.cpu_count(), user_api="blas"):
            cert = multihop.certify(obs, **imp)
        return cert, time.perf_counter() - t0
    finally:
        if old is None:
            os.environ.pop("MULTIHOP_BLAS_LIMIT", None)
        else:
            os.environ["MULTIHOP_BLAS_LIMIT"] = old


def _spin(seconds: float) -> None:  # pragma: no cover - runs in a child process
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1


#: (label, builder, jitter) of the gains table: the certified gains against the gains search
GAIN_CASES: list[tuple[str, str, float]] = [
    ("paper example, jitter 1e-6 (the limit)", "paper", 1e-6),
    ("paper example, jitter 0.02", "paper", 0.02),
    ("relay path (one sensor), jitter 1e-6", "relay", 1e-6),
    ("relay path (one sensor), jitter 0.03", "relay", 0.03),
    ("triple integrator, jitter 0.02", "triple", 0.02),
    ("unstable plant, T = 0.25, jitter 0.12", "unstable", 0.12),
    ("paper plant, T = 1, jitter 0.3", "paper_T1", 0.3),
]


def measure_gains(only: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """One row per gains case: nominal and robust gains, and what the gains search reaches
    (:func:`multihop.robust.gainsearch.gain_search`: the synchronous schedule, every firing
    order of a round, random drifted phases)."""
    import multihop
    from multihop.robust import Imperfections
    from multihop.robust.gainsearch import drift_schedules, gain_search

    rows = []
    for label, kind, eps in GAIN_CASES:
        if only and not any(o in label for o in only):
            continue
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        obs = multihop.design(scenario(kind))
        nom = multihop.certify(obs)
        t0 = time.perf_counter()
        rob = multihop.certify(obs, jitter=eps)
        t1 = time.perf_counter()
        res = gain_search(obs, Imperfections(jitter=eps),
                          schedules=drift_schedules(obs.scenario.p, orders=24, phases=16),
                          iterations=GAIN_ITERATIONS, norm_sums=True)
        t2 = time.perf_counter()
        rows.append({"case": label, "nominal_c": nom.gamma_c, "nominal_d": nom.gamma_d,
                     "robust_c": rob.gamma_c, "robust_d": rob.gamma_d,
                     "found_c": res.gamma_c, "found_d": res.gamma_d,
                     "schedule_c": res.schedule_c, "schedule_d": res.schedule_d,
                     "sync_c": res.synchronous_c, "sync_d": res.synchronous_d,
                     "paired_d": res.paired_d,
                     "norm_sum_c": res.norm_sum_c, "norm_sum_d": res.norm_sum_d,
                     "tried": res.tried, "seconds_certify": t1 - t0, "seconds_search": t2 - t1,
                     "source": getattr(rob.details, "source", None), "measured": when})
    return rows


#: ascent steps per output instant of the gains search (``gain_search(iterations=...)``)
GAIN_ITERATIONS = 12


def measure(quick: bool = False, only: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """One row per case (``only``: the cases whose label contains one of these), with two
    busy processes loading the machine (bounded in time)."""
    import multiprocessing as mp

    load = [mp.Process(target=_spin, args=(120.0 if quick else 1800.0,), daemon=True)
            for _ in range(2)]
    for proc in load:
        proc.start()
    try:
        return _measure(quick, only)
    finally:
        for proc in load:
            proc.terminate()
            proc.join()


def _measure(quick: bool, only: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    import multihop
    from multihop.robust import Imperfections, search

    rows = []
    for label, kind, imp in CASES[:2] if quick else CASES:
        if only and not any(o in label for o in only):
            continue
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        obs = multihop.design(scenario(kind))
        try:
            cert, t1 = _certify(obs, imp, 1)
            _, tn = _certify(obs, imp, None)
        except multihop.MultihopError as err:
            rows.append({"case": label, "error": str(err)})
            continue
        if not imp:  # nominal: only the thread policy is measured here
            rows.append({"case": label, "states": obs.scenario.n * obs.scenario.p,
                         "rate": cert.rate, "requested": obs.rate, "kappa": cert.kappa,
                         "seconds_1_thread": t1, "seconds_default": tn, "measured": when})
            continue
        found = search(obs, Imperfections(**imp), cert.rate, periods=40 if quick else 150,
                       starts=2 if quick else 3, refine=10 if quick else REFINE)
        rows.append({
            "case": label, "states": obs.scenario.n * obs.scenario.p, "rate": cert.rate,
            "requested": obs.rate, "kappa": cert.kappa, "kappa_found": found.kappa,
            "kappa_ratio": cert.kappa / max(found.kappa, 1e-300),
            "decay_found": found.decay, "rate_ratio": cert.rate / found.decay
            if found.decay > 0 and math.isfinite(found.decay) else None,
            "schedule": found.schedule, "kappa_schedule": found.kappa_schedule,
            "seconds_1_thread": t1, "seconds_default": tn,
            "source": getattr(cert.details, "source", None), "measured": when,
        })
    return rows


#: why the targets are missed (kept with the table when it is regenerated)
NOTES = """### Which argument gave each row; why targets are missed

* **The search (the "found" column).** Every schedule it tries is admissible
  (each agent's first exchange is a jitter interval; earlier tables started
  every timer at `T/2`, outside the declared set), and for each it takes the
  spectral norm of the transition matrix, the worst over every initial error
  (earlier tables: three random initial errors, up to about 2x below it),
  then a local search over interval signs and delivery bits (`refine`). It is
  a lower bound on the true worst transient; the ratio against it is an upper
  bound on the certificate's conservatism.
* **Delay and Bernoulli loss (met).** Without jitter the exchanges are
  synchronous and the error has an exact period map (sampled at `kT`, applied
  at `kT + delay`; with loss, its second-moment operator). `robust.periodmap`
  certifies it the way the exact nominal rung does (sup of exact powers, a
  rigorous tail from the positivity of the second-moment map, gains in
  `L2(Omega)` norms), and `certify` keeps it where it beats the block
  certificate (the higher rate, then the smaller kappa; `details.source`,
  `details.sources`). As delay and loss go to 0 its constants tend to the
  nominal ones: every constant within 1.1x at 1e-6 on the paper example and
  on a 6-agent ring (`tests/test_robust_periodmap.py`). Its rate is the
  requested one where the exact (mean-square) decay exceeds it, so the rate
  ratio of those rows is requested / exact decay, not conservatism.
* **Jitter (`robust.jitterframe`, argument "event frame").** An agent's
  jump changes only its own jumping coordinates; a message of the edge
  `(i, j)` reads `e_j` at `i`'s instant, so where it reads coordinates that
  never jump the firing order does not matter, and where it reads `j`'s
  jumping ones the value is one they take at that instant, covered by `j`'s
  own bound. Where no flowing coordinate is driven by a jumping one and these
  reads form an acyclic graph of agents (the paper example, the relay path,
  the triple integrator), each receiver's error is bounded by products over
  its own intervals in `[T - eps, T + eps]` (cells with a rigorous
  inflation, in a metric where the nominal period map contracts), the
  receivers chained along the graph, and `certify` keeps it where it beats
  the block certificate. Elsewhere (a cycle of such reads) the block
  certificate stays: each `(agent, hop)` block in its own norm, coupled
  through a sup-norm comparison one period at a time, paying `sqrt(cond P)`
  per block per period. On the unstable plant at T = 0.25 (jitter/T = 0.48),
  the event frame alone gave a kappa above the block certificate's (its
  receiver '3' read '2' through the sum of *all* its products, and '2''s
  flowing input was a product of two sups); `robust.jittersplit` (argument
  "component frames") splits each receiver into the components that no flow
  and no jump couples (agent '3''s hop 1 and hop 2: the read reaches only the
  fast one) and bounds the flowing input through its exact image on each
  jump's window, which met the target. What is left there is the chained
  pair still taken apart; a joint two-timer bound could gain at most about 2x.
* **The limit (jitter 1e-6).** The eps -> 0 limit is not the nominal system:
  a sender may fire just before its reader in one round and with it in the
  next, so the limit is a switched system over the firing orders of a round.
  `robust.jitterhead` bounds a head of rounds over those orders (each agent's
  k-th jump within its own window while the windows are disjoint, a
  perturbation proportional to `(4k + 3) eps`, Loewner bounds forward and
  backward), and the event frame restarted at every receiver's own jump after
  it: kappa and the rate within 1.1x of the nominal on the paper example and
  on a 4-agent relay path (`tests/test_robust_jitterframe.py`); the exact
  simulator realises a firing-order word above the nominal transient and
  below the bound. The gains are sups over all time, and from a zero error
  the timers drift, with no input, to any phases and firing order before the
  inputs act, and apart by whole periods: then no two agents' exchanges in
  the last tens of periods share a round index, and each agent's noise of
  norm 1 per exchange is admissible (`robust.gainsearch`, "rounds
  unpaired"). gamma_C: each receiver's gain now comes from its one-timer
  system with the flowing coordinates it reads (their response inside the
  state, where the cascade took it as an input of size `c_F`), which met
  the target on both rows at 1e-6 (the table; before, 1.4-1.8x; tests in
  `tests/test_robust_jitterframe.py`). gamma_D: the
  target is not attainable. With the rounds unpaired the simulator reaches
  more than 1.1x the nominal gamma_D on both rows (the summary line above), so
  every sound certificate at jitter 1e-6 is above it; the nominal gamma_D
  holds only because without jitter a round is one instant and the agents'
  noises share its unit norm. The chain of reads' gamma_D is within the
  ratio column of what the search reaches; where that ratio is 1, no sound
  bound is lower (`tests/test_robust_gainsearch.py`).
* **At most M consecutive losses (`robust.losswords`, argument "loss
  words").** Without jitter and delay the error is a constrained switched
  system `x+ = Q_L x` (`Q_L` affine in the delivery bits; on every edge at
  most M losses in a row). Where the admissible words are few every product
  is formed exactly, with an exact tail (every word of some length K
  contracts, so longer words split), and `M = 0` is the nominal exact
  certificate. Otherwise each `(agent, hop)` row block is enumerated exactly
  over the loss patterns of the edges upstream of it (agent `i`'s rows read
  only `i`'s in-edge bits), up to a branch budget, and longer words are
  bounded one period at a time by a dynamic programme over counter states
  (`robust.lossdp`: per agent, the run of losses ending the word on each
  in-edge, so that only admissible letters follow; the split products of the
  previous version admitted runs of up to 2M losses where two halves met),
  with a tail tested in norms scaled by `theta^hop`. On the 10-agent ring this
  took kappa from 335 to the value in the table, at a third of the time.
* **rate (target 0.8x).** Where the block norms do not allow the requested
  rate, the certificate claims 0.9 of the rate they allow
  (`robust.certify.RATE_MARGIN`); the search's slowest decay is the exact
  Floquet rate of periodic schedules.
* **Thread policy (the last two columns, both cores loaded).** With the policy
  off and every core for BLAS, certificates on small blocks are slower than
  on one thread; `multihop.blas` keeps one BLAS thread inside certificates on
  blocks up to `n p = 1000`."""


def gains_markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The gains table of section (g)."""
    if not rows:
        return []
    out = ["### The gains against the gains search", "",
           "`gamma_C` and `gamma_D` of `multihop.certify(design, jitter=...)` (and of the"
           " nominal certificate) against the largest `sup |e|` from a zero error that"
           " `multihop.robust.gainsearch.gain_search` reaches per unit `|d|_inf` / `|w|_inf`"
           " (the synchronous schedule, every firing order of a round, 16 random drifted"
           f" phases; {GAIN_ITERATIONS} ascent steps per output instant; each value is the"
           " simulator's, driven by an admissible input on an admissible schedule). A sound"
           " gain is never below the search's; the ratio bounds the certificate's"
           " conservatism. \"norm sums\": the nominal certificate's kind of bound (a sum of"
           " operator norms over cells and rounds, `phased_norm_sums`) at the worst of the"
           " same schedules: no bound of that kind is below it. gamma_D found: with the"
           " rounds unpaired (each agent's noise of norm 1 per exchange: admissible under"
           " jitter, the timers drift apart by whole periods; `robust.gainsearch`), in"
           " brackets the noise paired per round and the synchronous schedule's. Target at"
           " jitter 1e-6: each robust gain within 1.1x of the nominal one.", "",
           "| case | gamma_C robust | nominal | found (synchronous) | worst phases | ratio |"
           " norm sums | gamma_D robust | nominal | found, unpaired (paired; synchronous) |"
           " worst phases | ratio | norm sums | robust / nominal (C, D) | s, certify |"
           " s, search |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(
            f"| {r['case']} | {r['robust_c']:.4g} | {r['nominal_c']:.4g} |"
            f" {r['found_c']:.4g} ({r['sync_c']:.4g}) | {r['schedule_c']} |"
            f" {r['robust_c'] / r['found_c']:.3g}x | {r['norm_sum_c']:.4g} |"
            f" {r['robust_d']:.4g} |"
            f" {r['nominal_d']:.4g} | {r['found_d']:.4g} ({r.get('paired_d', math.nan):.4g};"
            f" {r['sync_d']:.4g}) |"
            f" {r['schedule_d']} | {r['robust_d'] / r['found_d']:.3g}x |"
            f" {r['norm_sum_d']:.4g} |"
            f" {r['robust_c'] / r['nominal_c']:.3g}, {r['robust_d'] / r['nominal_d']:.3g} |"
            f" {r['seconds_certify']:.3g} | {r['seconds_search']:.3g} |")
    tol = 1 + 1e-9
    beaten = [r["case"] for r in rows
              if r["found_c"] > r["robust_c"] * tol or r["found_d"] > r["robust_d"] * tol]
    limit = [r for r in rows if "1e-6" in r["case"]]
    met_c = [r["case"] for r in limit if r["robust_c"] <= 1.1 * r["nominal_c"]]
    met_d = [r["case"] for r in limit if r["robust_d"] <= 1.1 * r["nominal_d"]]
    above = [r for r in limit if r["found_d"] > 1.1 * r["nominal_d"]]
    out += ["", f"**never beaten**: {len(rows) - len(beaten)} of {len(rows)} rows"
            + (f"; BEATEN on: {'; '.join(beaten)}." if beaten else "."),
            "", f"**gamma_C within 1.1x of the nominal at jitter 1e-6**: met on {len(met_c)} of"
            f" {len(limit)} rows" + (f" ({'; '.join(met_c)})." if met_c else "."),
            "", f"**gamma_D within 1.1x of the nominal at jitter 1e-6**: met on {len(met_d)} of"
            f" {len(limit)} rows" + (f" ({'; '.join(met_d)})" if met_d else "")
            + (f"; on {len(above)} the search itself reaches more than 1.1x the nominal"
               " (" + "; ".join(f"{r['case']}: {r['found_d'] / r['nominal_d']:.3g}x, the"
                                f" certificate {r['robust_d'] / r['found_d']:.4f}x of it"
                                for r in above)
               + "), so no sound certificate can meet it there." if above else ".")]
    dates = sorted({r["measured"] for r in rows if r.get("measured")})
    out += ["", "Rows measured (`python -m benchmarks.robust --gains`): " + ", ".join(dates)
            + "."]
    return out


def markdown(rows: list[dict[str, Any]], gains: list[dict[str, Any]] | None = None
             ) -> list[str]:
    """Section (g) of RESULTS.md."""
    out = ["## (g) Robust certificates against the search (issue 20)", "",
           "`multihop.certify` under the declared imperfection, against the worst case the"
           " exact-simulation search (`multihop.robust.search`: per-agent jitter schedules,"
           " loss patterns, 150 periods, the worst over every initial error, i.e. the spectral"
           f" norm of the transition matrix, and a local search of {REFINE} more schedules)"
           " finds at the certified rate."
           " Targets: kappa within 10x of the largest transient found, rate at least 0.8x"
           " the slowest decay found. Times: the library's policy (one BLAS thread inside"
           " certificates on small blocks, `multihop.blas`) and the policy off with every"
           " core for BLAS, back to back on the same machine while two busy processes load"
           " both cores.", "",
           "| case | states | rate (requested) | kappa | found | kappa ratio | decay found |"
           " rate ratio | s, 1 thread | s, default | argument | worst schedule found |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['case']} | | refused: {r['error']} | | | | | | | | | |")
            continue
        if "kappa_found" not in r:
            out.append(f"| {r['case']} | {r['states']} | {r['rate']:.4g} ({r['requested']:g}) |"
                       f" {r['kappa']:.4g} | | | | | {r['seconds_1_thread']:.3g} |"
                       f" {r['seconds_default']:.3g} | nominal | |")
            continue
        rr = "" if r["rate_ratio"] is None else f"{r['rate_ratio']:.2f}"
        out.append(f"| {r['case']} | {r['states']} | {r['rate']:.4g} ({r['requested']:g}) |"
                   f" {r['kappa']:.4g} | {r['kappa_found']:.4g} | {r['kappa_ratio']:.3g}x |"
                   f" {r['decay_found']:.4g} | {rr} | {r['seconds_1_thread']:.3g} |"
                   f" {r['seconds_default']:.3g} | {r.get('source') or ''} |"
                   f" {r.get('kappa_schedule') or ''} |")
    judged = [r for r in rows if "kappa_ratio" in r]
    for what, ok in (("kappa within 10x", lambda r: r["kappa_ratio"] <= 10),
                     ("rate at least 0.8x (or the requested rate: a certificate claims no"
                      " more than asked)", lambda r: r["rate_ratio"] is None
                      or r["rate_ratio"] >= 0.8 or r["rate"] >= r["requested"] * (1 - 1e-9))):
        met = [r["case"] for r in judged if ok(r)]
        missed = [r["case"] for r in judged if not ok(r)]
        out += ["", f"**{what}**: met on {len(met)} of {len(judged)} rows"
                + (f"; missed on: {'; '.join(missed)}." if missed else ".")]
    dates = sorted({r["measured"] for r in rows if r.get("measured")})
    if dates:
        out += ["", "Rows measured (`python -m benchmarks.robust`, `--only` reruns some rows and"
                " keeps the others): " + ", ".join(dates) + "."]
    return [*out, "", *gains_markdown(gains or []), "", NOTES, ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two cases, short searches")
    ap.add_argument("--markdown", action="store_true", help="splice section (g) into RESULTS.md")
    ap.add_argument("--only", default="",
                    help="comma-separated substrings of case labels: rerun those rows only")
    ap.add_argument("--gains", action="store_true",
                    help="measure the gains table only (results.json key robust_gains)")
    ap.add_argument("--render-only", action="store_true",
                    help="re-render section (g) from results.json without measuring")
    args = ap.parse_args()
    path = HERE / "results.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    if args.gains:
        only = tuple(o for o in args.only.split(",") if o)
        fresh = {r["case"]: r for r in measure_gains(only)}
        old = {r["case"]: r for r in data.get("robust_gains", [])}
        data["robust_gains"] = [fresh.get(c) or old[c] for c, _, _ in GAIN_CASES
                                if c in fresh or c in old]
        path.write_text(json.dumps(data, indent=1, default=float))
        rows = data.get("robust", [])
    elif args.render_only:
        rows = data["robust"]
    else:
        only = tuple(o for o in args.only.split(",") if o)
        rows = measure(args.quick, only)
        if only:   # the other rows as they were, in the order of CASES
            fresh = {r["case"]: r for r in rows}
            old = {r["case"]: r for r in data.get("robust", [])}
            rows = [fresh.get(c) or old[c] for c, _, _ in CASES if c in fresh or c in old]
        data["robust"] = rows
        if not args.quick:
            path.write_text(json.dumps(data, indent=1, default=float))
    text = "\n".join(markdown(rows, data.get("robust_gains")))
    print(text)
    if args.markdown and not args.quick:
        md = HERE / "RESULTS.md"
        old = md.read_text()
        start = old.find("## (g) Robust certificates")
        end = old.find("\n## ", start + 1) if start >= 0 else -1
        if start < 0:
            anchor = old.find("## Profiles and proposed changes")
            new = old[:anchor] + text + "\n\n" + old[anchor:]
        else:
            new = old[:start] + text + "\n" + (old[end:] if end >= 0 else "")
        md.write_text(new)


if __name__ == "__main__":
    main()
