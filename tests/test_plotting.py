"""Figures (``multihop.plotting``): what is drawn, on which axes, and the error paths."""

from __future__ import annotations

import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import LineCollection

from multihop import plotting
from multihop.certificate import Certificate, CombinedDetails
from multihop.decomposition import decompose
from multihop.exceptions import InvalidInputError, OutputExistsError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.simulation import simulate

pytestmark = pytest.mark.usefixtures("close_figures")


@pytest.fixture(scope="module")
def runs(paper_scenario):
    """Nominal and noisy 2-s runs of the paper example."""
    nominal = simulate(paper_scenario, duration=2.0)
    noisy = simulate(paper_scenario, duration=2.0, process=0.02, measurement=0.01,
                     communication=0.01)
    return nominal, noisy


def fake_certificate(rate=0.9, kappa=20.0, gc=10.0, gd=5.0):
    return Certificate("direct", rate, 1.0, 0.9, 0.9, kappa, gc, gd, CombinedDetails({}))


def test_estimates_one_panel_per_state_with_hops(runs):
    fig = plotting.plot_estimates(runs[0], "3")
    axes = fig.axes
    assert len(axes) == 4
    titles = [a.get_title(loc="left") for a in axes]
    assert "through jumps (hop 1)" in titles[0]
    assert "own sensor (hop 0)" in titles[2]
    a = axes[0]
    plant, est = a.get_lines()[:2]
    tr = runs[0].run(0)
    assert np.array_equal(plant.get_ydata(), tr.x[:, 0])
    assert np.array_equal(est.get_ydata(), tr.xhat[:, 2, 0])
    assert est.get_linestyle() == "--"
    assert a.get_xlabel() == ""
    assert axes[2].get_xlabel() == "time t [s]"
    # jumps visible: the arc keeps both values at each jump (a vertical segment)
    k = tr.jump_index
    assert np.any(tr.xhat[k + 1, 2, 0] != tr.xhat[k, 2, 0])
    ticks = [c for c in a.collections if isinstance(c, LineCollection)]
    assert len(ticks[0].get_segments()) == tr.jump_times.size
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "plant state $x_k$"
    assert "agent 3" in labels[1]


def test_estimates_on_given_axes(runs):
    fig, ax = plt.subplots()
    assert plotting.plot_estimates(runs[0], "1", ax=ax, states=[0, 1], title="t") is fig
    assert len(ax.get_lines()) == 4
    assert ax.get_title(loc="left") == "t"
    fig, axs = plt.subplots(1, 2)
    plotting.plot_estimates(runs[0], "1", ax=axs, states=[2, 3])
    assert all(len(a.get_lines()) == 2 for a in axs)
    with pytest.raises(InvalidInputError, match="`ax` has 2 Axes for 4 states"):
        plotting.plot_estimates(runs[0], "1", ax=axs)


def test_estimates_errors(runs):
    with pytest.raises(InvalidInputError, match="unknown agent '9'; known agents: '1'"):
        plotting.plot_estimates(runs[0], "9")
    with pytest.raises(InvalidInputError, match=r"`states` must be indices in 0\.\.3"):
        plotting.plot_estimates(runs[0], "1", states=[4])
    with pytest.raises(InvalidInputError, match="`run` = 1"):
        plotting.plot_estimates(runs[0], "1", run=1)
    with pytest.raises(InvalidInputError, match="expected a Trajectory"):
        plotting.plot_estimates("run.npz", "1")  # type: ignore[arg-type]


def test_error_norms_log_scale_legend_and_units(runs):
    fig = plotting.plot_error_norms(runs[0])
    a = fig.axes[0]
    assert a.get_yscale() == "log"
    assert a.get_xlabel() == "time t [s]"
    assert "state units" in a.get_ylabel()
    assert [t.get_text() for t in a.get_legend().get_texts()] == \
        ["agent 1", "agent 2", "agent 3", "agent 4"]
    colours = [ln.get_color() for ln in a.get_lines()]
    assert colours == [plotting.agent_colour(i) for i in range(4)]
    lo, hi = a.get_ylim()
    e = runs[0].error_norm
    assert lo <= e.min()
    assert hi >= e.max()


def test_error_norms_with_certificate_and_iss_bound(runs):
    cert = fake_certificate()
    nominal, noisy = runs
    fig = plotting.plot_error_norms(nominal, certificate=cert, stacked=True)
    a = fig.axes[0]
    decay = [ln for ln in a.get_lines() if ln.get_label().startswith("certified")]
    assert len(decay) == 1
    assert decay[0].get_linestyle() == "--"
    assert "stacked $|e(0)|$" in decay[0].get_label()
    e0 = nominal.run(0).stacked_error_norm[0]
    assert decay[0].get_ydata()[0] == pytest.approx(20.0 * e0)
    assert not [ln for ln in a.get_lines() if ln.get_label().startswith("ISS")]
    assert any(ln.get_label() == "stacked $|e|$" for ln in a.get_lines())
    # realised d_sup, w_sup by default: the ISS bound appears for the noisy run
    a = plotting.plot_error_norms(noisy, certificate=cert).axes[0]
    iss = [ln for ln in a.get_lines() if ln.get_label().startswith("ISS")]
    assert len(iss) == 1
    one = noisy.run(0)
    floor = 10.0 * one.d_sup + 5.0 * one.w_sup
    assert iss[0].get_ydata()[-1] == pytest.approx(
        20.0 * np.exp(-0.9 * 2.0) * one.stacked_error_norm[0] + floor)
    below = a.get_legend()  # bounds are listed in the legend below the axes
    assert any(t.get_text().startswith("ISS") for t in below.get_texts())


def test_error_norms_of_a_batch(paper_scenario):
    batch = simulate(paper_scenario, duration=0.5, runs=3, process=0.01)
    a = plotting.plot_error_norms(batch, agents=["2"]).axes[0]
    labels = [str(h.get_label()) for h in a.get_lines()]
    assert labels == ["agent 2", "median (line) and min-max (band) of 3 runs"]  # no run lines


def test_comparison_opaque_against_transparent(runs):
    nominal, noisy = runs
    fig = plotting.plot_error_comparison(nominal, noisy, certificate=fake_certificate(),
                                         label="noise", d_inf=0.04, w_inf=0.02)
    a = fig.axes[0]
    data = [ln for ln in a.get_lines() if not ln.get_label().startswith(("certified", "ISS"))]
    faint = [ln for ln in data if ln.get_alpha() == plotting.COMPARE_ALPHA]
    solid = [ln for ln in data if ln.get_alpha() == 1.0]
    assert len(faint) == len(solid) == 4
    assert [ln.get_color() for ln in faint] == [ln.get_color() for ln in solid]
    assert np.array_equal(faint[1].get_ydata(), noisy.run(0).error_norm[:, 1])
    legends = [c for c in a.get_children() if c.__class__.__name__ == "Legend"]
    texts = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert "nominal (opaque)" in texts
    assert "noise (transparent)" in texts
    assert any(t.startswith("ISS bound") and "0.04" in t for t in texts)


def test_comparison_needs_the_same_agents(runs):
    other = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]), (Agent("a", [[1.0, 0.0]]),
                                                         Agent("b", [])),
                     Network((("a", "b"),), 0.1), DesignSpec(1.0))
    tr = simulate(other, duration=0.3, x0=[1.0, 0.0])
    with pytest.raises(InvalidInputError, match="different agents"):
        plotting.plot_error_comparison(runs[0], tr)


def test_network_shows_hops_and_dims(paper_scenario):
    fig = plotting.plot_network(paper_scenario)
    a = fig.axes[0]
    texts = [t.get_text() for t in a.texts]
    assert "$\\ell$ = 2\n2·0·2·0" in texts
    assert "$\\ell$ = 1\n2·2·0" in texts
    assert a.get_title(loc="left") == "network of 'paper-example'"
    assert len(a.patches) >= 4  # the arrows
    legend = [t.get_text() for t in a.get_legend().get_texts()]
    assert legend == ["$\\ell_i$ = 1", "$\\ell_i$ = 2"]
    # a Decomposition works too, on given axes
    _, ax = plt.subplots()
    plotting.plot_network(decompose(paper_scenario), ax=ax)
    assert len(ax.texts) == len(texts)


def test_network_without_sensor_and_not_detectable():
    sc = Scenario(Plant([[0.0, 1.0], [-1.0, 0.0]]),
                  (Agent("a", [[1.0, 0.0]]), Agent("b", [])),
                  Network((("b", "a"),), 0.1), DesignSpec(1.0))
    with pytest.warns(UserWarning, match="drawing the network without l_i"):
        fig = plotting.plot_network(sc)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "not detectable\n(no sensor)" in texts
    with pytest.raises(InvalidInputError, match="needs a Scenario or a Decomposition"):
        plotting.plot_network("paper.toml")  # type: ignore[arg-type]


def test_save_figure(tmp_path, runs):
    fig = plotting.plot_error_norms(runs[0])
    png = plotting.save_figure(fig, tmp_path / "f.png", dpi=50)
    assert png.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(OutputExistsError, match="exists; pass force=True"):
        plotting.save_figure(fig, png, force=False)
    with pytest.raises(InvalidInputError, match=r"use one of the suffixes .*\.png"):
        plotting.save_figure(fig, tmp_path / "f.txt")
    with pytest.raises(InvalidInputError, match="does not exist"):
        plotting.save_figure(fig, tmp_path / "no" / "f.pdf")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]


def test_only_plotting_imports_matplotlib():
    code = ("import sys, multihop, multihop.cli, multihop.experiments;"
            " bad = sorted(m for m in sys.modules if m.startswith('matplotlib'));"
            " assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
