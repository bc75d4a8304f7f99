"""The figures' labels: axes with units, titles naming the scenario, the legends and notes the issue asked for
(3-D: same limits in every panel, the sphere and the target in the legend; box plot: log option, whisker note;
disturbances: the +-u_max lines; training curves: seeds' band, stochastic-policy note)."""

from __future__ import annotations

import numpy as np
import pytest

from dobnet_trl import plotting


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
    plotting.trajectories_3d({"dobc": _arrays(0.1, rng), "a2c": _arrays(1.5, rng)}, 0, "3-D trajectories, large",
                             tmp_path / "t.png")
    fig = figures[0]
    axes = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(axes) == 2 and axes[0].get_xlim() == axes[1].get_xlim() == axes[0].get_zlim()
    assert axes[0].get_xlabel() == "x - x* [m]" and axes[1].get_zlabel() == "z - z* [m]"
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "target" in labels and any(label.startswith("converged region: radius R") for label in labels)
    assert fig._suptitle.get_text() == "3-D trajectories, large"


@pytest.mark.parametrize("log_scale", [False, True])
def test_boxplot_log_option_and_whisker_note(figures, tmp_path, log_scale):
    rng = np.random.default_rng(1)
    plotting.distance_boxplot({"rise": _arrays(0.01, rng), "a2c": _arrays(0.3, rng)}, "Distance, disturbance=small",
                              tmp_path / "b.png", log_scale=log_scale)
    ax = figures[0].axes[0]
    assert ax.get_yscale() == ("log" if log_scale else "linear") and ax.get_ylabel().startswith("distance to target [m]")
    assert "whiskers: 5th and 95th percentiles" in _texts(figures[0])


def test_disturbance_figure_labels_the_thrust_limit(figures, tmp_path):
    d = np.zeros((200, 3))
    plotting.example_disturbances({"large, episode 0": d}, 0.05, 120.0, tmp_path / "d.png")
    ax = figures[0].axes[0]
    assert ax.get_title() == "large, episode 0" and ax.get_ylabel() == "force [N]"
    assert "\u00b1u_max = \u00b1120 N (thrust limit)" in [t.get_text() for t in ax.get_legend().get_texts()]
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


def test_run_curves_draw_every_method_of_a_panel_in_the_papers_order(figures, tmp_path):
    from dobnet_trl.runs import RunRecord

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
