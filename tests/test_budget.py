"""The certificate budget is enforced, the estimate is measured, the progress is monotone.

A rung that runs past ``budget`` is stopped at one of its progress
checkpoints (a cooperative deadline on the smaller of CPU and wall-clock
time): ``auto`` then falls back to ``cascade``, ``all`` skips it by name, and
no constant is ever taken from a stopped rung. These tests use a registered
"slow" rung whose estimate says 0 s and whose loop never ends by itself
(bounded here, so that a broken deadline fails instead of hanging).
"""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from multihop import design, examples
from multihop.certificate import ladder
from multihop.certificate.ladder import Monotone, certify, certify_all
from multihop.certificate.rungs import Constants, Rung, register, rung, unregister
from multihop.io.summaries import certificate_report

#: iterations after which the slow rung gives up (far more than any budget below allows)
SPIN = 5_000_000


def _slow_run(ed, rate, grid, progress):
    x = 0.0
    for k in range(SPIN):
        x += math.sin(k)  # work, so that CPU time passes too
        if k % 1000 == 0:
            progress(min(0.99, k / SPIN))
    return Constants(1.0, 1.0, 1.0, rung("direct").name)  # never reached within the budget


def _slow(name: str) -> Rung:
    return Rung(name, f"{name}: a rung that overruns its estimate", True,
                lambda ed, rate: 0.0, _slow_run)


@pytest.fixture(scope="module")
def obs():
    return design(examples.paper())


def _monotone(seen: list[float]) -> bool:
    return all(0.0 <= a <= b <= 1.0 for a, b in itertools.pairwise(seen))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.lists(st.floats(-1.0, 2.0), max_size=8), max_size=5),
       st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
@pytest.mark.slow  # over ~0.6 s of CPU: the fast tier stays under a minute
def test_monotone_never_moves_back_and_ends_full(steps, shares) -> None:
    seen: list[float] = []
    bar = Monotone(seen.append)
    for values, share in zip(steps, shares, strict=False):
        step = bar.segment(share)
        for v in values:
            step(v)
    bar.done()
    assert _monotone(seen)
    assert seen[-1] == 1.0
    assert len(set(seen)) == len(seen)  # only changes are reported


def test_the_certificate_bar_is_monotone_and_ends_full(obs) -> None:
    seen: list[float] = []
    cert = certify(obs, progress=seen.append)
    assert cert.method == "direct"
    assert len(seen) > 3
    assert _monotone(seen)
    assert seen[-1] == 1.0


def test_the_estimate_and_the_time_taken_are_recorded(obs) -> None:
    cert = certify(obs)
    assert cert.estimated_seconds is not None
    assert cert.estimated_seconds > 0
    assert cert.seconds > 0
    assert not any("took" in n for n in cert.notes)  # notes do not depend on the load
    rep = certificate_report(cert)
    assert rep["seconds"] == cert.seconds
    assert rep["estimated_seconds"] == cert.estimated_seconds


def test_a_named_method_is_not_budgeted(obs) -> None:
    cert = certify(obs, method="direct", budget=1e-9)
    assert cert.method == "direct"
    assert math.isfinite(cert.kappa)


def _quick_cascade(ed, rate, grid, progress):
    progress(0.5)
    progress(1.0)
    return Constants(50.0, 60.0, 70.0, None)


def test_auto_falls_back_to_the_cascade_when_direct_overruns(obs, monkeypatch) -> None:
    slow = _slow("direct")
    quick = Rung("cascade", "cascade (a quick stand-in)", False, lambda ed, rate: 0.0,
                 _quick_cascade)
    swap = {"direct": slow, "cascade": quick}
    monkeypatch.setattr(ladder, "rung", lambda name: swap.get(name) or rung(name))
    seen: list[float] = []
    cert = certify(obs, budget=0.2, progress=seen.append)
    assert cert.method == "cascade"
    assert cert.kappa >= 50.0                 # the stand-in's constants, never the slow rung's
    (why,) = [n for n in cert.notes if n.startswith("auto: cascade because")]
    assert "direct was stopped after" in why
    assert "budget of 0.2 s" in why
    assert _monotone(seen)
    assert seen[-1] == 1.0


@pytest.mark.slow
def test_auto_stops_an_overrunning_direct_rung_and_falls_back(obs, monkeypatch) -> None:
    slow = _slow("direct")
    monkeypatch.setattr(ladder, "rung", lambda name: slow if name == "direct" else rung(name))
    seen: list[float] = []
    cert = certify(obs, budget=0.3, progress=seen.append)
    assert cert.method == "cascade"           # the real cascade: its constants are genuine
    assert cert.kappa > 1.0
    assert cert.kappa != 1.0
    (why,) = [n for n in cert.notes if n.startswith("auto: cascade because")]
    assert "direct was stopped after" in why
    assert "budget of 0.3 s" in why
    assert _monotone(seen)
    assert seen[-1] == 1.0


def test_all_skips_an_overrunning_rung_by_name(obs, monkeypatch) -> None:
    quick = Rung("quick", "quick: a stand-in that finishes at once", True,
                 lambda ed, rate: 0.0, _quick_cascade)
    costly = Rung("costly", "costly: estimated far over any budget", True,
                  lambda ed, rate: 1e9, _slow_run)
    for r in (quick, _slow("slow"), costly):
        register(r)
    monkeypatch.setattr(ladder, "rungs", lambda: (quick, rung("slow"), costly))
    try:
        seen: list[float] = []
        out, skipped = certify_all(obs, budget=0.3, progress=seen.append)
    finally:
        for name in ("quick", "slow", "costly"):
            unregister(name)
    assert "slow" not in out                        # no constant from a stopped rung
    assert skipped["slow"].startswith("stopped after")
    assert "budget of 0.3 s" in skipped["slow"]
    assert "estimated 0 s" in skipped["slow"]
    assert list(out) == ["quick"]                   # the others still ran
    assert out["quick"].kappa >= 50.0
    assert skipped["costly"].startswith("estimated 1e+09 s > budget")  # never started
    assert _monotone(seen)
    assert seen[-1] == 1.0
