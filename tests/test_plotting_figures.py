"""The figures' labels: axes with units, titles naming the scenario, the legends and notes the issue asked for
(trajectories: top view, same limits in every panel, one colour bar for depth, the converged region and the target
in the legend; box plot: horizontal, log option, whisker note, a page-width size; disturbances: the +-u_max lines,
the legend outside the panels; training curves: seeds' band, stochastic-policy note; observer: the R^2 computed
from the data drawn; one colour per method)."""

from __future__ import annotations

import numpy as np
import pytest

from dobnet_trl.evaluation import plotting


@pytest.fixture
def figures(monkeypatch):
    """The figures the functions draw, kept open for inspection (they close them after saving)."""
    kept = []
    monkeypatch.setattr(plotting.plt, "close", lambda fig=None: kept.append(fig))
    yield kept
    for fig in kept:
        plotting.plt.Figure.clear(fig)


def _arrays(scale: float, rng) -> dict:
    return {"position": scale * rng.standard_normal((3, 200, 3)).astype(np.float32),
            "initial_position": rng.uniform(-1, 1, (3, 3)).astype(np.float32)}


def _texts(fig) -> str:
    return " ".join(t.get_text() for t in fig.findobj(plotting.matplotlib.text.Text))


def test_trajectories_share_limits_and_label_axes(figures, tmp_path):
    rng = np.random.default_rng(0)
    plotting.trajectories_3d({"dobc": _arrays(0.1, rng), "a2c": _arrays(1.5, rng)}, 0, "Trajectories, large",
                             tmp_path / "t.png")
    fig = figures[0]
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == ["DOBC", "A2C"]
    assert panels[0].get_xlim() == panels[1].get_xlim() == panels[0].get_ylim()  # one scale, the target centred
    assert fig.get_supxlabel() == "x - x* [m]" and fig.get_supylabel() == "y - y* [m]"
    assert all(len(ax.get_xticks()) <= 5 for ax in panels)  # few ticks
    assert any("depth z - z* [m]" in ax.get_ylabel() for ax in fig.axes)  # the one shared colour bar
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "target" in labels and any(label.startswith("converged region:") for label in labels)
    assert fig._suptitle.get_text() == "Trajectories, large (top view)"


def test_trajectories_of_eleven_methods_fit_a_page(tmp_path):
    """Eleven methods: three rows of four, the legend in the free slot, a sensible aspect."""
    import matplotlib.image as mpimg

    rng = np.random.default_rng(3)
    path = plotting.trajectories_3d({m: _arrays(0.2, rng) for m in plotting.LABELS}, 0, "t", tmp_path / "t.png")
    height, width = mpimg.imread(path).shape[:2]
    assert 1000 <= width <= 1500 and 0.6 <= height / width <= 1.0


@pytest.mark.parametrize("log_scale", [False, True])
def test_boxplot_log_option_and_whisker_note(figures, tmp_path, log_scale):
    rng = np.random.default_rng(1)
    plotting.distance_boxplot({"rise": _arrays(0.01, rng), "a2c": _arrays(0.3, rng)}, "Distance, disturbance=small",
                              tmp_path / "b.png", log_scale=log_scale)
    ax = figures[0].axes[0]
    assert ax.get_xscale() == ("log" if log_scale else "linear")
    assert ax.get_xlabel().startswith("distance to target [m]")
    names = {float(tick): label.get_text() for tick, label in zip(ax.get_yticks(), ax.get_yticklabels())}
    assert [names[y] for y in sorted(names, reverse=True)] == ["RISE", "A2C"]  # the first method on top
    assert "whiskers: 5th and 95th percentiles" in _texts(figures[0])


def test_boxplot_of_eleven_methods_is_readable_at_page_width(tmp_path):
    """Horizontal boxes, the names on the y axis: about 900 x 600 px (it was 2904 x 504), so at ~700 px wide the
    10 pt labels stay ~12 px high."""
    import matplotlib.image as mpimg

    rng = np.random.default_rng(2)
    path = plotting.distance_boxplot({m: _arrays(0.1, rng) for m in plotting.LABELS}, "Distance", tmp_path / "b.png")
    height, width = mpimg.imread(path).shape[:2]
    assert 800 <= width <= 1000 and 0.5 <= height / width <= 0.9


def test_disturbance_figure_labels_the_thrust_limit(figures, tmp_path):
    d = np.zeros((200, 3))
    plotting.example_disturbances({"large, episode 0": d}, 0.05, 120.0, tmp_path / "d.png")
    ax = figures[0].axes[0]
    assert ax.get_title() == "large, episode 0" and ax.get_ylabel() == "force [N]"
    assert ax.get_legend() is None  # the legend is the figure's, above the panels, where it hides no peak
    assert "\u00b1u_max = \u00b1120 N (thrust limit)" in [t.get_text() for t in figures[0].legends[0].get_texts()]
    assert figures[0].axes[-1].get_xlabel() == "time [s]"


def test_training_curves_band_over_seeds(figures, tmp_path):
    frames = np.arange(1, 101) * 1000.0
    seeds = [(frames, -100 + s + np.zeros(100)) for s in (0.0, 5.0, 10.0)]
    plotting.training_curves({"dobnet_n64": seeds, "a2c": (frames, np.full(100, -50.0))}, "Training reward (large)",
                             tmp_path / "c.png")
    ax = figures[0].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["A2C", "DOB-Net n=64 (median of 3 seeds)"]  # the paper's order, whatever the dict's
    colors = {line.get_label().split(" (")[0]: line.get_color() for line in ax.get_lines()}
    assert colors == {"A2C": plotting.method_color("a2c"), "DOB-Net n=64": plotting.method_color("dobnet_n64")}
    assert len(ax.collections) == 1  # the band: only for the seeded method
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(-100) and band.max() == pytest.approx(-90)
    assert ax.get_ylabel() == "episode reward (training, stochastic policy)" and "frames" in ax.get_xlabel()
    assert "stochastic policy" in _texts(figures[0])


def test_each_method_keeps_one_distinct_colour():
    colors = [plotting.method_color(m) for m in plotting.LABELS]
    assert len(set(colors)) == len(colors) and plotting.method_color("not_a_method") is None
    assert set(plotting.METHOD_COLORS) == set(plotting.LABELS)


def test_observer_legend_shows_the_r2_of_the_probe_it_draws(figures, tmp_path):
    """The R^2 in the legend is linear_probe's on the arrays given, never a number passed in."""
    rng = np.random.default_rng(4)
    true_d = rng.standard_normal((10, 200, 3))
    embedding = np.concatenate([true_d @ rng.standard_normal((3, 8)), rng.standard_normal((10, 200, 8))], -1)
    embedding += 0.5 * rng.standard_normal(embedding.shape)
    path, r2 = plotting.observer_comparison(true_d, embedding, true_d + 1.0, 0.05, 0, tmp_path / "o.png")
    assert r2 == pytest.approx(plotting.linear_probe(embedding, true_d)[1]) and 0.3 < r2 < 0.99
    legend = figures[0].axes[0].get_legend()
    assert legend.get_bbox_to_anchor().y0 >= figures[0].axes[0].get_window_extent().y1 - 1  # above the panel
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["true d", "DOBC dhat", plotting.observer_label(r2)] and f"{r2:.2f}" in labels[-1]
    lines = {line.get_label(): line.get_color() for line in figures[0].axes[0].get_lines()}
    assert lines["DOBC dhat"] == plotting.method_color("dobc")
    assert lines[labels[-1]] == plotting.method_color("dobnet_n64")
    assert plotting.observer_comparison(true_d, None, true_d, 0.05, 0, tmp_path / "p.png")[1] is None


def test_the_observer_r2_in_the_docs_is_the_figures():
    """docs/results.md quotes the R^2 of results/large/observer_estimate.png as compare recorded it when it drew
    the figure (summary.json's observer_probe), not a typed-in number."""
    import json
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    probe = json.loads((root / "results" / "large" / "summary.json").read_text())["observer_probe"]
    quoted = re.findall(r"R\^2 = (\d\.\d\d) of the true d\(t\)", (root / "docs" / "results.md").read_text())
    assert quoted == [f"{probe['r2']:.2f}"] and probe["method"] == "dobnet_n64"


def test_run_curves_draw_every_method_of_a_panel_in_the_papers_order(figures, tmp_path):
    from dobnet_trl.evaluation.runs import RunRecord

    frames = np.arange(1, 51) * 1000.0

    def run(method: str, disturbance: str, seed: int, level: float) -> RunRecord:
        return RunRecord(path=tmp_path / f"{method}-{seed}.csv", method=method, disturbance=disturbance, seed=seed,
                         kind="learned", num_envs=None, curve=(frames, np.full(50, level)), curve_source="csv")

    runs = [run("dobnet_n64", "large", s, 0.1 + 0.01 * s) for s in range(3)] + [run("a2c", "large", 0, 0.3),
                                                                                run("a2c", "small", 0, 0.05)]
    plotting.run_curves(runs, tmp_path / "curves.png", ylabel="distance [m]", log_y=True)
    large, small = figures[0].axes
    assert [t.get_text() for t in large.get_legend().get_texts()] == ["A2C (seed 0)", "DOB-Net n=64 (median of 3 seeds)"]
    assert [line.get_color() for line in large.get_lines()] == [plotting.method_color("a2c"),
                                                                 plotting.method_color("dobnet_n64")]
    assert [t.get_text() for t in small.get_legend().get_texts()] == ["A2C (seed 0)"]


def test_curve_labels_name_the_recipe_where_the_method_does_not(figures, tmp_path):
    # the method is the network, the recipe how it learned: an A2C network trained by PPO is not "A2C" alone
    from dobnet_trl.evaluation.runs import RunRecord

    frames = np.arange(1, 51) * 1000.0

    def run(method: str, recipe: str, seed: int = 0) -> RunRecord:
        return RunRecord(path=tmp_path / f"{method}-{recipe}-{seed}.csv", method=method, disturbance="large",
                         seed=seed, kind="learned", num_envs=None, curve=(frames, np.full(50, -1.0)),
                         curve_source="csv", recipe=recipe)

    plotting.run_curves([run("a2c", "PPO"), run("dobnet_n64", "A2C")], tmp_path / "curves.png")
    texts = [t.get_text() for t in figures[0].axes[0].get_legend().get_texts()]
    assert texts == ["A2C net, by PPO (seed 0)", "DOB-Net n=64, by A2C (seed 0)"]
    plotting.run_curves([run("a2c", "A2C")], tmp_path / "curves2.png")
    assert [t.get_text() for t in figures[1].axes[0].get_legend().get_texts()] == ["A2C (seed 0)"]
