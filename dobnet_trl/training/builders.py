"""What the training loop builds: the loss (A2CLoss / ClipPPOLoss), the optimizer and its learning rate, the
collector (one process or worker processes) and the logger (wandb offline / csv / tensorboard / none)."""

from __future__ import annotations

import functools
import os
import shlex
import signal
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import TransformedEnv
from torchrl.objectives import A2CLoss, ClipPPOLoss

from dobnet_trl.checkpoints import TrainingInterrupted, make_method_env
from dobnet_trl.config import flatten, group_choices
from dobnet_trl.models.plain_actor import FastPolicy
from dobnet_trl.training.aids import ReturnNormalizer, make_disturbance_readout
from dobnet_trl.training.anchor import anchored_policy
from dobnet_trl.training.checks import LOGGER_BACKENDS, check_logger
from dobnet_trl.training.console import say


def _worker_env(cfg_dict: dict, num_envs: int, seed: int) -> TransformedEnv:
    # Module-level (picklable) factory for MultiSyncCollector workers.
    torch.set_num_threads(1)  # the workers share the cores: one thread each
    return make_method_env(OmegaConf.create(cfg_dict), num_envs=num_envs, seed=seed)


def make_loss(cfg: DictConfig, actor, critic, training_aids: bool = True) -> A2CLoss | ClipPPOLoss:
    """A2CLoss (train.algorithm=a2c, the paper's) or ClipPPOLoss (train.algorithm=ppo: several clipped epochs over
    each batch, the recurrent states as collected). Advantages always come from `compute_advantages`.
    training_aids: attach the one-learner loop's train.normalize_return statistics and train.aux_disturbance_coeff
    read-out (the population, which refuses both options, builds its loss without them)."""
    t = cfg.train
    common = dict(
        entropy_coeff=float(t.entropy_coeff),
        critic_coeff=float(t.critic_coeff),
        loss_critic_type=str(t.loss_critic_type),
        # TanhNormal has no closed-form entropy: the loss uses a Monte-Carlo estimate.
        samples_mc_entropy=int(t.samples_mc_entropy),
        # No target networks: call the actor and critic as they are instead of swapping their parameters in
        # functionally on every call (same parameters in the same order, bit-identical losses and gradients;
        # measured 2-3 % of the update at 256 envs).
        functional=False,
    )
    algorithm = str(t.algorithm)
    if algorithm == "a2c":
        loss = A2CLoss(actor_network=actor, critic_network=critic, **common)
    elif algorithm == "ppo":
        loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=float(t.ppo_clip),
                           normalize_advantage=False, **common)
        loss.set_keys(sample_log_prob="action_log_prob")
    else:
        raise ValueError(f"train.algorithm must be a2c or ppo, got {algorithm!r}")
    if not training_aids:
        return loss
    if bool(t.get("normalize_return", False)):  # the training loop's env count (make_loss has no env)
        loss.return_normalizer = ReturnNormalizer(int(cfg.env.num_envs), float(t.gamma))
    readout = make_disturbance_readout(cfg, actor)
    if readout is not None:  # registered after the networks: its parameters come last in the optimizer
        loss.disturbance_readout = readout
    # No value estimator is set up: the losses read the "advantage" and "value_target" of compute_advantages.
    return loss


def learning_rate(cfg: DictConfig, frames: int) -> float:
    """train.lr, or with train.lr_schedule=linear, train.lr decayed linearly to 0 at train.total_frames (the usual
    PPO annealing): a function of the frames seen, so a resumed run continues the same schedule."""
    lr, schedule = float(cfg.train.lr), str(cfg.train.lr_schedule)
    if schedule == "constant":
        return lr
    if schedule == "linear":
        total = float(cfg.train.total_frames)
        return lr * max(0.0, 1.0 - frames / total) if total > 0 else lr  # 0: a warm start alone, no update
    raise ValueError(f"train.lr_schedule must be constant or linear, got {schedule!r}")


def make_optimizer(cfg: DictConfig, loss: A2CLoss) -> torch.optim.Optimizer:
    """RMSprop or Adam over the loss's parameters. train.actor_lr_scale != 1: two groups, the actor's at
    train.lr x actor_lr_scale (each group's "lr_scale"; the schedule keeps the ratio): a slow actor next to a
    fast critic, for fine-tuning a warm-started actor."""
    t = cfg.train
    scale = float(t.actor_lr_scale)
    if not scale > 0:
        raise ValueError(f"train.actor_lr_scale must be > 0, got {scale}")
    if scale != 1.0:
        actor_params = list(loss.actor_network.parameters())
        ids = {id(p) for p in actor_params}
        params = [{"params": actor_params, "lr": float(t.lr) * scale, "lr_scale": scale},
                  {"params": [p for p in loss.parameters() if id(p) not in ids], "lr_scale": 1.0}]
    else:
        params = list(loss.parameters())
    if t.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=float(t.lr), alpha=float(t.rmsprop_alpha), eps=float(t.rmsprop_eps))
    if t.optimizer == "adam":
        return torch.optim.Adam(params, lr=float(t.lr))
    raise ValueError(f"train.optimizer must be rmsprop or adam, got {t.optimizer!r}")


def make_collector(cfg: DictConfig, env: TransformedEnv, actor, total_frames: int, seed_offset: int = 0):
    """Single process over the batched env (collector=single) or worker processes (collector=multi)."""
    from torchrl.collectors import Collector, MultiSyncCollector

    num_envs = env.batch_size[0]
    frames_per_batch = num_envs * int(cfg.train.frames_per_env)
    if cfg.collector.name == "single":
        # FastPolicy: the actor's step as one module over the same weights (bit-identical samples, measured 1.9x
        # faster collection at 16 envs, 1.24x at 256: docs/design/speed-notes.md); traj ids are never read by A2C.
        # train.anchor_teacher: the teacher labels each visited state while the student acts (training.anchor)
        policy = anchored_policy(cfg, FastPolicy(actor), env)
        return Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                         device=env.device, track_traj_ids=False)
    if cfg.collector.name == "multi":
        workers = int(cfg.collector.num_workers)
        if num_envs % workers:
            raise ValueError(f"env.num_envs ({num_envs}) must be a multiple of collector.num_workers ({workers})")
        cfg_dict = OmegaConf.to_container(cfg, resolve=True)
        # Each worker: its own batched env with its own seed, so every vehicle sees its own disturbances.
        fns = [functools.partial(_worker_env, cfg_dict, num_envs // workers,
                                 int(cfg.seed) + 7919 * (i + 1) + 104729 * seed_offset)
               for i in range(workers)]
        return MultiSyncCollector(fns, actor, frames_per_batch=frames_per_batch, total_frames=total_frames,
                                  device=env.device, cat_results=0)
    raise ValueError(f"collector.name must be one of {group_choices('collector')}, got {cfg.collector.name!r}")


def fast_optimizer(optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
    """The same optimizer, parameter groups and hyperparameters with the multi-tensor kernels: fused Adam
    (measured 3.7x faster than the per-tensor loop over K = 16 stacked DOB-Nets), foreach otherwise. Same
    arithmetic, float rounding aside (tests/test_population.py compares it with the ordinary optimizer)."""
    defaults = dict(optimizer.defaults)
    if isinstance(optimizer, torch.optim.Adam):
        defaults.update(fused=True, foreach=None)
    elif "foreach" in defaults:
        defaults["foreach"] = True
    groups = [{key: value for key, value in group.items() if key not in ("fused", "foreach")}
              for group in optimizer.param_groups]
    return type(optimizer)(groups, **defaults)


def make_logger(cfg: DictConfig, run_dir: Path):
    from torchrl.record.loggers import get_logger

    backend = cfg.logger.backend
    name = f"{cfg.method.name}-{cfg.disturbance.name}-s{cfg.seed}"
    if backend == "none":
        return None
    if backend == "wandb":
        os.environ.setdefault("WANDB_SILENT", "true")
        logger = get_logger(
            "wandb", logger_name=str(run_dir), experiment_name=name,
            wandb_kwargs={"offline": cfg.logger.mode == "offline", "project": cfg.logger.project,
                          "config": OmegaConf.to_container(cfg, resolve=True), "group": cfg.method.name},
        )
        return logger
    if backend == "csv":
        logger = get_logger("csv", logger_name=str(run_dir), experiment_name=name)
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
        return logger
    if backend == "tensorboard":
        check_logger(cfg)
        logger = get_logger("tensorboard", logger_name=str(run_dir), experiment_name=name)
        # add_hparams takes scalars only: the nested config as dotted keys, lists as text
        flat = {k: v if isinstance(v, (int, float, str, bool)) else str(v)
                for k, v in flatten(OmegaConf.to_container(cfg, resolve=True)).items()}
        logger.log_hparams(flat)
        return logger
    raise ValueError(f"logger.backend must be one of {', '.join(LOGGER_BACKENDS)}; got {backend!r}")


def finish_wandb(logger, error: BaseException | None) -> None:
    """Close the wandb run with the run's real outcome (an interruption is not exit code 0) and print how to
    upload it: offline runs sit under <run dir>/wandb/, where `wandb sync` from elsewhere does not look."""
    run = logger.experiment
    if error is None:
        exit_code = 0
    elif isinstance(error, KeyboardInterrupt):  # a second Ctrl-C
        exit_code = 128 + int(signal.SIGINT)
    else:
        exit_code = getattr(error, "exit_code", 1)
    if isinstance(error, TrainingInterrupted):
        run.summary["interrupted"] = True
    sync_dir = Path(run.dir).parent if getattr(run, "dir", None) else None
    offline = bool(getattr(getattr(run, "settings", None), "_offline", False))
    run.finish(exit_code=exit_code)
    if offline and sync_dir is not None:
        say(f"wandb offline run {sync_dir.name}; upload it with: wandb sync {shlex.quote(str(sync_dir))}")
