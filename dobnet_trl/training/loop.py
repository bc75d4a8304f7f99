"""The training loop (paper Algorithm 1 with TorchRL), one for K >= 1 learners: `train(cfg)` checks the config,
starts the run folder (run_folder.start_run) and runs `run_training` over a learner object, training.learner.Learner
(one learner) or training.population.Population (train.learners=K, or a resume of a population's folder).

Order of a run: build the learners (seeded), restore a resume, or warm start them (train.warm_start_from: an
earlier run's actor; train.warm_start: DAgger from a classical teacher, whose clone is checkpointed at frames 0),
then collect and update (update.rl_update) with the learning-rate schedule, a NaN guard, periodic checkpoints and
a stop on SIGINT / SIGTERM (a checkpoint, then TrainingInterrupted), and the final.pt. Checkpoints
(`checkpoint_<frames>.pt`, `final.pt`) are written atomically (dobnet_trl.checkpoints reads them).
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from dobnet_trl.checkpoints import (FINAL_NAME, WARM_START_PROGRESS, CheckpointWriteError, TrainingError,
                                    TrainingInterrupted, checkpoint_interval, save_checkpoint)
from dobnet_trl.config import CONF_DIR, method_kind
from dobnet_trl.evaluation.evaluate import run_evaluation
from dobnet_trl.files import discard_if_empty, hydra_output_dir
from dobnet_trl.training.builders import finish_wandb, learning_rate, make_logger
from dobnet_trl.training.checks import check_population_config, learner_learning_rates, learner_seeds, validate_config
from dobnet_trl.training.console import say
from dobnet_trl.training.learner import Learner
from dobnet_trl.training.population import Population
from dobnet_trl.training.resume import population_resume_paths, warm_start_continuation
from dobnet_trl.training.run_folder import (checkpoint_write_failed, choose_run_dir, resume_command, start_run,
                                            write_hydra_files)
from dobnet_trl.training.signals import StopOnSignal, warm_start_interrupted
from dobnet_trl.training.update import NonFiniteError, rl_update
from dobnet_trl.training.warm_start import warm_record


def train(cfg: DictConfig) -> float:
    """Train cfg.method; returns the mean episode reward of the last batches (a population: the learners' mean of
    theirs; what a sweeper maximises). SIGINT / SIGTERM write a checkpoint and raise TrainingInterrupted (the CLI
    exits with its exit_code)."""
    try:
        validate_config(cfg)
    except TrainingError:
        discard_if_empty(hydra_output_dir())  # a refused config leaves no folder (hydra made one before train)
        raise
    if method_kind(cfg.method.name) != "learned":
        return run_evaluation_instead(cfg)
    continued = warm_start_continuation(cfg)  # train.resume=DIR of a run stopped inside its warm start
    if continued is not None:
        cfg = continued
        validate_config(cfg)
    # K learners in one process (issue 15); train.resume naming a population's folder or K checkpoints resumes one
    population = (int(cfg.train.get("learners", 1)) != 1
                  or population_resume_paths(cfg.train.get("resume")) is not None)
    if population:
        check_population_config(cfg, options=not cfg.train.get("resume"))
        if not cfg.train.get("resume"):  # checked before any folder (a resume takes them from its checkpoints)
            learner_seeds(cfg)
            learner_learning_rates(cfg.train)
    elif OmegaConf.is_list(cfg.train.lr):  # train.lr=[x] with one learner (validate_config refused longer lists)
        cfg.train.lr = float(cfg.train.lr[0])
    run = start_run(cfg, population=population)
    try:
        if population:
            check_population_config(run.cfg)  # a resume's config is the checkpoints'
        with StopOnSignal() as stop:
            return run_training(run.cfg, run.run_dir, run.resume, run.start_note, stop,
                                Population if population else Learner)
    finally:
        run.close()


def run_training(cfg: DictConfig, run_dir: Path, resume: dict | None, start_note: str, stop: StopOnSignal,
                 kind: type[Learner] | type[Population] = Learner) -> float:
    """The loop over `kind`'s learners (Learner or Population) in the started run folder `run_dir`."""
    t = cfg.train
    if resume is None and t.get("warm_start") and not t.get("warm_start_from"):  # the run's first minutes: say where
        say(f"run folder {run_dir}: a DAgger warm start from {t.warm_start} comes first "
            f"({t.warm_start_rounds} rounds), then {int(t.total_frames):,} RL frames")
    learners = kind.build(cfg, run_dir, resume)
    frames, updates = learners.restore(resume) if resume is not None else (0, 0)
    logger = make_logger(cfg, run_dir)  # before the warm start: its rounds are logged too

    def log_warm(k: int, name: str, value: float, step: int) -> None:
        logger.log_scalar(f"{learners.scalar_prefix(k)}warm_start/{name}", value, step=step)

    cloned = False  # this process ran the DAgger warm start
    if resume is None and t.warm_start_from:
        learners.start_from(t.warm_start_from)
    elif resume is None and t.warm_start:
        # DAgger from a classical teacher before RL (dobnet_trl/training/warm_start.py); its own env and seed, so the RL
        # phase below draws the same episodes as a run without it. Its frames are reported, not counted in
        # train.total_frames (the RL budget and its learning-rate schedule stay those of a plain run).
        progress = run_dir / WARM_START_PROGRESS
        results = learners.dagger(lambda: stop.signum is not None, progress,
                                  log=log_warm if logger is not None else None)
        learners.warms = [warm_record(cfg, r, learners=learners.count) for r in results]
        if stop.signum is not None:  # a clone from part of the rounds is not the run asked for: no checkpoint
            message = warm_start_interrupted(stop.signum, results[0].rounds, int(t.warm_start_rounds), progress,
                                             resume_command(cfg, run_dir))
            say(message)
            raise TrainingInterrupted(message, exit_code=128 + int(stop.signum), checkpoint=None)
        cloned = True
    learners.seed_collection()
    if resume is None:
        learners.start_anchor()  # train.anchor_coeff: the reference is the actor as RL starts (a resume restored it)

    def checkpoint(name: str, at_boundary: bool, clone: bool = False) -> list[Path]:
        paths = []
        for path, state in learners.checkpoint_states(name, frames, updates, at_boundary, clone):
            try:
                save_checkpoint(path, state)
            except CheckpointWriteError as err:
                raise TrainingError(checkpoint_write_failed(err, cfg, path.parent, frames, resume_dir=run_dir)
                                    ) from None
            paths.append(path)
        return paths

    if cloned:
        # The clone before any RL (frames 0): evaluable like any checkpoint, and a resume from it goes on with RL.
        # Taken before the collector exists, so the env's RNG state is the one its first reset will draw from.
        checkpoint(f"checkpoint_{0:012d}.pt", at_boundary=True, clone=True)
        progress.unlink(missing_ok=True)  # the clone is written: its DAgger state (up to 1 GB) is not needed
    critic_only_updates = int(t.warm_start_critic_updates) if learners.warms[0] is not None else 0
    total_frames = int(t.total_frames)  # per learner, as in an ordinary run
    num_envs = learners.num_envs
    per_batch = num_envs * int(t.frames_per_env)  # each learner's frames per update
    batches = -(-max(0, total_frames - frames) // per_batch)
    collector = learners.collector(batches * learners.frames_per_batch, seed_offset=updates) if batches else None
    if resume is not None:
        torch.set_rng_state(_resumed_torch_rng(resume))  # after the collector's construction, as in the original run
    # The logged step axis is the run's env frames: a DAgger warm start of this run (or of the clone it resumes)
    # comes first, so its RL scalars follow the warm start's on one axis (wandb needs steps that only grow)
    warm = learners.warms[0] if t.get("warm_start") and not t.get("warm_start_from") else None
    step0 = int(warm["frames"]) if warm else 0
    every = checkpoint_interval(cfg, num_envs)
    say(learners.describe(run_dir, start_note))

    from tqdm import tqdm

    pbar = tqdm(total=total_frames, initial=frames, unit="frame", unit_scale=True, dynamic_ncols=True,
                disable=not bool(t.progress_bar), mininterval=1.0, smoothing=0.1)
    last_ckpt: list[Path] = []
    log_every = max(1, int(t.log_every_updates))
    schedule_lr = str(t.get("lr_schedule", "constant")) != "constant"
    learning_rate(learners.cfg, 0)  # a bad train.lr_schedule fails here, before any frame
    per_learner = " per learner" if learners.count > 1 else ""
    t_last, frames_last = time.perf_counter(), frames
    t_start, frames_start = t_last, frames  # the speed counts this process's frames (not a resume's)
    try:
        for data in collector or ():
            if schedule_lr:
                for group in learners.optimizer.param_groups:  # lr_scale: train.actor_lr_scale's actor group
                    group["lr"] = learning_rate(learners.cfg, frames) * group.get("lr_scale", 1.0)
            if getattr(learners, "anchor", None) is not None:
                learners.anchor.set_frames(frames)  # lambda of this batch: its decay is a function of the frames
            frames += per_batch
            updates += 1
            try:
                data, losses, grad_norm = rl_update(learners.cfg, data, learners,
                                                    critic_only=updates <= critic_only_updates)
            except NonFiniteError as err:
                last = last_ckpt[0] if last_ckpt else "none written yet"
                raise TrainingError(f"{err} at {frames:,} frames{per_learner} (update {updates}); stopping. Last good "
                                    f"checkpoint: {last}. Try a lower train.lr.") from None
            if cfg.collector.name != "single":
                collector.update_policy_weights_()
            for k, ep_reward, distance in learners.episodes(data):
                learners.recent[k] = (learners.recent[k] + [ep_reward])[-20:]
                pbar.set_postfix(reward=f"{ep_reward:.1f}", dist=f"{distance:.3f}", refresh=False)
                if logger is not None:
                    logger.log_scalar(f"{learners.scalar_prefix(k)}train/episode_reward", ep_reward,
                                      step=step0 + frames)
                    logger.log_scalar(f"{learners.scalar_prefix(k)}train/final_distance", distance,
                                      step=step0 + frames)
            if logger is not None and updates % log_every == 0:
                now = time.perf_counter()
                fps = learners.count * (frames - frames_last) / max(now - t_last, 1e-9)  # all learners' frames
                t_last, frames_last = now, frames
                for tag, value in learners.update_scalars(losses, grad_norm, data):
                    logger.log_scalar(tag, value, step=step0 + frames)
                logger.log_scalar("train/frames_per_s", fps, step=step0 + frames)
            pbar.update(per_batch)
            if frames % every == 0 and frames < total_frames:
                last_ckpt = checkpoint(f"checkpoint_{frames:012d}.pt", at_boundary=True)
            if stop.signum is not None and frames < total_frames:
                break
        at_boundary = (frames // num_envs) % int(cfg.env.max_steps) == 0
        if stop.signum is not None and frames < total_frames:
            name = f"checkpoint_{frames:012d}.pt"
            # A periodic checkpoint of this very state may have just been written: keep it rather than rewrite it.
            paths = ([f / name for f in learners.folders] if all((f / name).is_file() for f in learners.folders)
                     else checkpoint(name, at_boundary=at_boundary))
            where = ("at an episode boundary" if at_boundary else
                     "mid-episode: the episodes in flight restart on resume")
            note = learners.checkpoint_note(paths) + ("" if learners.count > 1 else f" ({where})")
            message = (f"interrupted by {signal.Signals(stop.signum).name} at {frames:,} frames{per_learner}; {note}. "
                       f"Resume with: {resume_command(cfg, run_dir)}")
            say(message)
            raise TrainingInterrupted(message, exit_code=128 + int(stop.signum), checkpoint=paths[0])
        last_ckpt = checkpoint(FINAL_NAME, at_boundary=at_boundary)
        if t.get("video"):
            record_videos(last_ckpt, learners.folders, run_dir)
    finally:
        pbar.close()
        for empty in run_dir.glob("*/videos"):  # TorchRL's csv logger makes one; without train.video it stays empty
            discard_if_empty(empty)
        if collector is not None:
            collector.shutdown()
        if logger is not None and cfg.logger.backend == "wandb":
            finish_wandb(logger, sys.exc_info()[1])  # a multirun's next job must not log into this run
    means = [sum(r) / len(r) for r in learners.recent if r]
    result = sum(means) / len(means) if means else float("nan")
    fps = learners.count * (frames - frames_start) / max(time.perf_counter() - t_start, 1e-9)
    say(f"done: {learners.frames_text(frames)} ({fps:,.0f} frames/s{' in all' if learners.count > 1 else ''}), "
        f"mean episode reward {result:.2f}; {learners.checkpoint_note(last_ckpt)}")
    return result


def record_videos(checkpoints: list[Path], folders: list[Path], run_dir: Path) -> None:
    """train.video: each final checkpoint's seeded episode as <run dir>/videos/<learner folder>-final.gif. A
    failure to draw it is reported, not raised: the training itself is done and saved."""
    from dobnet_trl.evaluation.replay import record_checkpoint_video

    for path, folder in zip(checkpoints, folders):
        name = "final.gif" if folder == run_dir else f"{folder.name}-final.gif"
        out = run_dir / "videos" / name
        try:
            say(f"video of {path} -> {record_checkpoint_video(path, out)}")
        except (ValueError, OSError, RuntimeError) as err:
            say(f"no video of {path}: {err}")


def _resumed_torch_rng(resume: dict) -> torch.Tensor:
    """The global RNG state a resume continues the collection with (a population's: its first learner's)."""
    return resume["learners"][0]["torch_rng"] if "learners" in resume else resume["torch_rng"]


def run_evaluation_instead(cfg: DictConfig) -> float:
    """rise / dobc / trajopt / predictive_mpc: nothing to train; evaluate them (so a sweep over all methods works).
    The evaluation keys come from conf/evaluate.yaml; seed S evaluates on evaluate's seed + S (seed 0: the same
    episodes as `python -m dobnet_trl.evaluate`); metrics go to <run dir>/evaluation.json."""
    print(f"[train] method {cfg.method.name!r} is {method_kind(cfg.method.name)} (not learned): there is nothing to train. "
          "Running its evaluation instead.")
    eval_keys = OmegaConf.load(CONF_DIR / "evaluate.yaml")
    eval_keys = {k: v for k, v in OmegaConf.to_container(eval_keys).items() if k not in ("defaults", "hydra")}
    ecfg = OmegaConf.merge(OmegaConf.create(eval_keys), OmegaConf.to_container(cfg, resolve=True))
    ecfg.seed = int(eval_keys.get("seed", 0)) + int(cfg.seed)
    if not ecfg.get("out"):
        run_dir = choose_run_dir(cfg)
        run_dir.mkdir(parents=True, exist_ok=True)
        write_hydra_files(run_dir, cfg)
        ecfg.out = str(run_dir / "evaluation.json")
    print(f"[train] evaluation: {ecfg.get('episodes')} episodes, seed {ecfg.seed}, metrics -> {ecfg.out}")
    result = run_evaluation(ecfg)
    if isinstance(result, dict) and "return_mean" in result:
        return float(result["return_mean"])
    return float(result) if isinstance(result, (int, float)) else float("nan")
