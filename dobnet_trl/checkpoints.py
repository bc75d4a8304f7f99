"""Checkpoints and the models a config builds: the library half of training, which evaluation, export and the
policy factory import (none of them imports the training script).

- `make_method_env(cfg)`: the batched env of a learned method (CatFrames only where it reads histories) with the
  primers of its recurrent policy and the RNG recorder an exact resume needs; `make_models(cfg, env)`: its actor and
  critic.
- `save_checkpoint` / `load_checkpoint` / `latest_checkpoint`: training checkpoints (`checkpoint_<frames>.pt`,
  `final.pt`), written atomically; `actor_from_checkpoint`: the trained actor of one, on today's config defaults.
"""

from __future__ import annotations

import copy
import math
import os
import re
from pathlib import Path
from typing import Callable

import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from torchrl.envs import Transform, TransformedEnv
from torchrl.modules import GRUModule, LSTMModule
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.config import compose
from dobnet_trl.envs import make_env_from_config
from dobnet_trl.envs.perturb import apply_domain_randomization
from dobnet_trl.files import signals_held, write_atomic
from dobnet_trl.models.networks import make_actor_critic, needs_history

__all__ = ["CHECKPOINT_GLOB", "FINAL_NAME", "CHECKPOINT_NAMES", "TrainingError", "TrainingInterrupted", "CheckpointError",
           "ResetRNGRecorder",
           "make_method_env", "critic_preview_steps", "make_models", "save_checkpoint", "load_checkpoint",
           "actor_from_checkpoint", "latest_checkpoint", "checkpoint_interval"]


CHECKPOINT_GLOB = "checkpoint_*.pt"
FINAL_NAME = "final.pt"
CHECKPOINT_RE = re.compile(r"checkpoint_(\d{12})\.pt")  # a periodic checkpoint; group 1: its frames


# The DAgger state of an unfinished warm start in the run folder (warm_start.dagger): the same command continues it
WARM_START_PROGRESS = "warm_start_progress.pt"
LEARNER_DIR = "learner_{}"  # learner k's checkpoints in a population's run folder (train.learners=K)


def is_run_checkpoint_name(name: str) -> bool:
    """A name train writes a checkpoint under (final.pt, checkpoint_<frames>.pt)."""
    return name == FINAL_NAME or CHECKPOINT_RE.fullmatch(name) is not None
# The names save_checkpoint writes (their temporaries are NAME.tmp<pid>, dobnet_trl.files).
CHECKPOINT_NAMES = r"checkpoint_\d{12}\.pt|final\.pt|warm_start_progress\.pt"  # and a warm start's DAgger state

# Test-only hook, None in normal use: called as hook(stage, path) with stage "written" (the temporary is complete
# but not renamed yet; path is the temporary) and "renamed" (path is the checkpoint). The kill tests set it in a
# child process to stop the writer at an exact point; a module attribute, unlike an environment variable, cannot
# leak into a user's run.
checkpoint_write_hook: Callable[[str, Path], None] | None = None


class TrainingError(RuntimeError):
    """A training run that must stop (NaN loss, refused run folder, bad checkpoint)."""


class TrainingInterrupted(TrainingError):
    """SIGINT / SIGTERM: a checkpoint was written (or a warm start's progress saved) and the way on printed; exit
    with `exit_code`. Defined here, not in train.py: under `python -m dobnet_trl.train` that module is __main__,
    and a class of it would not be the one dobnet_trl.training raises."""

    def __init__(self, message: str, exit_code: int, checkpoint: Path | None):
        super().__init__(message)
        self.exit_code = exit_code
        self.checkpoint = checkpoint


class CheckpointError(TrainingError):
    """A checkpoint file that cannot be read (empty, truncated, not a checkpoint); the message names the file."""


class CheckpointWriteError(TrainingError):
    """A checkpoint that could not be written (disk full, permissions); its staging file is already removed."""


def write_failure_reason(path: Path, err: BaseException) -> str:
    """Why writing `path` failed, in words: ENOSPC (said as such, with the space left) when the error or the disk
    says so, else the error itself. torch.save reports a full disk as a C++ stream error that names neither."""
    import errno
    import shutil

    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    full = getattr(err, "errno", None) == errno.ENOSPC or (free is not None and free < 16 * 2 ** 20)
    if full:
        left = f", {free / 2 ** 20:.1f} MiB left on the device of {path.parent}" if free is not None else ""
        return f"no space left on the device (ENOSPC{left}); free some space"
    return f"{type(err).__name__}: {err}"


class ResetRNGRecorder(Transform):
    """Remembers the base env's RNG state just before each reset.

    A checkpoint taken at an episode boundary stores this state, so a resumed run's first (full) reset draws
    exactly the episodes that the uninterrupted run drew there (the collector has already reset by then)."""

    lean_safe = True  # a reset hook only: LeanTransformedEnv may keep its fast step path (envs/transforms.py)

    def __init__(self, base_env):
        super().__init__()
        self._base = [base_env]  # a list: keep the env out of the transform's module tree
        self.state_before_reset: torch.Tensor | None = None

    def _reset_env_preprocess(self, tensordict):
        self.state_before_reset = self._base[0].get_rng_state().clone()
        return tensordict


def make_method_env(cfg: DictConfig, num_envs: int | None = None, seed: int | None = None,
                    actor=None, randomize: bool = True) -> TransformedEnv:
    """The batched training env of the method (CatFrames only where it reads histories) plus the policy's primers.
    train.disturbance_bias: its disturbances carry that constant push (disturbance.bias), evaluations do not.
    train.domain_randomization (randomize=False: not, e.g. an env to load a policy into): every episode draws its
    own vehicle and sensors (dobnet_trl/envs/perturb.py)."""
    push = float(cfg.train.get("disturbance_bias", 0.0) or 0.0)
    if push and not float(cfg.disturbance.get("bias", 0.0) or 0.0):
        cfg = copy.deepcopy(cfg)
        with open_dict(cfg.disturbance):
            cfg.disturbance.bias = push
    env = make_env_from_config(cfg, num_envs=num_envs, seed=seed, history=needs_history(cfg.method),
                               preview_steps=critic_preview_steps(cfg))
    if randomize:
        apply_domain_randomization(env, cfg.train.get("domain_randomization"), int(cfg.seed if seed is None else seed))
    if actor is None:
        actor, _ = make_actor_critic(cfg.method, env, obs_scale=cfg.train.obs_scale)
    primers = get_primers_from_module(actor, warn=False) if _has_recurrent(actor) else None
    if primers is not None:
        env.append_transform(primers)
    env.append_transform(ResetRNGRecorder(env.base_env))
    return env


def critic_preview_steps(cfg: DictConfig) -> list[int]:
    """train.critic_preview_steps (absent in checkpoints from before the option: no preview)."""
    return [int(k) for k in cfg.train.get("critic_preview_steps") or []]


def _has_recurrent(module) -> bool:
    return any(isinstance(m, (GRUModule, LSTMModule)) for m in module.modules())


def make_models(cfg: DictConfig, env) -> tuple:
    """(actor, critic) of cfg.method for env, with the network parameters of cfg.train, on the env's device."""
    actor, critic = make_actor_critic(cfg.method, env, obs_scale=cfg.train.obs_scale,
                                      value_scale=float(cfg.train.value_scale),
                                      critic_preview_steps=critic_preview_steps(cfg))
    device = env.device
    return actor.to(device), critic.to(device)


def save_checkpoint(path: Path, state: dict) -> None:
    """Write NAME.tmp<pid>, then rename: a reader never sees a half-written file. A SIGKILL in between leaves the
    temporary behind; the next start or resume of the run removes it (remove_stale_checkpoint_temporaries)."""
    hook = checkpoint_write_hook
    try:
        with signals_held():  # a second Ctrl-C stops the run after this save, not in the middle of it
            write_atomic(Path(path), lambda tmp: torch.save(state, tmp),
                         before_rename=(lambda tmp: hook("written", tmp)) if hook is not None else None)
    except (OSError, RuntimeError) as err:  # torch.save on a full disk: "basic_ios::clear: iostream error"
        raise CheckpointWriteError(f"could not write checkpoint {path}: {write_failure_reason(Path(path), err)}"
                                   ) from err
    if hook is not None:
        hook("renamed", Path(path))


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A training checkpoint (weights_only=True: tensors and plain containers only). PATH may be a run folder:
    its final.pt, else its latest checkpoint_*.pt."""
    path = Path(path)
    if path.is_dir():
        path = latest_checkpoint(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    hint = ("a write that was interrupted, or not a file written by dobnet_trl.train; resume from an earlier "
            "checkpoint_*.pt of its folder or delete it")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): {hint}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch's messages (EOFError, zip / unpickling errors) do not name the file
        raise CheckpointError(f"cannot read checkpoint {path} ({type(err).__name__}: {err}): {hint}") from err
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(state).__name__}, not a training checkpoint: {hint}")
    return state


def actor_from_checkpoint(checkpoint: str | os.PathLike | dict, env=None):
    """The trained actor of a checkpoint (and the env it expects, with the primers of its recurrent states):
    `actor, env = actor_from_checkpoint("run/final.pt")`; pass `env` (built by `make_method_env` from the same
    config) to reuse one."""
    state = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    # The stored training config over today's defaults: a checkpoint from before a new config key still loads.
    stored = OmegaConf.create(state["cfg"])
    # untyped (the schema's sections, dobnet_trl/schema.py, would refuse a key the checkpoint has and today's
    # config dropped): such a key is kept, unread
    defaults = OmegaConf.create(OmegaConf.to_container(compose([f"+method={stored.method.name}"])))
    OmegaConf.set_struct(defaults, False)
    cfg = OmegaConf.merge(defaults, stored)
    if env is None:
        env = make_method_env(cfg, randomize=False)  # the nominal vehicle: the env to run the policy in
    actor, _ = make_models(cfg, env)
    actor.load_state_dict(state["actor"])
    return actor, env


def latest_checkpoint(run_dir: Path) -> Path:
    """A run folder's final.pt, else its latest checkpoint_<frames>.pt."""
    run_dir = Path(run_dir)
    if (run_dir / FINAL_NAME).is_file():
        return run_dir / FINAL_NAME
    found = sorted(run_dir.glob(CHECKPOINT_GLOB))
    if not found:
        raise FileNotFoundError(f"no checkpoint (final.pt or {CHECKPOINT_GLOB}) in {run_dir}")
    return found[-1]


def run_checkpoints(run_dir: Path) -> list[Path]:
    """The checkpoints train wrote in run_dir, in frame order, final.pt last."""
    periodic = sorted(p for p in Path(run_dir).glob(CHECKPOINT_GLOB) if CHECKPOINT_RE.fullmatch(p.name))
    return periodic + [p for p in [Path(run_dir) / FINAL_NAME] if p.is_file()]


def checkpoint_interval(cfg: DictConfig, num_envs: int) -> int:
    """train.checkpoint_every_frames rounded up to whole rounds of episodes (all envs truncate together every
    max_steps steps), so that periodic checkpoints fall on episode boundaries and resume exactly."""
    steps = math.lcm(int(cfg.env.max_steps), int(cfg.train.frames_per_env))
    unit = steps * num_envs
    return max(1, math.ceil(int(cfg.train.checkpoint_every_frames) / unit)) * unit

