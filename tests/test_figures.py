"""Figures as a new user meets them: bounds only where the certificate applies, envelopes
of batches, paths drawn as paths, sweep heat maps that fit, and ``--bound`` on the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import osc_toml
from multihop import plotting
from multihop.cli.entry import main
from multihop.examples import oscillators
from multihop.io import save_trajectory
from multihop.io.scenario import example_scenario, example_text
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.scope import NOT_CERTIFIED, uncertified
from multihop.simulation import simulate

OSC = oscillators()


pytestmark = pytest.mark.usefixtures("close_figures")


def _labels(fig):
    return [t.get_text() for leg in fig.legends + [a.get_legend() for a in fig.axes]
            if leg is not None for t in leg.get_texts()] + \
        [str(h.get_label()) for a in fig.axes for h in a.get_lines()]


def test_scope_names_every_uncovered_setting():
    sc = example_scenario("paper", overrides=["simulation.timing.jitter=0.01",
                                              "simulation.timing.loss=0.1"])
    assert uncertified(sc.simulation) == f"{NOT_CERTIFIED} (jitter 0.01 s, loss 0.1)"


@pytest.mark.parametrize(("overrides", "drawn"), [({}, True), ({"delay": 0.005}, False),
                                                  ({"loss": 0.2}, False)])
def test_bound_only_where_it_applies(paper_design, paper_certificate, overrides, drawn):
    obs, cert = paper_design, paper_certificate
    sc = obs.scenario
    tr = simulate(sc, obs, duration=1.0, **overrides)
    fig = plotting.plot_error_norms(tr, certificate=cert)
    dashed = [h for h in fig.axes[0].get_lines() if h.get_linestyle() == "--"]
    assert bool(dashed) is drawn
    said = any(NOT_CERTIFIED in label for label in _labels(fig))
    assert said is not drawn


def test_comparison_with_delay_is_labelled_not_certified(paper_design, paper_certificate):
    obs, cert = paper_design, paper_certificate
    sc = obs.scenario
    nominal = simulate(sc, obs, duration=1.0)
    delayed = simulate(sc, obs, duration=1.0, delay=0.005)
    fig = plotting.plot_error_comparison(nominal, delayed, certificate=cert, label="delay")
    assert not [h for h in fig.axes[0].get_lines() if h.get_linestyle() == "--"]
    assert any(f"{NOT_CERTIFIED} (delay 0.005 s)" in label for label in _labels(fig))


def test_batches_are_drawn_as_envelopes(paper_design):
    obs = paper_design
    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.5, runs=5, process=0.02)
    fig = plotting.plot_error_norms(tr)
    a = fig.axes[0]
    bands = [c for c in a.collections if "Poly" in type(c).__name__]
    assert len(bands) == sc.p                   # one band per agent
    medians = [h for h in a.get_lines() if str(h.get_label()).startswith("agent")]
    assert len(medians) == sc.p                 # one median per agent, not runs x agents
    assert np.all(np.isfinite(bands[0].get_paths()[0].vertices[:, 1]))


def test_path_is_drawn_as_a_path_with_separate_labels():
    names = [str(k) for k in range(6)]
    edges = tuple((names[k], names[k + 1]) for k in range(5))
    C = np.eye(6)
    sc = Scenario(Plant(np.diag(-np.arange(1.0, 7.0))),
                  tuple(Agent(n, C[k:k + 1]) for k, n in enumerate(names)),
                  Network(edges, 0.1), DesignSpec(0.5))
    fig = plotting.plot_network(sc)
    a = fig.axes[0]
    fig.canvas.draw()
    nodes = a.collections[0].get_offsets()
    assert np.ptp(nodes[:, 1]) == 0  # on one line
    assert sorted(nodes[:, 0]) == list(nodes[:, 0]) or np.all(np.diff(nodes[:, 0]) != 0)
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in a.texts if t.get_text().startswith("$\\ell$")]
    assert len(boxes) == 6
    for i, b1 in enumerate(boxes):
        for b2 in boxes[i + 1:]:
            assert not b1.overlaps(b2)


OSC_TOML = osc_toml(1.0)


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    """A 2 x 2 sweep (period x loss), run inline."""
    pytest.importorskip("xarray")
    from multihop.sweeps import sweep

    folder = tmp_path_factory.mktemp("sweep")
    (folder / "osc.toml").write_text(OSC_TOML)
    return sweep(folder / "osc.toml", ["network.period=0.1,0.2", "simulation.timing.loss=0,0.3"],
                 runs=2, samples=10, scheduler="inline", output=folder / "s.nc")


def test_sweep_bounds_only_where_they_apply(small_sweep):
    from multihop.sweeps import plot_decay_rate, plot_envelopes

    fig = plot_envelopes(small_sweep)
    for ax in fig.axes:
        lossy = "loss = 0.3" in ax.get_title()
        bounds = [h for h in ax.get_lines() if h.get_label() == "certified bound"]
        notes = [t.get_text() for t in ax.texts if NOT_CERTIFIED.split()[0] in t.get_text()]
        assert bool(bounds) is not lossy, ax.get_title()
        assert bool(notes) is lossy, ax.get_title()
    ax = plot_decay_rate(small_sweep, "period")
    labels = [str(h.get_label()) for h in ax.get_lines()]
    assert any(NOT_CERTIFIED in label and "loss = 0.3" in label for label in labels), labels


def test_small_heatmap_keeps_title_and_colour_bar_label_inside(small_sweep):
    from multihop.sweeps import plot_steady_heatmap

    ax = plot_steady_heatmap(small_sweep)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = ax.figure
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    inside = fig.bbox
    bar_label = fig.axes[1].yaxis.label
    for text in (ax.title, bar_label):
        box = text.get_window_extent(renderer)
        assert inside.x0 - 1 <= box.x0, text.get_text()
        assert box.x1 <= inside.x1 + 1, text.get_text()
        assert inside.y0 - 1 <= box.y0, text.get_text()
        assert box.y1 <= inside.y1 + 1, text.get_text()


@pytest.mark.slow
@pytest.mark.parametrize("command", ["simulate", "plot"])
def test_cli_bound(capsys, tmp_path, command):
    paper_file = tmp_path / "paper.toml"
    paper_file.write_text(example_text("paper"))
    run = tmp_path / "run.nc"
    args = ["simulate", str(paper_file), "-o", str(run), "--set", "simulation.duration=0.5"]
    if command == "simulate":
        args += ["--plot", str(tmp_path / "e.png"), "--bound"]
    assert main(args) == 0, capsys.readouterr().err
    if command == "plot":
        assert main(["plot", str(run), "-o", str(tmp_path / "e.png"), "--bound"]) == 0
    assert (tmp_path / "e.png").read_bytes().startswith(b"\x89PNG")
    capsys.readouterr()
    code = main(["plot", str(run), "-o", str(tmp_path / "g.png"), "--kind", "graph", "--bound"])
    assert code == 2
    assert "--bound` applies to --kind errors only" in capsys.readouterr().err


def test_hybrid_time_view_draws_jumps_dashed(paper_design, capsys, tmp_path):
    from multihop.plotting.hybrid import plot_hybrid_time

    obs = paper_design

    sc = obs.scenario
    tr = simulate(sc, obs, duration=0.5)
    fig = plot_hybrid_time(tr)
    a, top = fig.axes
    dashed = [h for h in a.get_lines() if h.get_linestyle() == "--" and h.get_xdata().size]
    assert len(dashed) == sc.p * tr.jump_index.size       # one dashed segment per jump, agent
    x = dashed[0].get_xdata()
    assert x[0] == x[1]                                   # vertical: same t, j -> j + 1
    assert top.get_xlabel() == "jumps j"
    assert [t.get_text() for t in top.get_xticklabels()] == [str(j) for j in range(1, 6)]
    run = tmp_path / "run.npz"
    save_trajectory(tr, run)
    assert main(["plot", str(run), "-o", str(tmp_path / "h.png"), "--kind", "hybrid"]) == 0
    assert (tmp_path / "h.png").read_bytes().startswith(b"\x89PNG")
