"""``python -m benchmarks.update_certificates``: rerun section (e) only, splice it into RESULTS.md.

The other sections keep the measurements (and text) already in ``results.json``
and ``RESULTS.md``; the full ``python -m benchmarks`` reruns everything.
``--render-only`` re-renders section (e) from ``results.json`` without measuring.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
from pathlib import Path

from . import certificates
from .report import certificates_section, jsonable

HERE_RESULTS = Path(__file__).resolve().parent


def splice(res: dict) -> None:
    """Re-render section (e) of RESULTS.md from ``res`` (the other sections are kept)."""
    md = HERE_RESULTS / "RESULTS.md"
    text = md.read_text()
    start = text.find("## (e) Certificates at scale")
    # section (e) ends at the next section of its level: the sections after it are kept
    end = text.find("\n## ", start + 1) + 1 if start >= 0 else -1
    if end <= 0:
        end = text.find("## Profiles and proposed changes")
    section = "\n".join(certificates_section(res))
    text = text[:start if start >= 0 else end] + section + text[end:]
    md.write_text(text)


def main() -> None:
    import sys

    path = HERE_RESULTS / "results.json"
    res = json.loads(path.read_text())
    if "--render-only" not in sys.argv[1:]:
        res["certificates"] = certificates.run(False)
        path.write_text(json.dumps(jsonable(res), indent=1, sort_keys=False) + "\n")
    splice(res)
    print(certificates.render(res["certificates"]))


if __name__ == "__main__":
    main()
