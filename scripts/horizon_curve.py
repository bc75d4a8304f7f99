"""Median distance over steps 101-200 against the prediction horizon H on `large` (100 episodes, seed 1000):
MPC with perfect preview (trajopt mode=mpc) and the causal predictive MPC, with the same MPC settings (re-plan
every 4 steps, 6 iLQR iterations per re-plan): the only difference is what the planner knows of d.

    python scripts/horizon_curve.py --part preview --horizons 10 20 40 80   # -> results/large/horizon_curve/*.json
    python scripts/horizon_curve.py --part predictor --horizons 10 20 80    # (one file per point: run in parallel)
    python scripts/horizon_curve.py --plot             # -> results/large/horizon_curve.png (+ .md table)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dobnet_trl.config import compose
from dobnet_trl.evaluation.evaluate import evaluate

OUT = Path(__file__).resolve().parent.parent / "results" / "large"
HORIZONS = (10, 20, 40, 80)
REPLAN = 4
ITERATIONS = 6  # conf/method/predictive_mpc.yaml mpc.max_iter


def run(part: str, horizons: list[int]) -> dict:
    rows = {}
    for h in horizons:
        path = OUT / "horizon_curve" / f"{part}_H{h}.json"
        if path.exists():
            continue
        base = ["disturbance=large", "episodes=100", "seed=1000"]
        if part == "preview":
            ov = ["+method=trajopt", "method.mode=mpc", f"method.horizon={h}", f"method.replan_every={min(REPLAN, h)}",
                  f"method.mpc.max_iter={ITERATIONS}"]
        else:
            ov = ["+method=predictive_mpc", f"method.horizon={h}", f"method.replan_every={min(REPLAN, h)}"]
        metrics, _ = evaluate(compose(ov + base, config_name="evaluate"))
        rows[str(h)] = {"median_101_200": metrics["distance"]["steps_101_200"]["median"],
                        "converged_radius_median": metrics["converged_radius"]["median"],
                        "realisation_sha256": metrics["realisation_sha256"], "overrides": ov + base}
        print(part, h, rows[str(h)]["median_101_200"], flush=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rows[str(h)], indent=2, sort_keys=True))  # one file per point: resumable
    return rows


def plot() -> None:
    from dobnet_trl.evaluation import plotting  # noqa: F401  (sets the Agg backend)
    import matplotlib.pyplot as plt

    parts: dict[str, dict] = {"preview": {}, "predictor": {}}
    for f in sorted((OUT / "horizon_curve").glob("*_H*.json")):
        part, h = f.stem.split("_H")
        parts[part][h] = json.loads(f.read_text())
    # the default horizon (40) of the predictor is the evaluated method itself: reuse its result file
    default = json.loads((OUT / "predictive_mpc.json").read_text()) if (OUT / "predictive_mpc.json").exists() else None
    if default is not None and "40" not in parts["predictor"]:
        parts["predictor"]["40"] = {"median_101_200": default["distance"]["steps_101_200"]["median"],
                                    "converged_radius_median": default["converged_radius"]["median"]}
    refs = {m: json.loads((OUT / f"{m}.json").read_text())["distance"]["steps_101_200"]["median"]
            for m in ("dobc", "rise", "trajopt")}
    fig, ax = plt.subplots(figsize=(6, 4))
    for part, label, style in (("preview", "MPC, perfect preview", "o-"), ("predictor", "predictive MPC (causal)", "s-")):
        hs = sorted(int(h) for h in parts[part])
        ax.plot([h * 0.05 for h in hs], [parts[part][str(h)]["median_101_200"] for h in hs], style, label=label)
    for m, label, ls in (("dobc", "DOBC", "--"), ("rise", "RISE", ":"), ("trajopt", "oracle (full episode)", "-.")):
        ax.axhline(refs[m], color="grey", ls=ls, lw=1)
        ax.text(0.02, refs[m], label, va="bottom", fontsize=8, color="grey", transform=ax.get_yaxis_transform())
    ax.set_xscale("log")
    ticks = sorted({int(h) * 0.05 for p in parts.values() for h in p})
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("prediction horizon H [s] (re-plan every 0.2 s)")
    ax.set_ylabel("median distance, steps 101-200 [m]")
    ax.set_title("large: what foresight buys")
    ax.legend()
    fig.tight_layout()
    fig.savefig(OUT / "horizon_curve.png", dpi=120)
    hs = sorted({int(h) for p in parts.values() for h in p})
    lines = ["| H [steps] | H [s] | perfect preview [m] | predictive MPC [m] |", "|---|---|---|---|"]
    for h in hs:
        cells = [f"{parts[p][str(h)]['median_101_200']:.3f}" if str(h) in parts[p] else "" for p in ("preview", "predictor")]
        lines.append(f"| {h} | {h * 0.05:.2f} | {cells[0]} | {cells[1]} |")
    (OUT / "horizon_curve.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("preview", "predictor"))
    parser.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS))
    parser.add_argument("--plot", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.part:
        run(args.part, args.horizons)
    if args.plot:
        plot()
