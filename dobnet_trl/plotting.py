"""Figures of section V: distance box plots, 3-D trajectories with the converged region, example disturbances,
training curves, and the DOB-Net observer against the true disturbance and DOBC's estimate."""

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


def method_color(method: str) -> tuple[float, float, float] | None:
    """The method's colour, the same in every panel and figure: its place in LABELS over tab20's darker shades
    (then its lighter ones); None (matplotlib's cycle) for a method LABELS does not know."""
    if method not in LABELS:
        return None
    i = 2 * list(LABELS).index(method)
    return matplotlib.colormaps["tab20"].colors[i % 20 + i // 20]


def _in_label_order(methods: Iterable[str]) -> list[str]:
    """The methods in LABELS' order (the paper's), then any others sorted; `methods` is read once."""
    given = set(methods)
    return [m for m in LABELS if m in given] + sorted(given - set(LABELS))


def distance_boxplot(arrays: Mapping[str, Mapping[str, np.ndarray]], title: str, path: Path,
                     log_scale: bool = False) -> Path:
    """Box plots of ||q - q_target|| over steps 1-100 and 101-200 per method (Fig. 4, 5, 7). `log_scale`: a log
    distance axis (on `small` the converged distances span three decades)."""
    methods = list(arrays)
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.1 * len(methods) * 2), 4.2), sharey=True)
    for ax, (name, sl) in zip(axes, (("steps 1-100", slice(0, HALF)), ("steps 101-200", slice(HALF, None)))):
        data = [np.linalg.norm(arrays[m]["position"][:, sl], axis=-1).ravel() for m in methods]
        ax.boxplot(data, showfliers=False, whis=(5, 95))
        ax.set_xticks(range(1, len(methods) + 1), [_label(m) for m in methods], rotation=45, ha="right")
        ax.set_title(name)
        ax.grid(axis="y", alpha=0.3, which="both" if log_scale else "major")
        if log_scale:
            ax.set_yscale("log")
    axes[0].set_ylabel("distance to target [m]" + (" (log scale)" if log_scale else ""))
    fig.suptitle(title)
    fig.text(0.5, 0.005, "box: quartiles and median over all (episode, step) pairs; whiskers: 5th and 95th "
             "percentiles; points beyond them not drawn", ha="center", va="bottom", fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectories_3d(arrays: Mapping[str, Mapping[str, np.ndarray]], episode: int, title: str, path: Path) -> Path:
    """One episode's 3-D path per method with the converged-region sphere (radius R = max distance over the last
    50 steps), as in Fig. 6 and 8. Every panel has the same limits, so the spheres compare by eye."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    methods = list(arrays)
    cols = min(5, len(methods))
    rows = int(np.ceil(len(methods) / cols))
    fig = plt.figure(figsize=(3.4 * cols, 3.4 * rows + 0.5))
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    paths = {m: np.concatenate([arrays[m]["initial_position"][episode][None], arrays[m]["position"][episode]], 0)
             for m in methods}
    lim = max([1.0] + [float(np.abs(p).max()) for p in paths.values()])
    for i, m in enumerate(methods):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        pos = paths[m]
        radius = float(np.linalg.norm(pos[-CONVERGED_STEPS:], axis=-1).max())
        ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], lw=1.0, color="tab:blue")
        ax.scatter(*pos[0], color="k", s=10)
        ax.scatter([0], [0], [0], color="tab:red", marker="x", s=25)
        ax.plot_surface(radius * np.cos(u) * np.sin(v), radius * np.sin(u) * np.sin(v), radius * np.cos(v),
                        color="tab:red", alpha=0.25, linewidth=0)
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
        ax.set_xlabel("x - x* [m]", fontsize=6, labelpad=-8), ax.set_ylabel("y - y* [m]", fontsize=6, labelpad=-8)
        ax.set_zlabel("z - z* [m]", fontsize=6, labelpad=-8)
        ax.set_title(f"{_label(m)}\nR = {radius:.3f} m", fontsize=9)
        ax.tick_params(labelsize=5, pad=-3)
    handles = [Line2D([], [], color="tab:blue", lw=1, label=f"path (episode {episode})"),
               Line2D([], [], color="k", marker="o", ls="", ms=4, label="start"),
               Line2D([], [], color="tab:red", marker="x", ls="", ms=6, label="target"),
               Patch(color="tab:red", alpha=0.25, label=f"converged region: radius R = max distance over the last "
                                                      f"{CONVERGED_STEPS} steps")]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 0.94))  # room for the suptitle above the panel titles
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def example_disturbances(tables: Mapping[str, np.ndarray], dt: float, u_max: float, path: Path) -> Path:
    """d(t) per axis for one episode of each scenario (Fig. 2), with the thrust limit marked."""
    fig, axes = plt.subplots(len(tables), 1, figsize=(8, 2.4 * len(tables)), sharex=True, squeeze=False)
    for ax, (name, d) in zip(axes[:, 0], tables.items()):
        t = np.arange(d.shape[0]) * dt
        for k, axis in enumerate("xyz"):
            ax.plot(t, d[:, k], lw=1, label=f"d_{axis}")
        ax.axhline(u_max, color="k", ls="--", lw=0.8, label=f"\u00b1u_max = \u00b1{u_max:g} N (thrust limit)")
        ax.axhline(-u_max, color="k", ls="--", lw=0.8)
        ax.set_ylabel("force [N]")
        ax.set_title(name)
        ax.legend(loc="upper right", ncol=4, fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def training_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray] | Sequence[tuple[np.ndarray, np.ndarray]]],
                    title: str, path: Path) -> Path:
    """Mean episode reward against frames per method (Fig. 3). A method's value is one (frames, reward) curve, or
    a list of them (seeds): their median, with the seeds' min-max as a band."""
    from dobnet_trl.runs import seed_band, smooth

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


def observer_comparison(true_d: np.ndarray, dobnet_estimate: np.ndarray | None, dobc_dhat: np.ndarray | None,
                        dt: float, episode: int, r2: float | None, path: Path, title: str = "") -> Path:
    """The DOB-Net observer's (linearly probed) estimate and DOBC's dhat against the true d(t), one episode."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    t = np.arange(true_d.shape[1]) * dt
    for k, ax in enumerate(axes):
        ax.plot(t, true_d[episode, :, k], color="k", lw=1.2, label="true d")
        if dobc_dhat is not None:
            ax.plot(t, dobc_dhat[episode, :, k], lw=1, label="DOBC dhat")
        if dobnet_estimate is not None:
            lab = "DOB-Net observer (linear probe" + (f", R2={r2:.2f})" if r2 is not None else ")")
            ax.plot(t, dobnet_estimate[episode, :, k], lw=1, label=lab)
        ax.set_ylabel(f"d_{'xyz'[k]} [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or f"Disturbance and its estimates, episode {episode}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    """Learning curves of one's own runs (dobnet_trl.runs.RunRecord): one panel per disturbance, one line per
    method; several seeds of a method draw their median with the seeds' min-max as a band. `fmt`: the file
    format where the name does not say it (a staging file); `ylabel`, `note`, `log_y`: for curves that are not
    training rewards (a DAgger student's distance per round)."""
    from dobnet_trl.runs import group_runs, seed_band, smooth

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
            if len(rs) == 1:
                frames, reward = rs[0].curve
                v = smooth(reward)
                ax.plot(frames[len(frames) - len(v):], v, marker=marker, color=method_color(method),
                        label=f"{_label(method)} (seed {rs[0].seed}{where})")
                continue
            grid, med, low, high = seed_band([r.curve for r in rs])
            (line,) = ax.plot(grid, med, color=method_color(method),
                              label=f"{_label(method)} (median of {len(rs)} seeds{where})")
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


def main(argv: Sequence[str] | None = None) -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="python -m dobnet_trl.plotting",
        description="Tables and figures from folders, writing nothing unless asked.\n"
        "  FOLDER  prints the results table of a results folder written by `python -m dobnet_trl.compare`\n"
        "          (markdown, the README's format; compare draws the figures of section V, see its --help)\n"
        "  --runs  your own training runs: the aggregated table, and with --out their learning curves",
        epilog="examples:\n"
        "  python -m dobnet_trl.plotting results/large\n"
        "  python -m dobnet_trl.plotting --runs outputs/2026-12-15/10-00-00 --out curves.png\n"
        "  python -m dobnet_trl.plotting --runs multirun/learned_methods/2026-12-15_10-00-00 --out sweep.png "
        "--table-out sweep.md\n"
        "Curves come from the episode rewards that logger=csv (or logger=tensorboard) logs where a run has\n"
        "them, else from its checkpoints (one point per train.checkpoint_every_frames).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, nargs="?", help="a results folder, e.g. results/large")
    parser.add_argument("--runs", type=Path, nargs="+", metavar="DIR",
                        help="run folders or sweep folders (every run folder under them): prints the aggregated "
                        "table (one row per method and disturbance, median over seeds with min to max)")
    parser.add_argument("--out", type=Path, metavar="FILE.png", help="with --runs: draw the learning curves here")
    parser.add_argument("--table-out", type=Path, metavar="FILE.md", help="with --runs: also write the table here")
    parser.add_argument("--force", action="store_true", help="replace an existing --out / --table-out")
    args = parser.parse_args(argv)
    if (args.folder is None) == (args.runs is None):
        parser.error("give either a results FOLDER or --runs DIR [DIR ...]")
    if args.runs is None and (args.out or args.table_out):
        parser.error("--out and --table-out go with --runs")
    try:
        if args.runs is None:
            print(results_folder_table(args.folder))
            return 0
        return _runs_command(args)
    except (OSError, ValueError, KeyError) as err:
        print(f"dobnet_trl.plotting: error: {err}", file=sys.stderr)
        return 2


def _runs_command(args) -> int:
    from dobnet_trl import files
    from dobnet_trl.runs import read_runs, runs_table

    outputs = [p for p in (args.out, args.table_out) if p is not None]
    if args.out is not None and args.out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"--out {args.out}: a .png, .pdf or .svg file")
    for p in outputs:  # before reading anything: a refusal after minutes of loading helps nobody
        if p.exists() and not args.force:
            raise FileExistsError(f"{p} exists: choose another name, or add --force to replace it")
        files.check_writable_folder(p.parent, str(p))
    runs = read_runs(list(args.runs))
    table = runs_table(runs)
    print(f"{len(runs)} run(s) under {', '.join(map(str, args.runs))}:\n{table}")
    if args.table_out is not None:
        files.write_atomic(args.table_out, files.text_writer(table + "\n"))
        print(f"table -> {args.table_out}")
    if args.out is not None:
        sources = sorted({r.curve_source for r in runs if r.kind == "learned"})
        fmt = args.out.suffix.lower().lstrip(".")  # the staging name NAME.tmpPID has no suffix to go by
        files.write_atomic(args.out, lambda tmp: run_curves(runs, tmp, fmt=fmt))
        print(f"curves ({', '.join(sources) or 'none'}) -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
