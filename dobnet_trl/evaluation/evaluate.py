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
from typing import Any, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl import files
from dobnet_trl.control.policies import make_policy, method_kind, resolve_checkpoint
from dobnet_trl.envs import make_env_from_config
from dobnet_trl.envs.perturb import TRUE_OBSERVATION, apply_perturbation, check_perturbation, is_nominal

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
    policy = make_policy(cfg, env, checkpoint)  # may append primers: reset after
    # perturb.*: built from the nominal env, the policy now meets another vehicle, sensors or sea
    apply_perturbation(env, cfg.get("perturb"), cfg.env, seed)
    td0 = env.reset()
    info: dict[str, Any] = {"realisation": base.episode_realisation()}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(base.max_steps, policy, auto_reset=False, tensordict=td0, break_when_any_done=False)
    plans = getattr(policy, "results", None)  # the oracle's: one batched solve, at the episodes' start
    if plans:
        info["solve_time_s"] = sum(result.solve_time for result in plans)
        info["solver"] = plans[0].summary()
    return rollout, info


def settings_fingerprint(cfg: DictConfig) -> str:
    """sha256 of what decides an evaluation besides its realisation and its weights: the vehicle (env), the scenario
    (disturbance) and the method's own settings (e.g. a controller's gains). compare reuses a stored result only
    when it matches (an override such as method.wn=0.5 or env.mass=200 once reused the default's result)."""
    content = {key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("env", "disturbance", "method")}
    if not is_nominal(cfg.get("perturb")):  # nominal: the same fingerprint as before perturb existed
        content["perturb"] = check_perturbation(cfg.get("perturb"))
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def evaluate(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Metrics JSON content and per-episode arrays (for plots) of one method on one scenario."""
    perturb = check_perturbation(cfg.get("perturb"))  # a bad perturb.* key or value: before any rollout
    settings = settings_fingerprint(cfg)  # before anything below fills in the config
    episodes, seed = int(cfg.episodes), int(cfg.seed)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kind, checkpoint = method_kind(cfg), cfg.get("checkpoint")
    if checkpoint and kind != "learned":
        raise ValueError(f"method {cfg.method.name} is {kind}: it has no trained weights, so checkpoint={checkpoint} "
                         "would be ignored; remove checkpoint=")
    if kind == "learned":
        checkpoint = resolve_checkpoint(cfg, checkpoint)
    start = time.perf_counter()
    rollout, info = rollout_method(cfg, episodes, seed, checkpoint)
    wall = time.perf_counter() - start
    # the true state (with perturb's noise or delay, "observation" is what the controller read)
    truth = TRUE_OBSERVATION if TRUE_OBSERVATION in rollout["next"].keys() else "observation"
    position = rollout["next", truth][..., :3]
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
        settings_sha256=settings,
        return_mean=float(ret.mean()),
        return_median=float(ret.median()),
        cost_mean=float(-ret.mean()),
        action_saturation_fraction=float(
            (rollout["next", "applied_action"].abs() >= rollout.get("action").new_tensor(cfg.env.u_max)
             * perturb["thrust_scale"] - 1e-3).float().mean()  # the limit the vehicle clips at
        ),
        disturbance_peak_over_umax=_quantiles(
            rollout["next", "disturbance"].abs().amax(1) / rollout["action"].new_tensor(cfg.env.u_max)
        ),
        wall_time_s=wall,
    )
    if not is_nominal(perturb):
        metrics["perturb"] = perturb
    if kind == "learned":  # which weights: compare reuses a learned method's result only for the same file
        metrics.update(checkpoint=str(checkpoint), checkpoint_sha256=hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest())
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


def headline_metrics(method: str, disturbance: str, episodes: int, seed: int, checkpoint: str | Path | None = None,
                     overrides: Sequence[str] = ()) -> dict[str, float]:
    """The three numbers every study table reports for one evaluation: the median distance over steps 101-200, the
    converged radius and the mean return. `overrides`: more evaluate keys (perturb.*, disturbance.path=...). The
    global torch seed is set to `seed` first, so a method that draws from it (the oracle's solver start) repeats."""
    from dobnet_trl.config import compose

    keys = [f"+method={method}", f"disturbance={disturbance}", f"episodes={episodes}", f"seed={seed}",
            *([f"checkpoint={checkpoint}"] if checkpoint else []), *overrides]
    torch.manual_seed(seed)
    metrics, _ = evaluate(compose(keys, config_name="evaluate"))
    return {"d_101_200": metrics["distance"]["steps_101_200"]["median"],
            "converged_radius": metrics["converged_radius"]["median"], "return": metrics["return_mean"]}


def constant_push_error(method: str, checkpoint: str | Path | None = None, axis: int = 0, fraction: float = 0.5,
                        episodes: int = 16, seed: int = 1000, record_dir: str | Path | None = None) -> float:
    """The steady error under a constant push of `fraction` x u_max on one axis (`disturbance=recorded` on a
    constant record, random start positions as in every episode): the median over episodes of the mean distance
    over the last 50 of the 200 steps, in metres. A controller with integral action (RISE) or a disturbance
    estimate (DOBC, DOB-Net) holds it near 0; a memoryless one keeps an offset of push / gain.
    `record_dir`: where the constant record's CSV is written (a temporary folder if None)."""
    import tempfile

    from dobnet_trl.config import compose

    u_max = compose(config_name="evaluate").env.u_max
    if not (0 <= axis < 3 and 0.0 <= fraction <= 1.0):
        raise ValueError(f"constant_push_error: axis must be 0, 1 or 2 and fraction in [0, 1], got {axis}, {fraction}")
    force = [0.0, 0.0, 0.0]
    force[axis] = fraction * float(u_max[axis])
    rows = [f"{t:.1f},{force[0]},{force[1]},{force[2]}" for t in np.arange(0.0, 120.0, 0.5)]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(record_dir) if record_dir is not None else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        record = folder / f"constant_push_axis{axis}_{fraction:g}.csv"
        record.write_text("time_s,fx_N,fy_N,fz_N\n" + "\n".join(rows) + "\n")
        overrides = [f"+method={method}", "disturbance=recorded", f"disturbance.path={record}",
                     f"episodes={episodes}", f"seed={seed}"] + ([f"checkpoint={checkpoint}"] if checkpoint else [])
        _, arrays = evaluate(compose(overrides, config_name="evaluate"))
    distance = np.linalg.norm(arrays["position"], axis=-1)  # [episodes, steps]
    return float(np.median(distance[:, -50:].mean(-1)))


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
    files.write_atomic(path, files.json_writer(content))


def remove_stale_outputs(out: Path) -> list[Path]:
    """Temporaries of an earlier, killed write of this out= (and its .npz) whose process is gone; one line."""
    removed = files.remove_stale_temporaries(out.parent, names=[out.name, out.with_suffix(".npz").name])
    if removed:
        print(f"evaluate: removed {len(removed)} stale temporary file(s) of an interrupted write: "
              f"{', '.join(str(p) for p in removed)}")
    return removed


def sidecar_path(out: Path) -> Path:
    """The trajectory arrays written beside the metrics JSON."""
    return out.with_suffix(".npz")


def output_paths(cfg: DictConfig) -> list[Path]:
    """The files this evaluation will write (JSON first, then its .npz), checked before anything runs: out= must
    not be the sidecar itself, nothing existing is replaced without overwrite=true, and the folder is writable."""
    if not cfg.get("out"):
        return []
    out = Path(str(cfg.out))
    if out.suffix == ".npz":
        raise ValueError(f"out={out}: name the metrics JSON (e.g. {out.with_suffix('.json')}); the trajectory "
                         "arrays go beside it as .npz")
    if out.is_dir():
        raise IsADirectoryError(f"out={out} is a folder: name the metrics JSON file, e.g. {out / 'metrics.json'}")
    paths = [out] + ([sidecar_path(out)] if cfg.get("save_arrays", True) else [])
    if not cfg.get("overwrite", False):
        existing = [str(p) for p in paths if p.exists()]
        if existing:
            raise FileExistsError(f"{' and '.join(existing)} exist{'s' if len(existing) == 1 else ''}: choose "
                                  "another out=, or add overwrite=true to replace "
                                  f"{'it' if len(existing) == 1 else 'them'}")
    files.check_writable_folder(out.parent, f"out={out}")
    return paths


def write_results(paths: list[Path], metrics: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Stage every file, then rename them into place, the JSON last: a failure (disk full, ...) leaves neither a
    temporary file nor a JSON without its arrays (which would block the rerun)."""
    writers = [files.json_writer(metrics)] + ([files.npz_writer({**arrays, "realisation_sha256":
                                                                np.array(metrics["realisation_sha256"])})]
                                              if len(paths) > 1 else [])
    staged: list[tuple[Path, Path]] = []
    try:
        for path, write in zip(paths, writers):
            staged.append((files.stage(path, write), path))
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise
    files.commit(staged[::-1])


def summary_line(metrics: dict[str, Any]) -> str:
    """One line for the terminal; the whole JSON is in the file."""
    d1, d2 = metrics["distance"]["steps_1_100"], metrics["distance"]["steps_101_200"]
    text = (f"{metrics['method']} on {metrics['disturbance']} ({metrics['episodes']} episodes, seed {metrics['seed']}): "
            f"median distance {d1['median']:.3f} m (steps 1-100), {d2['median']:.3f} m (101-200); converged R "
            f"{metrics['converged_radius']['median']:.3f} m; return {metrics['return_mean']:.1f}")
    if "median_ratio_to_oracle" in metrics:
        text += f"; {100 * metrics['median_ratio_to_oracle']:.1f} % of the oracle"
    return text


def run_evaluation(cfg: DictConfig, quiet: bool = False) -> dict[str, Any]:
    """Evaluate, attach the oracle ratio when an oracle result on the same realisations is given, write out."""
    lock = None
    if cfg.get("out"):
        out = Path(str(cfg.out))
        files.check_writable_folder(out.parent, f"out={out}")  # also: a parent that is a file, named as such
        # One writer per out=: a second evaluation of the same file is refused while the first runs (both passed
        # the existence check, and the later rename replaced the earlier result).
        lock = files.FileLock(files.lock_path_for(out), f"out={out}",
                              say=lambda message: print(f"evaluate: {message}"))
        try:
            lock.acquire()
        except files.LockHeld as err:
            raise FileExistsError(f"{err} (another evaluation is writing it)") from None
    try:
        return _run_evaluation(cfg, quiet)
    finally:
        if lock is not None:
            lock.release()


def _run_evaluation(cfg: DictConfig, quiet: bool) -> dict[str, Any]:
    if cfg.get("out"):  # temporaries of an earlier, killed write of this out= (issue: stale files)
        remove_stale_outputs(Path(str(cfg.out)))
    paths = output_paths(cfg)  # before the run: a refusal after minutes of rollouts helps nobody
    oracle = cfg.get("oracle")
    oracle_metrics = None
    if oracle and method_kind(cfg) != "oracle":
        if not Path(oracle).is_file():
            raise FileNotFoundError(f"oracle={oracle}: no such file (run +method=trajopt with the same "
                                    "disturbance, episodes and seed first, with out= that path)")
        oracle_metrics = json.loads(Path(oracle).read_text())
    metrics, arrays = evaluate(cfg)
    if oracle_metrics is not None:
        add_oracle_ratio(metrics, oracle_metrics)
    if paths:
        write_results(paths, metrics, arrays)
    if not quiet:
        print(summary_line(metrics) + (f"\nmetrics -> {paths[0]}" if paths else ""))
    return metrics
