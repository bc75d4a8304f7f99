"""Figures of section V: distance box plots, 3-D trajectories with the converged region, example disturbances,
training curves, and the DOB-Net observer against the true disturbance and DOBC's estimate."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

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


def _label(method: str) -> str:
    return LABELS.get(method, method)


def distance_boxplot(arrays: Mapping[str, Mapping[str, np.ndarray]], title: str, path: Path) -> Path:
    """Box plots of ||q - q_target|| over steps 1-100 and 101-200 per method (Fig. 4, 5, 7)."""
    methods = list(arrays)
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.1 * len(methods) * 2), 4.2), sharey=True)
    for ax, (name, sl) in zip(axes, (("steps 1-100", slice(0, HALF)), ("steps 101-200", slice(HALF, None)))):
        data = [np.linalg.norm(arrays[m]["position"][:, sl], axis=-1).ravel() for m in methods]
        ax.boxplot(data, showfliers=False, whis=(5, 95))
        ax.set_xticks(range(1, len(methods) + 1), [_label(m) for m in methods], rotation=45, ha="right")
        ax.set_title(name)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("distance to target [m]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectories_3d(arrays: Mapping[str, Mapping[str, np.ndarray]], episode: int, title: str, path: Path) -> Path:
    """One episode's 3-D path per method with the converged-region sphere (radius R = max distance over the last
    50 steps), as in Fig. 6 and 8."""
    methods = list(arrays)
    cols = min(5, len(methods))
    rows = int(np.ceil(len(methods) / cols))
    fig = plt.figure(figsize=(3.4 * cols, 3.4 * rows))
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    for i, m in enumerate(methods):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        pos = np.concatenate([arrays[m]["initial_position"][episode][None], arrays[m]["position"][episode]], 0)
        radius = float(np.linalg.norm(pos[-50:], axis=-1).max())
        ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], lw=1.0, color="tab:blue")
        ax.scatter(*pos[0], color="k", s=10)
        ax.plot_surface(radius * np.cos(u) * np.sin(v), radius * np.sin(u) * np.sin(v), radius * np.cos(v),
                        color="tab:red", alpha=0.25, linewidth=0)
        lim = max(1.0, float(np.abs(pos).max()))
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
        ax.set_title(f"{_label(m)}\nR = {radius:.3f} m", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def example_disturbances(tables: Mapping[str, np.ndarray], dt: float, u_max: float, path: Path) -> Path:
    """d(t) per axis for one episode of each scenario (Fig. 2), with the thrust limit marked."""
    fig, axes = plt.subplots(len(tables), 1, figsize=(8, 2.4 * len(tables)), sharex=True, squeeze=False)
    for ax, (name, d) in zip(axes[:, 0], tables.items()):
        t = np.arange(d.shape[0]) * dt
        for k, axis in enumerate("xyz"):
            ax.plot(t, d[:, k], lw=1, label=axis)
        ax.axhline(u_max, color="k", ls="--", lw=0.8)
        ax.axhline(-u_max, color="k", ls="--", lw=0.8)
        ax.set_ylabel("force [N]")
        ax.set_title(name)
        ax.legend(loc="upper right", ncol=3, fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def training_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], title: str, path: Path) -> Path:
    """Mean episode reward against frames per method (Fig. 3)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for m, (frames, reward) in curves.items():
        if len(frames) == 0:
            continue
        k = max(1, len(reward) // 50)
        smooth = np.convolve(reward, np.ones(k) / k, mode="valid")
        ax.plot(frames[k - 1 :], smooth, label=_label(m))
    ax.set_xlabel("frames")
    ax.set_ylabel("episode reward")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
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
                        dt: float, episode: int, r2: float | None, path: Path) -> Path:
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


def main(argv: Sequence[str] | None = None) -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog="python -m dobnet_trl.plotting",
        description="The figures of section V are drawn by `python -m dobnet_trl.compare` (see its --help) from "
        "the metrics JSON and .npz files it writes. This command prints the results table of such a folder "
        "(markdown, the README's format) without writing anything.")
    parser.add_argument("folder", type=Path, help="a results folder, e.g. results/large")
    args = parser.parse_args(argv)
    try:
        print(results_folder_table(args.folder))
    except (OSError, ValueError, KeyError) as err:
        print(f"dobnet_trl.plotting: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
