"""The AUV environment, its disturbances and transforms; `make_env` composes them from the hydra config."""

from __future__ import annotations

from typing import Any

import torch
from omegaconf import DictConfig
from torchrl.envs import CatFrames, Compose, InitTracker, RewardSum, StepCounter, TransformedEnv

from dobnet_trl.config import compose, group_choices, kwargs_to_overrides
from dobnet_trl.envs.auv import AUVEnv
from dobnet_trl.envs.disturbances import DisturbanceDataError, make_disturbance
from dobnet_trl.envs.transforms import LeanTransformedEnv, PreviousAction

__all__ = ["AUVEnv", "PreviousAction", "LeanTransformedEnv", "make_env", "make_env_from_config", "DisturbanceDataError", "make_disturbance"]

HISTORY_KEYS = ("observation_history", "prev_action_history")


def make_env_from_config(
    cfg: DictConfig,
    num_envs: int | None = None,
    device: torch.device | str | None = None,
    seed: int | None = None,
    history: bool = True,
    preview_steps: list[int] | tuple[int, ...] = (),
) -> TransformedEnv:
    """The composed environment: AUVEnv + InitTracker, previous action, 10-step history, step count, episode
    reward. `history=False` leaves out the CatFrames windows (methods that do not read them run faster).
    `preview_steps`: the env also writes "disturbance_preview" (the privileged critic's input, models/networks.py)."""
    base = AUVEnv(cfg.env, cfg.disturbance, num_envs=num_envs, device=device, seed=cfg.seed if seed is None else seed,
                  preview_steps=preview_steps)
    transforms = [InitTracker(), PreviousAction(), StepCounter(), RewardSum()]
    if history:
        n = int(cfg.env.history_length)
        # One CatFrames over both keys (one buffer per key): the same windows as two transforms, half the overhead.
        transforms.append(
            CatFrames(N=n, dim=-1, in_keys=["observation", "prev_action"], out_keys=list(HISTORY_KEYS))
        )
    return LeanTransformedEnv(base, Compose(*transforms))


def make_env(num_envs: int | None = None, disturbance: str | None = None, seed: int | None = None,
             history: bool = True, overrides: list[str] | None = None, **kwargs: Any) -> TransformedEnv:
    """`make_env(num_envs=8, disturbance="large", seed=0)`: keyword arguments map onto the hydra config
    (env.* fields by name, `disturbance_<field>` onto disturbance.*, raw hydra `overrides` last)."""
    ov = kwargs_to_overrides({"disturbance": group_choices("disturbance")}, num_envs=num_envs,
                             disturbance=disturbance, seed=seed, **kwargs)
    cfg = compose(ov + list(overrides or []))
    return make_env_from_config(cfg, history=history)
