"""``python -m benchmarks.noise``: accuracy under noise (issue 23), written into RESULTS.md.

Three scenarios, every method of :func:`multihop.compare` on the same seeds and noise:

* ``paper``: the paper's example with its noisy case (Gaussian; process and
  measurement bounds 0.0179, communication 0.01);
* ``ring6-hetero``: a directed ring of 6 agents on three oscillators (1, 2 and
  3 rad/s); agent ``2k`` measures ``x_{2k}``, agent ``2k + 1`` measures
  ``0.1 x_{2k+1}``: with the common measurement bound, the odd sensors are 10x
  noisier relative to the state (the simulator has one measurement bound, so
  the heterogeneity is written in ``C_i``);
* ``paper-noisy-link``: the paper's example with the messages on the link
  ``1 -> 2`` ten times noisier (``link_noise``, seen by every method).

For each: the transient and steady-state RMSE (split at the certified settling
time), traffic, the method's own rate and the stability verdict; the exact
stationary RMS of both hybrid designs and its check against a 1000-run Monte
Carlo of the simulator (paper only); the error budget of ``hybrid-noise`` by
noise source; and the centralised Kalman–Bucy filter as the lower bound.

``--quick`` uses 4 runs, 100 Monte Carlo runs and short durations (a smoke test).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

__all__ = ["main", "ring6", "run"]

HERE = Path(__file__).resolve().parent
BEGIN, END = "<!-- noise-benchmark: begin -->", "<!-- noise-benchmark: end -->"
NOISE = {"process": 0.0179, "measurement": 0.0179, "communication": 0.01, "kind": "gaussian"}
X0 = [1.0, 0.5, -1.0, 0.5]


def ring6() -> Any:
    """The ring of six agents with heterogeneous sensors (see the module docstring)."""
    from multihop.model import Agent, DesignSpec, Network, Plant, Scenario

    def osc(w: float) -> np.ndarray:
        return np.array([[0.0, w], [-w, 0.0]])

    A = sla.block_diag(osc(1.0), osc(2.0), osc(3.0))
    names = [f"a{k}" for k in range(6)]
    agents = []
    for k in range(6):
        C = np.zeros((1, 6))
        C[0, k] = 1.0 if k % 2 == 0 else 0.1
        agents.append(Agent(names[k], C))
    edges = tuple((names[k], names[(k + 1) % 6]) for k in range(6))
    return Scenario(Plant(A), tuple(agents), Network(edges, 0.1), DesignSpec(1.0),
                    name="ring6-hetero")


def _cases(quick: bool) -> list[tuple[str, Any, dict[str, Any], Mapping[tuple[str, str], float]]]:
    from multihop import example_scenario

    dur = 6.0 if quick else 20.0
    paper = example_scenario("paper")
    ring = ring6()
    x0r = [1.0, 0.5, -1.0, 0.5, 0.8, -0.3]
    return [
        ("paper", paper, {"duration": dur, "x0": X0}, {}),
        ("ring6-hetero", ring, {"duration": dur, "x0": x0r}, {}),
        ("paper-noisy-link", paper, {"duration": dur, "x0": X0}, {("1", "2"): 10.0}),
    ]


def _budget(design: Any, nz: Any) -> dict[str, float]:
    """Exact stationary RMS with one noise source at a time (they add in mean square)."""
    from multihop.stationary_covariance import NoiseCovariance, stationary

    sc = design.scenario
    zero_m = [np.zeros_like(S) for S in nz.measurement]
    zero_w = [np.zeros_like(S) for S in nz.communication]
    parts = {
        "process": NoiseCovariance.held(sc, nz.hold_step, nz.process, zero_m, zero_w),
        "measurement": NoiseCovariance.held(sc, nz.hold_step, 0.0, list(nz.measurement),
                                            zero_w),
        "communication": NoiseCovariance.held(sc, nz.hold_step, 0.0, zero_m,
                                              list(nz.communication)),
    }
    return {k: stationary(design, v).rms for k, v in parts.items()}


def _monte_carlo(design: Any, runs: int, seed: int = 11) -> dict[str, float]:
    """Stationary prediction against ``runs`` runs of the simulator (records between exchanges)."""
    from multihop.simulation import simulate
    from multihop.stationary_covariance import NoiseCovariance, stationary

    sc = design.scenario
    h, T = 0.001, design.period
    nz = NoiseCovariance.from_scenario(sc, hold_step=h, **NOISE)
    st = stationary(design, nz)
    q = np.arange(5, round(T / h), 10)              # 9 phases a period, none at an exchange
    burn, dur = 5.0, 7.0
    times = np.concatenate([k * T + q * h for k in range(round(burn / T), round(dur / T))])
    x0 = np.asarray(X0)
    acc, done = [], 0
    t0 = time.perf_counter()
    while done < runs:
        r = min(250, runs - done)
        tr = simulate(sc, design, runs=r, sample_times=times, record="samples", duration=dur,
                      hold_step=h, x0=x0, xhat0=np.tile(x0, (sc.p, 1)), seed=seed + done,
                      **NOISE)
        acc.append((tr.error ** 2).sum(-1).mean(axis=(1, 2)))
        done += r
    per_run = np.concatenate(acc)
    mc = float(per_run.mean())
    se = float(per_run.std(ddof=1) / math.sqrt(per_run.size))
    pred = float(st.mean_square[np.isin(np.round(st.phases / h, 9), q)].mean())
    return {"runs": int(per_run.size), "predicted_rms": math.sqrt(pred),
            "monte_carlo_rms": math.sqrt(mc), "relative_gap": math.sqrt(mc / pred) - 1,
            "standard_error_rel": 0.5 * se / mc, "seconds": time.perf_counter() - t0,
            "exact_seconds": st.seconds}


def scale(p: int = 100, n: int = 16) -> dict[str, Any]:
    """Wall time of the exact stationary covariance on a directed ring of ``p`` agents."""
    from benchmarks.cases import ring
    from multihop import design
    from multihop.stationary_covariance import EXACT_LIMIT, NoiseCovariance, stationary

    d = design(ring(p, n).scenario)
    st = stationary(d, NoiseCovariance.held(d.scenario, d.period / 100, 1e-4, 1e-4, 1e-6))
    return {"p": p, "n": n, "hold_steps": 100, "seconds": st.seconds, "rms": st.rms,
            "exact_limit": EXACT_LIMIT}


def run(quick: bool = False, log: Any = print) -> dict[str, Any]:
    """Measure everything; returns the JSON-ready results."""
    from multihop import design, noise_design
    from multihop.baselines import METHODS, build_problem
    from multihop.baselines.comparison import compare, summary
    from multihop.baselines.hybrid import noise_covariance
    from multihop.noise_bounds import communication_floor
    from multihop.simulation import Overrides
    from multihop.stationary_covariance import stationary

    runs = 4 if quick else 20
    methods = [m for m in METHODS if m != "kim-shim-predictive"]
    out: dict[str, Any] = {"runs": runs, "cases": {}}
    for name, sc, sim, link in _cases(quick):
        log(f"[noise] {name}: compare {', '.join(methods)} ({runs} runs)")
        over = Overrides(hold_step=0.001, **sim, **NOISE)
        t0 = time.perf_counter()
        ds = compare(sc, methods, runs=runs, overrides=over, link_noise=link or None,
                     noise_budget=120.0)
        table = summary(ds)
        pb = build_problem(sc, 1, over, link or None)
        nz = noise_covariance(pb)
        base = design(sc)
        tuned, rep = noise_design(sc, nz)
        _, rep_fd = noise_design(sc, nz, gradient="finite-differences", budget=600.0)
        case = {
            "seconds": time.perf_counter() - t0,
            "settling_time": table["settling_time"],
            "methods": {m: {k: row.get(k) for k in ("rmse_transient", "rmse_steady", "rmse",
                                                    "rmse_noise",
                                                    "rate", "reaches_rate", "stable",
                                                    "bits_per_second", "messages_per_second",
                                                    "floats_per_message", "reason")}
                        for m, row in table["methods"].items()},
            "stationary": {"hybrid": stationary(base, nz).rms, "hybrid-noise": rep.rms,
                           "improvement": stationary(base, nz).rms / rep.rms,
                           "design_seconds": rep.seconds, "evaluations": rep.evaluations,
                           "kept_default": rep.kept_default, "gradient": rep.gradient,
                           "finite_differences": {"rms": rep_fd.rms, "seconds": rep_fd.seconds,
                                                  "evaluations": rep_fd.evaluations,
                                                  "out_of_budget": rep_fd.out_of_budget}},
            "budget": {"hybrid": _budget(base, nz), "hybrid-noise": _budget(tuned, nz)},
            "hybrid_noise_design": {
                "local_abscissa": [float(a) for a in tuned.local_abscissa],
                "consensus_radius": [[float(x) for x in row] for row in tuned.consensus_radius],
                "property1": bool(tuned.meets_property1)},
        }
        if name == "paper":
            mc_runs = 100 if quick else 1000
            log(f"[noise] {name}: stationary vs {mc_runs}-run Monte Carlo of the simulator")
            case["monte_carlo"] = {"hybrid": _monte_carlo(base, mc_runs),
                                   "hybrid-noise": _monte_carlo(tuned, mc_runs)}
            from multihop import certify

            cert = certify(tuned)
            case["certificate"] = {"requested_rate": cert.requested_rate,
                                   "certified_rate": cert.rate, "kappa": cert.kappa,
                                   "gamma_c": cert.gamma_c, "gamma_d": cert.gamma_d}
            cert0 = certify(base)
            case["certificate_default"] = {"certified_rate": cert0.rate, "kappa": cert0.kappa,
                                           "gamma_c": cert0.gamma_c, "gamma_d": cert0.gamma_d}
        case["communication_floor"] = dataclasses.asdict(communication_floor(base, nz))
        out["cases"][name] = case
    out["imperfect"] = imperfect(quick, log)
    log("[noise] scale: the exact stationary covariance at p = 100, n = 16")
    out["scale"] = scale(20, 8) if quick else scale()
    return out


#: the declared imperfections of the imperfect-network comparison (those of the robust section)
IMPERFECT = {"jitter": 0.01, "delay": 0.005, "loss": 0.1}


def imperfect(quick: bool = False, log: Any = print) -> dict[str, Any]:
    """Every method of ``compare`` on the paper's example under jitter, delay and loss."""
    from multihop import example_scenario
    from multihop.baselines import METHODS
    from multihop.baselines.comparison import compare, summary
    from multihop.simulation import Overrides

    runs = 4 if quick else 20
    methods = [m for m in METHODS if m != "kim-shim-predictive"]
    log(f"[noise] paper under jitter, delay and loss: compare ({runs} runs)")
    over = Overrides(hold_step=0.001, duration=6.0 if quick else 20.0, x0=X0, **NOISE,
                     **IMPERFECT)
    t0 = time.perf_counter()
    table = summary(compare(example_scenario("paper"), methods, runs=runs, overrides=over,
                            noise_budget=120.0))
    return {"runs": runs, "timing": dict(IMPERFECT), "seconds": time.perf_counter() - t0,
            "settling_time": table["settling_time"],
            "methods": {m: {k: row.get(k) for k in ("rmse_transient", "rmse_steady",
                                                    "rmse_noise", "stable", "imperfections")}
                        for m, row in table["methods"].items()}}


def _imperfect_lines(res: Mapping[str, Any]) -> list[str]:
    imp = res.get("imperfect")
    if not imp:
        return []
    tm = imp["timing"]
    out = [f"### paper, on an imperfect network (jitter {tm['jitter']:g} s, delay"
           f" {tm['delay']:g} s, loss {tm['loss']:g})", "",
           f"Every method on the simulator's schedule of each run ({imp['runs']} runs, the same"
           " exchange instants, delays and lost messages for every method that communicates;"
           f" steady state after {_f(imp['settling_time'])} s):", "",
           "| method | RMSE transient | RMSE steady | RMSE of the noise part | how it ran |",
           "|---|---|---|---|---|"]
    for m, row in imp["methods"].items():
        out.append(f"| {m} | {_f(row['rmse_transient'])} | {_f(row['rmse_steady'])} |"
                   f" {_f(row['rmse_noise'])} | {row.get('imperfections') or '–'} |")
    return [*out, ""]


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "∞"
        return f"{v:.{digits}g}"
    return str(v)


def markdown(res: Mapping[str, Any]) -> str:
    """The RESULTS.md section from :func:`run`'s results."""
    lines = [BEGIN, "", "## (f) Accuracy under noise (issue 23)", "",
             "Measured by `python -m benchmarks.noise` (every number below is read from its"
             f" run; {res['runs']} Monte Carlo runs a method, the same seeds and noise for all;"
             " Gaussian noise, process and measurement bounds 0.0179, communication 0.01,"
             " hold step 1 ms, T = 0.1 s, rate 1). *transient*: RMSE before the certified"
             " settling time of the hybrid designs (their bound has fallen to 1 % of the"
             " initial error), *steady*: after it. *rate*: the asymptotic rate of the"
             " method's own noise-free error dynamics. *noise part*: the RMS of the error"
             " minus the noise-free run's over the last half of the run (what the noise"
             " causes, without any transient: a slowly converging method's steady RMSE"
             " still holds its transient). `stationary` is the exact prediction of"
             " `multihop.stationary`.", ""]
    lines += [*_targets(res), "", KCF_NOTE, "", *_descent(res), ""]
    for name, case in res["cases"].items():
        st = case["stationary"]
        lines += [f"### {name}", "",
                  f"Steady state after {_f(case['settling_time'])} s. Exact stationary RMS:"
                  f" hybrid {_f(st['hybrid'], 4)}, hybrid-noise {_f(st['hybrid-noise'], 4)}"
                  f" (**{_f(st['improvement'])}x** better; design {_f(st['design_seconds'])} s,"
                  f" {st['evaluations']} stationary solutions).", "",
                  "| method | RMSE transient | RMSE steady | RMSE of the noise part | bit/s |"
                  " rate (1/s) | rate met | stable |", "|---|---|---|---|---|---|---|---|"]
        for m, row in case["methods"].items():
            lines.append(f"| {m} | {_f(row['rmse_transient'])} | {_f(row['rmse_steady'])} |"
                         f" {_f(row['rmse_noise'])} | {_f(row['bits_per_second'])} |"
                         f" {_f(row['rate'])} | {_f(row['reaches_rate'])} |"
                         f" {_f(row['stable'])} |")
        kf = case["methods"].get("kalman", {}).get("rmse_steady")
        hn = case["methods"].get("hybrid-noise", {}).get("rmse_steady")
        if kf and hn:
            lines += ["", "Distance to the centralised Kalman–Bucy filter (for white noise of"
                      " these intensities, the lower bound of every linear estimator with"
                      " these sensors; for the held noise simulated here, the filter tuned to"
                      f" its intensity): hybrid-noise's steady RMSE"
                      f" is {_f(hn / kf)}x the filter's (the default design's:"
                      f" {_f(case['methods']['hybrid']['rmse_steady'] / kf)}x); the budget"
                      " below says where the excess comes from."]
        fl = case.get("communication_floor")
        if fl:
            comm = case["budget"]["hybrid-noise"]["communication"]
            lines += ["", "Rigorous floor of the communication part for *every* design meeting"
                      " Property 1 at this rate (`multihop.noise_bounds.communication_floor`,"
                      f" {len(fl['blocks'])} qualifying hop blocks): {_f(fl['rms'], 3)};"
                      f" hybrid-noise's communication part is {_f(comm, 3)}"
                      f" ({_f(comm / fl['rms']) if fl['rms'] > 0 else '–'}x the floor)."]
        reasons = [(m, row["reason"]) for m, row in case["methods"].items() if row["reason"]]
        if reasons:
            lines += [""] + [f"* {m}: {r}" for m, r in reasons]
        b0, b1 = case["budget"]["hybrid"], case["budget"]["hybrid-noise"]
        lines += ["", "Error budget (exact stationary RMS, one noise source at a time):", "",
                  "| design | process | measurement | communication |", "|---|---|---|---|",
                  f"| hybrid | {_f(b0['process'])} | {_f(b0['measurement'])} |"
                  f" {_f(b0['communication'])} |",
                  f"| hybrid-noise | {_f(b1['process'])} | {_f(b1['measurement'])} |"
                  f" {_f(b1['communication'])} |", ""]
        if "monte_carlo" in case:
            lines += ["Prediction against the simulator (records between exchanges, after a"
                      " 5 s burn-in from zero error):", "",
                      "| design | runs | predicted | Monte Carlo | gap | 1 s.e. |"
                      " exact solve (s) |", "|---|---|---|---|---|---|---|"]
            for d, mc in case["monte_carlo"].items():
                lines.append(f"| {d} | {mc['runs']} | {_f(mc['predicted_rms'], 4)} |"
                             f" {_f(mc['monte_carlo_rms'], 4)} | {mc['relative_gap']:+.2%} |"
                             f" {mc['standard_error_rel']:.2%} | {_f(mc['exact_seconds'])} |")
            c, c0 = case["certificate"], case["certificate_default"]
            lines += ["", f"Certificate of hybrid-noise: certified rate {_f(c['certified_rate'])}"
                      f" (requested {_f(c['requested_rate'])}), kappa {_f(c['kappa'])},"
                      f" gamma_C {_f(c['gamma_c'])}, gamma_D {_f(c['gamma_d'])}; default"
                      f" design: rate {_f(c0['certified_rate'])}, kappa {_f(c0['kappa'])},"
                      f" gamma_C {_f(c0['gamma_c'])}, gamma_D {_f(c0['gamma_d'])}.", ""]
    lines += _imperfect_lines(res)
    if "scale" in res:
        sc = res["scale"]
        lines += [f"Cost of the exact stationary covariance: {_f(sc['seconds'])} s for a directed"
                  f" ring of {sc['p']} agents with n = {sc['n']} ({sc['hold_steps']} hold steps"
                  " a period, one core); above p n ="
                  f" {sc['exact_limit']} `stationary` refuses with its estimated cost and"
                  " `stationary_monte_carlo` estimates it with a confidence interval.", ""]
    lines += [END, ""]
    return "\n".join(lines)


def _descent(res: Mapping[str, Any]) -> list[str]:
    """The noise design's descent: exact (adjoint) gradient against finite differences."""
    rows = [(name, c["stationary"]) for name, c in res["cases"].items()
            if "finite_differences" in c["stationary"]]
    if not rows:
        return []
    out = ["Descent of the noise design (`noise_design`, L-BFGS-B): the exact gradient from"
           " the adjoint periodic Lyapunov equation against the finite-difference gradient"
           " (one stationary solution per parameter), same start, same family:", "",
           "| scenario | RMS reached, adjoint | RMS reached, finite differences | seconds,"
           " adjoint | seconds, finite differences | speed-up | evaluations (adjoint / fd) |",
           "|---|---|---|---|---|---|---|"]
    for name, st in rows:
        fd = st["finite_differences"]
        out.append(f"| {name} | {_f(st['hybrid-noise'], 6)} | {_f(fd['rms'], 6)} |"
                   f" {_f(st['design_seconds'])} | {_f(fd['seconds'])} |"
                   f" {_f(fd['seconds'] / st['design_seconds'])}x |"
                   f" {st['evaluations']} / {fd['evaluations']} |")
    return out


#: what the measurement showed about the kcf baseline (no number typed here)
KCF_NOTE = ("`kcf`'s consensus gain `eps` is tuned on the last round's gains, and its"
            " per-node covariances do not converge where a node cannot observe the plant"
            " alone: its tuning, hence its noise floor, depends on the run's length (a 10 s"
            " run picks a smaller `eps` and a lower floor than these 20 s runs; the issue's"
            " table was a 10 s run). The hybrid designs do not depend on the duration.")


def _targets(res: Mapping[str, Any]) -> list[str]:
    """The issue's targets, each checked on the measured numbers."""
    out = ["| target (issue 23) | measured | met |", "|---|---|---|"]
    cases = res["cases"]

    def row(text: str, value: str, ok: bool) -> None:
        out.append(f"| {text} | {value} | {'yes' if ok else '**no**'} |")

    if "paper" in cases:
        c = cases["paper"]
        hn, kcf = c["methods"]["hybrid-noise"], c["methods"]["kcf"]
        row("paper: hybrid-noise steady RMSE <= 0.0027", _f(hn["rmse_steady"], 4),
            hn["rmse_steady"] is not None and hn["rmse_steady"] <= 0.0027)
        row("paper: hybrid-noise exact stationary RMS <= 0.0027",
            _f(c["stationary"]["hybrid-noise"], 4), c["stationary"]["hybrid-noise"] <= 0.0027)
        row("paper: at or below kcf (steady RMSE, and its noise part)",
            f"{_f(hn['rmse_steady'], 3)} vs {_f(kcf['rmse_steady'], 3)};"
            f" {_f(hn['rmse_noise'], 3)} vs {_f(kcf['rmse_noise'], 3)}",
            hn["rmse_steady"] <= kcf["rmse_steady"] and hn["rmse_noise"] <= kcf["rmse_noise"])
        if "certificate" in c:
            cc = c["certificate"]
            row("paper: certified rate = requested rate",
                f"{_f(cc['certified_rate'], 6)} / {_f(cc['requested_rate'])}",
                abs(cc["certified_rate"] - cc["requested_rate"]) <= 1e-9 * cc["requested_rate"])
        if "monte_carlo" in c:
            gaps = [abs(v["relative_gap"]) for v in c["monte_carlo"].values()]
            row("paper: prediction within 5 % of a 1000-run Monte Carlo",
                ", ".join(f"{g:.2%}" for g in gaps), max(gaps) <= 0.05)
    for name in ("ring6-hetero", "paper-noisy-link"):
        if name in cases:
            s = cases[name]["stationary"]
            m = cases[name]["methods"]
            steady = m["hybrid"]["rmse_steady"] / m["hybrid-noise"]["rmse_steady"]
            row(f"{name}: noise design beats the default by >= 2x (exact; steady RMSE)",
                f"{_f(s['improvement'])}x; {_f(steady)}x", s["improvement"] >= 2 and steady >= 2)
    return out


def write(res: Mapping[str, Any], folder: Path) -> None:
    """Replace (or append) the section in ``folder/RESULTS.md``; results in ``noise.json``."""
    path = folder / "RESULTS.md"
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    section = markdown(res)
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1].lstrip("\n")
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text, encoding="utf-8")
    (folder / "noise.json").write_text(json.dumps(res, indent=1, allow_nan=False,
                                                  default=_plain) + "\n", encoding="utf-8")


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v))


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``[--quick] [--output DIR] [--from-json FILE]``."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.noise", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small runs (smoke test)")
    ap.add_argument("--output", type=Path, default=HERE, help="folder of RESULTS.md")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="rewrite the section from a noise.json of an earlier run")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.from_json is not None:
        res = json.loads(a.from_json.read_text(encoding="utf-8"))
    else:
        res = run(a.quick)
        res["seconds"] = time.perf_counter() - t0
    write(res, a.output)
    print(f"[noise] wrote {a.output / 'RESULTS.md'} ({res['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


