"""Figures of section V: distance box plots, trajectories (top view, depth as colour) with the converged region,
example disturbances, training curves, and the DOB-Net observer against the true disturbance and DOBC's estimate."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

LABELS = {
    "rise": "RISE", "dobc": "DOBC", "a2c": "A2C", "hwa2c_x": "HWA2C-x", "hwa2c_xu": "HWA2C-xu",
    "ra2c_x": "RA2C-x", "ra2c_xu": "RA2C-xu", "dobnet_n3": "DOB-Net n=3", "dobnet_n64": "DOB-Net n=64",
    "trajopt": "Traj. opt.", "predictive_mpc": "Predictive MPC",
}
HALF = 100
CONVERGED_STEPS = 50  # the converged region: max distance over the last 50 steps (evaluate.CONVERGED_WINDOW)


def _label(method: str) -> str:
    return LABELS.get(method, method)


# One colour per method in every figure (training and DAgger curves, box plots, the observer and robustness
# figures). The seven learned methods: six hues of Okabe and Ito's colour-blind-safe palette (its yellow is too faint
# for lines on white) and its grey for the plain A2C; the classical controllers: dark hues of Paul Tol's colour-blind-
# safe muted palette; the oracle black. The order is deliberate: the curves that bunch together (A2C, HWA2C-x,
# RA2C-x above; HWA2C-xu, RA2C-xu and the two DOB-Nets below) get hues far apart.
METHOD_COLORS = {
    "rise": "#882255",            # wine (Tol)
    "dobc": "#332288",            # indigo (Tol)
    "a2c": "#999999",             # grey
    "hwa2c_x": "#56B4E9",         # sky blue (Okabe-Ito)
    "hwa2c_xu": "#0072B2",        # blue
    "ra2c_x": "#E69F00",          # orange
    "ra2c_xu": "#009E73",         # bluish green
    "dobnet_n3": "#CC79A7",       # reddish purple
    "dobnet_n64": "#D55E00",      # vermillion
    "trajopt": "#000000",         # black: the oracle
    "predictive_mpc": "#999933",  # olive (Tol)
}
AXIS_COLORS = ("#0072B2", "#E69F00", "#009E73")  # d_x, d_y, d_z (Okabe-Ito: blue, orange, bluish green)
FONT = {"tick": 10, "label": 11, "title": 11, "suptitle": 12, "note": 8}  # readable at ~700 px display width


def method_color(method: str) -> str | None:
    """The method's colour (METHOD_COLORS), the same in every panel and figure; None (matplotlib's cycle) for a
    method it does not know."""
    return METHOD_COLORS.get(method)


def _in_label_order(methods: Iterable[str]) -> list[str]:
    """The methods in LABELS' order (the paper's), then any others sorted; `methods` is read once."""
    given = set(methods)
    return [m for m in LABELS if m in given] + sorted(given - set(LABELS))


def distance_boxplot(arrays: Mapping[str, Mapping[str, np.ndarray]], title: str, path: Path,
                     log_scale: bool = False) -> Path:
    """Box plots of ||q - q_target|| over steps 1-100 and 101-200 per method (Fig. 4, 5, 7): horizontal boxes, one
    row per method (the first on top, its name on the y axis), the two halves side by side. `log_scale`: a log
    distance axis (on `small` the converged distances span three decades)."""
    from matplotlib.colors import to_rgba

    methods = list(arrays)
    rows = np.arange(len(methods))[::-1]  # the first method on top
    fig, axes = plt.subplots(1, 2, figsize=(7.6, 1.5 + 0.36 * len(methods)), sharey=True, layout="constrained")
    for ax, (name, sl) in zip(axes, (("steps 1-100", slice(0, HALF)), ("steps 101-200", slice(HALF, None)))):
        data = [np.linalg.norm(arrays[m]["position"][:, sl], axis=-1).ravel() for m in methods]
        boxes = ax.boxplot(data, positions=rows, orientation="horizontal", widths=0.62, showfliers=False,
                           whis=(5, 95), patch_artist=True, medianprops={"color": "k", "lw": 1.6})
        for box, m in zip(boxes["boxes"], methods):
            box.set_facecolor(to_rgba(method_color(m) or "0.6", 0.55))
            box.set_edgecolor("0.2")
        ax.set_yticks(rows, [_label(m) for m in methods])
        ax.tick_params(labelsize=FONT["tick"])
        ax.set_title(name, fontsize=FONT["title"])
        ax.set_xlabel("distance to target [m]" + (" (log scale)" if log_scale else ""), fontsize=FONT["label"])
        ax.grid(axis="x", alpha=0.3)
        if log_scale:
            ax.set_xscale("log")
        else:
            ax.set_xlim(left=0)
    fig.suptitle(title, fontsize=FONT["suptitle"])
    fig.text(0.5, 0.0, "box: quartiles and median over all (episode, step) pairs; whiskers: 5th and 95th "
             "percentiles; points beyond them not drawn", ha="center", va="top", fontsize=FONT["note"], color="0.35")
    fig.savefig(path, dpi=120, bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    return path


def trajectories_3d(arrays: Mapping[str, Mapping[str, np.ndarray]], episode: int, title: str, path: Path) -> Path:
    """One episode's path per method (Fig. 6 and 8), seen from above: x-y panels on one shared scale, the colour
    of the path its depth z on one shared colour bar, and the converged region (radius R = max 3-D distance over the
    last 50 steps; the sphere's outline in this view). Four panels a row; the legend takes a free slot."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch
    from matplotlib.ticker import MaxNLocator

    methods = list(arrays)
    n = len(methods)
    cols = 4 if n > 6 else 3 if n > 4 else n  # 11 methods: 3 rows of 4; 5: 2 rows of 3 (a slot for the legend)
    rows = int(np.ceil(n / cols))
    spare = rows * cols > len(methods)
    paths = {m: np.concatenate([arrays[m]["initial_position"][episode][None], arrays[m]["position"][episode]], 0)
             for m in methods}
    radii = {m: float(np.linalg.norm(p[-CONVERGED_STEPS:], axis=-1).max()) for m, p in paths.items()}
    lim = 1.1 * max([1e-3] + [float(np.abs(p[:, :2]).max()) for p in paths.values()] + list(radii.values()))
    zlim = max([1e-3] + [float(np.abs(p[:, 2]).max()) for p in paths.values()])
    norm, cmap = Normalize(-zlim, zlim), matplotlib.colormaps["viridis"]
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols + 1.0, 2.3 * rows + 1.0 + (0 if spare else 0.5)),
                             sharex=True, sharey=True, squeeze=False, layout="constrained")
    for i, ax in enumerate(axes.flat):
        if i >= len(methods):
            ax.axis("off")
            continue
        m, pos = methods[i], paths[methods[i]]
        ax.add_patch(Circle((0, 0), radii[m], facecolor="0.55", alpha=0.3, edgecolor="0.25", lw=0.8, ls="--"))
        segments = np.stack([pos[:-1, :2], pos[1:, :2]], 1)
        line = LineCollection(segments, cmap=cmap, norm=norm, linewidths=1.6)
        line.set_array(0.5 * (pos[:-1, 2] + pos[1:, 2]))
        ax.add_collection(line)
        ax.plot(*pos[0, :2], "o", ms=6, mfc="white", mec="k", mew=1.2)
        ax.plot(0, 0, "+", ms=10, mew=1.6, color="k")
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.xaxis.set_major_locator(MaxNLocator(3, symmetric=True))
        ax.yaxis.set_major_locator(MaxNLocator(3, symmetric=True))
        ax.tick_params(labelsize=FONT["tick"] - 1)
        ax.set_title(_label(m), fontsize=FONT["title"], pad=3)
        ax.text(0.04, 0.04, f"R = {radii[m]:.3f} m", transform=ax.transAxes, fontsize=FONT["tick"] - 1,
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5})
        if i + cols >= len(methods):  # the lowest panel of its column: its x ticks, whatever is below it
            ax.tick_params(labelbottom=True)
    fig.supxlabel("x - x* [m]", fontsize=FONT["label"])
    fig.supylabel("y - y* [m]", fontsize=FONT["label"])
    bar = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=axes, shrink=0.7, aspect=30, pad=0.02)
    bar.set_label("depth z - z* [m] (path colour)", fontsize=FONT["label"])
    bar.ax.tick_params(labelsize=FONT["tick"] - 1)
    handles = [Line2D([], [], color=cmap(0.5), lw=1.6, label=f"path, episode {episode}"),
               Line2D([], [], marker="o", ls="", ms=6, mfc="white", mec="k", label="start"),
               Line2D([], [], marker="+", ls="", ms=10, mew=1.6, color="k", label="target"),
               Patch(facecolor=(0.55, 0.55, 0.55, 0.3), edgecolor="0.25", ls="--",
                     label=f"converged region:\nR = max distance over\nthe last {CONVERGED_STEPS} steps")]
    if spare:
        axes.flat[-1].legend(handles=handles, loc="center", fontsize=FONT["tick"] - 1, frameon=False)
    else:
        fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=FONT["tick"] - 1, frameon=False)
    fig.suptitle(title + " (top view)", fontsize=FONT["suptitle"])
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def example_disturbances(tables: Mapping[str, np.ndarray], dt: float, u_max: float, path: Path) -> Path:
    """d(t) per axis for one episode of each scenario (Fig. 2), with the thrust limit marked; one legend above the
    panels, so that it hides no peak."""
    fig, axes = plt.subplots(len(tables), 1, figsize=(8, 0.6 + 2.4 * len(tables)), sharex=True, squeeze=False,
                             layout="constrained")
    for ax, (name, d) in zip(axes[:, 0], tables.items()):
        t = np.arange(d.shape[0]) * dt
        for k, (axis, colour) in enumerate(zip("xyz", AXIS_COLORS)):
            ax.plot(t, d[:, k], lw=1.2, color=colour, label=f"d_{axis}")
        ax.axhline(u_max, color="k", ls="--", lw=0.8, label=f"\u00b1u_max = \u00b1{u_max:g} N (thrust limit)")
        ax.axhline(-u_max, color="k", ls="--", lw=0.8)
        ax.set_ylabel("force [N]", fontsize=FONT["label"])
        ax.set_title(name, fontsize=FONT["title"])
        ax.tick_params(labelsize=FONT["tick"])
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=4, fontsize=FONT["tick"], frameon=False)
    axes[-1, 0].set_xlabel("time [s]", fontsize=FONT["label"])
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def training_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray] | Sequence[tuple[np.ndarray, np.ndarray]]],
                    title: str, path: Path) -> Path:
    """Mean episode reward against frames per method (Fig. 3). A method's value is one (frames, reward) curve, or
    a list of them (seeds): their median, with the seeds' min-max as a band."""
    from dobnet_trl.evaluation.runs import seed_band, smooth

    fig, ax = plt.subplots(figsize=(7, 4.4))
    for m in _in_label_order(curves):
        curve = curves[m]
        seeds = list(curve) if isinstance(curve, list) else [curve]
        seeds = [c for c in seeds if len(c[0])]
        if not seeds:
            continue
        if len(seeds) == 1:
            frames, reward = seeds[0]
            v = smooth(reward)
            ax.plot(frames[len(frames) - len(v):], v, label=_label(m), color=method_color(m))
        else:
            grid, med, low, high = seed_band(seeds)
            (line,) = ax.plot(grid, med, label=f"{_label(m)} (median of {len(seeds)} seeds)", color=method_color(m))
            ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel("frames (environment steps)")
    ax.set_ylabel("episode reward (training, stochastic policy)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.text(0.5, 0.005, "training returns sample the stochastic policy (evaluation uses its mean action); "
             "smoothed; band: min-max over seeds", ha="center", va="bottom", fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def linear_probe(features: np.ndarray, target: np.ndarray, train_fraction: float = 0.5) -> tuple[np.ndarray, float]:
    """Least-squares map (with bias) from observer features [E, T, F] to the true disturbance [E, T, 3], fit on the
    first episodes and scored (R^2) on the rest, so that a 64-d embedding can be compared in newtons."""
    e = features.shape[0]
    split = max(1, min(e - 1, int(round(e * train_fraction)))) if e > 1 else 1
    x = np.concatenate([features, np.ones((*features.shape[:2], 1))], -1)
    w, *_ = np.linalg.lstsq(x[:split].reshape(-1, x.shape[-1]), target[:split].reshape(-1, 3), rcond=None)
    pred = x @ w
    test_x, test_y = pred[split:] if e > 1 else pred, target[split:] if e > 1 else target
    ss_res = ((test_x - test_y) ** 2).sum()
    ss_tot = ((test_y - test_y.mean((0, 1))) ** 2).sum()
    return pred, float(1 - ss_res / max(ss_tot, 1e-12))


def observer_label(r2: float | None) -> str:
    """The legend entry of the probed observer: its R^2 as linear_probe scored it (two decimals)."""
    return "DOB-Net observer (linear probe" + (f", R\u00b2 = {r2:.2f})" if r2 is not None else ")")


def observer_comparison(true_d: np.ndarray, dobnet_embedding: np.ndarray | None, dobc_dhat: np.ndarray | None,
                        dt: float, episode: int, path: Path, title: str = "",
                        dobnet_method: str = "dobnet_n64") -> tuple[Path, float | None]:
    """The DOB-Net observer's estimate and DOBC's dhat against the true d(t), one episode. The estimate is the
    linear probe (linear_probe) of `dobnet_embedding` [E, T, F] onto `true_d` [E, T, 3], fitted here, so the R^2
    in the legend is the one of the data drawn; returns the figure's path and that R^2 (None without an
    embedding)."""
    estimate, r2 = linear_probe(dobnet_embedding, true_d) if dobnet_embedding is not None else (None, None)
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.8), sharex=True, layout="constrained")
    t = np.arange(true_d.shape[1]) * dt
    for k, ax in enumerate(axes):
        ax.plot(t, true_d[episode, :, k], color="0.6", lw=3.2, label="true d", zorder=1)  # a band under both
        if dobc_dhat is not None:
            ax.plot(t, dobc_dhat[episode, :, k], lw=1.2, color=method_color("dobc"), label="DOBC dhat")
        if estimate is not None:
            ax.plot(t, estimate[episode, :, k], lw=1.2, color=method_color(dobnet_method), label=observer_label(r2))
        ax.set_ylabel(f"d_{'xyz'[k]} [N]", fontsize=FONT["label"])
        ax.tick_params(labelsize=FONT["tick"])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, fontsize=FONT["tick"], frameon=False)
    axes[-1].set_xlabel("time [s]", fontsize=FONT["label"])  # the legend above the panels: it hides no curve
    fig.suptitle(title or f"Disturbance and its estimates, episode {episode}", fontsize=FONT["suptitle"])
    if r2 is not None:
        fig.text(0.5, 0.0, f"linear probe: least squares from the {dobnet_embedding.shape[-1]}-d dhat embedding, "
                 "fitted on the first half of the episodes, R\u00b2 scored on the other half", ha="center",
                 va="top", fontsize=FONT["note"], color="0.35")
    fig.savefig(path, dpi=120, bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    return path, r2


def results_table(metrics: Mapping[str, Mapping], columns: Sequence[str] = ()) -> str:
    """Markdown table of the metrics JSONs of one scenario."""
    head = "| method | median d 1-100 [m] | median d 101-200 [m] | IQR 101-200 [m] | converged R median / p95 [m] | return | ratio to oracle |"
    lines = [head, "|" + "---|" * 7]
    for m, r in metrics.items():
        d1, d2 = r["distance"]["steps_1_100"], r["distance"]["steps_101_200"]
        ratio = r.get("median_ratio_to_oracle")
        lines.append(
            f"| {_label(m)} | {d1['median']:.3f} | {d2['median']:.3f} | {d2['q25']:.3f}-{d2['q75']:.3f} | "
            f"{r['converged_radius']['median']:.3f} / {r['converged_radius']['p95']:.3f} | {r['return_mean']:.1f} | "
            f"{'-' if ratio is None else f'{100 * ratio:.1f} %'} |"
        )
    return "\n".join(lines)


def load_metrics(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def results_folder_table(folder: Path) -> str:
    """The results table of a folder's per-method metrics JSONs (compare's out_dir), methods in the paper's order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    found = {p.stem: p for p in folder.glob("*.json") if p.stem in LABELS}
    if not found:
        raise FileNotFoundError(f"{folder}: no per-method metrics JSON ({', '.join(f'{m}.json' for m in LABELS)})")
    return results_table({m: load_metrics(found[m]) for m in LABELS if m in found})


REWARD_NOTE = "band: min-max over seeds; smoothed; training returns sample the stochastic policy (evaluate: its mean)"


def run_curves(runs: Sequence, path: Path, title: str = "", fmt: str | None = None,
               ylabel: str = "episode reward (training, stochastic policy)", note: str = REWARD_NOTE,
               log_y: bool = False) -> Path:
    """Learning curves of one's own runs (dobnet_trl.evaluation.runs.RunRecord): one panel per disturbance, one line per
    method; several seeds of a method draw their median with the seeds' min-max as a band. `fmt`: the file
    format where the name does not say it (a staging file); `ylabel`, `note`, `log_y`: for curves that are not
    training rewards (a DAgger student's distance per round)."""
    from dobnet_trl.evaluation.runs import group_runs, seed_band, smooth

    groups = {k: [r for r in rs if len(r.curve[0])] for k, rs in group_runs(list(runs)).items()}
    groups = {k: rs for k, rs in groups.items() if rs}
    if not groups:
        raise ValueError("none of these runs recorded a training curve (no checkpoint with a reward, no csv log): "
                         "classical methods have nothing to train")
    scenarios = sorted({d for _, d in groups})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6.5 * len(scenarios), 4.2), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        for method in _in_label_order(m for m, d in groups if d == scenario):
            rs = groups[(method, scenario)]
            sparse = all(r.curve_source == "checkpoints" for r in rs)
            marker, where = ("o", ", checkpoints") if sparse else (None, "")
            # the method is the network, the recipe how it learned: "A2C" trained by PPO reads "A2C net, by PPO"
            recipes = sorted({r.recipe for r in rs if r.recipe})
            by = f", by {' / '.join(recipes)}" if recipes and recipes != [_label(method)] else ""
            name = f"{_label(method)}{' net' if by and method == 'a2c' else ''}{by}"
            if len(rs) == 1:
                frames, reward = rs[0].curve
                v = smooth(reward)
                ax.plot(frames[len(frames) - len(v):], v, marker=marker, color=method_color(method),
                        label=f"{name} (seed {rs[0].seed}{where})")
                continue
            grid, med, low, high = seed_band([r.curve for r in rs])
            (line,) = ax.plot(grid, med, color=method_color(method),
                              label=f"{name} (median of {len(rs)} seeds{where})")
            ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_xlabel("frames (environment steps)")
        ax.set_ylabel(ylabel)
        if log_y:
            ax.set_yscale("log")
        ax.set_title(f"disturbance '{scenario}'")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or "Training curves", fontsize=11)
    fig.text(0.5, 0.005, note, ha="center", va="bottom", fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=120, format=fmt)
    plt.close(fig)
    return path
