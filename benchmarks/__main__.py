"""``python -m benchmarks [--quick] [--output DIR]``: measure, write RESULTS.md and results.json.

Sections (issue 5):

(a) :mod:`.simulation` the engine against solve_ivp and forward Euler, with accuracy;
(b) :mod:`.design_cost` decomposition, gains and certificates vs p and vs n;
(c) :mod:`.montecarlo` batched runs against a loop of single runs;
(d) :mod:`.machine` inner-loop flop rate against numpy's matmul, and peak memory.

``--quick`` runs tiny sizes (well under two minutes; the test suite uses it);
``--output`` chooses where the two files go (default: this folder). Run the full
benchmark with ``OPENBLAS_NUM_THREADS=1`` (set here if unset, before numpy loads).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

__all__ = ["main"]

HERE = Path(__file__).resolve().parent


def _log(quiet: bool) -> Any:
    def log(msg: str) -> None:
        if not quiet:
            print(msg, flush=True)
    return log


def measure(quick: bool, log: Any = print) -> dict[str, Any]:
    """Run every section; return the results (what ``results.json`` holds)."""
    from . import certificates, design_cost, machine, montecarlo, simulation
    from .config import FULL, QUICK
    from .machine_info import describe
    from .targets import evaluate

    cfg = QUICK if quick else FULL
    t0 = time.perf_counter()
    res: dict[str, Any] = {"quick": quick, "meta": describe(), "config": asdict(cfg)}
    res["simulation"], designs = simulation.run(cfg, log)
    res["design"] = design_cost.run(cfg, log)
    res["montecarlo"] = montecarlo.run(cfg, log)
    res["machine"] = machine.run(cfg, designs, log)
    res["certificates"] = certificates.run(quick, log)
    res["targets"] = evaluate(res)
    res["meta_end"] = describe()
    res["wall_seconds"] = time.perf_counter() - t0
    return res


def _sections(text: str) -> dict[str, str]:
    """``## `` heading -> the section's text (to the next ``## `` heading or the end)."""
    out: dict[str, str] = {}
    parts = ("\n" + text).split("\n## ")
    for part in parts[1:]:
        head = part.split("\n", 1)[0]
        out[head] = "## " + part.rstrip("\n") + "\n"
    return out


def keep_other_sections(old: str, new: str) -> str:
    r"""``new``, with the sections of ``old`` that ``new`` lacks appended in their order.

    Examples
    --------
    >>> keep_other_sections("# B\n\n## (a) x\n1\n\n## (g) y\n2\n", "# B\n\n## (a) x\n3\n")
    '# B\n\n## (a) x\n3\n\n## (g) y\n2\n'
    """
    have = _sections(new)
    extra = [body for head, body in _sections(old).items() if head not in have]
    if not extra:
        return new
    return new.rstrip("\n") + "\n\n" + "\n".join(extra)


def write(res: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """Write ``results.json`` and ``RESULTS.md`` into ``out``."""
    from .report import jsonable, render

    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "results.json", out / "RESULTS.md"
    js.write_text(json.dumps(jsonable(res), indent=1, sort_keys=False) + "\n",
                  encoding="utf-8")
    text = render(res)
    if md.is_file():                 # sections other scripts write ((f), (g), (i) ...) are kept
        text = keep_other_sections(md.read_text(encoding="utf-8"), text)
    md.write_text(text, encoding="utf-8")
    extra = out / "issue24.json"     # the issue 24 section (python -m benchmarks.issue24)
    if extra.is_file():
        from .issue24 import report as report24
        from .issue24 import write_section

        write_section(report24(json.loads(extra.read_text(encoding="utf-8"))), md)
    return js, md


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (under two minutes)")
    ap.add_argument("--output", type=Path, default=HERE,
                    help="folder for RESULTS.md and results.json (default: benchmarks/)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--render", type=Path, metavar="JSON",
                    help="measure nothing: re-render RESULTS.md from a results.json")
    args = ap.parse_args(argv)
    if args.render is not None:
        from .targets import evaluate

        res = json.loads(args.render.read_text(encoding="utf-8"))
        res["targets"] = evaluate(res)
    else:
        res = measure(args.quick, _log(args.quiet))
        res["command"] = "python -m benchmarks" + (" --quick" if args.quick else "")
    js, md = write(res, args.output)
    print(f"wrote {md} and {js} ({res['wall_seconds']:.0f} s)")
    for t in res["targets"]:
        state = "-" if t["met"] is None else ("met" if t["met"] else "MISSED")
        print(f"  [{state:>6}] {t['target']}: {t['value']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
