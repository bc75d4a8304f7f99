"""The robustness sweep: every method on `large` under one evaluation-time perturbation at a time (perturb.*, see
dobnet_trl/envs/perturb.py and docs/guide/robustness.md), the shipped models, the comparison's realisations.

    python scripts/robustness.py                       # results/robustness/: metrics.json, table.md, one figure each
    python scripts/robustness.py --episodes 20 --out /tmp/rob   # a quick look

The controllers keep their nominal model (DOBC and the predictive MPC plan with the nominal vehicle; the learned
policies were trained on it); only the simulated vehicle, its sensors or the sea change. The learned rows are the
shipped checkpoints (`pretrained/{method}-large.pt`: the distilled clones) plus the pure-RL DOB-Net
(`pretrained/rl/dobnet_n64-large-s0.pt`). Existing outputs are refused unless --force.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# one perturbation at a time; the nominal point (scale 1, no noise, no delay) is every curve's first point
PERTURBATIONS: dict[str, list[float]] = {
    "mass_scale": [0.7, 1.3, 1.6],
    "drag_scale": [0.5, 0.7, 1.3],
    "thrust_scale": [0.6, 0.8],
    "position_noise": [0.02, 0.05],
    "velocity_noise": [0.05, 0.1],
    "delay_steps": [1, 2, 4],
    "amplitude_scale": [1.25, 1.5],
}
NOMINAL = {"mass_scale": 1.0, "drag_scale": 1.0, "thrust_scale": 1.0, "position_noise": 0.0, "velocity_noise": 0.0,
           "delay_steps": 0, "amplitude_scale": 1.0}
# (row name, method, checkpoint or None for the shipped default)
ROWS = [("rise", "rise", None), ("dobc", "dobc", None), ("predictive_mpc", "predictive_mpc", None),
        ("trajopt (oracle)", "trajopt", None), ("a2c", "a2c", None), ("hwa2c_x", "hwa2c_x", None),
        ("hwa2c_xu", "hwa2c_xu", None), ("ra2c_x", "ra2c_x", None), ("ra2c_xu", "ra2c_xu", None),
        ("dobnet_n3", "dobnet_n3", None), ("dobnet_n64 (distilled)", "dobnet_n64", None),
        ("dobnet_n64 (pure RL, s0)", "dobnet_n64", "pretrained/rl/dobnet_n64-large-s0.pt")]
# the test points: each alone, does DOB-Net stay ahead of RISE and DOBC?
TEST_POINTS = [("mass_scale", 1.3), ("drag_scale", 0.7), ("thrust_scale", 0.6), ("position_noise", 0.05),
               ("delay_steps", 2)]


def settings() -> list[tuple[str, float]]:
    return [("nominal", 0.0)] + [(key, value) for key, values in PERTURBATIONS.items() for value in values]


def run(args: argparse.Namespace) -> dict:
    import torch

    from dobnet_trl.evaluation.evaluate import headline_metrics

    torch.set_num_threads(1)
    results: dict = {"episodes": args.episodes, "seed": args.seed, "disturbance": "large", "rows": {}}
    start = time.perf_counter()
    for row, method, checkpoint in ROWS:
        if args.methods and method not in args.methods:
            continue
        results["rows"][row] = {}
        for key, value in settings():
            results["rows"][row][f"{key}={value:g}" if key != "nominal" else "nominal"] = headline_metrics(
                method, "large", args.episodes, args.seed, REPO / checkpoint if checkpoint else None,
                [f"perturb.{key}={value}"] if key != "nominal" else [])
        print(f"[robustness] {row}: done ({time.perf_counter() - start:.0f} s)", flush=True)
    results["wall_s"] = time.perf_counter() - start
    return results


def _ordered(results: dict) -> list[tuple[str, dict]]:
    """The rows in ROWS order (metrics.json stores them sorted by name)."""
    rank = {row: i for i, (row, _, _) in enumerate(ROWS)}
    return sorted(results["rows"].items(), key=lambda item: rank.get(item[0], len(rank)))


def table(results: dict) -> str:
    columns = [c for c, _ in [("nominal", 0)]] + [f"{k}={v:g}" for k, vs in PERTURBATIONS.items() for v in vs]
    lines = [f"# Robustness on `large` ({results['episodes']} episodes, seed {results['seed']}): median distance "
             "101-200 [m]", "",
             "One perturbation at a time (perturb.*); the controllers keep their nominal model. Written by "
             "`python scripts/robustness.py`.", "",
             "| method | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for row, cells in _ordered(results):
        lines.append(f"| {row} | " + " | ".join(f"{cells[c]['d_101_200']:.3f}" if c in cells else "-"
                                               for c in columns) + " |")
    lines += ["", "## The test points: does DOB-Net n=64 stay ahead of RISE and DOBC?", "",
              "| perturbation | RISE | DOBC | DOB-Net (distilled) | DOB-Net (pure RL) | predictive MPC |",
              "|---|---|---|---|---|---|"]
    for key, value in TEST_POINTS:
        column = f"{key}={value:g}"
        cells = [results["rows"].get(r, {}).get(column, {}).get("d_101_200") for r in
                 ("rise", "dobc", "dobnet_n64 (distilled)", "dobnet_n64 (pure RL, s0)", "predictive_mpc")]
        lines.append(f"| {column} | " + " | ".join("-" if c is None else f"{c:.3f}" for c in cells) + " |")
    lines += ["", f"Wall-clock of the sweep: {results['wall_s']:.0f} s (one core)."]
    return "\n".join(lines) + "\n"


def figures(results: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dobnet_trl.evaluation import plotting

    paths = []
    for key, values in PERTURBATIONS.items():
        xs = [NOMINAL[key]] + list(values)
        order = sorted(range(len(xs)), key=lambda i: xs[i])
        fig, ax = plt.subplots(figsize=(8.0, 4.2), dpi=120, layout="constrained")
        methods = {row: method for row, method, _ in ROWS}
        for row, cells in _ordered(results):
            ys = [cells["nominal"]["d_101_200"]] + [cells[f"{key}={v:g}"]["d_101_200"] for v in values]
            main = row.startswith(("rise", "dobc", "dobnet_n64", "predictive", "trajopt"))
            style = "--" if "pure RL" in row else "-" if main else ":"  # one colour per method (plotting's)
            ax.plot([xs[i] for i in order], [ys[i] for i in order], style, marker="o", ms=3,
                    lw=1.8 if main else 1.2, color=plotting.method_color(methods.get(row, "")), label=row)
        ax.set_xlabel(f"perturb.{key}")
        ax.set_ylabel("median distance, steps 101-200 [m]")
        ax.set_yscale("log")
        ax.set_title(f"large, one perturbation: {key}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)  # beside, hiding nothing
        path = out / f"{key}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "robustness")
    parser.add_argument("--methods", nargs="*", help="only these methods (default: all rows)")
    parser.add_argument("--force", action="store_true", help="replace existing outputs")
    parser.add_argument("--replot", action="store_true",
                        help="rewrite table.md and the figures from --out's metrics.json (no evaluation)")
    args = parser.parse_args()
    from dobnet_trl import files

    if args.replot:
        results = json.loads((args.out / "metrics.json").read_text())
        files.write_atomic(args.out / "table.md", files.text_writer(table(results)))
        figures(results, args.out)
        return 0

    targets = [args.out / "metrics.json", args.out / "table.md"] + [args.out / f"{k}.png" for k in PERTURBATIONS]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not args.force:
        print(f"robustness: error: {existing[0]} exists (and {len(existing) - 1} more): pass --force to replace "
              "them, or choose another --out", file=sys.stderr)
        return 1
    files.check_writable_folder(args.out, f"--out {args.out}")
    results = run(args)
    files.write_atomic(args.out / "metrics.json", files.json_writer(results))
    files.write_atomic(args.out / "table.md", files.text_writer(table(results)))
    figures(results, args.out)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
