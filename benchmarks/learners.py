"""The project's update as the benchmarks time it: one ordinary learner (ProjectA2C) or K in one process
(PopulationBench), each one collected batch then training.update.rl_update per `.update()`."""

from __future__ import annotations

from typing import Any

import torch

from dobnet_trl.checkpoints import make_method_env, make_models
from dobnet_trl.models.networks import hidden_keys
from dobnet_trl.training.builders import make_collector, make_loss, make_optimizer
from dobnet_trl.training.learner import Learner
from dobnet_trl.training.population import Population
from dobnet_trl.training.update import rl_update


class ProjectA2C:
    """The project's own update: the training loop's builders (make_method_env, make_models, make_loss,
    make_optimizer, make_collector), then per update one collected batch and training.update.rl_update (the
    training loop's own body) and the episode-reward read the loop does."""

    def __init__(self, cfg: Any, num_envs: int, seed: int = 0):
        self.cfg = cfg
        torch.manual_seed(seed)
        self.env = make_method_env(cfg, num_envs=num_envs, seed=seed)
        self.actor, self.critic = make_models(cfg, self.env)
        self.loss_module = make_loss(cfg, self.actor, self.critic)
        self.optimizer = make_optimizer(cfg, self.loss_module)
        self.num_envs = num_envs
        self.h_keys = hidden_keys(cfg.method)
        frames = num_envs * int(cfg.train.frames_per_env)
        self.collector = make_collector(cfg, self.env, self.actor, total_frames=frames * 10**9)
        self.iterator = iter(self.collector)
        self.last_reward = float("nan")

    def update(self):
        # a Learner per update: the loss and optimizer stay attributes a variant may swap (speed_ablation)
        learner = Learner(self.cfg, self.actor, self.critic, self.loss_module, self.optimizer, self.num_envs,
                          self.h_keys, env=self.env)
        data, loss_td, _ = rl_update(self.cfg, next(self.iterator), learner)
        done = data["next", "done"].squeeze(-1)
        if done.any():  # as the training loop logs the finished episodes' return
            self.last_reward = data["next", "episode_reward"][done].mean().item()
        return loss_td

    def close(self):
        self.collector.shutdown()


class PopulationBench:
    """The population's loop body: one collected batch of K x N vehicles, then Population.update (rl_update)."""

    def __init__(self, cfg, num_learners: int, num_envs: int, seed: int = 0):
        torch.manual_seed(seed)
        self.pop = Population(cfg, num_learners, [seed + k for k in range(num_learners)], num_envs=num_envs,
                              env_seed=seed)
        self.collector = self.pop.collector(total_frames=self.pop.frames_per_batch * 10**9)
        self.iterator = iter(self.collector)

    def update(self) -> None:
        self.pop.update(next(self.iterator))

    def close(self) -> None:
        self.collector.shutdown()
