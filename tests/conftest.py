"""Suite-wide settings and the ``paper_*`` fixture family (see tests/README.md).

The fixtures build the paper's Section V example once per session: scenarios,
designs and certificates are frozen (their arrays read-only), so one instance
can serve every test. A test that needs a variation builds it with
:func:`multihop.examples.paper` or :func:`helpers.paper_at_radius`.
"""

import os
import sys
import time

# Many tiny expm / eigvalsh calls: OpenBLAS threads only add contention on small
# matrices (100x slower on a loaded 2-core machine). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")
sys.path.insert(0, os.path.dirname(__file__))

settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")


import pytest  # noqa: E402

from helpers import paper_at_radius  # noqa: E402
from multihop import certify, design, example_scenario  # noqa: E402
from multihop.io.scenario import example_text  # noqa: E402


# -- the paper family ---------------------------------------------------------------------------
@pytest.fixture(scope="session")
def paper_scenario():
    """The packaged Section V example, ``example_scenario("paper")`` (``paper.toml``).

    Four agents on a directed ring, the recommended ``"graded"`` consensus
    targets, simulation settings of the file (10 s, ``x0 = PAPER_X0``).
    """
    return example_scenario("paper")


@pytest.fixture(scope="session")
def paper_design(paper_scenario):
    """``design(paper_scenario)``; its scenario is ``paper_design.scenario``."""
    return design(paper_scenario)


@pytest.fixture(scope="session")
def paper_certificate(paper_design):
    """``certify(paper_design)`` with the default method and budget."""
    return certify(paper_design)


@pytest.fixture(scope="session")
def paper_own_design():
    """The paper's own consensus targets (every hop at ``exp(-rate T)``), as ``reproduce paper``.

    ``design(example_scenario("paper", overrides=["design.consensus=paper"]))``.
    """
    return design(example_scenario("paper", overrides=["design.consensus=paper"]))


@pytest.fixture(scope="session")
def paper_radius_design():
    """The simulation tests' design: :func:`helpers.paper_at_radius` (radius ``exp(-0.1)``).

    Hold step 1 ms, 10 s, scenario named ``"paper"``; the scenario is
    ``paper_radius_design.scenario``.
    """
    return design(paper_at_radius())


@pytest.fixture(scope="session")
def five_oscillators_design():
    """``design(oscillators([1, 2, 3, 4, 5]))``: gains ~9e6, the overflow / tightness case."""
    from multihop.examples import oscillators

    return design(oscillators([1.0, 2.0, 3.0, 4.0, 5.0]))


@pytest.fixture(scope="session")
def five_oscillators_direct(five_oscillators_design):
    """``certify(five_oscillators_design, method="direct")`` (two slow tests share it)."""
    return certify(five_oscillators_design, method="direct")


@pytest.fixture
def paper_file(tmp_path):
    """The packaged paper example written to ``tmp_path / "paper.toml"``."""
    path = tmp_path / "paper.toml"
    path.write_text(example_text("paper"))
    return path


@pytest.fixture
def cli(capsys):
    """``cli(*args) -> (exit code, stdout, stderr)`` of ``multihop`` in this process."""
    from multihop.cli.entry import main

    def run(*args):
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture
def close_figures():
    """Close every matplotlib figure after the test (``pytest.mark.usefixtures``)."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


# -- tiers ---------------------------------------------------------------------------------------
#: doctests of src/ that take more than ~1.5 s each (measured on the 2-core machine): they run
#: in the slow tier, so the fast tier stays under a minute. Each still runs in the whole suite.
SLOW_DOCTESTS = frozenset({
    "multihop.design_noise.noise_design",              # designs and certifies a noisy ring
    "multihop.certificate.ladder.certify",             # the ladder, several rungs
    "multihop.robust.margins.margin",                  # a margin search
    "multihop.robust.certify.certify_robust",          # robust certificates
    "multihop.robust.certify.certify",
    "multihop.baselines.comparison.compare",           # every estimator, simulated
    "multihop.baselines.figures.plot_envelopes",        # simulates and draws the envelopes
})


def pytest_collection_modifyitems(config, items):
    """Mark the doctests of :data:`SLOW_DOCTESTS` ``slow`` (src/ has no conftest of its own)."""
    for item in items:
        if isinstance(item, pytest.DoctestItem) and item.name in SLOW_DOCTESTS:
            item.add_marker(pytest.mark.slow)


# -- CPU time per test (--cpu-durations) --------------------------------------------------------
def pytest_addoption(parser):
    parser.addoption(
        "--cpu-durations", type=int, default=None, metavar="N",
        help="list the N tests that used the most CPU time of this process (setup, call and"
             " teardown): unlike --durations, hardly changed by other load on the machine",
    )


_CPU_SECONDS: dict[str, float] = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if item.config.getoption("--cpu-durations") is None:
        yield
        return
    start = time.process_time()
    yield
    _CPU_SECONDS[item.nodeid] = time.process_time() - start


def pytest_terminal_summary(terminalreporter, config):
    n = config.getoption("--cpu-durations")
    if n is None or not _CPU_SECONDS:
        return
    rows = sorted(_CPU_SECONDS.items(), key=lambda kv: -kv[1])
    terminalreporter.write_sep("=", f"top {n} CPU times (process time, s)")
    for nodeid, seconds in rows[:n]:
        terminalreporter.write_line(f"{seconds:7.2f}  {nodeid}")
    terminalreporter.write_line(f"{sum(_CPU_SECONDS.values()):7.2f}  in all {len(rows)} tests")


@pytest.fixture(autouse=True)
def _crash_files_in_tmp(tmp_path_factory, monkeypatch):
    """Internal errors save a traceback under ``$XDG_CACHE_HOME``: the tests' go to a temp dir."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.getbasetemp() / "xdg-cache"))
