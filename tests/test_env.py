"""AUVEnv behaviour: specs, partial resets, seeding, action checks, reward, truncation, termination."""

from __future__ import annotations


import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, RewardScaling, TransformedEnv
from torchrl.envs.utils import check_env_specs

from dobnet_trl.envs import AUVEnv, make_env, make_env_from_config
from dobnet_trl.envs.physics import integrate_period

NONE, F64 = "disturbance=none", "env.sim_dtype=float64"


def _actions(steps, n, seed=0, scale=150.0):
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.rand(steps, n, 3, generator=g) - 1) * scale


def _run(env, actions, td=None):
    """step_and_maybe_reset over a fixed action sequence (the way a collector steps); returns the stacked steps."""
    td = env.reset() if td is None else td
    out = []
    for a in actions:
        td.set("action", a)
        step, td = env.step_and_maybe_reset(td)
        out.append(step)
    return torch.stack(out, 1), td


def test_specs_pass_on_base_and_composed(make_base_env, make_composed_env):
    check_env_specs(make_base_env(4))
    check_env_specs(make_composed_env(4))
    check_env_specs(make_composed_env(3, F64, "disturbance=small", "env.terminate_distance=5.0"))
    env = make_composed_env(2)
    assert env.action_spec.shape == (2, 3) and env.action_spec.space.high[0].tolist() == [120.0] * 3
    assert env.observation_spec["observation"].shape == (2, 6)


def test_make_env_keywords_map_onto_the_config():
    env = make_env(num_envs=8, disturbance="large", seed=0)
    assert env.batch_size == (8,) and env.base_env.num_envs == 8
    assert env.base_env.disturbance.peak_ratio_range == (1.3, 1.5)
    small = make_env(num_envs=2, disturbance="small", seed=1, max_steps=50, u_max=[100.0, 100.0, 80.0])
    assert small.base_env.max_steps == 50 and small.action_spec.space.high[0].tolist() == [100.0, 100.0, 80.0]
    with pytest.raises(ValueError, match="unknown disturbance"):
        make_env(num_envs=2, disturbance="hurricane")
    with pytest.raises(TypeError, match="unknown keyword"):
        make_env(num_envs=2, not_a_field=1)
    assert "observation_history" not in make_env(num_envs=2, history=False).observation_spec.keys()


def test_partial_reset_isolates_rows(make_composed_env):
    env = make_composed_env(8, seed=11)
    acts = _actions(40, 8, seed=1)
    _, td = _run(env, acts[:7])
    base = env.base_env
    before = {k: getattr(base, k).clone() for k in ("position", "velocity", "step_count", "disturbance_table", "init_position")}
    td_before = td.clone()
    reset = torch.zeros(8, 1, dtype=torch.bool)
    reset[3] = True
    td.set("_reset", reset)
    td = env.reset(td)
    keep = torch.arange(8) != 3
    # env 5 (and every other row) untouched: internal state, tables, and every tensordict entry
    for k, v in before.items():
        assert torch.equal(getattr(base, k)[keep], v[keep]), k
    for key in ("observation", "prev_action", "observation_history", "prev_action_history", "step_count",
                "episode_reward", "is_init", "disturbance", "applied_action"):
        assert torch.equal(td[key][keep], td_before[key][keep]), key
    assert not td["is_init"][keep].any()
    # env 3 starts over: new start and disturbance episode, zero counters, zero previous action, fresh history
    assert base.step_count[3] == 0 and td["step_count"][3].item() == 0 and td["is_init"][3].item()
    assert not torch.equal(base.position[3], before["position"][3])
    assert (base.disturbance_table[3] - before["disturbance_table"][3]).abs().max() > 1.0
    assert torch.equal(td["prev_action"][3], torch.zeros(3))
    assert td["episode_reward"][3].item() == 0.0
    assert torch.equal(td["observation_history"][3], td["observation"][3].repeat(10))
    assert torch.equal(td["prev_action_history"][3], torch.zeros(30))
    # and the untouched rows go on exactly as in a twin env that saw no partial reset
    twin = make_composed_env(8, seed=11)
    _, td_twin = _run(twin, acts[:7])
    steps, _ = _run(env, acts[7:20], td)
    steps_twin, _ = _run(twin, acts[7:20], td_twin)
    for key in (("next", "observation"), ("next", "reward"), ("next", "observation_history"), ("next", "prev_action_history"),
                ("next", "disturbance"), ("next", "step_count"), ("next", "episode_reward")):
        assert torch.equal(steps[key][keep], steps_twin[key][keep]), key
    assert not torch.equal(steps["next", "observation"][3], steps_twin["next", "observation"][3])


def test_truncation_at_exactly_max_steps_and_auto_reset(make_composed_env):
    env = make_composed_env(3, "env.max_steps=20")
    _, td = _run(env, _actions(5, 3))
    td.set("_reset", torch.tensor([[False], [True], [False]]))  # desynchronise env 1
    td = env.reset(td)
    data = env.rollout(50, auto_reset=False, tensordict=td, break_when_any_done=False)
    nxt = data["next"]
    # truncated exactly when the episode's 20th step is taken, never otherwise; done == truncated (no termination)
    assert torch.equal(nxt["truncated"], nxt["step_count"] == 20)
    assert torch.equal(nxt["done"], nxt["truncated"]) and not nxt["terminated"].any()
    assert nxt["truncated"][0, :, 0].nonzero().flatten().tolist() == [14, 34]  # 5 steps done before the rollout
    assert nxt["truncated"][1, :, 0].nonzero().flatten().tolist() == [19, 39]  # reset just before it
    # after a truncation the row restarts: step count 0 and is_init, and is_init only then
    assert (data["step_count"][:, 1:][nxt["truncated"][:, :-1]] == 0).all()
    assert torch.equal(data["is_init"][:, 1:], nxt["truncated"][:, :-1])


def test_seeding_reproducible(make_composed_env):
    acts = _actions(230, 4, seed=2)  # past one episode: includes an automatic reset
    a, _ = _run(make_composed_env(4, seed=7), acts)
    b, _ = _run(make_composed_env(4, seed=7), acts)
    c, _ = _run(make_composed_env(4, seed=8), acts)
    for key in (("next", "observation"), ("next", "reward"), ("next", "disturbance"), "observation"):
        assert torch.equal(a[key], b[key]), key
    assert not torch.allclose(a["next", "observation"], c["next", "observation"])
    # set_seed on a used env replays the same episodes
    env = make_composed_env(4, seed=0)
    _run(env, acts[:13])
    env.set_seed(7)
    d, _ = _run(env, acts)
    assert torch.equal(d["next", "observation"], a["next", "observation"])
    # the generator state round-trips
    base = env.base_env
    state = base.get_rng_state()
    first = base.reset()["observation"]
    base.set_rng_state(state)
    assert torch.equal(base.reset()["observation"], first)


def test_generator_and_state_on_env_device(make_base_env):
    env = make_base_env(2)
    assert env.rng.device == env.device
    for t in (env.position, env.velocity, env.disturbance_table, env._cursor, env._simpson, env.params.inertia):
        assert t.device == env.device
    assert env.to("cpu") is env
    with pytest.raises(NotImplementedError, match="build a new one"):
        env.to("meta")


def test_disturbance_table_view_and_assignment(make_base_env):
    env = make_base_env(3, F64, NONE, seed=1)
    td = env.reset()
    table = env.disturbance_table
    assert table.shape == (3, 401, 3) and (table == 0).all()
    # assigning a table (e.g. a constant force for a controller test) is what the env then integrates
    env.disturbance_table = torch.full((3, 401, 3), 30.0, dtype=torch.float64)
    assert (env.disturbance_table == 30.0).all()
    td.set("action", torch.zeros(3, 3))
    out = env.step(td)["next"]
    assert torch.allclose(out["disturbance"], torch.full((3, 3), 30.0))
    snapshot = env.episode_realisation()["disturbance_table"]
    assert snapshot.is_contiguous() and snapshot.data_ptr() != env._table.data_ptr()
    with pytest.raises(ValueError, match="shape"):
        env.disturbance_table = torch.zeros(3, 10, 3)


def test_no_host_only_calls_in_the_step_path(make_cfg, monkeypatch):
    # Device-agnostic code: stepping the composed env (with partial resets) never converts to numpy or moves a
    # tensor to the CPU, which on a GPU would synchronise every step.
    env = make_env_from_config(make_cfg("env.max_steps=5"), num_envs=3, seed=0)
    td = env.reset()

    def refuse(self, *args, **kwargs):
        raise AssertionError("a host-only call (.numpy() / .cpu()) in the env's step path")

    monkeypatch.setattr(torch.Tensor, "numpy", refuse)
    monkeypatch.setattr(torch.Tensor, "cpu", refuse)
    for _ in range(12):  # two automatic resets of every row
        td.set("action", torch.zeros(3, 3))
        _, td = env.step_and_maybe_reset(td)


def test_nan_and_inf_actions_raise(make_base_env):
    env = make_base_env(4)
    td = env.reset()
    for bad in (float("nan"), float("inf"), float("-inf")):
        action = torch.zeros(4, 3)
        action[2, 1] = bad
        td.set("action", action)
        with pytest.raises(ValueError, match=r"env\(s\) \[2\].*NaN or infinite"):
            env.step(td)
    assert env.step_count.sum() == 0  # nothing advanced


def test_out_of_range_actions_are_clipped_and_recorded(make_base_env):
    envs = [make_base_env(4, F64, seed=3) for _ in range(2)]
    huge = torch.tensor([[1000.0, -500.0, 120.0], [121.0, -121.0, 0.0], [1e30, -1e30, 50.0], [0.0, 0.0, 0.0]])
    clipped = huge.clamp(-120.0, 120.0)
    outs = []
    for env, action in zip(envs, (huge, clipped)):
        td = env.reset()
        td.set("action", action)
        outs.append(env.step(td)["next"])
    assert torch.equal(outs[0]["applied_action"], clipped)
    assert torch.equal(outs[0]["observation"], outs[1]["observation"])
    assert torch.equal(outs[0]["reward"], outs[1]["reward"])  # the cost uses the applied force


def test_reward_by_hand_with_terminal_term(make_composed_env):
    env = make_composed_env(3, F64, "disturbance=small", history=False)
    data, _ = _run(env, _actions(200, 3, seed=4))
    x, x_next = data["observation"].double(), data["next", "observation"].double()
    u = data["next", "applied_action"].double()
    q = torch.tensor([1.0, 1.0, 1.0, 0.1, 0.1, 0.1], dtype=torch.float64)
    r = torch.full((3,), 1e-7, dtype=torch.float64)
    expected = -((x**2 * q).sum(-1) + (u**2 * r).sum(-1))
    expected[:, 199] -= (x_next[:, 199] ** 2 * q).sum(-1)  # final-state term at the 200th step
    assert torch.allclose(data["next", "reward"].squeeze(-1).double(), expected, rtol=1e-5, atol=1e-6)
    assert data["next", "truncated"][:, 199].all() and not data["next", "truncated"][:, :199].any()
    # the episode return (RewardSum) is the sum of the rewards
    assert torch.allclose(data["next", "episode_reward"][:, 199].squeeze(-1).double(), expected.sum(1), rtol=1e-5)
    assert data["next", "reward"].dtype == torch.float32 and data["next", "observation"].dtype == torch.float32


def test_optional_terminate_distance(make_composed_env):
    env = make_composed_env(16, "env.terminate_distance=1.0", seed=5)
    data = env.rollout(5, break_when_any_done=False)
    nxt = data["next"]
    dist = nxt["observation"][..., :3].norm(dim=-1, keepdim=True)
    assert torch.equal(nxt["terminated"], dist > 1.0)
    assert nxt["terminated"].any() and not nxt["terminated"].all()
    assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])
    # terminated rows are reset by the collector-style loop
    after = data["step_count"][:, 1:][nxt["done"][:, :-1]]
    assert (after == 0).all()


def test_stepping_past_max_steps_without_reset_is_safe(make_base_env):
    env = make_base_env(2, "env.max_steps=3")
    td = env.reset()
    for _ in range(6):
        td.set("action", torch.zeros(2, 3))
        td = env.step(td)["next"]
        assert torch.isfinite(td["observation"]).all()
    assert td["truncated"].all()


def test_partial_step_mask_advances_only_masked_rows(make_base_env):
    env = make_base_env(3, seed=1)
    td = env.reset()
    td.set("action", torch.full((3, 3), 50.0))
    before = env.position.clone()
    td.set("_step", torch.tensor([[True], [False], [True]]))
    out = env.step(td)["next"]
    assert torch.equal(env.position[1], before[1]) and env.step_count.tolist() == [1, 0, 1]
    assert out["reward"][1].item() == 0.0 and not torch.equal(env.position[0], before[0])
    # break_when_all_done rollouts use that mask
    env = make_base_env(2, "env.max_steps=4", seed=2)
    td = env.reset()
    td.set("action", torch.zeros(2, 3))
    td = env.step(td)["next"]
    td.set("_reset", torch.tensor([[False], [True]]))
    td = env.reset(td)
    data = env.rollout(10, auto_reset=False, tensordict=td, break_when_all_done=True)
    assert data.shape[1] == 4 and env.step_count.tolist() == [4, 4]


def test_episode_realisation_replays_the_trajectory(make_base_env):
    # The oracle contract: integrating the realisation's table with the same controls reproduces the episode.
    for sub in (1, 2):
        env = make_base_env(3, F64, "disturbance=large", f"env.substeps={sub}", seed=6)
        td = env.reset()
        real = env.episode_realisation()
        x, v = real["init_position"], real["init_velocity"]
        table, stride = real["disturbance_table"], 2 * sub
        acts = _actions(30, 3, seed=7)
        for k, a in enumerate(acts):
            td.set("action", a)
            td = env.step(td)["next"]
            force = a.double().clamp(-120.0, 120.0)
            x, v = integrate_period(x, v, force, table[:, k * stride : (k + 1) * stride + 1], env.dt, sub, env.params)
        assert torch.allclose(env.position, x, atol=1e-12) and torch.allclose(env.velocity, v, atol=1e-12)


def test_lean_transformed_env_matches_torchrl_path(make_cfg):
    # The builder's LeanTransformedEnv skips TorchRL's defensive per-step work; results must be identical.
    from dobnet_trl.envs import make_env_from_config

    cfg = make_cfg()
    lean = make_env_from_config(cfg, num_envs=4, seed=3)
    plain = TransformedEnv(AUVEnv(cfg.env, cfg.disturbance, num_envs=4, seed=3), lean.transform.clone())
    acts = _actions(210, 4, seed=8)
    a, _ = _run(lean, acts)
    b, _ = _run(plain, acts)
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    assert lean._lean()
    # any other transform in the chain falls back to TorchRL's own path, with the same results
    scaled = make_env_from_config(cfg, num_envs=4, seed=3)
    scaled.append_transform(RewardScaling(loc=0.0, scale=2.0))
    assert not scaled._lean()
    c, _ = _run(scaled, acts[:5])
    assert torch.allclose(c["next", "reward"], 2.0 * a["next", "reward"][:, :5])
    assert torch.equal(c["next", "observation"], a["next", "observation"][:, :5])
    check_env_specs(scaled)


def test_reset_output_is_a_fresh_tensordict(make_base_env):
    env = make_base_env(2)
    td = env.reset()
    assert isinstance(td, TensorDict) and td.batch_size == (2,)
    assert not td["done"].any() and td["applied_action"].abs().sum() == 0
