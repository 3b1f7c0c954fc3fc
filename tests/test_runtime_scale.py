"""A network's worth of agents on loopback: 50 agents, several per process (integration tier)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import KEY, free_base
from multihop import design
from multihop.examples import deep_chain
from multihop.runtime import RuntimeConfig, replay, run_live

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_fifty_agents_thirteen_per_process(tmp_path):
    sc = deep_chain(50)
    obs = design(sc)
    cfg = RuntimeConfig.build(sc, None, base_port=free_base(50), loopback=True, duration=6.0,
                              key=KEY)
    live = run_live(sc, obs, cfg, x0=np.ones(sc.n), agents_per_process=13, keep=tmp_path)
    pids = {p.read_text() for p in tmp_path.glob("agent-*-0.pid")}
    assert len(pids) == 4                              # 13 + 13 + 13 + 11 agents
    assert live.status == "ok"
    tr, t = live.trajectory.run(0), live.trace
    assert np.isfinite(tr.xhat).all()                  # every agent, every step
    assert t["count_agent"].size == 50
    assert np.all(t["count_jumps"] == 60)
    expected = int(t["count_expected"].sum())
    assert expected == 50 * 60
    on_time = int(t["count_applied"].sum()) / expected
    assert on_time > 0.5, on_time                      # loaded CI: most; an idle machine: all
    assert int(t["count_late"].sum() + t["count_missed"].sum() + t["count_applied"].sum()) \
        == expected
    e = tr.stacked_error_norm
    assert e[-1] < 0.5 * e[0]
    res = replay(live)
    assert res.max_rel_error <= 1e-6
    assert res.content_error <= 1e-12


def test_the_runtime_benchmark_rows_run():
    """``benchmarks/runtime.py``: the bare loop and a small live ring (no timing asserted)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.runtime import bare_loop, live_ring

    bare = bare_loop(4, 0.5)
    assert bare["sent"] == 20
    assert bare["received"] == 20
    assert bare["cpu_per_agent_second"] > 0
    row = live_ring(4, 1.5, per_process=2)
    assert row["processes"] == 2
    assert row["expected"] == 4 * 15
    assert row["replay_error"] <= 1e-6
    assert row["cpu_seconds"] > 0
    assert row["bits_per_second"] > 0
    assert row["cross_edges"] == 2                    # agents (0, 1) and (2, 3): 1 -> 2, 3 -> 0
    assert 0.0 <= row["on_time_cross"] <= 1.0
    assert row["on_time_within"] == 1.0               # the scheduler of one task per process


def test_section_i_is_written_from_the_json(tmp_path):
    """``--write-results``: RESULTS.md section (i) rendered from the JSON, the rest kept."""
    import json
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from benchmarks.runtime import SECTION, main

    res = json.loads((root / "benchmarks" / "runtime_results.json").read_text())
    md = tmp_path / "RESULTS.md"
    md.write_text(f"# R\n\n## (h) before\n\ntext\n\n{SECTION}\n\nstale-text-marker\n\n"
                  "## (j) after\n\nmore\n")
    js = tmp_path / "r.json"
    js.write_text(json.dumps(res))
    assert main(["--output", str(js), "--write-results", str(md), "--from-json"]) == 0
    text = md.read_text()
    assert text.startswith("# R\n\n## (h) before\n\ntext\n\n" + SECTION)
    assert text.endswith("## (j) after\n\nmore\n")
    assert "stale-text-marker" not in text
    for r in res["live"]:
        assert f"| {100 * r['on_time']:.2f} % |" in text
    bare = tmp_path / "fresh.md"                      # as `python -m benchmarks` leaves it
    bare.write_text("# R\n\n## (h) before\n")
    assert main(["--output", str(js), "--write-results", str(bare), "--from-json"]) == 0
    assert bare.read_text().startswith("# R\n\n## (h) before\n\n" + SECTION)
