"""A2C training of the learned methods (paper Algorithm 1) with TorchRL: `python -m dobnet_trl.train +method=NAME`.

Pieces, in the order the loop uses them: make_method_env and make_models (dobnet_trl.checkpoints: the batched
AUV env with the primers of the recurrent policy, and the networks of dobnet_trl.models), make_loss (A2CLoss or
ClipPPOLoss; compute_advantages: GAE with lambda = 1, the k-step returns of Algorithm 1), make_collector (TorchRL
Collector, or MultiSyncCollector with worker processes), make_optimizer (RMSprop / Adam), make_logger (wandb
offline / csv / tensorboard / none). Checkpoints (`checkpoint_<frames>.pt`, `final.pt`) are written atomically
into the run folder (dobnet_trl.checkpoints reads them); `train.resume=PATH` continues a run (PATH: a .pt file or
a run folder).
"""

from __future__ import annotations

import copy
import difflib
import functools
import logging
import math
import os
import re
import shlex
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.objectives import A2CLoss, ClipPPOLoss

# The checkpoint and model-building names are re-exported here: this module used to define them.
from dobnet_trl.checkpoints import (CHECKPOINT_GLOB, CHECKPOINT_NAMES, CHECKPOINT_RE, FINAL_NAME, CheckpointError,
                                    CheckpointWriteError, ResetRNGRecorder, TrainingError, TrainingInterrupted,
                                    actor_from_checkpoint, checkpoint_interval, critic_preview_steps,
                                    is_run_checkpoint_name, latest_checkpoint, load_checkpoint, make_method_env,
                                    make_models, save_checkpoint)
from dobnet_trl.config import (CONF_DIR, METHODS, compose, flatten, group_choices, method_kind, resolve_threads,
                               unknown_method_message)
from dobnet_trl.envs.physics import check_vehicle_config
from dobnet_trl.evaluate import run_evaluation
from dobnet_trl import files
from dobnet_trl.files import remove_stale_temporaries, write_atomic
from dobnet_trl.models import hidden_keys
from dobnet_trl.plain_actor import FastPolicy
from dobnet_trl.warm_start import TEACHERS, warm_record, warm_start, warm_start_source

# The training loop's name for make_method_env (kept so that code written against train.make_env still runs).
make_env = make_method_env


# The DAgger state of an unfinished warm start in the run folder (warm_start.dagger): the same command continues it
WARM_START_PROGRESS = "warm_start_progress.pt"


def warm_start_interrupted(signum: int, rounds: int, total: int, progress: Path) -> str:
    """The one line a stop during the warm start prints: where its state is and how to go on."""
    saved = (f"its state is saved in {progress}: run the same command with the same run folder "
             f"(hydra.run.dir={progress.parent}) to continue it" if progress.is_file()
             else "no state was saved, so start the run again")
    return (f"interrupted by {signal.Signals(signum).name} during the warm start (after round {rounds} of {total}); "
            f"no checkpoint is written before the warm start ends; {saved}")


class NonFiniteError(TrainingError):
    """A non-finite loss or gradient norm: a2c_update stops before the optimizer step (the weights stay good)."""


# ---------------------------------------------------------------------------------------------------- env
def _worker_env(cfg_dict: dict, num_envs: int, seed: int) -> TransformedEnv:
    # Module-level (picklable) factory for MultiSyncCollector workers.
    torch.set_num_threads(1)  # the workers share the cores: one thread each
    return make_env(OmegaConf.create(cfg_dict), num_envs=num_envs, seed=seed)


# ---------------------------------------------------------------------------------------------------- models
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


def clip_gradients(cfg: DictConfig, actor, critic, loss_module) -> torch.Tensor:
    """Clip to train.max_grad_norm, jointly (the paper / A2C's global norm) or per network ("separate": the
    critic's large value-error gradients then do not shrink the policy gradient). Returns the total norm."""
    max_norm = float(cfg.train.max_grad_norm)
    if cfg.train.clip_grad == "joint":
        return torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_norm)
    if cfg.train.clip_grad == "separate":
        a = torch.nn.utils.clip_grad_norm_(actor.parameters(), max_norm)
        c = torch.nn.utils.clip_grad_norm_(critic.parameters(), max_norm)
        return torch.linalg.vector_norm(torch.stack([a, c]))
    raise ValueError(f"train.clip_grad must be joint or separate, got {cfg.train.clip_grad!r}")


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


# ---------------------------------------------------------------------------------------------------- collector
def make_collector(cfg: DictConfig, env: TransformedEnv, actor, total_frames: int, seed_offset: int = 0):
    """Single process over the batched env (collector=single) or worker processes (collector=multi)."""
    from torchrl.collectors import Collector, MultiSyncCollector

    num_envs = env.batch_size[0]
    frames_per_batch = num_envs * int(cfg.train.frames_per_env)
    if cfg.collector.name == "single":
        # FastPolicy: the actor's step as one module over the same weights (bit-identical samples, measured 1.9x
        # faster collection at 16 envs, 1.24x at 256: docs/speed-notes.md); traj ids are never read by A2C.
        return Collector(env, FastPolicy(actor), frames_per_batch=frames_per_batch, total_frames=total_frames,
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


def compute_advantages(data: TensorDictBase, critic, gamma: float, lmbda: float) -> TensorDictBase:
    """GAE (lambda = 1: Algorithm 1's k-step returns) written to "advantage" and "value_target", which A2CLoss
    then uses as they are. Why not `loss.value_estimator`: TorchRL's GAE evaluates V(next) with
    is_init = next is_init OR is_init, which zeroes the h_t our feed-forward critic reads at the first step of
    every episode (a bias of the step-0 target, measured 2.1 against |V| ~ 5.7). Here V(next) sees the true
    ("next", ...) inputs; the critic masks h only at real episode starts."""
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    keys = critic.in_keys
    value = critic(data.select(*keys, strict=False))["state_value"]
    nxt = data["next"]
    next_value = critic(nxt.select(*keys, strict=False))["state_value"]
    advantage, target = generalized_advantage_estimate(
        gamma, lmbda, value, next_value, nxt["reward"], nxt["done"], nxt["terminated"], time_dim=data.ndim - 1)
    data.set("advantage", advantage)
    data.set("value_target", target)
    data.set("state_value", value)
    nxt.set("state_value", next_value)
    return data


def zero_hidden_at_episode_starts(data: TensorDictBase, keys: list[str]) -> TensorDictBase:
    """TorchRL's recurrent mode starts every trajectory window from the stored hidden input; make sure it is
    zero at episode starts (the primers already reset it; this keeps a stale state out of the loss pass)."""
    if keys:
        is_init = data["is_init"]
        for key in keys:
            h = data[key]
            data.set(key, torch.where(is_init.reshape(*is_init.shape[:-1], 1, 1), 0.0, h))
    return data


def shape_rewards(cfg: DictConfig, data: TensorDictBase, normalizer: "ReturnNormalizer | None" = None
                  ) -> TensorDictBase:
    """The rewards the critic's targets use: train.distance_reward adds -c |q_{t+1} - q_target| (m, the
    observation's first three entries), train.normalize_return divides by the running std of the discounted
    return (`normalizer`, updated with this batch first), then train.reward_scale scales. Training only: the
    env's reward, the logged episode returns and every evaluation stay the paper's. data: [envs, time]."""
    t = cfg.train
    reward = data["next", "reward"]
    distance_weight = float(t.get("distance_reward", 0.0) or 0.0)
    if distance_weight:
        reward = reward - distance_weight * data["next", "observation"][..., :3].norm(dim=-1, keepdim=True)
    if normalizer is not None:
        reward = normalizer(reward, data["next", "done"])
    reward_scale = float(t.reward_scale)
    if reward_scale != 1.0:
        reward = reward * reward_scale
    if reward is not data["next", "reward"]:
        data.set(("next", "reward"), reward)
    return data


class ReturnNormalizer(torch.nn.Module):
    """train.normalize_return (Stable-Baselines3's VecNormalize reward normalisation, the "what matters in
    on-policy RL" study's return scaling): each environment keeps its discounted return R <- gamma R + r (0 after
    an episode's end); the rewards are divided by the running std of every R seen. The critic then fits values of
    order 1 whatever the return scale (hundreds at first, tens once the vehicle holds its target), instead of a
    fixed train.value_scale. Its state (buffers) goes into the checkpoints, so a resume continues it exactly."""

    def __init__(self, num_envs: int, gamma: float):
        super().__init__()
        self.gamma = float(gamma)
        self.register_buffer("running_return", torch.zeros(num_envs, 1, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("var", torch.ones((), dtype=torch.float64))

    def forward(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """reward, done: [envs, time, 1]. Updates the statistics with the batch, then returns reward / std."""
        returns = []
        running = self.running_return
        for step in range(reward.shape[1]):  # a 20-200-step recursion over time, batched over the envs
            running = running * self.gamma + reward[:, step].to(torch.float64)
            returns.append(running)
            running = torch.where(done[:, step], 0.0, running)
        self.running_return.copy_(running)
        batch = torch.stack(returns, 1).flatten()
        # parallel (Chan et al.) merge of the batch's mean and variance into the running ones
        n, batch_mean, batch_var = batch.numel(), batch.mean(), batch.var(unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta * delta * self.count * n / total
        self.mean.copy_(self.mean + delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        return (reward / torch.sqrt(self.var + 1e-8)).to(reward.dtype)


class DisturbanceReadout(torch.nn.Module):
    """train.aux_disturbance_coeff: a linear read-out of DOB-Net's embedding ("dhat_embedding") fitted, with the
    observer, to the true disturbance d_t / u_max of each step (MSE). It makes the embedding the disturbance
    estimate the paper says it is, with a supervised signal the simulator has for free; the read-out is a
    training-only module (the deployed actor neither has it nor reads any privileged input)."""

    def __init__(self, actor, embedding_size: int, u_max, coeff: float):
        super().__init__()
        from tensordict.nn import TensorDictSequential

        self.head = torch.nn.Linear(embedding_size, 3)
        sequence = actor.module[0]  # ProbabilisticActor(TensorDictSequential(inputs, observer GRU, embedding, ...))
        keys = [m.out_keys for m in sequence.module]
        last = next(i for i, k in enumerate(keys) if "dhat_embedding" in k)
        # the same modules (shared parameters), stopped at the embedding; kept out of this module's parameters
        self.__dict__["observer"] = TensorDictSequential(*sequence.module[: last + 1])
        self.register_buffer("inv_u_max", 1.0 / torch.as_tensor(list(u_max), dtype=torch.float32))
        self.coeff = float(coeff)

    def forward(self, batch: TensorDictBase) -> torch.Tensor:
        with set_recurrent_mode(True):  # [envs, time] sequences from their stored hidden states
            embedding = self.observer(batch.select(*self.observer.in_keys, strict=False).copy())["dhat_embedding"]
        target = batch["next", "disturbance"] * self.inv_u_max.to(embedding.device)
        return self.coeff * torch.nn.functional.mse_loss(self.head(embedding), target)


def make_disturbance_readout(cfg: DictConfig, actor) -> DisturbanceReadout | None:
    """The read-out of train.aux_disturbance_coeff, for the methods with a disturbance embedding (DOB-Net; for the
    others validate_config refuses the option)."""
    coeff = float(cfg.train.get("aux_disturbance_coeff", 0.0) or 0.0)
    if coeff <= 0 or cfg.method.get("arch") != "dobnet":
        return None
    return DisturbanceReadout(actor, int(cfg.method.embedding_size), cfg.env.u_max, coeff)


def adapt_learning_rate(cfg: DictConfig, optimizer: torch.optim.Optimizer, kl: float) -> None:
    """train.desired_kl (rsl_rl's adaptive schedule): divide every group's rate by 1.5 when the minibatch's
    approximate KL (ClipPPOLoss's "kl_approx", measured before its step) exceeds 2 x desired_kl, multiply it by
    1.5 below desired_kl / 2, the base rate kept within [1e-5, 1e-2]. The rates live in the optimizer's state,
    so checkpoints and resumes carry them."""
    desired = float(cfg.train.desired_kl)
    factor = 1 / 1.5 if kl > 2.0 * desired else 1.5 if kl < 0.5 * desired else 1.0
    if factor == 1.0:
        return
    for group in optimizer.param_groups:
        scale = group.get("lr_scale", 1.0)
        group["lr"] = min(max(group["lr"] / scale * factor, 1e-5), 1e-2) * scale


def a2c_update(cfg: DictConfig, data: TensorDictBase, loss_module: A2CLoss, optimizer: torch.optim.Optimizer,
               actor, critic, h_keys: list[str], num_envs: int,
               critic_only: bool = False) -> tuple[TensorDictBase, TensorDictBase, torch.Tensor]:
    """One A2C update on a collected batch (the training loop's body; bench.ProjectA2C times this very function):
    [envs, time] reshape, zeroed hidden inputs at episode starts, reward scaling, advantages (no grad), A2CLoss,
    backward, gradient clipping, optimizer step. Returns (data, loss_td, grad_norm); raises NonFiniteError,
    before the optimizer step, on a non-finite loss or gradient norm. critic_only: step the critic's loss alone
    (after a warm start, so that the cloned actor waits for a critic fitted to it)."""
    t = cfg.train
    data = data.reshape(num_envs, -1)  # [envs, time]: recurrent losses need whole sequences
    zero_hidden_at_episode_starts(data, h_keys)
    # the critic fits shaped / normalised / scaled returns; logged episode rewards stay the env's
    shape_rewards(cfg, data, getattr(loss_module, "return_normalizer", None))
    with torch.no_grad():
        compute_advantages(data, critic, float(t.gamma), float(t.gae_lambda))
        if bool(t.normalize_advantage):
            adv = data["advantage"]
            data.set("advantage", (adv - adv.mean()) / adv.std().clamp_min(1e-8))
    if isinstance(loss_module, ClipPPOLoss):
        return _ppo_epochs(cfg, data, loss_module, optimizer, actor, critic, num_envs, critic_only)
    loss_td = _with_aux(loss_module, loss_module(data), data)
    grad_norm = _gradient_step(cfg, loss_td, optimizer, actor, critic, loss_module, critic_only)
    return data, loss_td, grad_norm


def _gradient_step(cfg: DictConfig, loss_td: TensorDictBase, optimizer, actor, critic, loss_module,
                   critic_only: bool = False) -> torch.Tensor:
    # The losses omit "loss_entropy" when entropy_coeff is 0 (no entropy bonus)
    terms = ("loss_critic",) if critic_only else ("loss_objective", "loss_critic", "loss_entropy", "loss_aux")
    loss = sum(loss_td[k] for k in terms if k in loss_td.keys())
    if not torch.isfinite(loss):
        raise NonFiniteError(f"non-finite loss ({loss.item()})")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = clip_gradients(cfg, actor, critic, loss_module)
    if not torch.isfinite(grad_norm):  # stop before the step: the weights (and checkpoints) stay good
        raise NonFiniteError("non-finite gradient norm")
    optimizer.step()
    return grad_norm


def _ppo_epochs(cfg: DictConfig, data: TensorDictBase, loss_module: ClipPPOLoss, optimizer, actor, critic,
                num_envs: int, critic_only: bool = False) -> tuple[TensorDictBase, TensorDictBase, torch.Tensor]:
    """train.ppo_epochs passes over the batch in train.ppo_minibatches minibatches of whole environments
    ([envs/M, time]: each minibatch keeps its 20-step sequences and their stored initial recurrent states, the
    usual recurrent-PPO choice). The behaviour log-probabilities are computed once, before the first step."""
    t = cfg.train
    with torch.no_grad(), set_recurrent_mode(True):
        dist = actor.get_dist(data.select(*actor.in_keys, strict=False).copy())
        data.set("action_log_prob", dist.log_prob(data["action"]))
    # near-equal minibatches of whole environments (fewer when there are fewer environments than minibatches)
    minibatches = max(1, min(int(t.ppo_minibatches), num_envs))
    norms = []
    adaptive = t.get("desired_kl") is not None and not critic_only
    for _ in range(int(t.ppo_epochs)):
        for idx in torch.randperm(num_envs).tensor_split(minibatches):
            batch = data[idx]
            loss_td = _with_aux(loss_module, loss_module(batch), batch)
            if adaptive:
                adapt_learning_rate(cfg, optimizer, float(loss_td["kl_approx"]))
            norms.append(_gradient_step(cfg, loss_td, optimizer, actor, critic, loss_module, critic_only))
    return data, loss_td, torch.stack(norms).mean()


def _with_aux(loss_module, loss_td: TensorDictBase, batch: TensorDictBase) -> TensorDictBase:
    """loss_td plus "loss_aux" (train.aux_disturbance_coeff) when the loss carries a disturbance read-out."""
    readout = getattr(loss_module, "disturbance_readout", None)
    if readout is not None:
        loss_td.set("loss_aux", readout(batch))
    return loss_td


# ---------------------------------------------------------------------------------------------------- logger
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
                for k, v in _flatten(OmegaConf.to_container(cfg, resolve=True)).items()}
        logger.log_hparams(flat)
        return logger
    raise ValueError(f"logger.backend must be one of {', '.join(LOGGER_BACKENDS)}; got {backend!r}")


LOGGER_BACKENDS = ("wandb", "csv", "tensorboard", "none")


def check_logger(cfg: DictConfig) -> None:
    """Before the run folder exists: a known backend, and its package installed (tensorboard is an extra)."""
    backend = OmegaConf.select(cfg, "logger.backend")
    if backend not in LOGGER_BACKENDS:
        raise TrainingError(f"logger.backend must be one of {', '.join(LOGGER_BACKENDS)}; got {backend!r}")
    if backend == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise TrainingError('logger=tensorboard needs the tensorboard package: pip install -e ".[tensorboard]" '
                                "(or logger=csv / logger=wandb)")


# ---------------------------------------------------------------------------------------------------- checkpoints
def remove_stale_checkpoint_temporaries(run_dir: Path) -> list[Path]:
    """Remove the temporaries of interrupted checkpoint writes in run_dir (this writer's names only, and only
    those whose process is gone) and say so in one line."""
    removed = remove_stale_temporaries(run_dir, CHECKPOINT_NAMES)
    if removed:
        _say(f"removed {len(removed)} stale temporary file(s) of an interrupted checkpoint write in "
             f"{run_dir}: {', '.join(p.name for p in removed)}")
    return removed


# ---------------------------------------------------------------------------------------------------- training
def train(cfg: DictConfig) -> float:
    """Train cfg.method; returns the mean episode reward of the last batches (what a sweeper maximises).
    SIGINT / SIGTERM write a checkpoint and raise TrainingInterrupted (the CLI exits with its exit_code)."""
    try:
        validate_config(cfg)
    except TrainingError:
        _discard_if_empty(_hydra_output_dir())  # a refused config leaves no folder (hydra made one before train)
        raise
    if method_kind(cfg.method.name) != "learned":
        return _run_evaluation_instead(cfg)
    from dobnet_trl.population import population_resume_paths

    # K learners in one process (issue 15); train.resume naming a population's folder or K checkpoints resumes one
    if int(cfg.train.get("learners", 1)) != 1 or population_resume_paths(cfg.train.get("resume")) is not None:
        from dobnet_trl.population import train_population

        return train_population(cfg)
    if OmegaConf.is_list(cfg.train.lr):  # train.lr=[x] with one learner (validate_config refused longer lists)
        cfg.train.lr = float(cfg.train.lr[0])
    run = start_run(cfg)
    try:
        with _StopOnSignal() as stop:
            return _train(run.cfg, run.run_dir, run.resume, run.start_note, stop)
    finally:
        run.close()


def _train(cfg: DictConfig, run_dir: Path, resume: dict | None, start_note: str, stop: "_StopOnSignal") -> float:
    t = cfg.train
    torch.manual_seed(int(cfg.seed))
    if resume is None and t.get("warm_start") and not t.get("warm_start_from"):  # the run's first minutes: say where
        _say(f"run folder {run_dir}: a DAgger warm start from {t.warm_start} comes first "
             f"({t.warm_start_rounds} rounds), then {int(t.total_frames):,} RL frames")

    env = make_env(cfg)
    actor, critic = make_models(cfg, env)
    loss_module = make_loss(cfg, actor, critic)
    optimizer = make_optimizer(cfg, loss_module)
    num_envs = env.batch_size[0]
    total_frames = int(t.total_frames)
    frames, updates = 0, 0
    readout = getattr(loss_module, "disturbance_readout", None)
    normalizer = getattr(loss_module, "return_normalizer", None)
    if resume is not None:
        _restore_aid(resume, normalizer, "return_normalizer", "train.normalize_return", "false")
        actor.load_state_dict(resume["actor"])
        critic.load_state_dict(resume["critic"])
        _restore_aid(resume, readout, "disturbance_readout", "train.aux_disturbance_coeff", "0")
        optimizer.load_state_dict(resume["optimizer"])
        frames, updates = int(resume["frames"]), int(resume["updates"])
        if resume.get("env_rng") is not None:
            env.base_env.set_rng_state(resume["env_rng"])
        if not resume.get("at_episode_boundary", False):
            _say(f"note: resuming from a checkpoint taken mid-episode ({frames} frames): "
                 "the episodes in flight restart, so the run will not match an uninterrupted one exactly.")
    cfg_dict = OmegaConf.to_container(cfg, resolve=True)
    warm = resume.get("warm_start") if resume is not None else None
    if resume is None and t.warm_start_from:
        # RL from an earlier run's actor (e.g. a warm start's frames-0 clone): a fine-tuning recipe can then be
        # compared on one and the same clone. Its warm-start record comes along (the frames it cost).
        actor_state, warm = warm_start_source(t.warm_start_from, cfg.method.name)
        actor.load_state_dict(actor_state)
        if t.get("warm_start_critic", False):
            # RL fine-tuning of an RL run: its critic fits this actor's values already; a fresh one (the default,
            # right for a clone, which has no critic worth keeping) needs many updates before its advantages help
            try:
                critic.load_state_dict(load_checkpoint(t.warm_start_from)["critic"])
            except (KeyError, RuntimeError) as err:
                raise TrainingError(f"train.warm_start_critic=true: the critic of {t.warm_start_from} does not fit "
                                    f"this run's critic (its inputs or sizes differ: {str(err).splitlines()[0]}); "
                                    "pass train.warm_start_critic=false") from None
        _say(f"warm start from {t.warm_start_from} ({warm['from_frames']:,} RL frames, "
             f"{int(warm.get('frames', 0)):,} warm-start frames{', with its critic' if t.get('warm_start_critic') else ''})")
    elif resume is None and t.warm_start:
        # DAgger from a classical teacher before RL (dobnet_trl/warm_start.py); its own env and seed, so the RL
        # phase below draws the same episodes as a run without it. Its frames are reported, not counted in
        # train.total_frames (the RL budget and its learning-rate schedule stay those of a plain run).
        _say(f"warm start: DAgger from {t.warm_start} ({t.warm_start_rounds} rounds of {num_envs} episodes)")
        progress = run_dir / WARM_START_PROGRESS
        result = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), stop=lambda: stop.signum is not None,
                            say=_say, progress=progress)
        warm = warm_record(cfg, result)
        if stop.signum is not None:  # a clone from part of the rounds is not the run asked for: no checkpoint
            message = warm_start_interrupted(stop.signum, result.rounds, int(t.warm_start_rounds), progress)
            _say(message)
            raise TrainingInterrupted(message, exit_code=128 + int(stop.signum), checkpoint=None)
        # The clone before any RL (frames 0): evaluable like any checkpoint, and a resume from it goes on with RL.
        # Taken before the collector exists, so the env's RNG state is the one its first reset will draw from.
        save_checkpoint(run_dir / f"checkpoint_{0:012d}.pt",
                        {**_run_state(cfg_dict, 0, 0, actor, critic, optimizer, env.base_env.get_rng_state(), True,
                                      [], warm), **_aid_states(readout, normalizer)})
        progress.unlink(missing_ok=True)  # the clone is written: its DAgger state (up to 1 GB) is not needed
    critic_only_updates = int(t.warm_start_critic_updates) if warm is not None else 0
    frames_per_batch = num_envs * int(t.frames_per_env)
    remaining = max(0, total_frames - frames)
    remaining = math.ceil(remaining / frames_per_batch) * frames_per_batch
    # seed_offset: resumed worker processes (collector=multi) must not replay the episodes they began with.
    collector = make_collector(cfg, env, actor, total_frames=remaining, seed_offset=updates) if remaining else None
    if resume is not None:
        torch.set_rng_state(resume["torch_rng"])  # after the collector's construction, as in the original run
    logger = make_logger(cfg, run_dir)
    every = checkpoint_interval(cfg, num_envs)
    recorder = next(tr for tr in env.transform if isinstance(tr, ResetRNGRecorder))
    h_keys = hidden_keys(cfg.method)
    _say(f"{cfg.method.name} on disturbance={cfg.disturbance.name}: {num_envs} envs x {t.frames_per_env} "
         f"steps per update, {total_frames:,} frames, collector={cfg.collector.name}, run dir {run_dir}{start_note}")

    def checkpoint(name: str, at_boundary: bool) -> Path:
        env_rng = None
        if cfg.collector.name == "single":
            # The collector resets the envs right after the last step of an episode: the state before that
            # reset is the one that redraws the same next episodes.
            env_rng = recorder.state_before_reset if at_boundary else env.base_env.get_rng_state()
        path = run_dir / name
        state = _run_state(cfg_dict, frames, updates, actor, critic, optimizer, env_rng, at_boundary, rewards, warm)
        try:
            save_checkpoint(path, {**state, **_aid_states(readout, normalizer)})
        except CheckpointWriteError as err:
            raise TrainingError(checkpoint_write_failed(err, cfg, run_dir, frames)) from None
        return path

    from tqdm import tqdm

    pbar = tqdm(total=total_frames, initial=frames, unit="frame", unit_scale=True, dynamic_ncols=True,
                disable=not bool(t.progress_bar), mininterval=1.0, smoothing=0.1)
    rewards = list(resume.get("recent_rewards", [])) if resume is not None else []
    last_reward = sum(rewards) / len(rewards) if rewards else float("nan")
    last_ckpt = None
    log_every = max(1, int(t.log_every_updates))
    schedule_lr = str(t.get("lr_schedule", "constant")) != "constant"
    learning_rate(cfg, 0)  # a bad train.lr_schedule fails here, before any frame
    t_last, frames_last = time.perf_counter(), frames
    t_start, frames_start = t_last, frames
    try:
        for data in collector or ():
            if schedule_lr:
                for group in optimizer.param_groups:
                    group["lr"] = learning_rate(cfg, frames) * group.get("lr_scale", 1.0)
            frames += data.numel()
            updates += 1
            try:
                data, loss_td, grad_norm = a2c_update(cfg, data, loss_module, optimizer, actor, critic, h_keys,
                                                         num_envs, critic_only=updates <= critic_only_updates)
            except NonFiniteError as err:
                raise TrainingError(f"{err} at {frames:,} frames (update {updates}); stopping. Last good checkpoint: "
                                    f"{last_ckpt or 'none written yet'}. Try a lower train.lr.") from None
            if cfg.collector.name != "single":
                collector.update_policy_weights_()

            done = data["next", "done"].squeeze(-1)
            if done.any():
                ep_reward = data["next", "episode_reward"][done].mean().item()
                distance = data["next", "observation"][..., :3].norm(dim=-1)[done].mean().item()
                rewards.append(ep_reward)
                rewards = rewards[-20:]
                last_reward = sum(rewards) / len(rewards)
                pbar.set_postfix(reward=f"{ep_reward:.1f}", dist=f"{distance:.3f}", refresh=False)
                if logger is not None:
                    logger.log_scalar("train/episode_reward", ep_reward, step=frames)
                    logger.log_scalar("train/final_distance", distance, step=frames)
            if logger is not None and updates % log_every == 0:
                now = time.perf_counter()
                fps = (frames - frames_last) / max(now - t_last, 1e-9)
                t_last, frames_last = now, frames
                logger.log_scalar("train/lr", optimizer.param_groups[-1]["lr"], step=frames)
                for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "loss_aux", "kl_approx"):
                    if key in loss_td.keys():  # no "loss_entropy" without an entropy bonus (entropy_coeff=0)
                        logger.log_scalar(f"train/{key}", loss_td[key].item(), step=frames)
                logger.log_scalar("train/grad_norm", grad_norm.item(), step=frames)
                logger.log_scalar("train/frames_per_s", fps, step=frames)
                logger.log_scalar("train/action_scale", data["scale"].mean().item(), step=frames)
            pbar.update(data.numel())
            if frames % every == 0 and frames < total_frames:
                last_ckpt = checkpoint(f"checkpoint_{frames:012d}.pt", at_boundary=True)
            if stop.signum is not None and frames < total_frames:
                break
        steps_per_episode = int(cfg.env.max_steps)
        if stop.signum is not None and frames < total_frames:
            _interrupt(stop.signum, cfg, run_dir, frames, at_boundary=(frames // num_envs) % steps_per_episode == 0,
                       checkpoint=checkpoint)
        last_ckpt = checkpoint(FINAL_NAME, at_boundary=(frames // num_envs) % steps_per_episode == 0)
    finally:
        pbar.close()
        if collector is not None:
            collector.shutdown()
        if logger is not None and cfg.logger.backend == "wandb":
            _finish_wandb(logger, sys.exc_info()[1])  # a multirun's next job must not log into this run
    fps = (frames - frames_start) / max(time.perf_counter() - t_start, 1e-9)
    _say(f"done: {frames:,} frames ({fps:,.0f} frames/s), mean episode reward {last_reward:.2f}; "
         f"checkpoint {last_ckpt}")
    return last_reward


def checkpoint_write_failed(err: Exception, cfg: DictConfig, folder: Path, frames: int,
                            resume_dir: Path | None = None) -> str:
    """The message of a checkpoint write into `folder` that failed at `frames`: why, the last good checkpoint, how
    to go on (resume_dir: the folder a resume names, a population's above its learner folders; default folder)."""
    good = _checkpoints(folder)
    last = f"the last good checkpoint is {good[-1]}" if good else "no earlier checkpoint of this run exists"
    again = (f"resume with: {resume_command(cfg, resume_dir or folder)}" if good else
             "start the run again with the same command")
    return f"{err} (at {frames:,} frames); {last}, which is kept as it was. Once the cause is fixed, {again}"


def _restore_aid(resume: dict, module: torch.nn.Module | None, key: str, option: str, off: str) -> None:
    """Load a training-only module's state (_aid_states) from the checkpoint being resumed; `option` is the config
    key that switches the module on, `off` its value that switches it off."""
    if module is None:
        return
    if key not in resume:
        raise TrainingError(f"{option} is on, but the checkpoint to resume was trained without it (no {key} state "
                            f"to continue): resume it with {option}={off}, or start a new run")
    module.load_state_dict(resume[key])


def _aid_states(readout: "DisturbanceReadout | None", normalizer: "ReturnNormalizer | None") -> dict:
    """The training-only modules a resume needs besides the networks: train.aux_disturbance_coeff's read-out and
    train.normalize_return's running statistics (absent when off)."""
    states = {}
    if readout is not None:
        states["disturbance_readout"] = readout.state_dict()
    if normalizer is not None:
        states["return_normalizer"] = normalizer.state_dict()
    return states


def _run_state(cfg_dict: dict, frames: int, updates: int, actor, critic, optimizer, env_rng, at_boundary: bool,
               rewards: list[float], warm: dict | None) -> dict:
    """What a training checkpoint holds (dobnet_trl.checkpoints reads it back); reward_mean: the mean of the
    recent episode rewards kept for it, NaN before the first episode ends."""
    return {
        "cfg": cfg_dict, "method": cfg_dict["method"]["name"], "frames": frames, "updates": updates,
        "actor": actor.state_dict(), "critic": critic.state_dict(), "optimizer": optimizer.state_dict(),
        "env_rng": env_rng, "torch_rng": torch.get_rng_state(), "at_episode_boundary": at_boundary,
        "reward_mean": sum(rewards) / len(rewards) if rewards else float("nan"), "recent_rewards": list(rewards),
        "warm_start": warm,
    }


# ---------------------------------------------------------------------------------------------------- signals
class _StopOnSignal:
    """SIGINT / SIGTERM during training only set a flag: the loop finishes the update in flight, writes a
    checkpoint and stops (an exception raised inside the collector or the optimizer step could leave either
    half-done). A second signal stops at once, without a checkpoint. Handlers can only be set from the main
    thread; elsewhere (a launcher's worker thread) the signals keep their default behaviour."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "_StopOnSignal":
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt  # the second one: the CLI prints one line and exits without a checkpoint
        self.signum = signum
        print(f"\n[train] {signal.Signals(signum).name} received: finishing the update in flight, then writing a "
              "checkpoint (send it again to stop at once, without one)", flush=True)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def resume_command(cfg: DictConfig, run_dir: Path) -> str:
    """The command that continues this run in its folder (the resumed run takes its config from the checkpoint)."""
    return f"python -m dobnet_trl.train +method={cfg.method.name} train.resume={shlex.quote(str(run_dir))}"


def _interrupt(signum: int, cfg: DictConfig, run_dir: Path, frames: int, at_boundary: bool, checkpoint) -> None:
    name = f"checkpoint_{frames:012d}.pt"
    # A periodic checkpoint of this very state may have just been written: keep it rather than rewrite it.
    path = run_dir / name if (run_dir / name).is_file() else checkpoint(name, at_boundary=at_boundary)
    where = "at an episode boundary" if at_boundary else "mid-episode: the episodes in flight restart on resume"
    message = (f"interrupted by {signal.Signals(signum).name} at {frames:,} frames; checkpoint {path} ({where}). "
               f"Resume with: {resume_command(cfg, run_dir)}")
    _say(message)
    raise TrainingInterrupted(message, exit_code=128 + int(signum), checkpoint=path)


def _finish_wandb(logger, error: BaseException | None) -> None:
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
        _say(f"wandb offline run {sync_dir.name}; upload it with: wandb sync {shlex.quote(str(sync_dir))}")


# ---------------------------------------------------------------------------------------------------- run folder
# Keys a resumed run may change: they extend the run or change how it is logged, checkpointed or threaded, not
# what it computes. Any other key given on the command line with a value unlike the checkpoint's is refused.
RESUME_MAY_CHANGE = ("train.total_frames", "train.resume", "train.run_dir", "train.overwrite", "train.progress_bar",
                     "train.log_every_updates", "train.checkpoint_every_frames", "logger", "threads")
RUN_LOG_NAME = "train.log"
HYDRA_SUBDIR = ".hydra"
_CHECKPOINT_RE = CHECKPOINT_RE

# The [train] lines go to the console (print) and, through this logger, to the run folder's train.log. It does not
# propagate: under hydra the root logger's console handler would print every line twice.
_RUN_LOG = logging.getLogger("dobnet_trl.train.run")
_RUN_LOG.propagate = False
_RUN_LOG.setLevel(logging.INFO)


def _say(message: str) -> None:
    print(f"[train] {message}", flush=True)
    _RUN_LOG.info(message)


class Run:
    """A started training run: the config that runs (for a resume: the checkpoint's, see resume_config), its
    folder, the checkpoint it resumes (or None) and the log file attached for it (close() detaches it)."""

    def __init__(self, cfg: DictConfig, run_dir: Path, resume: dict | None, start_note: str,
                 log_handler: logging.Handler | None, lock: "files.FileLock | None" = None):
        self.cfg, self.run_dir, self.resume, self.start_note = cfg, run_dir, resume, start_note
        self._log_handler, self._lock = log_handler, lock

    def close(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self._log_handler is not None:
            _RUN_LOG.removeHandler(self._log_handler)
            self._log_handler.close()
            self._log_handler = None


def start_run(cfg: DictConfig, population: bool = False) -> Run:
    """Everything before the first update that can refuse a run, in an order that writes nothing when it does:
    load the checkpoint to resume (clear errors naming the file), take its config (refusing conflicting
    overrides), choose the folder (a resume continues in the run's own folder unless told otherwise), refuse or
    set aside existing checkpoints, and only then create the folder, its train.log and its .hydra/ files. A
    failed start leaves no empty folder behind (hydra creates its run folder before train is called).

    population: a run of train.learners learners (dobnet_trl/population.py), whose checkpoints live in
    <run dir>/learner_k/; a resume then loads one checkpoint per learner (population.load_population_resume) and
    run.resume is {"cfg": the population's config, "frames", "learners": the K states, "paths": their files}."""
    hydra_dir = _hydra_output_dir()
    lock: files.FileLock | None = None
    created = False
    try:
        if population:
            from dobnet_trl.population import load_population_resume

            resume, resume_paths = load_population_resume(cfg)
        else:
            resume, resume_path = _load_resume(cfg)
            resume_paths = [resume_path] if resume_path is not None else []
        if resume is not None:
            cfg = resume_config(cfg, resume, resume_paths[0] if len(resume_paths) == 1 else
                                f"the learners' checkpoints {', '.join(map(str, resume_paths))}")
        torch.set_num_threads(resolve_threads(cfg))
        home = _resume_home(resume_paths, population)
        run_dir = _run_dir(cfg, home)
        if run_dir.exists() and not run_dir.is_dir():
            raise TrainingError(f"the run folder {run_dir} is a file, not a folder: choose another hydra.run.dir "
                                "(or train.run_dir)")
        # One writer per run folder: a second start (or resume) there while the first runs is refused, before
        # it looks at the folder's checkpoints (both would otherwise see none and write over each other).
        created = not run_dir.exists()
        lock = files.FileLock(run_dir / files.LOCK_NAME, f"run folder {run_dir}", say=_say)
        try:
            lock.acquire()
        except files.LockHeld as err:
            raise TrainingError(f"{err} (two trainings in one folder would overwrite each other's checkpoints)"
                                ) from None
        in_place = home is not None and _same_dir(home, run_dir)
        folders = _checkpoint_folders(cfg, run_dir, population)
        for folder in folders:
            _refuse_existing(folder, resume_paths[0] if resume_paths else None, in_place,
                             overwrite=bool(cfg.train.overwrite), home=run_dir)
        if resume is not None:
            _refuse_finished(cfg, resume, resume_paths)
        run_dir.mkdir(parents=True, exist_ok=True)
    except BaseException:
        try:
            if lock is not None:
                lock.release()
                if created:
                    _discard_if_empty(run_dir)
            _discard_if_empty(hydra_dir)
        except OSError:  # tidying up must not hide the reason the start failed
            pass
        raise
    if hydra_dir is not None and not _same_dir(hydra_dir, run_dir):
        _move_hydra_log(hydra_dir, run_dir)  # hydra's own log follows the run; its empty folder goes
        _discard_if_empty(hydra_dir)
    handler = logging.FileHandler(run_dir / RUN_LOG_NAME, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter("[%(asctime)s] %(message)s"))
    _RUN_LOG.addHandler(handler)
    run = Run(cfg, run_dir, resume, "", handler, lock)
    try:
        if in_place:
            run.start_note = f"; resuming {resume_paths[0].name} ({int(resume['frames']):,} frames) in place"
            for folder, path in zip(folders, resume_paths):
                _prepare_in_place_resume(cfg, folder, path, int(resume["frames"]))
        else:
            if bool(cfg.train.overwrite):
                for folder in dict.fromkeys([*folders, run_dir]):  # a population's .hydra/ is in run_dir
                    old = (_checkpoints(folder) + [p for p in [folder / HYDRA_SUBDIR] if p.is_dir()]
                           + [p for p in [folder / WARM_START_PROGRESS] if p.is_file()])
                    _set_aside(folder, old, "train.overwrite=true")
            if resume_paths:
                run.start_note = (f"; resuming {', '.join(map(str, resume_paths))} "
                                  f"({int(resume['frames']):,} frames)")
        remove_stale_checkpoint_temporaries(run_dir)
        _write_hydra_files(run_dir, cfg)
    except BaseException:
        run.close()
        raise
    return run


def _refuse_finished(cfg: DictConfig, resume: dict, paths: list[Path]) -> None:
    """A resume with nothing left to train (its frames >= train.total_frames) is refused: it used to rewrite the
    finished run's final.pt (a new file recording the lower budget), which a later extension then diverged from."""
    done, total = int(resume["frames"]), int(cfg.train.total_frames)
    if done >= total:
        names = ", ".join(map(str, paths))
        raise TrainingError(
            f"{names} already holds {done:,} frames and train.total_frames={total}: nothing to train, and the "
            f"finished run is left as it is. To train it further, pass train.total_frames above {done} "
            f"(e.g. train.total_frames={2 * done if done else 1})")


_hydra_output_dir = files.hydra_output_dir  # None outside a hydra app (dobnet_trl.config.compose)


def _hydra_run_dir_given() -> bool:
    """hydra.run.dir on the command line, or a multirun (each job has its own folder): a resume goes there."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return False
    if hc.mode == RunMode.MULTIRUN:
        return True
    return any(str(o).lstrip("+").split("=", 1)[0] == "hydra.run.dir" for o in hc.overrides.hydra)


_same_dir = files.same_path


def _run_dir(cfg: DictConfig, home: Path | None = None) -> Path:
    """train.run_dir, else (for a resume of a run folder's checkpoints, unless hydra.run.dir is given) the run's
    own folder `home`, else hydra's run folder (or runs/<timestamp> outside hydra). Does not create it."""
    if cfg.train.get("run_dir"):
        return Path(cfg.train.run_dir)
    if home is not None and not _hydra_run_dir_given():
        return home
    hydra_dir = _hydra_output_dir()
    if hydra_dir is not None:
        return hydra_dir
    return Path("runs") / time.strftime("%Y-%m-%d_%H-%M-%S")


def _resume_home(paths: list[Path], population: bool) -> Path | None:
    """The run folder a resume of `paths` continues in place: a checkpoint's own folder when this writer named
    it; for a population, the folder above learner_0/ ... learner_{K-1}/ when path k is in learner_k/. Else None."""
    if not paths or not all(_is_run_checkpoint(p) for p in paths):
        return None
    if not population:
        return paths[0].parent
    from dobnet_trl.population import LEARNER_DIR

    homes = {os.path.abspath(p.parent.parent) for p in paths}
    if len(homes) != 1 or any(p.parent.name != LEARNER_DIR.format(k) for k, p in enumerate(paths)):
        return None
    return paths[0].parent.parent


def _checkpoint_folders(cfg: DictConfig, run_dir: Path, population: bool) -> list[Path]:
    """Where the run writes its checkpoints: the run folder, or a population's learner_k/ folders in it."""
    if not population:
        return [run_dir]
    from dobnet_trl.population import LEARNER_DIR

    return [run_dir / LEARNER_DIR.format(k) for k in range(int(cfg.train.learners))]


def _is_run_checkpoint(path: Path) -> bool:
    """A checkpoint this writer names (final.pt, checkpoint_<frames>.pt): its folder is a run folder. Any other
    .pt (e.g. pretrained/NAME.pt) is not continued in place."""
    return is_run_checkpoint_name(path.name)


def _checkpoints(run_dir: Path) -> list[Path]:
    """The checkpoints this writer wrote in run_dir, in frame order, final.pt last."""
    periodic = sorted(p for p in run_dir.glob(CHECKPOINT_GLOB) if _CHECKPOINT_RE.fullmatch(p.name))
    return periodic + [p for p in [run_dir / FINAL_NAME] if p.is_file()]


def _refuse_existing(run_dir: Path, resume_path: Path | None, in_place: bool, overwrite: bool,
                     home: Path | None = None) -> None:
    """Refuse to write into run_dir when it holds another run's checkpoints. home: the folder a resume of that
    run names (a population's run folder when run_dir is one of its learner_k/ folders; default run_dir)."""
    existing = _checkpoints(run_dir) if run_dir.is_dir() else []
    if not existing or overwrite or in_place:
        return
    if resume_path is None:
        raise TrainingError(
            f"{run_dir} already holds checkpoints ({existing[-1].name}, ...): refusing to overwrite them. "
            f"Continue that run with train.resume={home or run_dir}, choose another hydra.run.dir, "
            "or pass train.overwrite=true (the old checkpoints are then moved to a replaced-<time>/ folder).")
    raise TrainingError(
        f"{run_dir} already holds checkpoints of another run ({existing[-1].name}, ...): refusing to resume "
        f"{resume_path} into it. Resume in the checkpoint's own folder (leave out hydra.run.dir / train.run_dir), "
        "choose an empty folder, or pass train.overwrite=true (the old checkpoints are then moved aside).")


def _set_aside(run_dir: Path, paths: list[Path], why: str) -> Path | None:
    """Move paths into a new run_dir/replaced-<time>/ (nothing is deleted) and say so in one line."""
    if not paths:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    backup, n = run_dir / f"replaced-{stamp}", 1
    while backup.exists():
        n += 1
        backup = run_dir / f"replaced-{stamp}-{n}"
    backup.mkdir()
    for path in paths:
        os.replace(path, backup / path.name)
    _say(f"{why}: moved {', '.join(p.name for p in paths)} to {backup}")
    return backup


def _prepare_in_place_resume(cfg: DictConfig, run_dir: Path, resume_path: Path, frames: int) -> None:
    """Checkpoints later than the one resumed belong to a future this run rewrites: set them aside. When a
    finished run is extended (train.total_frames above its frames), its final.pt becomes checkpoint_<frames>.pt,
    so the folder's latest checkpoint is right even if the extension stops before its first checkpoint."""
    later = []
    for path in _checkpoints(run_dir):
        if _same_dir(path, resume_path):
            continue
        match = _CHECKPOINT_RE.fullmatch(path.name)
        if match is None or int(match.group(1)) > frames:  # final.pt is never earlier than a periodic one
            later.append(path)
    _set_aside(run_dir, later, f"resuming {resume_path.name} ({frames:,} frames) in place")
    if resume_path.name == FINAL_NAME and int(cfg.train.total_frames) > frames:
        target = run_dir / f"checkpoint_{frames:012d}.pt"
        if target.exists():
            _set_aside(run_dir, [resume_path], "extending the run")
        else:
            os.replace(resume_path, target)
            _say(f"extending the run to {int(cfg.train.total_frames):,} frames: its final.pt ({frames:,} frames) "
                 f"is now {target.name}")


def _write_hydra_files(run_dir: Path, cfg: DictConfig) -> None:
    """.hydra/{config,overrides,hydra}.yaml, written here (conf/config.yaml sets hydra.output_subdir: null) only
    once the run folder checks passed: a refused run must not rewrite the record of the run beside its
    checkpoints. config.yaml is the config that runs (a resumed run's: the checkpoint's)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return
    if hc.output_subdir is not None:
        return  # hydra wrote them itself (hydra.output_subdir given on the command line)
    out = run_dir / HYDRA_SUBDIR
    out.mkdir(exist_ok=True)
    for name, content in (("config.yaml", cfg), ("overrides.yaml", hc.overrides.task),
                          ("hydra.yaml", HydraConfig.instance().cfg)):
        text = OmegaConf.to_yaml(content)
        write_atomic(out / name, lambda tmp, text=text: tmp.write_text(text, encoding="utf-8"))


def _move_hydra_log(hydra_dir: Path, run_dir: Path) -> None:
    """Point hydra's job log file handler (hydra_dir/<job>.log) at the same name in run_dir."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        if isinstance(handler, logging.FileHandler) and _same_dir(Path(handler.baseFilename).parent, hydra_dir):
            moved = logging.FileHandler(run_dir / Path(handler.baseFilename).name, mode="a", encoding="utf-8")
            moved.setFormatter(handler.formatter)
            moved.setLevel(handler.level)
            root.removeHandler(handler)
            handler.close()
            root.addHandler(moved)


_discard_if_empty = files.discard_if_empty


def _load_resume(cfg: DictConfig) -> tuple[dict | None, Path | None]:
    """The checkpoint train.resume names (a .pt, or a run folder: its final.pt, else its latest checkpoint)."""
    if not cfg.train.get("resume"):
        return None, None
    path = Path(cfg.train.resume)
    if not path.exists():
        raise TrainingError(f"train.resume={path}: no such file or folder (name a run folder or a checkpoint .pt)")
    if path.is_dir():
        try:
            path = latest_checkpoint(path)
        except FileNotFoundError:
            raise TrainingError(
                f"train.resume={path}: the folder holds no checkpoint (final.pt or {CHECKPOINT_GLOB}), so there is "
                "nothing to resume: a run stopped before its first checkpoint (train.checkpoint_every_frames) "
                f"starts again from frame 0 with the same command and hydra.run.dir={path}") from None
    state = load_checkpoint(path)
    if state.get("method") != cfg.method.name:
        raise TrainingError(f"train.resume checkpoint {path} is for method {state.get('method')!r}, "
                            f"not {cfg.method.name!r}")
    if not isinstance(state.get("cfg"), dict):
        raise CheckpointError(f"checkpoint {path} holds no training config: it cannot be resumed")
    return state, path


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    return flatten(tree, prefix)


def _under(key: str, prefixes) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def _given_keys(cfg: DictConfig) -> set[str]:
    """The keys this invocation sets: those named on a hydra command line (a group name stands for its whole
    section) plus those whose value differs from the defaults of the method (train(compose([...])) from Python,
    and presets, which set keys under other names)."""
    given: set[str] = set()
    try:
        from hydra.core.hydra_config import HydraConfig

        given.update(str(o).lstrip("+~").split("=", 1)[0] for o in HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        pass
    defaults = _flatten(OmegaConf.to_container(compose([f"+method={cfg.method.name}"]), resolve=True))
    missing = object()
    given.update(k for k, v in _flatten(OmegaConf.to_container(cfg, resolve=True)).items()
                 if defaults.get(k, missing) != v)
    return given


def _drop(tree: dict, dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    for part in parents:
        tree = tree.get(part)
        if not isinstance(tree, dict):
            return
    tree.pop(leaf, None)


def _overlay(base: dict, top: dict) -> dict:
    """top over base, recursively; a config-group section whose name differs is taken whole from top (another
    group option has other keys)."""
    out = dict(base)
    for key, value in top.items():
        below = base.get(key)
        if isinstance(value, dict) and isinstance(below, dict) and value.get("name") == below.get("name"):
            out[key] = _overlay(below, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resume_config(cfg: DictConfig, state: dict, path: Path | str = "the checkpoint") -> DictConfig:
    """The config a resumed run runs with: the checkpoint's, with the RESUME_MAY_CHANGE keys this invocation
    gives, and today's defaults for keys newer than the checkpoint. A key outside RESUME_MAY_CHANGE given with a
    value unlike the checkpoint's is refused (TrainingError listing them): silently keeping it would make the
    recorded config lie (an optimizer state restored with the old lr), and taking it would make a different run."""
    stored = state["cfg"]
    current = OmegaConf.to_container(cfg, resolve=True)
    given = _given_keys(cfg)
    old, new = _flatten(stored), _flatten(current)
    conflicts = [k for k in new if k in old and new[k] != old[k] and _under(k, given)
                 and not _under(k, RESUME_MAY_CHANGE)]
    if conflicts:
        # A changed group option (disturbance=small) differs in many keys: name the option, not each key.
        groups = {k[: -len(".name")] for k in conflicts if k.endswith(".name")}
        shown = [f"{k[: -len('.name')]}={new[k]} (checkpoint: {old[k]})" if k.endswith(".name") and k[:-5] in groups
                 else f"{k}={new[k]} (checkpoint: {old[k]})"
                 for k in conflicts if k.endswith(".name") or not _under(k, groups)]
        raise TrainingError(
            f"train.resume={cfg.train.resume}: these overrides conflict with the config of {path}: "
            f"{', '.join(shown)}. A resumed run keeps its checkpoint's config: drop them (the run continues with "
            f"the checkpoint's values) or start a new run. Keys that may change on resume: "
            f"{', '.join(RESUME_MAY_CHANGE)}.")
    kept = copy.deepcopy(stored)
    for key in RESUME_MAY_CHANGE:
        if any(_under(g, [key]) for g in given):
            _drop(kept, key)  # given now: this invocation's value
    resumed = OmegaConf.create(_overlay(current, kept))
    for key, meaning in ABSENT_MEANS.items():  # a key newer than the checkpoint: what its run did without it
        if key not in old and not _under(key, given):
            OmegaConf.update(resumed, key, meaning, force_add=True)
    return resumed


# Training options newer than some checkpoints: a checkpoint without the key trained without the option, so its
# resume goes on without it (should a default ever switch one on, it would otherwise change the run silently).
ABSENT_MEANS = {"train.distance_reward": 0.0, "train.disturbance_bias": 0.0, "train.aux_disturbance_coeff": 0.0,
                "train.normalize_return": False, "train.desired_kl": None, "train.warm_start_critic": False}


def _run_evaluation_instead(cfg: DictConfig) -> float:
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
        run_dir = _run_dir(cfg)
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_hydra_files(run_dir, cfg)
        ecfg.out = str(run_dir / "evaluation.json")
    print(f"[train] evaluation: {ecfg.get('episodes')} episodes, seed {ecfg.seed}, metrics -> {ecfg.out}")
    result = run_evaluation(ecfg)
    if isinstance(result, dict) and "return_mean" in result:
        return float(result["return_mean"])
    return float(result) if isinstance(result, (int, float)) else float("nan")


# ---------------------------------------------------------------------------------------------------- config checks
MAX_FRAMES = 1e13  # frames budgets above this are typos (1e30 once overflowed deep in the collector)


def validate_config(cfg: DictConfig) -> None:
    if "method" not in cfg or cfg.method is None:
        raise TrainingError(f"no method selected: pass +method=NAME with NAME one of: {', '.join(METHODS)}")
    if cfg.method.get("name") not in METHODS:
        raise TrainingError(unknown_method_message(cfg.method.get("name")))
    try:  # before any folder or file: a vehicle that cannot be simulated, named by its key
        check_vehicle_config(cfg.env)
    except ValueError as err:
        raise TrainingError(str(err)) from None
    for key in ("total_frames", "frames_per_env", "checkpoint_every_frames"):
        value = cfg.train.get(key)
        if value is None and key == "checkpoint_every_frames":
            continue
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise TrainingError(f"train.{key} must be a whole number of frames, got {value!r}") from None
        if not math.isfinite(number) or number != int(number) or number > MAX_FRAMES:
            raise TrainingError(f"train.{key} must be a whole number of frames up to {MAX_FRAMES:.0e} (about 50 "
                                f"years at 6,000 frames/s), got {value!r}")
    source = cfg.train.get("warm_start_from")
    if source and not Path(str(source)).exists():
        raise TrainingError(f"train.warm_start_from={source}: no such file or folder (name a checkpoint .pt or a "
                            "run folder)")
    if int(cfg.train.frames_per_env) < 1:
        raise TrainingError(f"train.frames_per_env must be >= 1, got {cfg.train.frames_per_env}")
    # 0 RL frames is a run of the warm start alone: its clone is the final.pt (resume it with more frames for RL)
    if int(cfg.train.total_frames) < (0 if cfg.train.get("warm_start") else 1):
        raise TrainingError(f"train.total_frames must be >= 1 without a warm start (0 RL frames is the default "
                            f"recipe's DAgger clone alone), got {cfg.train.total_frames}: pass train.total_frames=N "
                            "or a preset that trains from scratch (preset=ppo, a2c or paper)")
    if method_kind(cfg.method.name) == "learned":  # the others run an evaluation and log nothing
        check_logger(cfg)
    try:
        resolve_threads(cfg)
    except ValueError as err:
        raise TrainingError(str(err)) from None
    _check_rates(cfg.train)
    teacher = cfg.train.get("warm_start")
    # train.warm_start_from replaces the DAgger warm start (the default recipe has one): no teacher is run then
    if float(cfg.train.get("disturbance_bias", 0.0) or 0.0) and float(cfg.disturbance.get("bias", 0.0) or 0.0):
        raise TrainingError(f"train.disturbance_bias ({cfg.train.disturbance_bias}) and disturbance.bias "
                            f"({cfg.disturbance.bias}) both set the training push: pass one of them")
    if float(cfg.train.get("aux_disturbance_coeff", 0.0) or 0.0) > 0 and cfg.method.get("arch") != "dobnet":
        raise TrainingError(f"train.aux_disturbance_coeff fits DOB-Net's disturbance embedding; {cfg.method.name} "
                            "has none (dobnet_n3, dobnet_n64 have): pass train.aux_disturbance_coeff=0")
    if teacher is not None and not cfg.train.get("warm_start_from"):
        if str(teacher) not in TEACHERS:
            raise TrainingError(f"train.warm_start must be null or one of {', '.join(TEACHERS)} (a causal classical "
                                f"controller to clone), got {teacher!r}")


# The paper's learning rate is 7e-4; RMSprop and Adam move every weight by about lr per update whatever the
# gradient's size, so lr >= 1 moves each weight by more than its whole initial scale at every step (train.lr=1e8
# took the weights to 1e9): an error. Up to 1 a rate is only unusual: a warning outside [1e-6, 1e-2], where a run
# either learns nothing in its budget (1e-6 x ~10 k updates) or is 14x the paper's rate (a shipped model used 2.1e-3).
LR_ERROR_ABOVE = 1.0
LR_WARN_RANGE = (1e-6, 1e-2)


def learner_learning_rates(t: DictConfig) -> list:
    """train.lr as one value per learner (train.learners=K, issue 15): a number is every learner's rate; a list
    spreads sweep arms over the learners of one process (train.lr=[7e-4,2.1e-3]) and has K rates, or one for all.
    The values are returned unchecked (_check_rates checks each)."""
    lr, k = t.get("lr"), int(t.get("learners", 1))
    if not OmegaConf.is_list(lr):
        return [lr] * k
    rates = list(lr)
    if len(rates) == 1:
        return rates * k
    if k == 1:
        raise TrainingError(f"train.lr={rates} lists one rate per learner, but train.learners=1: give one number, "
                            f"train.learners={len(rates)} (one process), or a hydra sweep "
                            f"(-m train.lr={','.join(str(r) for r in rates)})")
    if len(rates) != k:
        raise TrainingError(f"train.lr has {len(rates)} rates for train.learners={k}: give {k} rates (one per "
                            "learner) or one")
    return rates


def _check_rates(t: DictConfig) -> None:
    """train.gamma in (0, 1] (a discount), train.gae_lambda in [0, 1], train.lr > 0 and at most LR_ERROR_ABOVE
    (each learner's rate, for a list: learner_learning_rates)."""
    def number(key: str, raw=None) -> float:
        raw = t.get(key) if raw is None else raw
        try:
            value = float(raw)
        except (TypeError, ValueError):
            raise TrainingError(f"train.{key} must be a number, got {raw!r}") from None
        if not math.isfinite(value):
            raise TrainingError(f"train.{key} must be finite, got {value}")
        return value

    gamma, lmbda = number("gamma"), number("gae_lambda")
    if not 0 < gamma <= 1:
        raise TrainingError(f"train.gamma must be in (0, 1] (a discount factor; the paper: 0.99), got {gamma}")
    if not 0 <= lmbda <= 1:
        raise TrainingError(f"train.gae_lambda must be in [0, 1] (1: the paper's k-step returns), got {lmbda}")
    for lr in dict.fromkeys(number("lr", raw) for raw in learner_learning_rates(t)):
        _check_lr(lr)
    for key in ("distance_reward", "aux_disturbance_coeff", "disturbance_bias"):
        if number(key, t.get(key, 0.0) or 0.0) < 0:
            raise TrainingError(f"train.{key} must be >= 0 (0: off), got {t.get(key)}")
    if not number("disturbance_bias", t.get("disturbance_bias", 0.0) or 0.0) <= 1:
        raise TrainingError(f"train.disturbance_bias must be in [0, 1] (a fraction of u_max), got {t.disturbance_bias}")
    if t.get("desired_kl") is not None:
        if not number("desired_kl") > 0:
            raise TrainingError(f"train.desired_kl must be null (off) or > 0 (e.g. 0.01), got {t.desired_kl}")
        if str(t.algorithm) != "ppo":
            raise TrainingError("train.desired_kl adapts the rate between PPO minibatches: it needs "
                                f"train.algorithm=ppo, got {t.algorithm!r}")
        if str(t.get("lr_schedule", "constant")) != "constant":
            raise TrainingError("train.desired_kl replaces the learning-rate schedule: pass "
                                f"train.lr_schedule=constant (got {t.lr_schedule!r})")


def _check_lr(lr: float) -> None:
    if lr <= 0:
        raise TrainingError(f"train.lr must be > 0 (the paper: 7e-4), got {lr}")
    if lr > LR_ERROR_ABOVE:
        raise TrainingError(f"train.lr={lr:g} is above {LR_ERROR_ABOVE:g}: RMSprop/Adam move every weight by about lr "
                            "per update, so the weights blow up (the paper: 7e-4)")
    if not LR_WARN_RANGE[0] <= lr <= LR_WARN_RANGE[1]:
        warnings.warn(f"train.lr={lr:g} is outside [{LR_WARN_RANGE[0]:g}, {LR_WARN_RANGE[1]:g}] (the paper: 7e-4): "
                      f"{'expect no learning within the budget' if lr < LR_WARN_RANGE[0] else 'expect instability'}",
                      stacklevel=4)  # the caller of validate_config


def check_overrides(overrides: list[str]) -> None:
    """Fail early, with the valid choices, on an unknown method or a misspelled key (hydra's own messages for a
    key say only 'not in struct')."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception:
        return  # hydra reports syntax errors itself
    base = None
    # Two passes: every method and group choice first (the key check composes the tree with them, which would fail
    # on an unknown one with hydra's traceback instead of this message), then the keys.
    key_overrides = []
    for ov in parsed:
        key = ov.key_or_group
        if key in ("hydra.run.dir", "hydra.sweep.dir") and not ov.is_sweep_override():
            folder = Path(str(ov.value()))
            blocker = files.file_in_the_way(folder)
            if blocker is not None:  # hydra would fail creating it, with a traceback (FileExistsError)
                raise TrainingError(f"{key}={folder}: {blocker} is a file, not a folder; choose another {key}")
            continue
        if key.startswith("hydra") or ov.package:
            continue
        if key == "method":
            values = [str(v) for v in _override_values(ov)]
            bad = [v for v in values if v not in METHODS]
            if bad:
                raise TrainingError(unknown_method_message(bad[0]))
            continue
        if key in ("env", "disturbance", "collector", "logger", "preset"):
            choices = group_choices(key)
            bad = [str(v) for v in _override_values(ov) if str(v) not in choices]
            if bad:
                raise TrainingError(f"unknown {key} {bad[0]!r}; valid choices: {', '.join(choices)}")
            continue
        key_overrides.append(ov)
    for ov in key_overrides:
        key = ov.key_or_group
        if ov.is_add() or ov.is_force_add() or ov.is_delete():
            continue
        if base is None:  # the tree these keys live in: defaults + the (non-sweep) group choices given
            groups = ("method", "env", "disturbance", "collector", "logger", "preset")
            base = compose([o.input_line for o in parsed
                            if o.key_or_group in groups and not o.is_sweep_override() and o.input_line])
        parent_key, _, leaf = key.rpartition(".")
        parent = OmegaConf.select(base, parent_key) if parent_key else base
        if parent is None or not isinstance(parent, DictConfig):
            top = [k for k in base.keys()]
            raise TrainingError(f"unknown config key {key!r}: {parent_key!r} is not a config section; "
                                f"sections and keys: {', '.join(top)}")
        if leaf not in parent.keys():  # keys(), not `in`: a required ??? value counts as absent for `in`
            valid = [str(k) for k in parent.keys()]
            hint = difflib.get_close_matches(leaf, valid, n=1)
            where = f" of {parent_key}" if parent_key else ""
            did_you_mean = f" (did you mean {'.'.join(filter(None, [parent_key, hint[0]]))!r}?)" if hint else ""
            raise TrainingError(f"unknown config key {key!r}{did_you_mean}; valid keys{where}: {', '.join(valid)} "
                                "(prefix with + to add a new key)")


def _override_values(ov) -> list:
    if ov.is_sweep_override():
        try:
            return list(ov.sweep_string_iterator())
        except Exception:
            return []
    value = ov.value()
    return value if isinstance(value, list) else [value]


# ---------------------------------------------------------------------------------------------------- CLI
def _hydra_main():
    import hydra

    @hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
    def main(cfg: DictConfig) -> float:
        try:
            return train(cfg)
        except TrainingInterrupted as err:  # already said (one line, with the resume command): no traceback
            raise SystemExit(err.exit_code) from None
        except TrainingError as err:  # a refused config or run folder: the message names the problem; hydra
            # would print a traceback of our own raise before it. A sweep's job re-raises: its launcher (joblib,
            # submitit) reports a job's exception, where a SystemExit would take down the worker
            from hydra.core.hydra_config import HydraConfig
            from hydra.types import RunMode

            if HydraConfig.get().mode == RunMode.MULTIRUN:
                raise
            print(f"error: {err}", file=sys.stderr)
            raise SystemExit(1) from None

    return main


def cli(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    overrides = [a for a in argv if not a.startswith("-") and "=" in a]
    try:
        check_overrides(overrides)
    except TrainingError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    try:
        _hydra_main()()
    except TrainingError as err:  # raised outside the job (main prints and exits for those inside)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:  # before training started, or a second Ctrl-C: no checkpoint, no traceback
        print("[train] interrupted: stopped at once, no checkpoint written by this stop", file=sys.stderr)
        sys.exit(128 + signal.SIGINT)


if __name__ == "__main__":
    cli()
