"""The composed transforms across full, automatic and partial resets: previous action, CatFrames windows,
InitTracker, StepCounter, RewardSum."""

from __future__ import annotations

import torch

from dobnet_trl.envs import PreviousAction

H = 10  # env.history_length


def _policy(seed=0, scale=200.0):
    g = torch.Generator().manual_seed(seed)

    def act(td):
        td.set("action", (2 * torch.rand(td.batch_size[0], 3, generator=g) - 1) * scale)
        return td

    return act


def _expected_windows(obs, prev, starts):
    """Reference 10-step windows from the per-step tensors [T, d] of one env; `starts` = indices where an
    episode starts (the window is padded with the first frame, CatFrames' padding="same")."""
    out_obs, out_prev = [], []
    start = 0
    for t in range(obs.shape[0]):
        if t in starts:
            start = t
        idx = [max(start, t - H + 1 + k) for k in range(H)]
        out_obs.append(obs[idx].reshape(-1))
        out_prev.append(prev[idx].reshape(-1))
    return torch.stack(out_obs), torch.stack(out_prev)


def test_previous_action_history_and_init_across_auto_resets(make_composed_env):
    env = make_composed_env(3, "env.max_steps=15", seed=2)
    data = env.rollout(40, policy=_policy(1), break_when_any_done=False)
    nxt = data["next"]
    for e in range(3):
        done = nxt["done"][e, :, 0]
        starts = {0} | {t + 1 for t in done.nonzero().flatten().tolist() if t + 1 < 40}
        assert starts == {0, 15, 30}
        # prev_action at t is the applied (clipped) force of step t-1 within the episode, zero at its start
        applied = nxt["applied_action"][e]
        assert applied.abs().max() <= 120.0 and (applied.abs() == 120.0).any()
        for t in range(40):
            expected = torch.zeros(3) if t in starts else applied[t - 1]
            assert torch.equal(data["prev_action"][e, t], expected), t
            assert torch.equal(nxt["prev_action"][e, t], applied[t])
        # the 10-step windows over observation and prev_action (root = what the policy reads at step t)
        obs_w, prev_w = _expected_windows(data["observation"][e], data["prev_action"][e], starts)
        assert torch.equal(data["observation_history"][e], obs_w)
        assert torch.equal(data["prev_action_history"][e], prev_w)
        # the newest frame of the window is the current observation
        assert torch.equal(data["observation_history"][e, :, -6:], data["observation"][e])
        # InitTracker: True exactly at episode starts; StepCounter counts the episode's steps
        assert data["is_init"][e, :, 0].nonzero().flatten().tolist() == sorted(starts)
        steps = torch.tensor([t - max(s for s in starts if s <= t) for t in range(40)])
        assert torch.equal(data["step_count"][e, :, 0], steps)
        # RewardSum: the running episode return, restarting at each episode
        rewards = nxt["reward"][e, :, 0]
        for t in range(40):
            s = max(s for s in starts if s <= t)
            assert torch.allclose(nxt["episode_reward"][e, t, 0], rewards[s : t + 1].sum(), rtol=1e-5)


def test_transforms_across_a_partial_reset(make_composed_env):
    env = make_composed_env(6, seed=3)
    td = env.reset()
    assert td["is_init"].all() and (td["prev_action"] == 0).all()
    assert torch.equal(td["observation_history"], td["observation"].repeat(1, H))
    act = _policy(2)
    for _ in range(12):
        td = act(td)
        _, td = env.step_and_maybe_reset(td)
    assert not td["is_init"].any() and (td["step_count"] == 12).all()
    before = td.clone()
    mask = torch.tensor([False, True, False, False, True, False]).unsqueeze(-1)
    td.set("_reset", mask)
    td = env.reset(td)
    rows, keep = mask.squeeze(-1), ~mask.squeeze(-1)
    assert torch.equal(td["is_init"].squeeze(-1), rows)
    assert torch.equal(td["step_count"].squeeze(-1), torch.where(rows, 0, 12))
    assert (td["prev_action"][rows] == 0).all() and (td["episode_reward"][rows] == 0).all()
    assert torch.equal(td["observation_history"][rows], td["observation"][rows].repeat(1, H))
    assert (td["prev_action_history"][rows] == 0).all()
    for key in ("observation", "prev_action", "observation_history", "prev_action_history", "episode_reward"):
        assert torch.equal(td[key][keep], before[key][keep]), key
    # one more step: the reset rows' windows hold their first two frames, the others slide on
    td = act(td)
    step, td = env.step_and_maybe_reset(td)
    nxt = step["next"]
    assert torch.equal(nxt["observation_history"][rows, -12:-6], step["observation"][rows])
    assert torch.equal(nxt["observation_history"][rows, :6], step["observation"][rows])
    assert torch.equal(nxt["observation_history"][keep, :-6], before["observation_history"][keep, 6:])
    assert torch.equal(nxt["prev_action_history"][rows, -3:], nxt["applied_action"][rows])
    assert (nxt["prev_action_history"][rows, :-3] == 0).all()
    assert not td["is_init"].any()
    assert torch.equal(td["step_count"].squeeze(-1), torch.where(rows, 1, 13))


def test_previous_action_transform_alone(make_base_env):
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(make_base_env(2, seed=4), PreviousAction())
    td = env.reset()
    assert td["prev_action"].shape == (2, 3) and (td["prev_action"] == 0).all()
    td.set("action", torch.tensor([[500.0, 0.0, -10.0], [1.0, 2.0, 3.0]]))
    step, td = env.step_and_maybe_reset(td)
    assert torch.equal(td["prev_action"], torch.tensor([[120.0, 0.0, -10.0], [1.0, 2.0, 3.0]]))
    assert "prev_action" in env.observation_spec.keys()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td)
    assert torch.equal(td["prev_action"], torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]))


def test_history_off_and_keys(make_composed_env):
    env = make_composed_env(2, history=False)
    td = env.reset()
    for key in ("observation", "prev_action", "is_init", "step_count", "episode_reward", "disturbance", "applied_action"):
        assert key in td.keys(), key
    assert "observation_history" not in td.keys()
    full = make_composed_env(2).reset()
    assert full["observation_history"].shape == (2, 6 * H) and full["prev_action_history"].shape == (2, 3 * H)
