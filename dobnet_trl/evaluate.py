"""Evaluation: any method on seeded, fixed disturbance realisations, identical for every method.

    python -m dobnet_trl.evaluate +method=dobnet_n64 disturbance=large episodes=100 seed=0 out=results/x.json

All `episodes` run as one batch of environments from one seeded reset, so every method with the same
(disturbance, episodes, seed) faces exactly the same initial states and disturbance tables; the JSON records a
fingerprint of that realisation (`realisation_sha256`) so that this can be checked afterwards.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.atomic import remove_stale_temporaries, write_atomic
from dobnet_trl.config import CONF_DIR, METHODS, resolve_threads
from dobnet_trl.envs import make_env_from_config

HALF = 100  # the paper's box plots split the 200-step episode into steps 1-100 and 101-200
CONVERGED_WINDOW = 50  # converged region: max distance over the last 50 steps


# ------------------------------------------------------------------------------------------------- metrics
def _quantiles(values: torch.Tensor) -> dict[str, float]:
    flat = values.reshape(-1).double()
    q = torch.quantile(flat, torch.tensor([0.25, 0.5, 0.75], dtype=torch.float64))
    return {"median": float(q[1]), "q25": float(q[0]), "q75": float(q[2])}


def distance_metrics(distance: torch.Tensor) -> dict[str, Any]:
    """Metrics of section V from distances ||q_t - q_target|| [episodes, steps] of the states after each action
    (step t = 1..T). Quantiles pool every (episode, step) pair of a half, as the paper's box plots do."""
    if distance.ndim != 2:
        raise ValueError(f"distance must be [episodes, steps], got shape {tuple(distance.shape)}")
    steps = distance.shape[1]
    if steps < max(HALF + 1, CONVERGED_WINDOW):
        raise ValueError(f"need at least {HALF + 1} steps per episode for the half-episode metrics, got {steps}")
    radius = distance[:, -CONVERGED_WINDOW:].amax(1).double()
    return {
        "distance": {
            "steps_1_100": _quantiles(distance[:, :HALF]),
            f"steps_101_{steps}" if steps != 200 else "steps_101_200": _quantiles(distance[:, HALF:]),
            "all_steps": _quantiles(distance),
        },
        "converged_radius": {
            "median": float(radius.median()) if radius.numel() % 2 else float(torch.quantile(radius, 0.5)),
            "p95": float(torch.quantile(radius, 0.95)),
            "mean": float(radius.mean()),
        },
    }


def add_oracle_ratio(metrics: dict[str, Any], oracle_metrics: dict[str, Any]) -> None:
    """median_ratio_to_oracle: the method's median distance over steps 101-200 over the oracle's, on the same
    realisations (the paper's 502 % / 187 % / 265 % headline; the half-1 and whole-episode ratios beside it)."""
    if metrics.get("realisation_sha256") != oracle_metrics.get("realisation_sha256"):
        raise ValueError("the oracle ran on different disturbance realisations: the ratio would be meaningless")
    d, o = metrics["distance"], oracle_metrics["distance"]
    metrics["median_ratio_to_oracle"] = d["steps_101_200"]["median"] / o["steps_101_200"]["median"]
    metrics["median_ratio_to_oracle_steps_1_100"] = d["steps_1_100"]["median"] / o["steps_1_100"]["median"]
    metrics["median_ratio_to_oracle_all_steps"] = d["all_steps"]["median"] / o["all_steps"]["median"]


def realisation_fingerprint(realisation: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for key in sorted(realisation):
        digest.update(key.encode())
        digest.update(realisation[key].detach().to("cpu", torch.float64).contiguous().numpy().tobytes())
    return digest.hexdigest()


# ------------------------------------------------------------------------------------------------- running
def rollout_method(cfg: DictConfig, episodes: int, seed: int, checkpoint: str | None = None) -> tuple[TensorDictBase, dict]:
    """Run cfg.method for one episode on each of `episodes` seeded environments; returns the rollout
    [episodes, max_steps] and extra information (realisation, solver report for the oracle)."""
    env = make_env_from_config(cfg, num_envs=episodes, seed=seed, history=True)
    base = env.base_env
    kind = str(cfg.method.kind)
    info: dict[str, Any] = {}
    if kind == "oracle":
        from dobnet_trl.trajopt import OpenLoopPolicy, plan

        td0 = env.reset()
        realisation = base.episode_realisation()
        start = time.perf_counter()
        result = plan(realisation, cfg.env, cfg.method, device=base.device)
        info["solve_time_s"] = time.perf_counter() - start
        info["solver"] = result.summary()
        policy = OpenLoopPolicy(result.controls)
    else:
        from dobnet_trl.policies import make_policy

        policy = make_policy(cfg, env, checkpoint)  # may append primers: reset after
        td0 = env.reset()
        realisation = base.episode_realisation()
    info["realisation"] = realisation
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(base.max_steps, policy, auto_reset=False, tensordict=td0, break_when_any_done=False)
    return rollout, info


def evaluate(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Metrics JSON content and per-episode arrays (for plots) of one method on one scenario."""
    episodes, seed = int(cfg.episodes), int(cfg.seed)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    start = time.perf_counter()
    rollout, info = rollout_method(cfg, episodes, seed, cfg.get("checkpoint"))
    wall = time.perf_counter() - start
    position = rollout["next", "observation"][..., :3]
    distance = position.norm(dim=-1)
    if not torch.isfinite(distance).all():
        raise FloatingPointError(f"method {cfg.method.name}: the rollout produced non-finite states")
    metrics = distance_metrics(distance)
    ret = rollout["next", "reward"].sum((-2, -1))
    metrics.update(
        method=str(cfg.method.name),
        disturbance=str(cfg.disturbance.name),
        episodes=episodes,
        seed=seed,
        realisation_sha256=realisation_fingerprint(info["realisation"]),
        return_mean=float(ret.mean()),
        return_median=float(ret.median()),
        cost_mean=float(-ret.mean()),
        action_saturation_fraction=float(
            (rollout["next", "applied_action"].abs() >= rollout.get("action").new_tensor(cfg.env.u_max) - 1e-3).float().mean()
        ),
        disturbance_peak_over_umax=_quantiles(
            rollout["next", "disturbance"].abs().amax(1) / rollout["action"].new_tensor(cfg.env.u_max)
        ),
        wall_time_s=wall,
    )
    if "solve_time_s" in info:
        metrics["oracle_solve_time_s"] = info["solve_time_s"]
        metrics["oracle_solver"] = _jsonable(info["solver"])
    arrays = {
        "position": position.cpu().numpy().astype(np.float32),
        "action": rollout["next", "applied_action"].cpu().numpy().astype(np.float32),
        "disturbance": rollout["next", "disturbance"].cpu().numpy().astype(np.float32),
        "initial_position": info["realisation"]["init_position"].cpu().numpy().astype(np.float32),
        "reward": rollout["next", "reward"].squeeze(-1).cpu().numpy().astype(np.float32),
    }
    for key in ("dhat", "dhat_embedding"):
        if key in rollout.keys():
            arrays[key] = rollout[key].cpu().numpy().astype(np.float32)
    return metrics, arrays


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, torch.Tensor):
        return obj.tolist() if obj.numel() <= 16 else {"median": float(obj.double().median()), "max": float(obj.double().max())}
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def write_json_atomic(path: Path, content: dict[str, Any], overwrite: bool = False) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists: choose another out=, or add overwrite=true to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(content, indent=2, sort_keys=True)
    write_atomic(path, lambda tmp: tmp.write_text(text))


def write_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: savez would append ".npz" to a file name
            np.savez_compressed(f, **arrays)

    write_atomic(path, write)


def remove_stale_outputs(out: Path) -> list[Path]:
    """Temporaries of an earlier, killed write of this out= (and its .npz) whose process is gone; one line."""
    removed = remove_stale_temporaries(out.parent, names=[out.name, out.with_suffix(".npz").name])
    if removed:
        print(f"evaluate: removed {len(removed)} stale temporary file(s) of an interrupted write: "
              f"{', '.join(str(p) for p in removed)}")
    return removed


def run_evaluation(cfg: DictConfig) -> dict[str, Any]:
    """Evaluate, attach the oracle ratio when an oracle result on the same realisations is given, write out."""
    out = Path(cfg.out) if cfg.get("out") else None
    if out is not None:
        remove_stale_outputs(out)
    if out is not None and out.exists() and not cfg.get("overwrite", False):
        raise FileExistsError(f"{out} exists: choose another out=, or add overwrite=true to replace it")
    oracle = cfg.get("oracle")
    oracle_metrics = None
    if oracle and str(cfg.method.kind) != "oracle":
        if not Path(oracle).is_file():
            raise FileNotFoundError(f"oracle={oracle}: no such file (run +method=trajopt with the same "
                                    "disturbance, episodes and seed first, with out= that path)")
        oracle_metrics = json.loads(Path(oracle).read_text())
    metrics, arrays = evaluate(cfg)
    if oracle_metrics is not None:
        add_oracle_ratio(metrics, oracle_metrics)
    if out is not None:
        write_json_atomic(out, metrics, overwrite=bool(cfg.get("overwrite", False)))
        if cfg.get("save_arrays", True):
            write_npz_atomic(out.with_suffix(".npz"), arrays)
    print(json.dumps({k: metrics[k] for k in ("method", "disturbance", "distance", "converged_radius", "return_mean")
                      if k in metrics}, indent=1))
    if "median_ratio_to_oracle" in metrics:
        print(f"median_ratio_to_oracle: {metrics['median_ratio_to_oracle']:.3f}")
    return metrics


@hydra.main(config_path=str(CONF_DIR), config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    if "method" not in cfg:
        raise SystemExit(f"evaluate: choose a method with +method=NAME, NAME one of: {', '.join(METHODS)}")
    torch.set_num_threads(resolve_threads(cfg))
    run_evaluation(cfg)


if __name__ == "__main__":
    main()
