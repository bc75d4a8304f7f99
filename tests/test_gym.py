"""The gymnasium view of one vehicle."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch

import dobnet_trl  # noqa: F401  (registers the id)
from dobnet_trl.gym_registration import GYM_ID

# The checker's advice about a non-normalised action box and an unbounded observation box is expected here.
_EXPECTED = ("symmetric and normalized space", "minimum value is -infinity", "maximum value is infinity")


def _check(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in _EXPECTED)]
    assert not unexpected, unexpected


@pytest.mark.heavy
def test_registered_and_passes_the_checker():
    assert GYM_ID in gymnasium.registry
    env = gymnasium.make(GYM_ID)
    _check(env)
    assert env.action_space.shape == (3,) and np.allclose(env.action_space.high, 120.0)
    assert env.observation_space.shape == (6,) and env.observation_space.dtype == np.float32
    _check(gymnasium.make(GYM_ID, disturbance="small", normalized_actions=True))


def test_episode_seeding_and_truncation():
    env = gymnasium.make(GYM_ID, disturbance="large")
    obs1, info = env.reset(seed=123)
    assert obs1.dtype == np.float32 and obs1.shape == (6,) and set(info) == {"disturbance", "applied_action"}
    obs2, _ = env.reset(seed=123)
    obs3, _ = env.reset(seed=124)
    assert np.array_equal(obs1, obs2) and not np.array_equal(obs1, obs3)
    env.reset(seed=5)
    env.action_space.seed(0)
    steps, rewards = 0, []
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        rewards.append(reward)
        assert isinstance(reward, float) and not terminated
        if truncated:
            break
    assert steps == 200
    with pytest.raises(RuntimeError, match="episode is over"):
        env.unwrapped.step(env.action_space.sample())
    env.reset()
    env.step(np.zeros(3, dtype=np.float32))


def test_same_physics_as_the_batched_env():
    from dobnet_trl.envs import make_env

    gym_env = gymnasium.make(GYM_ID, disturbance="small").unwrapped
    obs, _ = gym_env.reset(seed=9)
    base = make_env(num_envs=1, disturbance="small", seed=9, history=False).base_env
    td = base.reset()
    assert np.array_equal(obs, td["observation"][0].numpy())
    g = np.random.default_rng(0)
    for _ in range(20):
        a = g.uniform(-150, 150, size=3).astype(np.float32)
        obs, reward, *_ , info = gym_env.step(a)
        td.set("action", torch.from_numpy(a).reshape(1, 3))
        td = base.step(td)["next"]
        assert np.array_equal(obs, td["observation"][0].numpy())
        assert reward == pytest.approx(float(td["reward"]), rel=1e-6)
        assert np.array_equal(info["applied_action"], np.clip(a, -120, 120))


def test_unseeded_copies_differ_and_normalized_actions_scale():
    a, b = gymnasium.make(GYM_ID).unwrapped, gymnasium.make(GYM_ID).unwrapped
    assert not np.array_equal(a.reset()[0], b.reset()[0])
    seeded = [gymnasium.make(GYM_ID, seed=3).unwrapped for _ in range(2)]  # seed= at make: deterministic
    assert np.array_equal(seeded[0].reset()[0], seeded[1].reset()[0])
    env = gymnasium.make(GYM_ID, normalized_actions=True).unwrapped
    env.reset(seed=0)
    *_, info = env.step(np.array([0.5, -1.0, 2.0], dtype=np.float32))
    assert np.allclose(info["applied_action"], [60.0, -120.0, 120.0])


@pytest.mark.filterwarnings("ignore:.*render_mode")
def test_bad_actions_and_arguments():
    env = gymnasium.make(GYM_ID).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(TypeError, match="one vehicle"):
        gymnasium.make(GYM_ID, num_envs=4)
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        gymnasium.make(GYM_ID, render_mode="ansi")  # ("human" is gymnasium's HumanRendering over rgb_array)


def test_spec_max_episode_steps_is_the_env_episode_length():
    env = gymnasium.make(GYM_ID)
    assert env.spec.max_episode_steps == 200 == int(env.unwrapped.cfg.env.max_steps)
    short = gymnasium.make(GYM_ID, max_steps=5)  # a shorter episode: the env truncates itself first
    short.reset(seed=0)
    flags = [short.step(np.zeros(3, dtype=np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_rgb_array_render():
    env = gymnasium.make(GYM_ID, render_mode="rgb_array", disturbance="small")
    assert env.metadata["render_fps"] == round(1 / float(env.unwrapped.cfg.env.dt))
    env.reset(seed=1)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.shape == (360, 720, 3)
    assert first.std() > 0
    for _ in range(10):
        env.step(np.full(3, 120.0, dtype=np.float32))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(first, later)  # the vehicle moved, the curve grew
    env.reset(seed=1)
    assert np.array_equal(env.render(), first)  # a new episode starts from a clean picture
    env.close()
    with pytest.raises(RuntimeError, match="reset"):
        gymnasium.make(GYM_ID, render_mode="rgb_array").unwrapped.render()
    with pytest.warns(UserWarning, match="render_mode"):
        assert gymnasium.make(GYM_ID).unwrapped.render() is None
