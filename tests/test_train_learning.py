"""On a trivial task (no disturbance, 40-step episodes) A2C improves its deterministic return measurably."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.config import compose
from dobnet_trl.checkpoints import load_checkpoint, make_method_env, make_models
from dobnet_trl.train import train


def _greedy_return(cfg, actor_state=None) -> float:
    env = make_method_env(cfg, num_envs=64, seed=123)  # fixed evaluation episodes
    actor, _ = make_models(cfg, env)
    if actor_state is not None:
        actor.load_state_dict(actor_state)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(int(cfg.env.max_steps), actor, break_when_any_done=False)
    return td["next", "episode_reward"][:, -1].mean().item()


@pytest.mark.heavy
def test_a2c_improves_on_trivial_task(tmp_path):
    torch.set_num_threads(1)
    cfg = compose(["+method=a2c", "preset=a2c", "disturbance=none", "env.num_envs=32", "env.max_steps=40",
                   "train.total_frames=64000", "train.lr=2e-3", "logger=none", "train.progress_bar=false",
                   f"train.run_dir={tmp_path}"])
    torch.manual_seed(cfg.seed)
    before = _greedy_return(cfg)  # the same initial weights train() starts from (same seed)
    train(cfg)
    after = _greedy_return(cfg, load_checkpoint(tmp_path)["actor"])
    # measured: -45.3 -> -27.3; an untrained or broken update stays near -45
    assert after > before + 0.25 * abs(before), (before, after)
