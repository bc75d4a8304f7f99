"""One ordinary learner (train.learners=1): the method's actor and critic, their loss and optimizer, and the
training-only aids; what the training loop (training.loop) and the update (update.rl_update) ask of it. A
population (training.population.Population) answers the same questions for K stacked learners."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator, Sequence

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torch import nn

from dobnet_trl.checkpoints import ResetRNGRecorder, TrainingError, load_checkpoint, make_method_env, make_models
from dobnet_trl.models.networks import hidden_keys
from dobnet_trl.training.aids import aid_states, restore_aid
from dobnet_trl.training.anchor import ImitationAnchor, make_anchor
from dobnet_trl.training.builders import make_collector, make_loss, make_optimizer
from dobnet_trl.training.console import say
from dobnet_trl.training.update import NonFiniteError, clip_gradients
from dobnet_trl.training.warm_start import ScalarLog, WarmStartResult, set_log_std, warm_start, warm_start_source


class Learner:
    """One learner of cfg.method on `num_envs` envs (rl_update's Learners with count 1). `build` makes it as the
    training loop does; tests and benchmarks wrap modules they built themselves (env None: no collection)."""

    count = 1

    def __init__(self, cfg: DictConfig, actor, critic, loss: nn.Module, optimizer: torch.optim.Optimizer,
                 num_envs: int, h_keys: Sequence[str] | None = None, env=None):
        self.cfg, self.actor, self.critic, self.loss, self.optimizer = cfg, actor, critic, loss, optimizer
        self.num_envs = int(num_envs)
        self.h_keys = list(hidden_keys(cfg.method) if h_keys is None else h_keys)
        self.env = env
        self.readout = getattr(loss, "disturbance_readout", None)
        self.return_normalizer = getattr(loss, "return_normalizer", None)
        self.anchor: ImitationAnchor | None = None  # train.anchor_coeff (build makes it)
        self.recent: list[list[float]] = [[]]  # the last 20 episode rewards (per learner)
        self.warms: list[dict | None] = [None]  # the warm-start record (per learner)
        self.folders: list[Path] = []

    @classmethod
    def build(cls, cfg: DictConfig, run_dir: Path, resume: dict | None = None) -> "Learner":
        """The run's env, networks, loss and optimizer, seeded by cfg.seed (a resume then overwrites them)."""
        torch.manual_seed(int(cfg.seed))
        env = make_method_env(cfg)
        actor, critic = make_models(cfg, env)
        loss = make_loss(cfg, actor, critic)
        learner = cls(cfg, actor, critic, loss, make_optimizer(cfg, loss), env.batch_size[0], env=env)
        learner.folders = [Path(run_dir)]
        learner.cfg_dict = OmegaConf.to_container(cfg, resolve=True)
        learner.recorder = next(tr for tr in env.transform if isinstance(tr, ResetRNGRecorder))
        learner.anchor = make_anchor(cfg, actor, env, learner.h_keys)
        return learner

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * int(self.cfg.train.frames_per_env)

    # ------------------------------------------------------------------------------------------------ update
    def normalize_advantages(self, data: TensorDictBase) -> None:
        adv = data["advantage"]
        data.set("advantage", (adv - adv.mean()) / adv.std().clamp_min(1e-8))

    def minibatches(self, count: int) -> list[torch.Tensor]:
        """PPO's minibatches of whole environments, drawn from the global RNG."""
        return list(torch.randperm(self.num_envs).tensor_split(count))

    def loss_of(self, loss_td: TensorDictBase, terms: Sequence[str]) -> tuple[torch.Tensor, TensorDictBase]:
        return sum(loss_td[k] for k in terms if k in loss_td.keys()), loss_td

    def check_finite(self, value: torch.Tensor, what: str) -> None:
        if not torch.isfinite(value):
            raise NonFiniteError(f"non-finite loss ({value.item()})" if what == "loss" else f"non-finite {what}")

    def clip_gradients(self) -> torch.Tensor:
        return clip_gradients(self.cfg, self.actor, self.critic, self.loss)

    def step(self) -> None:
        self.optimizer.step()

    # ------------------------------------------------------------------------------------------------ the loop
    def restore(self, resume: dict) -> tuple[int, int]:
        """Continue from a checkpoint: weights, aids, optimizer, the env's RNG; returns (frames, updates)."""
        restore_aid(resume, self.return_normalizer, "return_normalizer", "train.normalize_return", "false")
        self.actor.load_state_dict(resume["actor"])
        self.critic.load_state_dict(resume["critic"])
        restore_aid(resume, self.readout, "disturbance_readout", "train.aux_disturbance_coeff", "0")
        self.optimizer.load_state_dict(resume["optimizer"])
        frames, updates = int(resume["frames"]), int(resume["updates"])
        if self.anchor is not None:  # the frozen reference (none for a teacher), then its saved weights into it
            self.anchor.freeze_reference()
            restore_aid(resume, self.anchor.reference, "anchor_reference", "train.anchor_coeff", "0")
        if resume.get("env_rng") is not None:
            self.env.base_env.set_rng_state(resume["env_rng"])
        if not resume.get("at_episode_boundary", False):
            say(f"note: resuming from a checkpoint taken mid-episode ({frames} frames): "
                "the episodes in flight restart, so the run will not match an uninterrupted one exactly.")
        self.recent = [list(resume.get("recent_rewards", []))]
        self.warms = [resume.get("warm_start")]
        return frames, updates

    def start_from(self, source: str) -> None:
        """train.warm_start_from: RL from an earlier run's actor (e.g. a warm start's frames-0 clone), so that a
        fine-tuning recipe can be compared on one and the same clone; its warm-start record comes along."""
        t = self.cfg.train
        actor_state, warm = warm_start_source(source, self.cfg.method.name)
        self.actor.load_state_dict(actor_state)
        if t.get("warm_start_from_log_std") is not None:  # the source's exploration noise replaced
            set_log_std(self.actor, float(t.warm_start_from_log_std))
        if t.get("warm_start_critic", False):
            # RL fine-tuning of an RL run: its critic fits this actor's values already; a fresh one (the default,
            # right for a clone, which has no critic worth keeping) needs many updates before its advantages help
            try:
                self.critic.load_state_dict(load_checkpoint(source)["critic"])
            except (KeyError, RuntimeError) as err:
                raise TrainingError(f"train.warm_start_critic=true: the critic of {source} does not fit "
                                    f"this run's critic (its inputs or sizes differ: {str(err).splitlines()[0]}); "
                                    "pass train.warm_start_critic=false") from None
        say(f"warm start from {source} ({warm['from_frames']:,} RL frames, "
            f"{int(warm.get('frames', 0)):,} warm-start frames{', with its critic' if t.get('warm_start_critic') else ''})")
        self.warms = [warm]

    def dagger(self, stop: Callable[[], bool], progress: Path, log: ScalarLog | None = None
               ) -> list[WarmStartResult]:
        """The DAgger warm start from train.warm_start (dobnet_trl/training/warm_start.py), on its own env and seed."""
        t = self.cfg.train
        say(f"warm start: DAgger from {t.warm_start} ({t.warm_start_rounds} rounds of {self.num_envs} episodes)")
        cfg = self.cfg
        return [warm_start(cfg, self.actor, lambda **kw: make_method_env(cfg, **kw), stop=stop, say=say,
                           progress=progress, log=log)]

    def seed_collection(self) -> None:
        """The collection goes on from the RNG state the construction (and a warm start) left."""

    def start_anchor(self) -> None:
        """RL starts (after a warm start, not on a resume): freeze the anchor's reference, the actor as it is now."""
        if self.anchor is not None:
            self.anchor.freeze_reference()

    def collector(self, total_frames: int, seed_offset: int):
        # seed_offset: resumed worker processes (collector=multi) must not replay the episodes they began with
        return make_collector(self.cfg, self.env, self.actor, total_frames=total_frames, seed_offset=seed_offset)

    def describe(self, run_dir: Path, start_note: str) -> str:
        cfg, t = self.cfg, self.cfg.train
        return (f"{cfg.method.name} on disturbance={cfg.disturbance.name}: {self.num_envs} envs x {t.frames_per_env} "
                f"steps per update, {int(t.total_frames):,} frames, collector={cfg.collector.name}, run dir "
                f"{run_dir}{start_note}")

    def env_rng(self, at_boundary: bool, clone: bool = False) -> torch.Tensor | None:
        """The env's RNG state a checkpoint stores: the one that redraws the same next episodes. The collector
        resets the envs right after the last step of an episode: at a boundary, the state before that reset. A
        clone (frames 0) is taken before the first reset; worker processes (collector=multi) keep their own."""
        before = self.recorder.state_before_reset
        if clone:
            return before if before is not None else self.env.base_env.get_rng_state()
        if self.cfg.collector.name != "single":
            return None
        return before if at_boundary else self.env.base_env.get_rng_state()

    def checkpoint_states(self, name: str, frames: int, updates: int, at_boundary: bool, clone: bool = False
                          ) -> Iterator[tuple[Path, dict]]:
        """(path, state) of the checkpoint `name` (dobnet_trl.checkpoints reads it back); reward_mean: the mean of
        the recent episode rewards, NaN before the first episode ends."""
        rewards = self.recent[0]
        state = {
            "cfg": self.cfg_dict, "method": self.cfg_dict["method"]["name"], "frames": frames, "updates": updates,
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(), "env_rng": self.env_rng(at_boundary, clone),
            "torch_rng": torch.get_rng_state(), "at_episode_boundary": at_boundary,
            "reward_mean": sum(rewards) / len(rewards) if rewards else float("nan"), "recent_rewards": list(rewards),
            "warm_start": self.warms[0],
        }
        anchor = self.anchor.state() if self.anchor is not None else {}
        yield self.folders[0] / name, {**state, **aid_states(self.readout, self.return_normalizer), **anchor}

    def episodes(self, data: TensorDictBase) -> list[tuple[int, float, float]]:
        """(learner, mean return, mean final distance) of the episodes that ended in the batch."""
        done = data["next", "done"].squeeze(-1)
        if not done.any():
            return []
        ep_reward = data["next", "episode_reward"][done].mean().item()
        distance = data["next", "observation"][..., :3].norm(dim=-1)[done].mean().item()
        return [(0, ep_reward, distance)]

    def update_scalars(self, losses: TensorDictBase, grad_norm: torch.Tensor, data: TensorDictBase
                       ) -> list[tuple[str, float]]:
        scalars = [("train/lr", self.optimizer.param_groups[-1]["lr"])]
        for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "loss_aux", "loss_anchor",
                    "kl_approx"):
            if key in losses.keys():  # no "loss_entropy" without an entropy bonus (entropy_coeff=0)
                scalars.append((f"train/{key}", losses[key].item()))
        if self.anchor is not None:
            scalars.append(("train/anchor_coeff", self.anchor.coeff))
        return scalars + [("train/grad_norm", grad_norm.item()), ("train/action_scale", data["scale"].mean().item())]

    def scalar_prefix(self, k: int) -> str:
        return ""

    def frames_text(self, frames: int) -> str:
        return f"{frames:,} frames"

    def checkpoint_note(self, paths: list[Path]) -> str:
        return f"checkpoint {paths[0]}"
