"""The paper's comparison: the ten methods and the causal predictive MPC on one scenario, the same realisations,
one table and the figures.

    python -m dobnet_trl.compare disturbance=large episodes=100 seed=1000 out_dir=results/large

The oracle runs first so that every other method gets `median_ratio_to_oracle`. Learned methods use the shipped
`pretrained/{method}-{small|large}.pt` (or `checkpoint_dir=`); a missing checkpoint is reported, not faked.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from dobnet_trl import files
from dobnet_trl.config import METHODS, compose, flatten, method_kind
from dobnet_trl.control.policies import PRETRAINED_DIR, TRAINING_SCENARIO
from dobnet_trl.envs import make_env_from_config
from dobnet_trl.evaluation import plotting
from dobnet_trl.evaluation.evaluate import evaluate, realisation_fingerprint, run_evaluation, settings_fingerprint


def scenario_overrides(cfg: DictConfig) -> list[str]:
    """`env.K=V` / `disturbance.K=V` for every vehicle or scenario key of this comparison that differs from its
    defaults: each method's evaluation composes its own config, and once ran on the default vehicle whatever
    env.u_max= or env.mass= the comparison was given."""
    base = compose([f"disturbance={cfg.disturbance.name}"], config_name="compare")
    overrides = []
    for section in ("env", "disturbance", "perturb"):
        given = flatten(OmegaConf.to_container(cfg[section], resolve=True))
        default = flatten(OmegaConf.to_container(base[section], resolve=True))
        for key, value in given.items():
            if key not in default:
                overrides.append(f"++{section}.{key}={_literal(value)}")
            elif value != default[key]:
                overrides.append(f"{section}.{key}={_literal(value)}")
    return overrides


def _literal(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_literal(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_literal(v)}" for k, v in value.items()) + "}"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return json.dumps(value)  # quoted: a path or a name with any character
    return repr(value)


def _method_cfg(cfg: DictConfig, method: str, out: Path, oracle: Path | None, checkpoint: Path | None) -> DictConfig:
    overrides = [
        f"+method={method}", f"disturbance={cfg.disturbance.name}", f"episodes={int(cfg.episodes)}",
        f"seed={int(cfg.seed)}", f"out={out}", f"overwrite={str(bool(cfg.overwrite)).lower()}",
    ] + scenario_overrides(cfg) + [str(o) for o in cfg.get("extra_overrides", [])]
    if oracle is not None:
        overrides.append(f"oracle={oracle}")
    if checkpoint is not None:
        overrides.append(f"checkpoint={checkpoint}")
    return compose(overrides, config_name="evaluate")


def realisation_sha256(cfg: DictConfig) -> str:
    """The fingerprint every method's evaluation will record for this (disturbance, episodes, seed): one seeded
    reset of the batch, as evaluate does it (the realisation does not depend on the method)."""
    env = make_env_from_config(cfg, num_envs=int(cfg.episodes), seed=int(cfg.seed), history=False)
    env.reset()
    return realisation_fingerprint(env.base_env.episode_realisation())


def stale_reasons(stored: dict[str, Any], expected: dict[str, Any], default_settings: str | None = None) -> list[str]:
    """Why a stored metrics JSON is not the result this comparison would compute (empty: it is).
    default_settings: the settings fingerprint of this method without any override; a JSON written before
    settings were fingerprinted counts as made with those (it is then reused only when no override is given)."""
    reasons = []
    for key, want in expected.items():
        if key == "checkpoint_sha256" and key not in stored:
            continue  # written before checkpoints were fingerprinted (the shipped results): settings decide
        if key == "settings_sha256" and key not in stored:
            if want != default_settings:
                reasons.append("it records no settings fingerprint (an older result, made with the default vehicle, "
                               "scenario and method settings), while this comparison changes them")
            continue
        if key == "settings_sha256" and stored.get(key) != want:
            reasons.append(f"made with other vehicle, scenario or method settings (env, disturbance, method, "
                           f"extra_overrides; settings_sha256 {str(stored.get(key))[:12]}, not {want[:12]})")
        elif stored.get(key) != want:
            reasons.append(f"{key} {stored.get(key)!r}, not {want!r}")
    return reasons


def arrays_stale_reasons(npz: Path, sha: str, episodes: int) -> list[str]:
    """Why a stored trajectory .npz does not belong to these realisations (empty: it does)."""
    try:
        with np.load(npz) as data:
            if "realisation_sha256" in data.files:
                stored = str(data["realisation_sha256"])
                return [] if stored == sha else [f"realisation_sha256 {stored!r}, not {sha!r}"]
            n = data["position"].shape[0] if "position" in data.files else None
    except Exception as err:  # unreadable: certainly not reusable
        return [f"unreadable ({err})"]
    return [] if n == episodes else [f"{n} episodes, not {episodes}"]


def plan_comparison(cfg: DictConfig, order: list[str], ckpt_dir: Path, out_dir: Path, sha: str) -> dict[str, Any]:
    """Decide, before anything runs, what each method gets: 'reuse' (JSON and arrays match), 'arrays' (the JSON
    matches, its arrays are missing: recompute them, keep the JSON), 'run', or 'skip' (no checkpoint). An existing
    file that does not match is a conflict: refused unless overwrite=true."""
    scenario, episodes, seed = str(cfg.disturbance.name), int(cfg.episodes), int(cfg.seed)
    plan: dict[str, Any] = {"actions": {}, "checkpoints": {}, "skipped": {}, "conflicts": []}
    # this comparison without any override (its scenario's recording kept): what an unfingerprinted JSON was made with
    default_cfg = compose([f"disturbance={scenario}"] + ([f"disturbance.path={_literal(str(cfg.disturbance.path))}"]
                                                         if scenario == "recorded" else []), config_name="compare")
    for method in order:
        out = out_dir / f"{method}.json"
        npz = out.with_suffix(".npz")
        expected: dict[str, Any] = {"method": method, "disturbance": scenario, "episodes": episodes, "seed": seed,
                                    "realisation_sha256": sha}
        if method_kind(method) == "learned":
            checkpoint = ckpt_dir / f"{method}-{TRAINING_SCENARIO.get(scenario, 'large')}.pt"
            if not checkpoint.is_file():
                plan["skipped"][method] = f"no checkpoint {checkpoint}"
                continue
            plan["checkpoints"][method] = checkpoint
            expected["checkpoint_sha256"] = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
        expected["settings_sha256"] = settings_fingerprint(_method_cfg(cfg, method, out, None, None))
        action = "run"
        if out.exists():
            try:
                default = settings_fingerprint(_method_cfg(default_cfg, method, out, None, None))
                reasons = stale_reasons(json.loads(out.read_text()), expected, default)
            except (OSError, ValueError) as err:
                reasons = [f"unreadable ({err})"]
            if not reasons:
                action = "arrays"
                if npz.exists():
                    reasons = [f"{npz.name}: {r}" for r in arrays_stale_reasons(npz, sha, episodes)]
                    action = "reuse" if not reasons else "run"
            if reasons:
                plan["conflicts"].append(f"{out}: " + "; ".join(reasons))
        elif npz.exists():
            plan["conflicts"].append(f"{npz}: arrays without their metrics JSON (their settings are unknown)")
        plan["actions"][method] = "run" if cfg.overwrite else action
    summary = out_dir / "summary.json"
    if summary.exists():
        try:
            stored = json.loads(summary.read_text())
        except (OSError, ValueError) as err:
            stored = {"unreadable": str(err)}
        want = {"scenario": scenario, "episodes": episodes, "seed": seed, "methods": [str(m) for m in cfg.methods]}
        reasons = [f"{k} {stored.get(k)!r}, not {v!r}" for k, v in want.items()
                   if stored.get(k) != v and not (k == "methods" and k not in stored)]
        if reasons:
            plan["conflicts"].append(f"{summary} (and the table and figures beside it): " + "; ".join(reasons))
    return plan


def run_comparison(cfg: DictConfig) -> dict[str, Any]:
    out_dir = Path(cfg.out_dir)
    methods = [str(m) for m in cfg.methods]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; valid: {', '.join(METHODS)}")
    scenario = str(cfg.disturbance.name)
    ckpt_dir = Path(cfg.checkpoint_dir) if cfg.get("checkpoint_dir") else PRETRAINED_DIR
    order = (["trajopt"] if "trajopt" in methods else []) + [m for m in methods if m != "trajopt"]
    sha = realisation_sha256(cfg)
    plan = plan_comparison(cfg, order, ckpt_dir, out_dir, sha)
    if plan["conflicts"] and not cfg.overwrite:
        raise FileExistsError(
            f"{out_dir} holds results of other settings than disturbance={scenario} episodes={cfg.episodes} "
            f"seed={cfg.seed} (realisation {sha[:12]}), nothing was run or written:\n  - "
            + "\n  - ".join(plan["conflicts"])
            + "\nChoose another out_dir=, or add overwrite=true to recompute and replace them.")
    files.check_writable_folder(out_dir, f"out_dir={out_dir}")
    results: dict[str, Any] = {}
    skipped: dict[str, str] = plan["skipped"]
    for method, why in skipped.items():
        print(f"compare: skipping {method}: {why}")
    oracle_json: Path | None = None
    reused: list[str] = []
    from tqdm import tqdm

    bar = tqdm(total=len([m for m in order if m not in skipped]), desc="compare", unit="method", dynamic_ncols=True,
               disable=not bool(cfg.get("progress_bar", True)))
    say = bar.write if not bar.disable else print  # lines above the bar, not through it
    for method in order:
        if method in skipped:
            continue
        bar.set_postfix_str(method)
        out = out_dir / f"{method}.json"
        action = plan["actions"][method]
        if action in ("reuse", "arrays"):
            results[method] = json.loads(out.read_text())
            reused.append(method)
            if action == "arrays":
                # the JSONs are committed, the trajectory arrays (.npz) are not: recompute the arrays only
                mcfg = _method_cfg(cfg, method, out, None, plan["checkpoints"].get(method))
                torch.manual_seed(int(cfg.seed))
                fresh, arrays = evaluate(mcfg)
                files.write_atomic(out.with_suffix(".npz"), files.npz_writer(
                    {**arrays, "realisation_sha256": np.array(fresh["realisation_sha256"])}))
                drift = _metric_drift(results[method], fresh)
                note = f"; its arrays recomputed -> {out.with_suffix('.npz').name}" + (f" ({drift})" if drift else "")
            else:
                note = ""
            say(f"compare: {method}: reusing {out} (same disturbance, episodes, seed and realisation"
                f"{', checkpoint' if 'checkpoint_sha256' in results[method] else ''}){note}")
        else:
            mcfg = _method_cfg(cfg, method, out, None if method == "trajopt" else oracle_json,
                               plan["checkpoints"].get(method))
            torch.manual_seed(int(cfg.seed))
            results[method] = run_evaluation(mcfg, quiet=True)
            say(f"compare: {method}: evaluated -> {out}")
        if method == "trajopt":
            oracle_json = out
        bar.update()
    bar.close()
    observer: dict[str, Any] = {}
    figures = make_figures(cfg, results, out_dir, observer)
    table = plotting.results_table({m: results[m] for m in methods if m in results})
    summary = {"scenario": scenario, "episodes": int(cfg.episodes), "seed": int(cfg.seed), "methods": methods,
               "realisation_sha256": sha, "skipped": skipped, "reused": reused,
               "figures": [str(f) for f in figures], "table_markdown": table}
    if observer:
        summary["observer_probe"] = observer
    files.write_atomic(out_dir / "table.md", files.text_writer(
        table + "\n" + "".join(f"\n- {m}: {why}" for m, why in skipped.items()) + "\n"))
    files.write_atomic(out_dir / "summary.json", files.text_writer(json.dumps(summary, indent=2)))
    print(table)
    return summary


def _metric_drift(stored: dict[str, Any], fresh: dict[str, Any]) -> str:
    """A warning when today's code no longer reproduces the stored JSON (its arrays would then not match it)."""
    a = stored["distance"]["steps_101_200"]["median"]
    b = fresh["distance"]["steps_101_200"]["median"]
    if abs(a - b) <= 1e-6 * max(abs(a), 1e-9):
        return ""
    return f"warning: today's median distance 101-200 is {b:.6f} m, the stored JSON says {a:.6f} m"


def make_figures(cfg: DictConfig, results: dict[str, Any], out_dir: Path,
                 observer: dict[str, Any] | None = None) -> list[Path]:
    """The figures of section V from out_dir's arrays; `observer` (a dict) receives the observer probe's method
    and R^2 where the observer figure is drawn."""
    observer = {} if observer is None else observer
    methods = [m for m in cfg.methods if (out_dir / f"{m}.npz").is_file() and m in results]
    arrays = {m: dict(np.load(out_dir / f"{m}.npz")) for m in methods}
    scenario = str(cfg.disturbance.name)
    figures = []
    if arrays:
        figures.append(plotting.distance_boxplot(arrays, f"Distance to target, disturbance={scenario}",
                                                 out_dir / "distance_boxplot.png",
                                                 log_scale=bool(cfg.get("boxplot_log", False))))
        figures.append(plotting.trajectories_3d(arrays, int(cfg.example_episode), f"Trajectories, {scenario}",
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
        dhat = arrays["dobc"].get("dhat") if "dobc" in arrays else None
        path, r2 = plotting.observer_comparison(
            true_d, arrays[dob]["dhat_embedding"] if dob is not None else None, dhat, float(cfg.env.dt),
            int(cfg.example_episode), out_dir / "observer_estimate.png",
            f"Disturbance and its estimates, {scenario}, episode {int(cfg.example_episode)}", dobnet_method=dob or "")
        figures.append(path)
        if r2 is not None:  # the probe's R^2 the figure shows, for summary.json (docs/results.md quotes it)
            observer["method"], observer["r2"] = dob, round(r2, 4)
    return figures


def load_training_curves(ckpt_dir: Path, scenario: str, methods: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Episode-reward curves (frames, reward) written beside the checkpoints: curves/{method}-{scenario}.csv, the
    csv logger's `frames,value` rows (scripts/train_pretrained.sh copies them there); where seeds' curves
    ({method}-{scenario}-s<seed>.csv) are there too, the list of them (drawn as median and band)."""
    curves: dict[str, Any] = {}
    for m in methods:
        seeds = [_read_curve(p) for p in sorted((ckpt_dir / "curves").glob(f"{m}-{scenario}-s*.csv"))]
        seeds = [c for c in seeds if c is not None]
        if len(seeds) > 1:
            curves[m] = seeds
            continue
        one = _read_curve(ckpt_dir / "curves" / f"{m}-{scenario}.csv")
        if one is not None:
            curves[m] = one
    return curves


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    if not path.is_file():
        return None
    data = np.loadtxt(path, delimiter=",", ndmin=2)
    return (data[:, 0], data[:, 1]) if data.size else None
