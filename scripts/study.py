"""The training-recipe study (issue: learned controllers that beat the tuned baselines).

Each arm is a set of training overrides on top of `+method=dobnet_n64 disturbance=large`; every arm is trained
with the same seeds and budget, and every checkpoint is evaluated on the comparison's realisations (100 episodes,
seed 1000, ratio against results/large/trajopt.json). Resumable: a finished run is skipped, an interrupted one
resumed, an evaluated checkpoint is not evaluated again.

    python scripts/study.py run --arms base privileged ppo --seeds 0 1 --frames 10000000 --jobs 2
    python scripts/study.py table            # results/study/table.md from the evaluations found

Runs go to runs/study/<budget>/<arm>/s<seed>/ (not in git); per-checkpoint metrics to
results/study/evals/<budget>/<arm>-s<seed>.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run from a checkout: this checkout's package (dobnet_trl.reproduce.launch)
RUNS = REPO / "runs" / "study"
RESULTS = REPO / "results" / "study"
BASE = ["+method=dobnet_n64", "logger=csv", "train.progress_bar=false"]
# Every arm spells out all the recipe keys (so an arm means the same whatever today's defaults are). `base` is the
# A2C recipe that was the default before this study (the paper's A2C with value_scale 10).
A2C = {"train.algorithm": "a2c", "train.optimizer": "rmsprop", "train.lr": "7e-4", "train.normalize_advantage": "false",
       "train.entropy_coeff": "0.01", "train.critic_preview_steps": "[]", "train.value_scale": "10.0",
       "train.clip_grad": "joint", "train.lr_schedule": "constant",
       # RL from scratch, spelled out (preset=distill and preset=warm_mpc start with a DAgger warm start)
       "train.warm_start": "null", "train.actor_lr_scale": "1.0"}
PPO = {**A2C, "train.algorithm": "ppo", "train.optimizer": "adam", "train.lr": "3e-4",
       "train.normalize_advantage": "true", "train.ppo_epochs": "4", "train.ppo_minibatches": "4", "train.ppo_clip": "0.2"}
PREVIEW = {"train.critic_preview_steps": "[0,5,10,20,40]"}
ARMS: dict[str, dict[str, str]] = {
    "base": A2C,
    "normadv_ent0": {**A2C, "train.normalize_advantage": "true", "train.entropy_coeff": "0"},
    "privileged": {**A2C, **PREVIEW},
    "privileged_normadv": {**A2C, **PREVIEW, "train.normalize_advantage": "true"},
    "ppo": PPO,
    "ppo_privileged": {**PPO, **PREVIEW},
    "ppo_privileged_ent0": {**PPO, **PREVIEW, "train.entropy_coeff": "0"},
    # stabilisers: per-network gradient clipping (the critic's value-error gradient, norms of 1e3-1e4, no longer
    # shrinks the policy's share of the joint clip) and the learning rate annealed linearly to 0
    "ppo_privileged_sep": {**PPO, **PREVIEW, "train.clip_grad": "separate"},
    "ppo_privileged_stable": {**PPO, **PREVIEW, "train.clip_grad": "separate", "train.lr_schedule": "linear"},
    # and a steady push in training (constant offset per episode, U(-0.25, 0.25) x u_max): integral-like action
    "ppo_privileged_stable_bias": {**PPO, **PREVIEW, "train.clip_grad": "separate", "train.lr_schedule": "linear",
                                   "disturbance.bias": "0.25"},
    # the first two-stage recipe: DAgger from the causal predictive MPC (dobnet_trl/training/warm_start.py), 30 rounds,
    # checkpoints every 0.5 M frames for the frames-to-quality curve
    "ppo_privileged_stable_warm_mpc": {**PPO, **PREVIEW, "train.clip_grad": "separate", "train.lr_schedule": "linear",
                                       "train.warm_start": "predictive_mpc", "train.warm_start_rounds": "30",
                                       "train.warm_start_epochs": "2", "train.warm_start_minibatch_envs": "16",
                                       "train.warm_start_lr": "1e-3", "train.warm_start_teacher_fraction": "1.0",
                                       "train.warm_start_teacher_fraction_decay": "0.5",
                                       "train.warm_start_log_std": "-2.0", "train.warm_start_critic_updates": "50",
                                       "train.warm_start_polish_epochs": "0",
                                       "train.checkpoint_every_frames": "500000"},
    # fine-tuning the same clone (the frames-0 checkpoint of the arm above, same seed) gently: a 10x slower actor
    # than critic, no entropy bonus, 200 critic-only updates first ({clone}: that checkpoint, per seed)
    "warm_mpc_finetune": {**PPO, **PREVIEW, "train.clip_grad": "separate", "train.lr_schedule": "linear",
                          "train.warm_start_from": "{clone}", "train.actor_lr_scale": "0.1",
                          "train.entropy_coeff": "0", "train.warm_start_critic_updates": "200",
                          "train.checkpoint_every_frames": "500000"},
}
CLONE_ARM = "ppo_privileged_stable_warm_mpc"
# DAgger clones without RL (`clone`): the warm start alone, then one critic-only update, so final.pt's actor is the
# clone. On top of preset=warm_mpc (the same DAgger settings as the arms above unless a key is overridden here).
CLONES: dict[str, dict[str, str]] = {
    "r30": {"train.warm_start_rounds": "30"},
    "r60": {"train.warm_start_rounds": "60"},
    # fewer rounds, then 30 passes over all rounds' data with the learning rate annealed to 0 (the 60-round clone's
    # loss was still falling: under-fitted), at a linear instead of quadratic training cost
    "r40p30": {"train.warm_start_rounds": "40", "train.warm_start_polish_epochs": "30"},
    # more rounds before the same polish: 60 rounds alone gave 0.140 m on large s0 (r40p30: 0.158-0.162 m)
    "r60p30": {"train.warm_start_rounds": "60", "train.warm_start_polish_epochs": "30"},  # = preset=distill
    # and a steady push in the DAgger episodes (a constant offset per episode, U(-b, b) x u_max): the teacher's
    # observer cancels it, so the clone is taught an integral-like action
    "r40p30_bias": {"train.warm_start_rounds": "40", "train.warm_start_polish_epochs": "30",
                    "disturbance.bias": "0.5"},
    # preset=distill's clone with randomised sensors in every DAgger episode (noise, delay); the teacher reads the
    # true state (train.teacher_true_state), the student its sensors (docs/guide/robustness.md)
    "r60p30_sensordr": {"train.warm_start_rounds": "60", "train.warm_start_polish_epochs": "30",
                        "train.domain_randomization.position_noise": "0.07",
                        "train.domain_randomization.velocity_noise": "0.05",
                        "train.domain_randomization.delay_steps": "3"},
    # the same with half the episodes' sensors exact (train.domain_randomization.nominal_fraction): the all-noisy
    # clone above lost 53 % on the nominal sea (0.181 against 0.118 m)
    "r60p30_sensordr_nom50": {"train.warm_start_rounds": "60", "train.warm_start_polish_epochs": "30",
                              "train.domain_randomization.position_noise": "0.07",
                              "train.domain_randomization.velocity_noise": "0.05",
                              "train.domain_randomization.delay_steps": "3",
                              "train.domain_randomization.nominal_fraction": "0.5"},
    # p = 0.7: p = 0.5 still lost 26 % on the nominal sea (0.149 against 0.118 m) while leading RISE under noise and
    # delay by 0.06-0.11 m: more exact episodes trade some of that lead for the nominal
    "r60p30_sensordr_nom70": {"train.warm_start_rounds": "60", "train.warm_start_polish_epochs": "30",
                              "train.domain_randomization.position_noise": "0.07",
                              "train.domain_randomization.velocity_noise": "0.05",
                              "train.domain_randomization.delay_steps": "3",
                              "train.domain_randomization.nominal_fraction": "0.7"},
}
CLONE_RUNS, CLONE_RESULTS = REPO / "runs" / "dagger", REPO / "results" / "dagger"
DEFAULT_CLONE = "r60p30"  # the clone conf/config.yaml trains (tests/test_warm_start.py ties the two)


NUM_ENVS = 64  # set by --envs: every arm of a stage trains with the same environment count
SCENARIO = "large"  # set by --scenario: the training and evaluation disturbance


def budget_name(frames: int) -> str:
    return f"{SCENARIO}-{frames // 1_000_000}M-{NUM_ENVS}envs"


def run_dir(arm: str, seed: int, frames: int) -> Path:
    return RUNS / budget_name(frames) / arm / f"s{seed}"


def train_overrides(arm: str, seed: int, frames: int, extra: list[str]) -> dict[str, str]:
    """One run's overrides (key -> value): the base, the arm's ({clone}: its seed's clone), --extra, the stage's."""
    clone = run_dir(CLONE_ARM, seed, frames) / "checkpoint_000000000000.pt"
    keys = [*BASE, *[f"{k}={v.format(clone=clone)}" for k, v in ARMS[arm].items()], *extra,
            f"disturbance={SCENARIO}", f"env.num_envs={NUM_ENVS}", f"seed={seed}", f"train.total_frames={frames}"]
    return dict(k.split("=", 1) for k in keys)


def launch(jobs: list, args: argparse.Namespace) -> list[str]:
    """The runs as hydra multiruns (dobnet_trl/reproduce/launch.py: --launcher, --jobs at a time, --hydra)."""
    from dobnet_trl.reproduce.launch import run_options

    return run_options(jobs, args, "study")


def finished(folder: Path, frames: int) -> bool:
    """A run whose final.pt holds at least `frames` frames (a smaller final.pt is extended by resuming)."""
    import torch

    final = folder / "final.pt"
    return final.is_file() and int(torch.load(final, map_location="cpu", weights_only=True)["frames"]) >= frames


def comparison_metrics(ckpt: Path, scenario: str) -> dict:
    """A DOB-Net checkpoint's metrics on the comparison's realisations of `scenario` (100 episodes, seed 1000),
    with its ratio to the oracle's (results/<scenario>/trajopt.json)."""
    import torch

    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.evaluate import add_oracle_ratio, evaluate

    torch.set_num_threads(1)
    metrics, _ = evaluate(compose(["+method=dobnet_n64", f"disturbance={scenario}", "episodes=100", "seed=1000",
                                   f"checkpoint={ckpt}"], config_name="evaluate"))
    add_oracle_ratio(metrics, json.loads((REPO / "results" / scenario / "trajopt.json").read_text()))
    return metrics


def checkpoint_record(ckpt: Path, scenario: str) -> dict:
    """One checkpoint's study record: its comparison metrics on `scenario` and its training frames and reward."""
    import torch

    metrics = comparison_metrics(ckpt, scenario)
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    return {
        "frames": int(state["frames"]),
        "median_distance_101_200": metrics["distance"]["steps_101_200"]["median"],
        "converged_radius": metrics["converged_radius"]["median"],
        "ratio_to_oracle": metrics.get("median_ratio_to_oracle"),
        "return_mean": metrics["return_mean"],
        "train_reward": state.get("reward_mean"),
        # env frames of the warm start before RL (train.warm_start), not counted in "frames"
        "warm_start_frames": int((state.get("warm_start") or {}).get("frames", 0)),
    }


def record_new_checkpoints(folder: Path, record: dict, scenario: str, label: str | None = None) -> dict:
    """Add to `record` ({checkpoint name: checkpoint_record}) every checkpoint of `folder` not in it yet, in frame
    order, final.pt last; with `label`, print each one's distance."""
    for ckpt in sorted(folder.glob("checkpoint_*.pt")) + sorted(folder.glob("final.pt")):
        if ckpt.name in record:
            continue
        record[ckpt.name] = checkpoint_record(ckpt, scenario)
        if label is not None:
            print(f"[study] {label} {ckpt.name}: {record[ckpt.name]['median_distance_101_200']:.3f} m", flush=True)
    return record


def evaluate_run(arm: str, seed: int, frames: int) -> dict:
    """Evaluate every checkpoint of one run not evaluated yet; returns {checkpoint name: metrics}."""
    from dobnet_trl import files

    out = RESULTS / "evals" / budget_name(frames) / f"{arm}-s{seed}.json"
    done = json.loads(out.read_text()) if out.is_file() else {}
    record_new_checkpoints(run_dir(arm, seed, frames), done, SCENARIO)
    out.parent.mkdir(parents=True, exist_ok=True)
    files.write_atomic(out, files.json_writer(done))
    return done


def constant_push_error(checkpoint: Path | None, method: str = "dobnet_n64", axis: int = 0, fraction: float = 0.5,
                        episodes: int = 16) -> float:
    """evaluate.constant_push_error with the study's record folder (runs/study/)."""
    from dobnet_trl.evaluation.evaluate import constant_push_error as push_error

    return push_error(method, checkpoint, axis=axis, fraction=fraction, episodes=episodes, record_dir=RUNS)


def cmd_push(args: argparse.Namespace) -> None:
    import torch

    from dobnet_trl import files

    torch.set_num_threads(1)
    out = RESULTS / "constant_push.json"
    found = json.loads(out.read_text()) if out.is_file() else {}
    for method in ("rise", "dobc"):
        found.setdefault(method, constant_push_error(None, method))
    for f in sorted(RUNS.glob("*/*/s*/final.pt")):
        key = str(f.parent.relative_to(RUNS))
        if key not in found:
            found[key] = constant_push_error(f)
    out.parent.mkdir(parents=True, exist_ok=True)
    files.write_atomic(out, files.json_writer(found))
    for key, value in found.items():
        print(f"{key}: steady error {100 * value:.2f} cm under 60 N (0.5 u_max) on x")


def wall_clock(folder: Path) -> float | None:
    """Seconds from the start of the training command to its end, as `run` recorded them (None if absent)."""
    stamp = folder / "wall_s.txt"
    if stamp.is_file():
        return float(stamp.read_text())
    # else the training's own closing line, "done: F frames (R frames/s)": the first found (train.log: the run's own)
    lines = [line for log in (folder / "study.log", folder / "train.log") if log.is_file()
             for line in log.read_text().splitlines()]
    for line in lines:
        line = line.split("] ", 1)[1] if line.startswith("[20") else line  # train.log's lines carry a time stamp
        if line.startswith("[train] done:") or line.startswith("done:"):
            frames, rate = line.split("done: ")[1].split(" frames (")
            rate = float(rate.split(" ")[0].replace(",", ""))
            # a clone with no RL frames ("done: 0 frames (0 frames/s)"): its cost is the warm start's, recorded apart
            return float(frames.replace(",", "")) / rate if rate > 0 else None
    return None


def cmd_run(args: argparse.Namespace) -> None:
    from dobnet_trl.reproduce.launch import folder_job as job

    global NUM_ENVS, SCENARIO
    NUM_ENVS, SCENARIO = args.envs, args.scenario
    jobs = [(arm, seed) for arm in args.arms for seed in args.seeds]
    for arm in args.arms:
        if arm not in ARMS:
            sys.exit(f"unknown arm {arm!r}; arms: {', '.join(ARMS)}")
    print(f"[study] {len(jobs)} runs of {args.frames:,} frames, {args.jobs} at a time: "
          + ", ".join(f"{a}/s{s}" for a, s in jobs), flush=True)
    todo = [(arm, seed) for arm, seed in jobs if not finished(run_dir(arm, seed, args.frames), args.frames)]
    # a fine-tuning arm whose clone is missing: make it first (the clone arm's warm start and one update; its
    # frames-0 checkpoint is the clone), then fine-tune
    clones = sorted({seed for arm, seed in todo if any("{clone}" in v for v in ARMS[arm].values())
                     and not (run_dir(CLONE_ARM, seed, args.frames) / "checkpoint_000000000000.pt").is_file()})
    failures = launch([job({**train_overrides(CLONE_ARM, seed, args.frames, args.extra), "train.total_frames": "1"},
                           run_dir(CLONE_ARM, seed, args.frames), f"clone s{seed}") for seed in clones], args)
    failures += launch([job(train_overrides(arm, seed, args.frames, args.extra), run_dir(arm, seed, args.frames),
                            f"{arm}/s{seed}") for arm, seed in todo], args)
    if getattr(args, "dry_run", False):
        return
    for arm, seed in jobs:
        if finished(run_dir(arm, seed, args.frames), args.frames):
            final = evaluate_run(arm, seed, args.frames).get("final.pt", {})
            print(f"[study] {arm}/s{seed}: final d101-200 {final.get('median_distance_101_200', float('nan')):.3f} m",
                  flush=True)
    for failure in failures:
        print(f"[study] FAILED {failure}", flush=True)
    cmd_table(args)


def clone_overrides(tag: str, seed: int, scenario: str) -> dict[str, str]:
    keys = [*BASE, "preset=warm_mpc", *[f"{k}={v}" for k, v in CLONES[tag].items()], f"disturbance={scenario}",
            f"env.num_envs={NUM_ENVS}", f"seed={seed}", "train.total_frames=1"]
    return dict(k.split("=", 1) for k in keys)


def finetune_name(tag: str, frames: int, anchor: float = 0.0, anchor_teacher: str | None = None) -> str:
    """`TAG_rlFM`, then `_anchorL` (the frozen clone as the anchor's reference) or `_tanchorL` (a teacher labels)."""
    suffix = f"_{'t' if anchor_teacher else ''}anchor{anchor:g}" if anchor else ""
    return f"{tag}_rl{frames / 1e6:g}M{suffix}"


DR_SENSORS = ("train.domain_randomization.position_noise=0.07 train.domain_randomization.velocity_noise=0.05 "
              "train.domain_randomization.delay_steps=3")
# The --suffix / --extra pairs measured (results/dagger/): the table's caption says what each suffix set.
FINETUNE_SUFFIXES = {
    "dist1": "train.distance_reward=1.0", "dist3": "train.distance_reward=3.0", "alr1": "train.actor_lr_scale=1.0",
    "alr1_dr": "train.actor_lr_scale=1.0 train.domain_randomization.mass_scale=[0.7,1.4] "
               "train.domain_randomization.drag_scale=[0.6,1.4] train.domain_randomization.thrust_scale=[0.5,1.0] "
               + DR_SENSORS,
    "sensordr": DR_SENSORS,
}


def clone_checkpoint(tag: str, seed: int, scenario: str) -> Path:
    """The clone a fine-tuning starts from: this checkout's `clone` run, else the shipped seed
    (pretrained/seeds/dobnet_n64-SCENARIO-sSEED-dagger-TAG.pt), so a fresh checkout can fine-tune without cloning."""
    run = CLONE_RUNS / f"{scenario}-{tag}" / f"s{seed}" / "final.pt"
    shipped = REPO / "pretrained" / "seeds" / f"dobnet_n64-{scenario}-s{seed}-dagger-{tag}.pt"
    return run if run.is_file() or not shipped.is_file() else shipped


def finetune_overrides(tag: str, seed: int, scenario: str, frames: int, anchor: float = 0.0,
                       anchor_teacher: str | None = None) -> dict[str, str]:
    """PPO for `frames` after the clone `tag` (preset=distill's gentle RL keys: actor at 0.1 x lr, no entropy
    bonus, 200 critic-only updates): what `train.total_frames=frames` adds to the distillation recipe; with
    `anchor`, the imitation anchor train.anchor_coeff (and its teacher, train.anchor_teacher)."""
    clone = clone_checkpoint(tag, seed, scenario)
    keys = [*BASE, "preset=distill", f"disturbance={scenario}", f"env.num_envs={NUM_ENVS}", f"seed={seed}",
            f"train.warm_start_from={clone}", f"train.total_frames={frames}"]
    if anchor:
        keys += [f"train.anchor_coeff={anchor}", f"train.anchor_teacher={anchor_teacher or 'null'}"]
    return dict(k.split("=", 1) for k in keys)


def evaluate_seed(ckpt: Path, out: Path, seed: int, scenario: str) -> dict:
    """One final checkpoint's metrics on its scenario (and, from `large`, on collected: as docs/results.md pairs
    them), its cost and its steady error under the constant push; each written once to out/s<seed>*.json."""
    import torch

    from dobnet_trl import files

    torch.set_num_threads(1)  # the push run below too
    out.mkdir(parents=True, exist_ok=True)
    for where in [scenario] + (["collected"] if scenario == "large" else []):
        f = out / (f"s{seed}.json" if where == scenario else f"s{seed}-{where}.json")
        if not f.is_file():
            files.write_atomic(f, files.json_writer(comparison_metrics(ckpt, where)))
    record = out / f"s{seed}-train.json"  # what the run cost (kept with the results: runs/ is not in git)
    if not record.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        warm = state.get("warm_start") or {}
        cost = {k: warm.get(k) for k in ("teacher", "frames", "rounds", "polish_epochs", "seconds")}
        wall = wall_clock(ckpt.parent)  # the whole run (warm start and RL) where the runner recorded it
        files.write_atomic(record, files.json_writer({**cost, "rl_frames": int(state["frames"]), "wall_s": wall}))
    push = out / f"s{seed}-push.json"
    if not push.is_file():
        files.write_atomic(push, files.json_writer({"checkpoint": _rel(ckpt),
                                                    "steady_error_push_0.5umax_x_m": constant_push_error(ckpt)}))
    return json.loads((out / f"s{seed}.json").read_text())


def _rel(path: Path) -> str:
    try:
        return str(Path(path).relative_to(REPO))
    except ValueError:
        return str(path)


def run_seeds(jobs: list[tuple[str, int, Path, dict[str, str], Path]], args: argparse.Namespace) -> None:
    """Train what is missing (a hydra multirun, `--jobs` at a time) and evaluate every final: jobs of (scenario,
    seed, run folder, training overrides, results folder)."""
    from dobnet_trl.reproduce.launch import folder_job as job

    todo = [job(keys, folder, _rel(folder)) for _, _, folder, keys, _ in jobs if not (folder / "final.pt").is_file()]
    failures = launch(todo, args)
    if getattr(args, "dry_run", False):
        return
    for scenario, seed, folder, _, out in jobs:
        if (folder / "final.pt").is_file():
            metrics = evaluate_seed(folder / "final.pt", out, seed, scenario)
            print(f"[study] {_rel(folder)}: d101-200 {metrics['distance']['steps_101_200']['median']:.3f} m",
                  flush=True)
    for failure in failures:
        print(f"[study] FAILED {failure}", flush=True)


def cmd_clone(args: argparse.Namespace) -> None:
    """DAgger clones without RL: train the missing ones (`--jobs` at a time), evaluate each, write the table."""
    global NUM_ENVS
    NUM_ENVS = args.envs
    for tag in args.tags:
        if tag not in CLONES:
            sys.exit(f"unknown clone recipe {tag!r}; recipes: {', '.join(CLONES)}")
    run_seeds([(args.scenario, seed, CLONE_RUNS / f"{args.scenario}-{tag}" / f"s{seed}",
                clone_overrides(tag, seed, args.scenario), CLONE_RESULTS / f"{args.scenario}-{tag}")
               for tag in args.tags for seed in args.seeds], args)
    cmd_table(args)


def cmd_finetune(args: argparse.Namespace) -> None:
    """The RL stage after existing clones (`clone` first), evaluated like them."""
    global NUM_ENVS
    NUM_ENVS = args.envs
    if args.extra and not args.suffix:  # else their runs and results would share a folder with the plain stage's
        sys.exit("finetune --extra needs --suffix NAME: the folder name that tells these runs apart")
    known = FINETUNE_SUFFIXES.get(args.suffix)
    if known is not None and not args.extra:
        args.extra = known.split()  # a measured suffix brings its own keys
    elif known is not None and args.extra != known.split():
        sys.exit(f"--suffix {args.suffix} means --extra {known}; name other keys with another suffix")
    jobs = []
    for tag in args.tags:
        for seed in args.seeds:
            if not clone_checkpoint(tag, seed, args.scenario).is_file():
                sys.exit(f"no clone {args.scenario}-{tag}/s{seed}: run `study.py clone --tags {tag}` first")
            name = f"{args.scenario}-{finetune_name(tag, args.frames, args.anchor, args.anchor_teacher)}"
            name += f"_{args.suffix}" if args.suffix else ""
            keys = finetune_overrides(tag, seed, args.scenario, args.frames, args.anchor, args.anchor_teacher)
            keys.update(dict(k.split("=", 1) for k in args.extra))
            jobs.append((args.scenario, seed, CLONE_RUNS / name / f"s{seed}", keys, CLONE_RESULTS / name))
    run_seeds(jobs, args)
    cmd_table(args)


def seed_rows(folders: list[tuple[str, str, Path]]) -> list[str]:
    """Table rows (median over seeds, min-max) of the (scenario, label, results folder) given."""
    rows = []
    for scenario, label, folder in folders:
        seeds = sorted(int(f.stem[1:]) for f in folder.glob("s*.json") if f.stem[1:].isdigit())
        if not seeds:
            continue
        load = lambda name: json.loads((folder / name).read_text()) if (folder / name).is_file() else None
        main = [load(f"s{s}.json") for s in seeds]
        d = [m["distance"]["steps_101_200"]["median"] for m in main]
        radius = [m["converged_radius"]["median"] for m in main]
        ratio = statistics.median(m["median_ratio_to_oracle"] for m in main)
        ret = statistics.median(m["return_mean"] for m in main)
        coll = [c["distance"]["steps_101_200"]["median"] for s in seeds if (c := load(f"s{s}-collected.json"))]
        push = [p["steady_error_push_0.5umax_x_m"] for s in seeds if (p := load(f"s{s}-push.json"))]
        costs = [r for s in seeds if (r := load(f"s{s}-train.json"))]
        # the whole run, else the warm start's; a clone's RL stage (one update) is its closing line's "done", so
        # its cost is the warm start's plus that
        walls = [(r.get("seconds") or 0) + (r.get("wall_s") or 0) if (r.get("rl_frames") or 0) < 100_000
                 else r.get("wall_s") or r.get("seconds") for r in costs]
        walls = [w for w in walls if w]
        span = lambda v, unit=1.0, f="{:.3f}": (f"{f.format(statistics.median(v) * unit)} "
                                                f"({f.format(min(v) * unit)}-{f.format(max(v) * unit)})") if v else "-"
        wall = f"{statistics.median(walls):.0f} s" if walls else "-"
        rows.append(f"| {scenario} | {label} | {','.join(map(str, seeds))} | {span(d)} m | {span(radius)} m | "
                    f"{100 * ratio:.0f} % | {ret:.1f} | {span(coll)} | {span(push, 100, '{:.2f}')} cm | {wall} |")
    return rows


# The paper's A2C at its 16 agents with the stabiliser (issue 10's stability test): preset=paper_stable, i.e.
# preset=paper plus advantage normalisation, per-network clipping, the learning rate annealed linearly to 0, the
# asymmetric critic and the actor at 0.05 x the paper's rate (conf/preset/paper_stable.yaml says what each measured).
# The earlier attempts: `--extra train.actor_lr_scale=1.0` (all but the last), then `=0.1`.
STABILISED_PAPER = ["preset=paper_stable"]
STABILITY_RUNS, STABILITY_RESULTS = RUNS / "stability", RESULTS / "stability"
STABILITY_AFTER = 10_000_000  # the test: after this many frames, no checkpoint worse than `STABILITY_FACTOR` x best
STABILITY_FACTOR = 2.0


def stability_overrides(seeds: list[int], frames: int, extra: list[str] = ()) -> dict[str, str]:
    """One population process (train.learners: K seeds of 16 environments in one process, docs/guide/population.md)."""
    keys = [*BASE, *STABILISED_PAPER, *extra, "disturbance=large", f"seed={seeds[0]}", f"train.learners={len(seeds)}",
            f"train.learners_seeds=[{','.join(map(str, seeds))}]", f"train.total_frames={frames}"]
    return dict(k.split("=", 1) for k in keys)


def stability_resume_overrides(folder: Path, frames: int) -> dict[str, str] | None:
    """The command that continues an interrupted stability run in its folder (a population resumes all its
    learners, docs/guide/population.md), or None: nothing to resume (no checkpoints yet, or every learner finished)."""
    learners = sorted(folder.glob("learner_*"))
    if not learners or not any(d.glob("checkpoint_*.pt") for d in learners):
        return None
    if all((d / "final.pt").is_file() for d in learners):
        return None
    return {**dict(k.split("=", 1) for k in BASE), "train.resume": str(folder), "train.total_frames": str(frames)}


def stability_verdict(curve: dict[int, float], after: int = STABILITY_AFTER, factor: float = STABILITY_FACTOR
                      ) -> dict:
    """curve: frames -> median distance 101-200 of one learner's checkpoints. Best over the whole run; the worst
    checkpoint after `after` frames; passed when that worst is at most `factor` x the best."""
    best_frames = min(curve, key=curve.get)
    late = {f: d for f, d in curve.items() if f > after}
    worst_frames = max(late, key=late.get) if late else None
    worst = late[worst_frames] if late else float("nan")
    return {"best": curve[best_frames], "best_frames": best_frames, "worst_after": worst,
            "worst_after_frames": worst_frames, "ratio": worst / curve[best_frames] if late else float("nan"),
            "passed": bool(late) and worst <= factor * curve[best_frames], "checkpoints_after": len(late)}


def cmd_stability(args: argparse.Namespace) -> None:
    """Train (unless --evaluate-only) the stabilised paper A2C at 16 envs as one population, evaluate every
    checkpoint of every learner (each once), write results/study/stability/<name>.{json,md} with the verdict."""
    from dobnet_trl import files

    folder = Path(args.run_dir) if args.run_dir else STABILITY_RUNS / args.name
    finished = folder.is_dir() and all((folder / f"learner_{k}" / "final.pt").is_file()
                                        for k in range(len(args.seeds)))
    if not args.evaluate_only and not finished:
        folder.mkdir(parents=True, exist_ok=True)
        # an interrupted run (its learners' checkpoints, no final.pt) continues where it stopped
        from dobnet_trl.reproduce.launch import Job

        args.jobs = 1
        resume = stability_resume_overrides(folder, args.frames)
        one = (Job(resume, folder, folder.parent, "${train.resume}", f"stability {args.name} (resumed)") if resume
               else Job(stability_overrides(args.seeds, args.frames, args.extra), folder, folder.parent, folder.name,
                        f"stability {args.name}"))
        start = time.time()
        failures = launch([one], args)
        wall = folder / "wall_s.txt"  # summed over the run's starts
        before = float(wall.read_text()) if wall.is_file() else 0.0
        wall.write_text(f"{before + time.time() - start:.0f}")
        if failures:
            sys.exit(f"[study] stability run failed: {failures[0]}")
    out = STABILITY_RESULTS / f"{args.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    done = json.loads(out.read_text()) if out.is_file() else {}
    for k, seed in enumerate(args.seeds):
        record = done.setdefault(f"s{seed}", {})
        record_new_checkpoints(folder / f"learner_{k}", record, "large", label=f"s{seed}")
        files.write_atomic(out, files.json_writer(done))
    lines = [f"# Stability at 16 environments: {args.name}", "",
             "The paper's A2C (preset=paper: 16 agents, 20-step returns, RMSprop 7e-4, entropy 0.01, gamma 0.99) with "
             "the stabiliser of `" + " ".join(STABILISED_PAPER + list(args.extra)) + "` (conf/preset/"
             "paper_stable.yaml" + (", then `--extra`" if args.extra else "") + "), DOB-Net n=64 on `large`, one "
             "population process of the seeds below (`python scripts/study.py stability "
             f"--name {args.name} --seeds {' '.join(map(str, args.seeds))} --frames {args.frames}"
             + (f" --extra {' '.join(args.extra)}" if args.extra else "") + "`). Every "
             "checkpoint (every 2 M frames) evaluated as the comparison is: 100 episodes, seed 1000, deterministic "
             f"policy, median distance over steps 101-200. Test: after {STABILITY_AFTER / 1e6:.3g} M frames no "
             f"checkpoint worse than {STABILITY_FACTOR:g} x the run's best. For scale: RISE 0.175 m, DOBC 0.199 m.",
             ""]
    curves = {s: {int(v["frames"]): v["median_distance_101_200"] for v in r.values()} for s, r in done.items() if r}
    all_frames = sorted({f for c in curves.values() for f in c})
    lines += ["| frames | " + " | ".join(curves) + " |", "|---|" + "---|" * len(curves)]
    lines += [f"| {f / 1e6:.3g} M | " + " | ".join(f"{c[f]:.3f}" if f in c else "-" for c in curves.values()) + " |"
              for f in all_frames]
    after = f"{STABILITY_AFTER / 1e6:.3g} M"
    lines += ["", f"| seed | best (at) | worst after {after} (at) | worst / best | checkpoints after {after} | verdict |",
              "|---|---|---|---|---|---|"]
    for s, c in curves.items():
        v = stability_verdict(c)
        at = (f"{v['worst_after']:.3f} m ({v['worst_after_frames'] / 1e6:.3g} M)" if v["worst_after_frames"]
              else "-")
        reached = max(c)
        # a violation is final (a later, better best only raises the ratio); a pass needs the whole budget
        verdict = ("FAILED" if v["checkpoints_after"] and not v["passed"] else "passed" if reached >= args.frames
                   else f"pending ({reached / 1e6:.3g} of {args.frames / 1e6:.3g} M frames)")
        lines.append(f"| {s} | {v['best']:.3f} m ({v['best_frames'] / 1e6:.3g} M) | {at} | {v['ratio']:.2f} | "
                     f"{v['checkpoints_after']} | {verdict} |")
    wall = folder / "wall_s.txt"
    if wall.is_file():
        lines += ["", f"Wall-clock: {float(wall.read_text()):,.0f} s for the whole population process."]
    files.write_atomic(out.with_suffix(".md"), files.text_writer("\n".join(lines) + "\n"))
    print("\n".join(lines))


def cmd_table(args: argparse.Namespace) -> None:
    rows = []
    # the runs' folders are not in git: the median wall-clock of each arm, recorded when they were there
    recorded = RESULTS / "evals" / "wall_s.json"
    recorded_walls = {budget: {arm: [float(s)] for arm, s in arms.items()}
                      for budget, arms in (json.loads(recorded.read_text()) if recorded.is_file() else {}).items()
                      if isinstance(arms, dict)}
    for budget_dir in sorted(p for p in (RESULTS / "evals").glob("*") if p.is_dir()):
        by_arm: dict[str, dict[int, dict]] = {}
        for f in sorted(budget_dir.glob("*.json")):
            arm, _, seed = f.stem.rpartition("-s")
            by_arm.setdefault(arm, {})[int(seed)] = json.loads(f.read_text())
        for arm, seeds in by_arm.items():
            finals = {s: r["final.pt"] for s, r in seeds.items() if "final.pt" in r}
            if not finals:
                continue
            d = [v["median_distance_101_200"] for v in finals.values()]
            radius = [v["converged_radius"] for v in finals.values()]
            best = [min(c["median_distance_101_200"] for c in r.values()) for r in seeds.values()]
            walls = [wall_clock(RUNS / budget_dir.name / arm / f"s{s}")
                     for s in finals]
            walls = [w for w in walls if w is not None] or recorded_walls.get(budget_dir.name, {}).get(arm, [])
            rows.append((budget_dir.name, arm, sorted(finals), statistics.median(d), min(d), max(d),
                         statistics.median(radius), statistics.median(best),
                         statistics.median(walls) if walls else float("nan")))
    lines = [
        "# Training-recipe study: DOB-Net n=64",
        "",
        "Evaluation: 100 episodes, seed 1000 (the comparison's realisations), deterministic policy; distance = median "
        "over episodes of the per-episode median distance over steps 101-200. `final` is the run's last "
        "checkpoint; `best ckpt` the best of its periodic checkpoints (selected on the evaluation episodes, so "
        "optimistic: shown for the learning curve only). For scale, on `large`: RISE 0.175 m, DOBC 0.199 m, oracle "
        "0.045 m; on `small`: RISE 0.013 m, DOBC 0.015 m, oracle 0.003 m. Budget `S-FM-Nenvs`: scenario, frames per "
        "run, environments.",
        "Arms: `scripts/study.py` (`ARMS`). Regenerate: `python scripts/study.py run --arms ARM... --seeds 0 1 --envs 64 "
        "[--scenario small] --frames F` then `python scripts/study.py table`; wall-clock was measured with 3-5 runs "
        "sharing the 2 cores.",
        "",
        "| budget | arm | seeds | final distance, median (min-max) | converged radius (median) | best ckpt (median) "
        "| wall-clock per run |",
        "|---|---|---|---|---|---|---|",
    ]
    for budget, arm, seeds, med, lo, hi, radius, best, wall in rows:
        lines.append(f"| {budget} | {arm} | {','.join(map(str, seeds))} | {med:.3f} m ({lo:.3f}-{hi:.3f}) | "
                     f"{radius:.3f} m | {best:.3f} m | {wall:.0f} s |")
    clones = seed_rows([(f.name.partition("-")[0], f.name.partition("-")[2] + (" (preset=distill)" if f.name.endswith(
        f"-{DEFAULT_CLONE}") else ""), f) for f in sorted(CLONE_RESULTS.glob("*-*"))])
    header = ["| scenario | recipe | seeds | distance 101-200, median (min-max) | converged radius, median (min-max) "
              "| ratio to oracle | return | collected | push error | wall-clock per run |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    if clones:
        lines += [
            "",
            "## DAgger clones (preset=distill) and the RL stage after them",
            "",
            "The warm start alone: `python scripts/study.py clone --tags TAG --scenario S --seeds 0 1 2` (recipes in "
            f"`CLONES`, on top of preset=warm_mpc; `{DEFAULT_CLONE}` is preset=distill's recipe: "
            "DAgger from the causal predictive MPC, 60 rounds and 30 polish epochs, 64 environments, no RL). "
            "`TAG_rlFM`: then F M frames of preset=distill's gentle PPO stage (`python scripts/study.py "
            "finetune --tags TAG --frames F --scenario S --seeds ...`, i.e. `train.total_frames=F`); `_anchorL`: the same "
            "with the imitation anchor train.anchor_coeff=L (the frozen clone as reference, docs/guide/warm-start.md; "
            "`finetune ... --anchor L`); `_tanchorL`: the anchor's labels from the predictive MPC on the student's "
            "own states (`--anchor L --anchor-teacher predictive_mpc`, model-based); a further suffix names "
            "finetune's `--suffix S --extra KEYS`: " + "; ".join(f"`_{k}`: {v}" for k, v in FINETUNE_SUFFIXES.items())
            + ". Same evaluation; "
            "`collected`: the `large` model on the measured records (RISE 0.006 m, DOBC 0.007 m); push: steady "
            "error under a constant 0.5 u_max push on x (16 episodes, mean over the last 50 of 200 steps; RISE "
            "0.05 cm, DOBC < 0.01 cm). For scale, `large`: RISE 0.175 m (R 0.400 m, return -47.5), DOBC 0.199 m; "
            "`small`: RISE 0.013 m (R 0.052 m, return -23.7), DOBC 0.015 m. Wall-clock: the whole run where "
            "recorded, else the warm start's, with 2-6 jobs sharing the 2 cores.",
            "",
            *header, *clones,
        ]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def set_output_root(root: Path) -> None:
    """Every folder the study writes, under `root` instead of the checkout."""
    global RUNS, RESULTS, CLONE_RUNS, CLONE_RESULTS, STABILITY_RUNS, STABILITY_RESULTS
    RUNS, RESULTS = root / "runs" / "study", root / "results" / "study"
    CLONE_RUNS, CLONE_RESULTS = root / "runs" / "dagger", root / "results" / "dagger"
    STABILITY_RUNS, STABILITY_RESULTS = RUNS / "stability", RESULTS / "stability"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train what is missing, evaluate every checkpoint, write the table")
    run.add_argument("--arms", nargs="+", required=True)
    run.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    run.add_argument("--frames", type=int, default=10_000_000)
    run.add_argument("--scenario", default="large", choices=["large", "small"])
    run.add_argument("--envs", type=int, default=64, help="env.num_envs of every run")
    run.add_argument("--jobs", type=int, default=1, help="training processes at a time (one thread each)")
    run.add_argument("--extra", nargs="*", default=[], help="more overrides for every run (e.g. env.num_envs=1024)")
    clone = sub.add_parser("clone", help="DAgger clones without RL: train the missing, evaluate, write the table")
    clone.add_argument("--tags", nargs="+", required=True, help=f"recipes: {', '.join(CLONES)}")
    clone.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    clone.add_argument("--scenario", default="large", choices=["large", "small"])
    clone.add_argument("--envs", type=int, default=64)
    clone.add_argument("--jobs", type=int, default=1)
    finetune = sub.add_parser("finetune", help="the RL stage after existing clones: train the missing, evaluate")
    finetune.add_argument("--tags", nargs="+", required=True, help="the clones' recipes")
    finetune.add_argument("--frames", type=int, default=1_000_000)
    finetune.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    finetune.add_argument("--scenario", default="large", choices=["large", "small"])
    finetune.add_argument("--envs", type=int, default=64)
    finetune.add_argument("--jobs", type=int, default=1)
    finetune.add_argument("--anchor", type=float, default=0.0, help="train.anchor_coeff (0: no imitation anchor)")
    finetune.add_argument("--anchor-teacher", default=None, choices=["predictive_mpc", "dobc", "rise"],
                          help="train.anchor_teacher (default: the frozen clone is the anchor's reference)")
    finetune.add_argument("--extra", nargs="*", default=[], help="more overrides, e.g. train.distance_reward=1.0")
    finetune.add_argument("--suffix", default="", help="appended to the folder name (_SUFFIX): name the --extra keys; a measured one (FINETUNE_SUFFIXES) "
                               "brings its keys")
    stab = sub.add_parser("stability", help="the paper's A2C at 16 envs + the stabiliser, K seeds in one process: "
                                            "train, evaluate every checkpoint, the verdict")
    stab.add_argument("--name", default="paper16-stable")
    stab.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    stab.add_argument("--frames", type=int, default=50_000_000)
    stab.add_argument("--run-dir", default=None, help="the population's run folder (default runs/study/stability/NAME)")
    stab.add_argument("--evaluate-only", action="store_true", help="evaluate the checkpoints found; no training")
    stab.add_argument("--extra", nargs="*", default=[], help="more overrides, e.g. train.actor_lr_scale=0.1")
    sub.add_parser("table", help="write results/study/table.md from the evaluations found")
    sub.add_parser("push", help="steady error of every finished run (and RISE, DOBC) under a constant push")
    from dobnet_trl.reproduce.launch import add_options

    for name in ("run", "clone", "finetune", "stability"):
        add_options(sub.choices[name], jobs_default=1 if name == "stability" else None)
    parser.add_argument("--output-root", type=Path, default=None, metavar="DIR",
                        help="runs/ and results/ of the study under DIR (default: this checkout)")
    args = parser.parse_args()
    if args.output_root is not None:
        set_output_root(args.output_root.resolve())
    {"run": cmd_run, "clone": cmd_clone, "finetune": cmd_finetune, "table": cmd_table,
     "push": cmd_push, "stability": cmd_stability}[args.command](args)


if __name__ == "__main__":
    main()
