"""Shared test setup: one torch thread (2 shared cores), composed configs cached per override set."""

from __future__ import annotations

import copy
import os

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
torch.set_num_threads(1)

_CFG_CACHE: dict[tuple[str, ...], object] = {}


def compose_cached(*overrides: str):
    """A fresh copy of the hydra config composed with these overrides (composition is cached: ~0.1 s each)."""
    from dobnet_trl.config import compose

    key = tuple(overrides)
    if key not in _CFG_CACHE:
        _CFG_CACHE[key] = compose(list(overrides))
    return copy.deepcopy(_CFG_CACHE[key])


@pytest.fixture
def make_cfg():
    """`make_cfg("disturbance=none", "env.sim_dtype=float64")` -> DictConfig (a copy: safe to modify)."""
    return compose_cached


@pytest.fixture
def cfg():
    """The default composed config (env=auv, disturbance=large)."""
    return compose_cached()


@pytest.fixture
def make_base_env():
    """`make_base_env(num_envs, *overrides, seed=0)` -> AUVEnv built from the composed config."""
    from dobnet_trl.envs import AUVEnv

    def build(num_envs: int = 4, *overrides: str, seed: int = 0, **kwargs):
        c = compose_cached(*overrides)
        return AUVEnv(c.env, c.disturbance, num_envs=num_envs, seed=seed, **kwargs)

    return build


@pytest.fixture
def make_composed_env():
    """`make_composed_env(num_envs, *overrides, seed=0, history=True)` -> the composed TorchRL env."""
    from dobnet_trl.envs import make_env_from_config

    def build(num_envs: int = 4, *overrides: str, seed: int = 0, history: bool = True):
        return make_env_from_config(compose_cached(*overrides), num_envs=num_envs, seed=seed, history=history)

    return build
