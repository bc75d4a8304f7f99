"""K learners of one method in one process (issue 15, train.learners=K): the Population object, its networks
stacked (training.stacked) so that one call evaluates all K, and what the training loop (training.loop) and the
update (update.rl_update) ask of it: the same questions training.learner.Learner answers for one learner.

Learner k is an ordinary run's equal: its own weights, optimizer state, seed, env.num_envs vehicles, total_frames,
advantage normalisation, PPO minibatches (from its own generator) and gradient clipping; its checkpoints, in
<run dir>/learner_k/, are ordinary ones (evaluate and export read them).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Callable, Iterator, Sequence

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.modules import ProbabilisticActor

from dobnet_trl.checkpoints import LEARNER_DIR, ResetRNGRecorder, make_method_env, make_models
from dobnet_trl.models.networks import hidden_keys, make_actor_critic
from dobnet_trl.training.builders import fast_optimizer, make_loss, make_optimizer
from dobnet_trl.training.checks import learner_learning_rates, learner_seeds
from dobnet_trl.training.console import say
from dobnet_trl.training.stacked import (PopulationNet, PopulationPolicy, learner_slice, make_population,
                                         parameter_pairs, unstack)
from dobnet_trl.training.update import (NonFiniteError, clip_learner_gradients, clip_per_learner, learner_means,
                                        rl_update, scaled_step)
from dobnet_trl.training.warm_start import (ScalarLog, WarmStartResult, cloning_errors, dagger, set_log_std,
                                            warm_start_source)


def make_population_loss(cfg, actor: ProbabilisticActor, critic: PopulationNet):
    """train.make_loss over the population networks (ClipPPOLoss or A2CLoss as configured), unreduced: the
    update averages each learner's own terms (`learner_means`), so that the summed loss's gradient for learner
    k is exactly its ordinary run's (one mean over all K learners would be the same only up to a factor K, and
    not at all with unequal minibatches)."""
    loss = make_loss(cfg, actor, critic, training_aids=False)
    loss.reduction = "none"
    return loss


def population_cloning_step(actor: ProbabilisticActor, optimizer: torch.optim.Optimizer, batch: TensorDictBase,
                            u_max: torch.Tensor, max_grad_norm: float, num_learners: int,
                            stage: str = "step") -> list[float]:
    """warm_start.cloning_step for K learners: `batch` is [K * minibatch, T], learner k's episodes in block k.
    Each learner's loss is the mean over its own block and the update sums them, so learner k's gradient is the
    one cloning_step computes on its block; each is clipped by its own norm. Returns the K losses."""
    errors = cloning_errors(actor, batch, u_max)
    losses = errors.reshape(num_learners, -1).mean(1)
    if not bool(torch.isfinite(losses).all()):
        bad = [k for k, v in enumerate(losses.tolist()) if not math.isfinite(v)]
        raise FloatingPointError(f"non-finite behaviour-cloning loss in warm-start {stage} (learners {bad})")
    optimizer.zero_grad(set_to_none=True)
    losses.sum().backward()
    clip_per_learner(list(actor.parameters()), num_learners, max_grad_norm)
    optimizer.step()
    return losses.tolist()


def learner_config(cfg, seed: int, lr: float) -> dict:
    """The config of the ordinary run a learner is the equal of (what its checkpoints store): its seed and rate."""
    out = OmegaConf.to_container(cfg, resolve=True)
    out["seed"] = int(seed)
    out["train"].update(learners=1, learners_seeds=None, lr=float(lr))
    return out


class Population:
    """K learners of cfg.method in one process: one env of K x num_envs vehicles, the K ordinary (actor, critic)
    pairs they started from (kept as templates for `unstack` into per-learner checkpoints), the population
    networks, loss, optimizer and per-learner minibatch generators.

    Learner k's initial weights are those of an ordinary run with `seed=seeds[k]`: the same torch.manual_seed
    and the same construction order as training.learner.Learner.build (make_method_env builds one actor for its
    primers, then
    make_models). Its learning rate is `lrs[k]` (default: train.lr, a number or a list of K rates or of one):
    `self.cfg` is cfg with train.lr = lrs[0], the optimizer's rate, and the others scale its steps."""

    def __init__(self, cfg, num_learners: int, seeds: Sequence[int], num_envs: int | None = None,
                 env_seed: int | None = None, lrs: Sequence[float] | None = None):
        if len(seeds) != num_learners:
            raise ValueError(f"{num_learners} learners need {num_learners} seeds, got {list(seeds)}")
        if lrs is None:
            lrs = list(cfg.train.lr) if OmegaConf.is_list(cfg.train.lr) else [cfg.train.lr]
        lrs = [float(r) for r in lrs] * (num_learners if len(lrs) == 1 else 1)
        if len(lrs) != num_learners:
            raise ValueError(f"{num_learners} learners need {num_learners} learning rates (or one), got {lrs}")
        self.lrs = lrs
        # relative to learner 0's rate (a factor of exactly 1 for learners at that rate); None: all at one rate
        self.lr_factors = None if len(set(lrs)) == 1 else torch.tensor([r / lrs[0] for r in lrs])
        cfg = copy.deepcopy(cfg)
        cfg.train.lr = lrs[0]
        self.cfg = cfg
        self.num_learners = int(num_learners)
        self.num_envs = int(num_envs if num_envs is not None else cfg.env.num_envs)
        self.seeds = [int(s) for s in seeds]
        self.env = make_method_env(cfg, num_envs=self.num_learners * self.num_envs,
                            seed=int(cfg.seed) if env_seed is None else int(env_seed))
        self.singles = []
        for s in self.seeds:
            torch.manual_seed(s)
            make_actor_critic(cfg.method, self.env, obs_scale=cfg.train.obs_scale)  # make_env's primer actor
            self.singles.append(make_models(cfg, self.env))
        self.actor, self.critic = make_population([a for a, _ in self.singles], [c for _, c in self.singles],
                                                  self.env.action_spec)
        self.loss = make_population_loss(cfg, self.actor, self.critic)
        self.optimizer = fast_optimizer(make_optimizer(cfg, self.loss))
        self.h_keys = hidden_keys(cfg.method)
        self.generators = [torch.Generator().manual_seed(s) for s in self.seeds]
        self.return_normalizer = None  # the population refuses train.normalize_return (config.population_unsupported)
        self.recent: list[list[float]] = [[] for _ in range(self.num_learners)]  # each learner's last 20 returns
        self.warms: list[dict | None] = [None] * self.num_learners  # each learner's warm-start record
        self.folders: list[Path] = []  # learner_k/ of the run folder (build)
        # what learner k's checkpoints record: the ordinary run it equals, and the population's own seed
        self.configs = [learner_config(self.cfg, s, lr) for s, lr in zip(self.seeds, self.lrs)]
        self.run_seed = int(cfg.seed)
        self.recorder = next(tr for tr in self.env.transform if isinstance(tr, ResetRNGRecorder))

    @classmethod
    def build(cls, cfg: DictConfig, run_dir: Path, resume: dict | None = None) -> "Population":
        """The run's population: train.learners learners (seeds learner_seeds, rates learner_learning_rates), their
        checkpoint folders learner_k/ in run_dir (start_run refused taken ones)."""
        seeds = learner_seeds(cfg)
        lrs = [float(r) for r in learner_learning_rates(cfg.train)]
        env_seed = int(cfg.seed)
        if resume is not None and not resume["exact"]:
            # no shared env state to continue: seed it anew, but not with the seed whose episodes it began with
            env_seed += int(resume["learners"][0]["updates"])
        folders = [Path(run_dir) / LEARNER_DIR.format(k) for k in range(len(seeds))]
        for folder in folders:
            folder.mkdir(parents=True, exist_ok=True)
        pop = cls(cfg, len(seeds), seeds, num_envs=int(cfg.env.num_envs), env_seed=env_seed, lrs=lrs)
        pop.folders = folders
        return pop

    @property
    def count(self) -> int:
        return self.num_learners

    @property
    def frames_per_batch(self) -> int:
        return self.num_learners * self.num_envs * int(self.cfg.train.frames_per_env)

    def collector(self, total_frames: int, seed_offset: int = 0):
        """One TorchRL Collector over the whole population env (K x num_envs vehicles; one process, so no worker
        seeds to offset)."""
        from torchrl.collectors import Collector

        return Collector(self.env, PopulationPolicy(self.actor), frames_per_batch=self.frames_per_batch,
                         total_frames=total_frames, device=self.env.device, track_traj_ids=False)

    def update(self, data: TensorDictBase, critic_only: bool = False
               ) -> tuple[TensorDictBase, dict[str, torch.Tensor], torch.Tensor]:
        """rl_update of all K learners, each as its own ordinary run: (data, {term: [K] loss of the last step},
        [K] gradient norm, the mean over the steps)."""
        return rl_update(self.cfg, data, self, critic_only=critic_only)

    # ------------------------------------------------------------------------------------------------ update
    def normalize_advantages(self, data: TensorDictBase) -> None:
        """Each learner standardises its own advantages, as its ordinary run would."""
        k_count, adv = self.num_learners, data["advantage"]
        flat = adv.reshape(k_count, -1)
        mean, std = flat.mean(1), flat.std(1).clamp_min(1e-8)
        shape = (k_count, -1) + (1,) * (adv.ndim - 1)
        data.set("advantage", ((adv.reshape(k_count, self.num_envs, *adv.shape[1:]) - mean.view(shape))
                               / std.view(shape)).reshape(adv.shape))

    def minibatches(self, count: int) -> list[torch.Tensor]:
        """PPO's minibatches: num_envs / count of each learner's envs, drawn from each learner's own generator (the
        same permutations as an ordinary run whose global RNG has that state)."""
        offsets = (torch.arange(self.num_learners) * self.num_envs).unsqueeze(1)
        # K small randperms (one per learner's generator): index bookkeeping, not network work
        perms = torch.stack([torch.randperm(self.num_envs, generator=g) for g in self.generators]) + offsets
        return [idx.reshape(-1) for idx in perms.tensor_split(count, dim=1)]

    def loss_of(self, loss_td: TensorDictBase, terms: Sequence[str]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """[K] each learner's loss (the sum of its mean terms) and {term: [K]}: the unreduced loss averaged per
        learner, so that learner k's gradient is exactly its ordinary run's."""
        means = learner_means(loss_td, self.num_learners, terms)
        return torch.stack(list(means.values())).sum(0), means

    def check_finite(self, value: torch.Tensor, what: str) -> None:
        if not torch.isfinite(value).all():
            bad = torch.nonzero(~torch.isfinite(value)).flatten().tolist()
            raise NonFiniteError(f"non-finite {what} of learner(s) {bad}")

    def clip_gradients(self) -> torch.Tensor:
        return clip_learner_gradients(self.cfg, self.actor, self.critic, self.num_learners)

    def step(self) -> None:
        # Adam / RMSprop are elementwise: one over stacked parameters is K independent ones
        scaled_step(self.optimizer, self.lr_factors)

    # ------------------------------------------------------------------------------------------------ warm start
    def warm_start(self, stop=lambda: False, say=print, progress: Path | None = None,
                   log: ScalarLog | None = None) -> list[WarmStartResult]:
        """The DAgger warm start (train.warm_start) of all K learners at once (warm_start.dagger): one env of K x
        num_envs vehicles and one teacher for them all, each learner taught on its own rows with its own teacher
        rows, minibatches and clipping. Adam over the stacked actor equals K Adams (elementwise), as in RL."""
        t = self.cfg.train
        optimizer = fast_optimizer(torch.optim.Adam(self.actor.parameters(), lr=float(t.warm_start_lr)))
        max_norm = float(t.warm_start_max_grad_norm)

        def step(batch: TensorDictBase, u_max: torch.Tensor, stage: str) -> list[float]:
            return population_cloning_step(self.actor, optimizer, batch, u_max, max_norm, self.num_learners, stage)

        cfg = copy.deepcopy(self.cfg)
        cfg.env.num_envs = self.num_envs
        return dagger(cfg, self.actor, PopulationPolicy(self.actor), optimizer, step, self.seeds,
                      lambda **kw: make_method_env(cfg, **kw), stop, say, progress, log=log)

    def learner(self, k: int) -> tuple:
        """Learner k as an ordinary (actor, critic) pair (its template modules, overwritten with its weights)."""
        return unstack(self.actor, self.critic, k, *self.singles[k])

    @torch.no_grad()
    def load_learner(self, k: int, actor_state: dict | None = None, critic_state: dict | None = None) -> None:
        """Overwrite learner k's actor and/or critic weights with ordinary state dicts (the rest stays)."""
        actor, critic = self.learner(k)  # the templates first take the learner's current weights
        if actor_state is not None:
            actor.load_state_dict(actor_state)
        if critic_state is not None:
            critic.load_state_dict(critic_state)
        for stacked, single, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            stacked[k].copy_(single.t() if transposed else single)

    def learner_optimizer_state(self, k: int) -> dict:
        """Learner k's slice of the optimizer state as the state_dict of train.make_optimizer over its ordinary
        loss (the layout an ordinary checkpoint stores; Adam / RMSprop state is elementwise, so the slice is
        exactly that learner's state)."""
        actor, critic = self.singles[k]
        single = make_optimizer(self.cfg, make_loss(self.cfg, actor, critic))
        index = {id(p): i for i, p in enumerate(p for g in single.param_groups for p in g["params"])}
        state = {}
        for stacked, param, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            entry = self.optimizer.state.get(stacked)
            if entry:
                state[index[id(param)]] = {
                    key: (learner_slice(v, k, transposed).clone() if torch.is_tensor(v) and v.shape == stacked.shape
                          else v.clone() if torch.is_tensor(v) else v)
                    for key, v in entry.items()}
        out = single.state_dict()
        out["state"] = state
        factor = 1.0 if self.lr_factors is None else float(self.lr_factors[k])
        for group, pop_group in zip(out["param_groups"], self.optimizer.param_groups):
            group["lr"] = pop_group["lr"] * factor  # the schedule's current rate, the learner's own
        return out

    @torch.no_grad()
    def load_learner_optimizer_state(self, k: int, state_dict: dict) -> None:
        """The inverse of learner_optimizer_state: write an ordinary optimizer state_dict (learner k's) into the
        population optimizer's slices of learner k. Per-parameter tensors go to the learner's slice; the rest (the
        step count) is one value for the whole optimizer, equal for learners resumed at the same update."""
        actor, critic = self.singles[k]
        single = make_optimizer(self.cfg, make_loss(self.cfg, actor, critic))
        index = {id(p): i for i, p in enumerate(p for g in single.param_groups for p in g["params"])}
        saved = {int(i): entry for i, entry in state_dict["state"].items()}
        for stacked, param, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            entry = saved.get(index[id(param)])
            if not entry:
                continue
            target = self.optimizer.state[stacked]
            for key, value in entry.items():
                if torch.is_tensor(value) and value.shape == param.shape:
                    if key not in target:
                        target[key] = torch.zeros_like(stacked)
                    learner_slice(target[key], k, transposed).copy_(value)
                else:
                    target[key] = value.clone() if torch.is_tensor(value) else value
        if k == 0:  # the optimizer runs at learner 0's rate (the others scale its steps): take its current rate
            for pop_group, group in zip(self.optimizer.param_groups, state_dict["param_groups"]):
                pop_group["lr"] = float(group["lr"])

    # ------------------------------------------------------------------------------------------------ the loop
    def restore(self, resume: dict) -> tuple[int, int]:
        """Continue from the K checkpoints of resume.load_population_resume; returns (frames, updates)."""
        frames, updates = int(resume["frames"]), int(resume["learners"][0]["updates"])
        if not resume["exact"]:
            say("note: these checkpoints hold no shared env state to continue (they are not one population's "
                "learners in order, or were written before populations recorded it): the resumed run draws other "
                "episodes than an uninterrupted one would, from the same distribution")
        elif not resume["learners"][0].get("at_episode_boundary", False):
            say(f"note: resuming from checkpoints taken mid-episode ({frames:,} frames): the episodes in flight "
                "restart, so the run will not match an uninterrupted one exactly.")
        for k, state in enumerate(resume["learners"]):
            self.load_learner(k, actor_state=state["actor"], critic_state=state["critic"])
            self.load_learner_optimizer_state(k, state["optimizer"])
            generator = (state.get("population") or {}).get("generator")
            if resume["exact"] and generator is not None:
                self.generators[k].set_state(generator)
            self.recent[k] = list(state.get("recent_rewards", []))
        # each learner keeps its own warm-start record (K clones of K seeds each have their own DAgger history)
        self.warms = [state.get("warm_start") for state in resume["learners"]]
        if resume["exact"]:
            self.env.base_env.set_rng_state((resume["learners"][0].get("population") or {})["env_rng"])
        return frames, updates

    def start_from(self, source: str) -> None:
        """train.warm_start_from for every learner: the seeds then differ in the critics, the minibatches and the
        episodes only (a fine-tuning recipe over seeds from one clone)."""
        actor_state, warm = warm_start_source(source, self.cfg.method.name)
        for k in range(self.num_learners):
            self.load_learner(k, actor_state=actor_state)
        if self.cfg.train.get("warm_start_from_log_std") is not None:  # the source's exploration noise replaced
            set_log_std(self.actor, float(self.cfg.train.warm_start_from_log_std))
        self.warms = [warm] * self.num_learners  # the one actor every learner started from
        say(f"warm start of all {self.num_learners} learners from {source} ({warm['from_frames']:,} RL frames)")

    def dagger(self, stop: Callable[[], bool], progress: Path, log: ScalarLog | None = None
               ) -> list[WarmStartResult]:
        """DAgger for all K learners in one process (warm_start): one env and one teacher for them all."""
        t = self.cfg.train
        say(f"warm start: DAgger from {t.warm_start} for {self.num_learners} learners ({t.warm_start_rounds} rounds "
            f"of {self.num_envs} episodes each)")
        return self.warm_start(stop=stop, say=say, progress=progress, log=log)

    def start_anchor(self) -> None:
        """No anchor: check_population_config refuses train.anchor_coeff > 0 (config.population_unsupported)."""

    def seed_collection(self) -> None:
        torch.manual_seed(self.run_seed)  # the collection's draws (one global RNG for the whole population env)

    def describe(self, run_dir: Path, start_note: str) -> str:
        cfg, t, lrs = self.cfg, self.cfg.train, self.lrs
        rates = f"train.lr {lrs[0]:g}" if len(set(lrs)) == 1 else f"train.lr {', '.join(f'{r:g}' for r in lrs)}"
        return (f"{cfg.method.name} on disturbance={cfg.disturbance.name}: {self.num_learners} learners (seeds "
                f"{self.seeds}; {rates}) x {self.num_envs} envs x {t.frames_per_env} steps per update, "
                f"{int(t.total_frames):,} frames each, run dir {run_dir}{start_note}")

    def env_rng(self, at_boundary: bool, clone: bool = False) -> torch.Tensor:
        """The shared env's RNG state: at an episode boundary the one before the collector's reset (which redraws
        the next episodes); before the first reset (a clone's checkpoint at 0 frames) the one that reset draws from."""
        before = self.recorder.state_before_reset
        return before if at_boundary and before is not None else self.env.base_env.get_rng_state()

    def checkpoint_states(self, name: str, frames: int, updates: int, at_boundary: bool, clone: bool = False
                          ) -> Iterator[tuple[Path, dict]]:
        """(path, state) of each learner's ordinary checkpoint `name`, one at a time."""
        env_rng = self.env_rng(at_boundary, clone)
        for k in range(self.num_learners):
            actor, critic = self.learner(k)
            rewards = self.recent[k]
            yield self.folders[k] / name, {
                "cfg": self.configs[k], "method": self.cfg.method.name, "frames": frames, "updates": updates,
                "actor": actor.state_dict(), "critic": critic.state_dict(),
                "optimizer": self.learner_optimizer_state(k),
                # the population's env and RNG are shared: no state that would replay this learner's episodes
                "env_rng": None, "torch_rng": torch.get_rng_state(), "at_episode_boundary": at_boundary,
                "reward_mean": sum(rewards) / len(rewards) if rewards else float("nan"),
                "recent_rewards": list(rewards), "warm_start": self.warms[k],
                # what a population resume restores (load_population_resume): the shared env's RNG state, the
                # population's seed and this learner's minibatch generator
                "population": {"learners": self.num_learners, "learner": k, "seeds": self.seeds, "lrs": self.lrs,
                               "seed": self.run_seed, "env_rng": env_rng, "generator": self.generators[k].get_state()},
            }

    def episodes(self, data: TensorDictBase) -> list[tuple[int, float, float]]:
        """(learner, mean return, mean final distance) over the episodes that ended in the batch, per learner."""
        k_count = self.num_learners
        done = data["next", "done"].reshape(k_count, -1)
        if not done.any():
            return []
        ended = done.sum(1)
        returns = (data["next", "episode_reward"].reshape(k_count, -1) * done).sum(1) / ended.clamp_min(1)
        distance = data["next", "observation"][..., :3].norm(dim=-1).reshape(k_count, -1)
        distance = (distance * done).sum(1) / ended.clamp_min(1)
        return [(k, r, d) for k, (n, r, d) in enumerate(zip(ended.tolist(), returns.tolist(), distance.tolist()))
                if n]

    def update_scalars(self, losses: dict[str, torch.Tensor], grad_norm: torch.Tensor, data: TensorDictBase
                       ) -> list[tuple[str, float]]:
        values = {key: v.tolist() for key, v in losses.items()}
        values["grad_norm"] = grad_norm.tolist()
        return [(f"{self.scalar_prefix(k)}train/{key}", v[k]) for k in range(self.num_learners)
                for key, v in values.items()]

    def scalar_prefix(self, k: int) -> str:
        return f"{LEARNER_DIR.format(k)}/"

    def frames_text(self, frames: int) -> str:
        return f"{self.num_learners} learners x {frames:,} frames"

    def checkpoint_note(self, paths: list[Path]) -> str:
        return f"checkpoints {paths[0].parent.parent}/learner_*/{paths[0].name}"
