"""The paper's comparison: the ten methods and the causal predictive MPC on one scenario, the same realisations,
one table and the figures.

    python -m dobnet_trl.compare disturbance=large episodes=100 seed=1000 out_dir=results/large

The oracle runs first so that every other method gets `median_ratio_to_oracle`. Learned methods use the shipped
`pretrained/{method}-{small|large}.pt` (or `checkpoint_dir=`); a missing checkpoint is reported, not faked.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from dobnet_trl import plotting
from dobnet_trl.config import CONF_DIR, METHODS, compose, resolve_threads
from dobnet_trl.evaluate import run_evaluation
from dobnet_trl.policies import PRETRAINED_DIR, TRAINING_SCENARIO


def _method_cfg(cfg: DictConfig, method: str, out: Path, oracle: Path | None, checkpoint: Path | None) -> DictConfig:
    overrides = [
        f"+method={method}", f"disturbance={cfg.disturbance.name}", f"episodes={int(cfg.episodes)}",
        f"seed={int(cfg.seed)}", f"out={out}", f"overwrite={str(bool(cfg.overwrite)).lower()}",
    ] + [str(o) for o in cfg.get("extra_overrides", [])]
    if cfg.disturbance.get("path") not in (None, "???") and cfg.disturbance.name == "recorded":
        overrides.append(f"disturbance.path={cfg.disturbance.path}")
    if oracle is not None:
        overrides.append(f"oracle={oracle}")
    if checkpoint is not None:
        overrides.append(f"checkpoint={checkpoint}")
    return compose(overrides, config_name="evaluate")


def run_comparison(cfg: DictConfig) -> dict[str, Any]:
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    methods = [str(m) for m in cfg.methods]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; valid: {', '.join(METHODS)}")
    scenario = str(cfg.disturbance.name)
    ckpt_dir = Path(cfg.checkpoint_dir) if cfg.get("checkpoint_dir") else PRETRAINED_DIR
    results: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    oracle_json: Path | None = None
    order = (["trajopt"] if "trajopt" in methods else []) + [m for m in methods if m != "trajopt"]
    for method in order:
        out = out_dir / f"{method}.json"
        checkpoint = None
        method_kind = compose([f"+method={method}"]).method.kind
        if method_kind == "learned":
            checkpoint = ckpt_dir / f"{method}-{TRAINING_SCENARIO.get(scenario, 'large')}.pt"
            if not checkpoint.is_file():
                skipped[method] = f"no checkpoint {checkpoint}"
                print(f"compare: skipping {method}: {skipped[method]}")
                continue
        if out.exists() and out.with_suffix(".npz").exists() and not cfg.overwrite:
            print(f"compare: reusing {out} (overwrite=true to recompute)")
            results[method] = json.loads(out.read_text())
        else:
            # the JSONs are committed, the trajectory arrays (.npz) are not: recompute both when one is missing
            mcfg = _method_cfg(cfg, method, out, None if method == "trajopt" else oracle_json, checkpoint)
            if out.exists():
                mcfg.overwrite = True
            torch.manual_seed(int(cfg.seed))
            results[method] = run_evaluation(mcfg)
        if method == "trajopt":
            oracle_json = out
    figures = make_figures(cfg, results, out_dir)
    table = plotting.results_table({m: results[m] for m in methods if m in results})
    summary = {"scenario": scenario, "episodes": int(cfg.episodes), "seed": int(cfg.seed), "skipped": skipped,
               "figures": [str(f) for f in figures], "table_markdown": table}
    (out_dir / "table.md").write_text(table + "\n" + "".join(f"\n- {m}: {why}" for m, why in skipped.items()) + "\n")
    tmp = out_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, out_dir / "summary.json")
    print(table)
    return summary


def make_figures(cfg: DictConfig, results: dict[str, Any], out_dir: Path) -> list[Path]:
    methods = [m for m in cfg.methods if (out_dir / f"{m}.npz").is_file() and m in results]
    arrays = {m: dict(np.load(out_dir / f"{m}.npz")) for m in methods}
    scenario = str(cfg.disturbance.name)
    figures = []
    if arrays:
        figures.append(plotting.distance_boxplot(arrays, f"Distance to target, disturbance={scenario}",
                                                 out_dir / "distance_boxplot.png"))
        figures.append(plotting.trajectories_3d(arrays, int(cfg.example_episode), f"3-D trajectories, {scenario}",
                                                out_dir / "trajectories_3d.png"))
        any_arr = next(iter(arrays.values()))
        figures.append(plotting.example_disturbances(
            {f"{scenario}, episode {k}": any_arr["disturbance"][k] for k in range(min(2, any_arr["disturbance"].shape[0]))},
            float(cfg.env.dt), float(cfg.env.u_max[0]), out_dir / "example_disturbances.png"))
    curves = load_training_curves(Path(cfg.checkpoint_dir) if cfg.get("checkpoint_dir") else PRETRAINED_DIR,
                                  TRAINING_SCENARIO.get(scenario, "large"), list(cfg.methods))
    if curves:
        figures.append(plotting.training_curves(curves, f"Training reward (trained on {TRAINING_SCENARIO.get(scenario, 'large')})",
                                                out_dir / "training_reward.png"))
    dob = next((m for m in ("dobnet_n64", "dobnet_n3") if m in arrays and "dhat_embedding" in arrays[m]), None)
    if dob is not None or "dobc" in arrays:
        true_d = (arrays.get(dob) or arrays["dobc"])["disturbance"]
        estimate, r2 = (None, None)
        if dob is not None:
            estimate, r2 = plotting.linear_probe(arrays[dob]["dhat_embedding"], arrays[dob]["disturbance"])
        dhat = arrays["dobc"].get("dhat") if "dobc" in arrays else None
        figures.append(plotting.observer_comparison(true_d, estimate, dhat, float(cfg.env.dt), int(cfg.example_episode),
                                                    r2, out_dir / "observer_estimate.png"))
    return figures


def load_training_curves(ckpt_dir: Path, scenario: str, methods: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Episode-reward curves (frames, reward) written beside the checkpoints: curves/{method}-{scenario}.csv, the
    csv logger's `frames,value` rows (scripts/train_pretrained.sh copies them there)."""
    curves = {}
    for m in methods:
        path = ckpt_dir / "curves" / f"{m}-{scenario}.csv"
        if path.is_file():
            data = np.loadtxt(path, delimiter=",", ndmin=2)
            if data.size:
                curves[m] = (data[:, 0], data[:, 1])
    return curves


@hydra.main(config_path=str(CONF_DIR), config_name="compare", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(resolve_threads(cfg))
    run_comparison(cfg)


if __name__ == "__main__":
    main()
