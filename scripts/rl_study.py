"""The pure-RL recipe study (DOB-Net n=64 on `large`, no teacher, no model): arms, runs, evaluation, table.

"Pure RL": no teacher, no model-based labels and no model knowledge in the actor or its targets. Privileged
simulator information appears only where the deployed actor never reads it: the asymmetric critic's disturbance
preview and the auxiliary disturbance loss's target (train.aux_disturbance_coeff).

    python scripts/rl_study.py run --arms stable precaux_nr --seeds 0 1 --frames 8000000 --jobs 2
    python scripts/rl_study.py run --arms stable_obs_push --seeds 0 1 --frames 50000000 --population
    python scripts/rl_study.py evaluate      # every checkpoint on held-out episodes, the chosen ones on seed 1000
    python scripts/rl_study.py table         # results/study/rl/table.md

Checkpoints are chosen on held-out episodes (seed 2000, 50 episodes: never the comparison's seed 1000); the
chosen and the final checkpoint are then measured as the comparison measures every method (100 episodes, seed
1000), on the measured records (`collected`) and under a constant 0.5 u_max push. The runs are hydra multiruns of
dobnet_trl.train (joblib, `--jobs` at a time; `--launcher submitit_slurm` on a cluster). Runs go to
runs/rl-study/<arm>/s<seed>/ (or pop-s<seeds>/learner_k/; not in git; --output-root DIR: under DIR); evaluations to
results/study/rl/evals/<arm>-s<seed>.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run from a checkout: this checkout's package (dobnet_trl.reproduce.launch)
RUNS = REPO / "runs" / "rl-study"
RESULTS = REPO / "results" / "study" / "rl"
SELECT_SEED, SELECT_EPISODES = 2000, 50   # checkpoint choice: held-out realisations
COMPARE_SEED, COMPARE_EPISODES = 1000, 100  # the comparison's realisations
RISE_HELD_OUT = 0.203  # RISE on the held-out episodes: evaluate +method=rise disturbance=large episodes=50 seed=2000

# Every arm spells out all its recipe keys, so an arm means the same whatever today's defaults are.
COMMON = {"+method": "dobnet_n64", "disturbance": "large", "logger": "csv", "train.progress_bar": "false",
          "train.warm_start": "null", "train.warm_start_from": "null", "train.actor_lr_scale": "1.0",
          "train.algorithm": "ppo", "train.optimizer": "adam", "train.lr": "3e-4", "train.lr_schedule": "linear",
          "train.normalize_advantage": "true", "train.clip_grad": "separate",
          "train.critic_preview_steps": "[0,5,10,20,40]", "env.num_envs": "256", "train.frames_per_env": "20",
          "train.checkpoint_every_frames": "2000000", "train.distance_reward": "0.0",
          "train.aux_disturbance_coeff": "0.0", "train.normalize_return": "false", "train.value_scale": "10.0",
          "disturbance.bias": "0.0", "train.disturbance_bias": "0.0", "train.desired_kl": "null"}
# SB3-parity PPO on the GRU policy (GAE lambda 0.95, 5 epochs, log std -0.5, no entropy bonus)
PARITY = {**COMMON, "train.entropy_coeff": "0", "train.gae_lambda": "0.95", "train.ppo_epochs": "5",
          "train.ppo_minibatches": "4", "method.init_log_std": "-0.5"}
# the training-recipe study's best pure-RL arm (ppo_privileged_stable: preset=ppo) at 256 environments
STABLE = {**COMMON, "train.entropy_coeff": "0.01", "train.gae_lambda": "1.0", "train.ppo_epochs": "4",
          "train.ppo_minibatches": "4", "method.init_log_std": "0.0"}
# the three ingredients aimed at what the paper's reward pays too little for: a precision term (distance),
# constant pushes in training (steady offsets), the embedding fitted to the true disturbance
PRECISION = {"train.distance_reward": "1.0", "disturbance.bias": "0.25"}
AUX = {"train.aux_disturbance_coeff": "1.0"}
RETURN_NORM = {"train.normalize_return": "true", "train.value_scale": "1.0"}
ARMS: dict[str, dict[str, str]] = {
    # the default recipe (= preset=paper_stable): the paper's A2C at 16 agents, 50 M frames, with the stabiliser;
    # its three seeds are the stability study's (python scripts/study.py stability), shipped as pretrained/rl/
    "paper_stable": {"+method": "dobnet_n64", "disturbance": "large", "logger": "csv", "train.progress_bar": "false",
                     "preset": "paper_stable", "env.num_envs": "16"},
    "parity": PARITY,
    "parity_prec": {**PARITY, **PRECISION},
    "parity_precaux": {**PARITY, **PRECISION, **AUX},
    "stable": STABLE,
    "stable_precaux": {**STABLE, **PRECISION, **AUX},
    "stable_precaux_nr": {**STABLE, **PRECISION, **AUX, **RETURN_NORM},
    "parity_precaux_nr": {**PARITY, **PRECISION, **AUX, **RETURN_NORM},
    # less exploration noise (std 0.37 u_max instead of 1: at 1 most sampled thrusts saturate) and no entropy
    # bonus (it widened the std from 1.05 to 1.19 u_max in stable_precaux); then 5x the minibatch steps per frame
    "lowstd_precaux": {**STABLE, **PRECISION, **AUX, "method.init_log_std": "-1.0", "train.entropy_coeff": "0"},
    "lowstd_precaux_e10m8": {**STABLE, **PRECISION, **AUX, "method.init_log_std": "-1.0", "train.entropy_coeff": "0",
                             "train.ppo_epochs": "10", "train.ppo_minibatches": "8"},
    # the KL-adaptive rate (legged_gym / rsl_rl) on the low-noise arm: the largest rate the policy's KL allows
    "lowstd_precaux_kl": {**STABLE, **PRECISION, **AUX, "method.init_log_std": "-1.0", "train.entropy_coeff": "0",
                          "train.desired_kl": "0.01", "train.lr_schedule": "constant", "train.lr": "1e-3"},
    # the low-noise arm at 64 environments: 4x the updates per frame (the earlier study's PPO reached 0.29 m in
    # 5 M frames at 64 environments, while 256 environments were at 0.62 m after 4 M)
    "lowstd_precaux_64": {**STABLE, **PRECISION, **AUX, "method.init_log_std": "-1.0", "train.entropy_coeff": "0",
                          "env.num_envs": "64"},
    # 64 environments (4x the updates per frame of 256; the earlier study's ppo_privileged_stable, i.e.
    # preset=ppo, is this arm without the ingredients): which of the three ingredients pays
    "ppo64_aux": {**STABLE, **AUX, "env.num_envs": "64"},
    "ppo64_dist_aux": {**STABLE, **AUX, "train.distance_reward": "1.0", "env.num_envs": "64"},
    "ppo64_precaux": {**STABLE, **PRECISION, **AUX, "env.num_envs": "64"},
    # large-batch PPO with the KL-adaptive rate (legged_gym / rsl_rl), on the return-normalised arm
    "parity_precaux_nr_kl": {**PARITY, **PRECISION, **AUX, **RETURN_NORM, "train.desired_kl": "0.01",
                             "train.lr_schedule": "constant", "train.lr": "1e-3"},
    # gradient steps per frame: SB3's PPO (8 envs x 256 steps, 10 epochs x 8 minibatches) takes 80 Adam steps per
    # 2,048 frames (0.039 per frame); preset=ppo (64 envs x 20 steps, 4 x 4) 16 per 1,280 (0.0125), the 256-env parity
    # arms 20 per 5,120 (0.0039): at equal frames SB3's policy moves 3-10x further. This arm takes 80 per 1,280
    # (0.0625), with a checkpoint every 0.5 M frames for the curve at SB3's 2.46 M
    "ppo64_e10m8": {**STABLE, "env.num_envs": "64", "train.ppo_epochs": "10", "train.ppo_minibatches": "8",
                    "train.checkpoint_every_frames": "500000"},
}
# RL fine-tuning of the shipped pure-RL seeds (pretrained/rl/, the default recipe's 50 M frames): the same A2C goes
# on from seed k's actor ("{seed}" below) with a fresh critic, fitted alone for its first 2,000 updates. Still pure
# RL: the source actor never saw a teacher. The control arm only trains longer; the precision arm adds the two
# training-only aids aimed at what the default misses (the last centimetres, steady pushes).
FINE_TUNE = {**ARMS["paper_stable"], "train.warm_start_from": "pretrained/rl/dobnet_n64-large-s{seed}.pt",
             "train.warm_start_critic_updates": "2000", "train.lr": "3.5e-4", "train.checkpoint_every_frames": "2000000"}
ARMS["ft_cont"] = FINE_TUNE
ARMS["ft_prec"] = {**FINE_TUNE, "train.distance_reward": "1.0", "train.disturbance_bias": "0.3"}
# the same with the source run's critic (train.warm_start_critic) and half the rate: at 4 M frames the two arms
# above had lost ground (held-out 0.261 / 0.282 m against the source's 0.215 m), the fresh critic's advantages
# being the likely cause
FINE_TUNE_CRITIC = {**FINE_TUNE, "train.warm_start_critic": "true", "train.warm_start_critic_updates": "200",
                    "train.lr": "1.75e-4"}
ARMS["ftc_cont"] = FINE_TUNE_CRITIC
ARMS["ftc_prec"] = {**FINE_TUNE_CRITIC, "train.distance_reward": "1.0", "train.disturbance_bias": "0.3"}
# ftc_prec held 14.1 cm under the 0.5 u_max push (its source 8.7 cm): the training push up to the test's 0.5 u_max
# and a 3x precision term, at the fresh-critic arms' rate
ARMS["ftc_push"] = {**FINE_TUNE_CRITIC, "train.distance_reward": "3.0", "train.disturbance_bias": "0.5",
                    "train.lr": "3.5e-4"}
# issue 32: ftc_push with domain randomisation over the robustness sweep's perturbations (mass x1.3, drag x0.7,
# thrust x0.6, 5 cm position noise, a 2-step delay each lie inside the ranges), to measure what it buys off the
# nominal vehicle and costs on it
# ftc_push again at ftc_push_dr's budget, beside it (the table's ftc_push rows are 10 M-frame runs: with the linear
# learning-rate schedule a shorter budget is another run)
ARMS["ftc_push_nodr"] = dict(ARMS["ftc_push"])
ARMS["ftc_push_dr"] = {**ARMS["ftc_push"], "train.domain_randomization.mass_scale": "[0.7,1.4]",
                       "train.domain_randomization.drag_scale": "[0.6,1.4]",
                       "train.domain_randomization.thrust_scale": "[0.5,1.0]",
                       "train.domain_randomization.position_noise": "0.07",
                       "train.domain_randomization.velocity_noise": "0.05",
                       "train.domain_randomization.delay_steps": "3"}
# ftc_push with the precision term (train.precision_reward: 1 - exp(-|e| / 0.1 m)) in place of the linear distance
# term: near the target its slope (20 per m at 0, 12 at 5 cm) is 4-7x the linear term's 3, beyond 0.3 m it is flat
ARMS["ftc_push_exp"] = {**ARMS["ftc_push"], "train.distance_reward": "0.0", "train.precision_reward": "2.0",
                        "train.precision_scale": "0.1"}
# ftc_push from a narrower policy: the shipped seeds end at log std -0.5 / -0.5 / 0 (0.6-1.0 u_max of noise on
# every training action: the mean is learned for rollouts that noisy); -1.5 is 0.22 u_max
ARMS["ftc_push_lowstd"] = {**ARMS["ftc_push"], "train.warm_start_from_log_std": "-1.5"}
# Diagnostic, not DOB-Net: our PPO on the memoryless MLP (+method=a2c) with every setting of scripts/sb3_baseline.py's
# PPO (8 envs x 256 steps, 10 epochs x 8 minibatches of 256 frames, Adam 3e-4 constant, GAE 0.95, no entropy bonus,
# log std -0.5, one joint gradient clip 0.5, return normalisation, no privileged critic) and fixed input scales near
# the observations' std (SB3: running statistics). If it learns as SB3 does (0.213 m at 2.46 M frames), the gap
# to SB3 is the recurrent policy's, not the pipeline's.
ARMS["mlp_sb3"] = {**COMMON, "+method": "a2c", "env.num_envs": "8", "train.frames_per_env": "256",
                   "train.ppo_epochs": "10", "train.ppo_minibatches": "8", "train.lr_schedule": "constant",
                   "train.gae_lambda": "0.95", "train.entropy_coeff": "0", "method.init_log_std": "-0.5",
                   "train.clip_grad": "joint", "train.max_grad_norm": "0.5", "train.normalize_return": "true",
                   "train.value_scale": "1.0", "train.critic_preview_steps": "[]",
                   "train.obs_scale": "[0.3,0.3,0.3,0.2,0.2,0.2]", "train.checkpoint_every_frames": "500000"}
# mlp_sb3's recipe on DOB-Net n=64: the same 2,048 frames per update and 10 x 8 minibatches, as 64 envs x 32 steps
# (truncated back-propagation through 32 steps from the collected hidden state; 8 x 256-step sequences would
# cost the GRU 8x the per-timestep passes)
ARMS["gru_sb3"] = {**ARMS["mlp_sb3"], "+method": "dobnet_n64", "env.num_envs": "64", "train.frames_per_env": "32"}
# gru_sb3 levels off at a constant rate (held-out 0.38-0.39 m from 1 M to 1.5 M frames): annealed to 0 over the
# budget, as every A2C arm's; and with the training push and distance term of ftc_push (the only aids measured to
# pay, there) and the critic's disturbance preview (privileged, training only)
ARMS["gru_sb3_lin"] = {**ARMS["gru_sb3"], "train.lr_schedule": "linear"}
ARMS["gru_sb3_lin_push"] = {**ARMS["gru_sb3_lin"], "train.distance_reward": "3.0", "train.disturbance_bias": "0.5"}
ARMS["gru_sb3_lin_preview"] = {**ARMS["gru_sb3_lin"], "train.critic_preview_steps": "[0,5,10,20,40]"}
# mlp_sb3's recipe on the history-window MLP (HWA2C-xu: the last states and actions as inputs, memory without a
# recurrent pass, as fast per frame as the MLP)
ARMS["hwa2c_xu_sb3"] = {**ARMS["mlp_sb3"], "+method": "hwa2c_xu"}
# paper_stable from scratch with the fine-tuning's precision aids (ftc_push: distance term 3, constant pushes
# U(-0.5, 0.5) u_max) and fixed input scales near the observations' std under `large` (positions 0.25-0.32 m,
# velocities 0.16-0.24 m/s, measured on RISE's and paper_stable's episodes): SB3's PPO normalises its inputs, ours
# read metres, so a 5 cm error moves the first layer 3-5x less than a normalised input would
ARMS["stable_obs_push"] = {**ARMS["paper_stable"], "train.obs_scale": "[0.3,0.3,0.3,0.2,0.2,0.2]",
                           "train.distance_reward": "3.0", "train.disturbance_bias": "0.5"}


def run_dir(arm: str, seed: int) -> Path:
    return RUNS / arm / f"s{seed}"


def population_dir(arm: str, seeds: list[int]) -> Path:
    """An arm's seeds trained as one population process (--population): learner k in learner_k/."""
    return RUNS / arm / ("pop-s" + "_".join(map(str, seeds)))


def seed_folders() -> list[tuple[Path, str, int]]:
    """Every run folder with its arm and seed: runs/rl-study/<arm>/s<seed>/ and a population's learner_k/ (the k-th
    seed of its pop-s<seeds> name); screens under _screens/<arm>/."""
    from dobnet_trl.reproduce.plan import population_dirs

    found = []
    for root in (RUNS, RUNS / "_screens"):
        for folder in sorted(root.glob("*/s*")):
            if folder.is_dir() and folder.name[1:].isdigit():
                found.append((folder, folder.parent.name, int(folder.name[1:])))
        for arm in sorted(p for p in root.glob("*") if p.is_dir()):
            found += [(pop / f"learner_{k}", arm.name, seed) for pop, seeds in population_dirs(arm)
                      for k, seed in enumerate(seeds) if (pop / f"learner_{k}").is_dir()]
    return found


def arm_overrides(arm: str, seed: int, frames: int) -> dict[str, str]:
    """The run's keys: the arm's ({seed} filled in), the frames, the seed."""
    return {**{k: v.replace("{seed}", str(seed)) for k, v in ARMS[arm].items()}, "train.total_frames": str(frames),
            "seed": str(seed)}


def launch_jobs(arms: list[str], seeds: list[int], frames: int, population: bool = False) -> list:
    """The unfinished runs as hydra multirun jobs (dobnet_trl/reproduce/launch.py): runs/rl-study/<arm>/ the sweep
    folder, s<seed> (or, with `population`, pop-s<seeds>) the subdir; an interrupted run resumes in its folder."""
    from dobnet_trl.reproduce.launch import folder_job

    jobs = []
    for arm in arms:
        if population and len(seeds) > 1:  # K learners in one process: each an ordinary run's equal, cheaper
            folder = population_dir(arm, seeds)
            if all((folder / f"learner_{k}" / "final.pt").is_file() for k in range(len(seeds))):
                print(f"[rl-study] {arm} {folder.name}: finished, skipped", flush=True)
                continue
            keys = {**arm_overrides(arm, seeds[0], frames), "train.learners": str(len(seeds)),
                    "train.learners_seeds": "[" + ",".join(map(str, seeds)) + "]"}
            jobs.append(folder_job(keys, folder, f"{arm} {folder.name}"))
            continue
        for seed in seeds:
            if (run_dir(arm, seed) / "final.pt").is_file():
                print(f"[rl-study] {arm} s{seed}: finished, skipped", flush=True)
            else:
                jobs.append(folder_job(arm_overrides(arm, seed, frames), run_dir(arm, seed), f"{arm} s{seed}"))
    return jobs


def cmd_run(args: argparse.Namespace) -> None:
    from dobnet_trl.reproduce.launch import run_options

    unknown = [a for a in args.arms if a not in ARMS]
    if unknown:
        sys.exit(f"unknown arm(s) {unknown}; arms: {', '.join(ARMS)}")
    if failures := run_options(launch_jobs(args.arms, args.seeds, args.frames, args.population), args, "rl-study"):
        sys.exit("[rl-study] " + "; ".join(failures))


def _metrics(method: str, ckpt: Path, scenario: str, seed: int, episodes: int, path: str | None = None) -> dict:
    from dobnet_trl.evaluation.evaluate import headline_metrics

    return headline_metrics(method, scenario, episodes, seed, ckpt, [f"disturbance.path={path}"] if path else [])


def _started(folder: Path) -> float | None:
    """The run's start (the first line of its train.log, "[YYYY-mm-dd HH:MM:SS,mmm] ..."), as a POSIX time."""
    from datetime import datetime, timezone

    log = folder / "train.log"
    if not log.is_file():  # a population's learner_k/: the process's log is its parent's
        log = folder.parent / "train.log"
    if not log.is_file():
        return None
    try:
        stamp = log.read_text().split("]", 1)[0].lstrip("[")
        return datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").replace(tzinfo=timezone.utc).timestamp()
    except (ValueError, IndexError):
        return None


def evaluate_folder(folder: Path, record: dict) -> dict:
    """Held-out metrics of every checkpoint not in `record` yet (with its wall-clock since the run started);
    then, for a finished run, the comparison's metrics of the chosen (best held-out distance) and the final
    checkpoint. A run stopped early (a screen) keeps its held-out curve only."""
    import torch

    from dobnet_trl.evaluation.evaluate import constant_push_error

    torch.set_num_threads(1)
    # the arm's network (an arm may train another one than DOB-Net, e.g. the MLP diagnostic; every arm that is no
    # longer in ARMS trained DOB-Net)
    method = (record.get("overrides") or {}).get("+method", "dobnet_n64")
    held = record.setdefault("held_out", {})
    start = _started(folder)
    for ckpt in sorted(folder.glob("checkpoint_*.pt")) + sorted(folder.glob("final.pt")):
        if ckpt.name not in held:
            state = torch.load(ckpt, map_location="cpu", weights_only=True)
            held[ckpt.name] = {"frames": int(state["frames"]), "train_reward": state.get("reward_mean"),
                               "wall_s": ckpt.stat().st_mtime - start if start is not None else None,
                               **_metrics(method, ckpt, "large", SELECT_SEED, SELECT_EPISODES)}
            print(f"[rl-study] {folder.parent.name}/{folder.name} {ckpt.name}: held-out "
                  f"{held[ckpt.name]['d_101_200']:.3f} m", flush=True)
    if not (folder / "final.pt").is_file():
        return record
    chosen = min(held, key=lambda name: held[name]["d_101_200"])
    record["chosen"] = chosen
    compare = record.setdefault("comparison", {})
    for name in dict.fromkeys([chosen, "final.pt"]):
        if name not in compare:
            ckpt = folder / name
            row = _metrics(method, ckpt, "large", COMPARE_SEED, COMPARE_EPISODES)
            row["collected_d_101_200"] = _metrics(method, ckpt, "collected", COMPARE_SEED, COMPARE_EPISODES)[
                "d_101_200"]
            row["push_error_m"] = constant_push_error(method, ckpt)
            compare[name] = row
    return record


def cmd_evaluate(args: argparse.Namespace) -> None:
    from dobnet_trl import files

    (RESULTS / "evals").mkdir(parents=True, exist_ok=True)
    for folder, arm, seed in seed_folders():
        if args.arms and arm not in args.arms:
            continue
        out = RESULTS / "evals" / f"{arm}-s{seed}.json"
        record = json.loads(out.read_text()) if out.is_file() else {}
        record["arm"], record["seed"] = arm, seed
        record["overrides"] = ARMS.get(arm)
        wall = folder / "train.log"
        if wall.is_file():
            record["train_log_bytes"] = wall.stat().st_size
        files.write_atomic(out, files.json_writer(evaluate_folder(folder, record)))


def _span(values: list[float], scale: float = 1.0, fmt: str = "{:.3f}") -> str:
    if not values:
        return "-"
    v = [x * scale for x in values]
    return f"{fmt.format(statistics.median(v))} ({fmt.format(min(v))} to {fmt.format(max(v))})"


def cmd_table(args: argparse.Namespace) -> None:
    from dobnet_trl import files

    records = [json.loads(p.read_text()) for p in sorted((RESULTS / "evals").glob("*.json"))]
    arms: dict[str, list[dict]] = {}
    for r in records:
        arms.setdefault(r["arm"], []).append(r)
    lines = ["# Pure-RL recipe study: DOB-Net n=64 on `large`", "",
             "No teacher, no model: RL from scratch, PPO or the paper's A2C (scripts/rl_study.py, `ARMS`). "
             "`paper_stable` is the default recipe (its seeds: the stability study's 50 M runs, three learners in "
             "one population process, 8,994 s on one core; pretrained/rl/). The same PPO as `ppo64_precaux` "
             "without its three aids (preset=ppo, results/study/table.md `ppo_privileged_stable`, seeds 0-2, 5 M "
             "frames at 64 environments) scored 0.287 (0.251 to 0.308) m. The checkpoint is chosen on "
             f"held-out episodes (seed {SELECT_SEED}, {SELECT_EPISODES} episodes); it is then measured on the "
             f"comparison's {COMPARE_EPISODES} episodes (seed {COMPARE_SEED}): median distance over steps 101-200, "
             "converged radius, the paper's return, the `large` model on the measured records (`collected`) and "
             "the steady error under a constant 0.5 u_max push. Median (min-max) over seeds. For scale: RISE "
             "0.175 m / R 0.400 m / return -47.5 / collected 0.006 m / push 0.05 cm; DOBC 0.199 m / 0.425 m / "
             "-52.2 / 0.007 m / 0.00 cm; SB3 PPO (MLP, 2.46 M frames) 0.213 m. The `ft*` arms fine-tune the "
             "shipped seeds (paper_stable, 50 M frames; seed k from seed k's model: s0 there measured 0.200 m / "
             "R 0.346 m / -48.7 / collected 0.049 m / push 8.68 cm): their frames are on top of its 50 M. "
             "`mlp_sb3` and `hwa2c_xu_sb3` are diagnostics on other networks (the memoryless MLP and the "
             "history-window MLP, `+method` in their keys) with scripts/sb3_baseline.py's PPO settings; `gru_sb3` "
             "is the same recipe on DOB-Net.", "",
             "| arm | seeds | frames | chosen at | d 101-200 [m] | converged R [m] | return | collected [m] | "
             "push error [cm] | final ckpt: d 101-200 [m] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for arm, rs in arms.items():
        done = [r for r in rs if "chosen" in r]
        if not done:
            continue
        chosen = [r["comparison"][r["chosen"]] for r in done]
        final = [r["comparison"]["final.pt"] for r in done]
        at = [r["held_out"][r["chosen"]]["frames"] / 1e6 for r in done]
        frames = max(r["held_out"]["final.pt"]["frames"] for r in done) / 1e6
        lines.append(f"| {arm} | {','.join(str(r['seed']) for r in done)} | {frames:.1f} M | "
                     f"{', '.join(f'{a:.0f} M' for a in at)} | {_span([c['d_101_200'] for c in chosen])} | "
                     f"{_span([c['converged_radius'] for c in chosen])} | "
                     f"{_span([c['return'] for c in chosen], fmt='{:.1f}')} | "
                     f"{_span([c['collected_d_101_200'] for c in chosen])} | "
                     f"{_span([c['push_error_m'] for c in chosen], 100, '{:.2f}')} | "
                     f"{_span([f['d_101_200'] for f in final])} |")
    lines += ["", "## Screens: the held-out distance along each run", "",
              "Every run, the arms above included, with its checkpoints' median distance over steps 101-200 on the "
              f"held-out episodes (seed {SELECT_SEED}, {SELECT_EPISODES} episodes; RISE: "
              f"{RISE_HELD_OUT:.3f} m there). Runs stopped early (screens) were stopped once an arm measured no "
              "better than another at the same frames, to give their core to the next arm; the wall-clock is the "
              "run's own, with 3-4 trainings sharing the 2 cores.", "",
              "| arm | seed | envs | frames: held-out d 101-200 [m] | wall-clock to the last [min] |", "|---|---|---|---|---|"]
    for r in records:
        held = sorted(r["held_out"].values(), key=lambda h: h["frames"])
        curve = ", ".join(f"{h['frames'] / 1e6:.1f} M: {h['d_101_200']:.3f}" for h in held)
        wall = held[-1].get("wall_s") if held else None
        envs = (r.get("overrides") or {}).get("env.num_envs", "-")
        lines.append(f"| {r['arm']} | {r['seed']} | {envs} | {curve} | "
                     f"{wall / 60:.0f} |" if wall else f"| {r['arm']} | {r['seed']} | {envs} | {curve} | - |")
    lines += ["", "Arms (every key: `ARMS` in scripts/rl_study.py):", ""]
    for arm in arms:
        if arm in ARMS:
            diff = {k: v for k, v in ARMS[arm].items() if COMMON.get(k) != v}
            lines.append(f"- `{arm}`: " + " ".join(f"{k}={v}" for k, v in diff.items()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    files.write_atomic(RESULTS / "table.md", files.text_writer("\n".join(lines) + "\n"))
    print("\n".join(lines))


def main() -> None:
    from dobnet_trl.reproduce.launch import add_options

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train arms x seeds (a finished run is skipped, an interrupted one resumed)")
    run.add_argument("--arms", nargs="+", required=True)
    run.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    run.add_argument("--frames", type=int, default=5_000_000)
    run.add_argument("--population", action="store_true",
                     help="each arm's seeds as one population process (train.learners=K: runs/rl-study/<arm>/"
                          "pop-s<seeds>/learner_k/), K learners for about one process's cost per frame")
    add_options(run, jobs_default=2)
    ev = sub.add_parser("evaluate", help="evaluate every run folder's checkpoints")
    ev.add_argument("--arms", nargs="*")
    sub.add_parser("table", help="write results/study/rl/table.md")
    parser.add_argument("--output-root", type=Path, default=None, metavar="DIR",
                        help="runs/rl-study/ and results/study/rl/ under DIR (default: this checkout)")
    args = parser.parse_args()
    if args.output_root is not None:
        global RUNS, RESULTS
        root = args.output_root.resolve()
        RUNS, RESULTS = root / "runs" / "rl-study", root / "results" / "study" / "rl"
    {"run": cmd_run, "evaluate": cmd_evaluate, "table": cmd_table}[args.command](args)


if __name__ == "__main__":
    main()
