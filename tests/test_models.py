"""Networks of the seven learned methods: keys, bounds, and the recurrent-state boundary (no leak across episodes)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode

from dobnet_trl.checkpoints import make_method_env
from dobnet_trl.config import compose, methods_of_kind
from dobnet_trl.models.networks import critic_hidden_keys, hidden_keys, make_actor_critic
from dobnet_trl.training.builders import make_collector, make_loss

LEARNED = methods_of_kind("learned")
RECURRENT = ("ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64")


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _setup(method, num_envs=3, max_steps=7, extra=()):
    cfg = compose([f"+method={method}", f"env.num_envs={num_envs}", f"env.max_steps={max_steps}", *extra])
    torch.manual_seed(0)
    env = make_method_env(cfg)
    actor, critic = make_actor_critic(cfg.method, env, obs_scale=cfg.train.obs_scale)
    return cfg, env, actor, critic


@pytest.mark.parametrize("method", LEARNED)
def test_keys_and_bounds(method):
    cfg, _, actor, critic = _setup(method)
    # The env's primers must come from this actor: rebuild the env around it.
    env = make_method_env(cfg, actor=actor)
    with set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(9, actor, break_when_any_done=False)
    u_max = torch.tensor(list(cfg.env.u_max))
    assert td["action"].shape == (3, 9, 3)
    assert (td["next", "applied_action"].abs() <= u_max).all()  # the env clips the sampled force
    assert (td["force_loc"].abs() <= u_max).all()  # the Gaussian's mean stays within the thrust limits
    critic(td)
    assert td["state_value"].shape == (3, 9, 1)
    for key in hidden_keys(cfg.method):
        assert key in td.keys() and ("next", key) in td.keys(True)
    if method.startswith("dobnet"):
        n = int(cfg.method.embedding_size)
        assert td["dhat_embedding"].shape == (3, 9, n)
        assert td["disturbance_dynamics"].shape == (3, 9, int(cfg.method.hidden_size))
        # h_t written by the second GRU is its next hidden state (1 layer: output == hidden).
        torch.testing.assert_close(td["disturbance_dynamics"], td["next", "dynamics_hidden"][..., 0, :])
    if method.startswith("hwa2c"):
        assert "observation_history" in td.keys()
    else:
        assert "observation_history" not in td.keys()  # CatFrames only where the method reads it


def test_critic_reads_previous_hidden_masked_at_episode_start():
    cfg, env, actor, critic = _setup("dobnet_n3")
    assert critic_hidden_keys(cfg.method) == ["dynamics_hidden"]
    td = TensorDict(
        {"observation": torch.zeros(2, 6), "prev_action": torch.zeros(2, 3),
         "dynamics_hidden": torch.randn(2, 1, 64), "is_init": torch.tensor([[True], [False]])},
        batch_size=[2],
    )
    v1 = critic(td.clone())["state_value"]
    td2 = td.clone()
    td2["dynamics_hidden"][0] = torch.randn(1, 64)  # a stale hidden in an episode's first step is ignored
    torch.testing.assert_close(critic(td2)["state_value"][0], v1[0])
    td2["dynamics_hidden"][1] = torch.randn(1, 64)
    assert not torch.allclose(critic(td2)["state_value"][1], v1[1])


@pytest.mark.parametrize("method", ["ra2c_xu", "dobnet_n64"])
def test_hidden_state_never_leaks_across_episode_boundary(method):
    """Episodes of 7 steps in batches of 20: resets fall mid-batch. (1) Collection: after a reset, the policy's
    outputs equal those of the same observations fed to a fresh policy state. (2) Loss pass: the recurrent
    recomputation over [envs, time] (what A2CLoss runs) reproduces the collected outputs, so it restarts the
    hidden state at the same place."""
    cfg, _, actor, critic = _setup(method, num_envs=3, max_steps=7)
    env = make_method_env(cfg, actor=actor)
    collector = make_collector(cfg, env, actor, total_frames=3 * 20 * 2)
    it = iter(collector)
    next(it)
    data = next(it)  # second batch: starts mid-episode (carried hidden) and holds resets
    collector.shutdown()
    assert data.batch_size == (3, 20)
    is_init = data["is_init"].squeeze(-1)
    assert is_init[:, 1:].any() and not is_init[:, 0].all()
    first_key = hidden_keys(cfg.method)[0]
    # Stored hidden input is zero at every episode start.
    assert (data[first_key][is_init] == 0).all()

    # (2) loss pass: recurrent mode over [envs, time], as in A2CLoss.
    replay = data.select(*actor.in_keys, *hidden_keys(cfg.method), strict=False).clone()
    with torch.no_grad(), set_recurrent_mode(True), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(replay)
    torch.testing.assert_close(out["loc"], data["loc"], rtol=1e-5, atol=1e-5)

    # (1) a fresh sequence (zero hidden) from the reset reproduces the collected outputs after the reset...
    env_i, t0 = [int(v) for v in is_init[:, 1:].nonzero()[0]]
    t0 += 1
    seg = data[env_i : env_i + 1, t0:].select(*actor.in_keys, *hidden_keys(cfg.method), strict=False).clone()
    for key in hidden_keys(cfg.method):
        # fresh: zero at every episode start in the segment; garbage elsewhere (never read)
        starts = seg["is_init"].unsqueeze(-1)
        seg[key] = torch.where(starts, 0.0, torch.randn_like(seg[key]) * 5)
    with torch.no_grad(), set_recurrent_mode(True):
        fresh = actor(seg)
    torch.testing.assert_close(fresh["loc"][0], data["loc"][env_i, t0:], rtol=1e-5, atol=1e-5)
    # ... while carrying the previous episode's final hidden state in would change them (the test can fail).
    leaked = seg.clone()
    for key in hidden_keys(cfg.method):
        leaked[key][:, 0] = data["next", key][env_i, t0 - 1]
    with torch.no_grad(), set_recurrent_mode(True):
        leaked = actor(leaked)
    assert not torch.allclose(leaked["loc"][0], data["loc"][env_i, t0:], atol=1e-4)


def test_training_batches_get_zero_hidden_at_episode_starts():
    """TorchRL's recurrent mode starts each trajectory window from the *stored* hidden input: the training loop
    zeroes it at is_init (defensive: the primers already do) so a stale state can never enter the loss pass."""
    from dobnet_trl.training.update import zero_hidden_at_episode_starts

    is_init = torch.zeros(2, 5, 1, dtype=torch.bool)
    is_init[0, 3] = is_init[1, 0] = True
    td = TensorDict({"is_init": is_init, "rnn_hidden": torch.randn(2, 5, 1, 8)}, batch_size=[2, 5])
    before = td["rnn_hidden"].clone()
    zero_hidden_at_episode_starts(td, ["rnn_hidden"])
    assert (td["rnn_hidden"][is_init.squeeze(-1)] == 0).all()
    torch.testing.assert_close(td["rnn_hidden"][~is_init.squeeze(-1)], before[~is_init.squeeze(-1)])


def test_advantages_are_algorithm_1s_k_step_returns_and_the_loss_backpropagates():
    """lambda = 1: value_target = the k-step return of Algorithm 1, bootstrapped with V(next) at the rollout end
    and at each truncation (max_steps=7 puts truncations inside the 20-step rollout), summed by hand here."""
    from dobnet_trl.training.update import compute_advantages

    cfg, _, actor, critic = _setup("dobnet_n3", num_envs=2, max_steps=7, extra=("preset=a2c",))  # the A2CLoss
    env = make_method_env(cfg, actor=actor)
    loss = make_loss(cfg, actor, critic)
    collector = make_collector(cfg, env, actor, total_frames=40)
    data = next(iter(collector)).reshape(2, -1)
    collector.shutdown()
    gamma = float(cfg.train.gamma)
    with torch.no_grad():
        compute_advantages(data, critic, gamma, 1.0)
    reward, done = data["next", "reward"], data["next", "done"]
    assert done.any() and not data["next", "terminated"].any()
    next_value = data["next", "state_value"]
    expected = torch.zeros_like(reward)
    for t in reversed(range(reward.shape[1])):
        tail = next_value[:, t] if t == reward.shape[1] - 1 else torch.where(done[:, t], next_value[:, t], expected[:, t + 1])
        expected[:, t] = reward[:, t] + gamma * tail
    torch.testing.assert_close(data["value_target"], expected, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(data["advantage"], expected - data["state_value"], rtol=1e-5, atol=1e-4)
    out = loss(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.backward()
    grads = [p.grad for p in actor.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_tanh_normal_alternative_stays_within_limits():
    cfg, _, actor, _ = _setup("a2c", extra=["method.distribution=tanh_normal", "method.loc_bound=3.0"])
    env = make_method_env(cfg, actor=actor)
    with set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(5, actor, break_when_any_done=False)
    assert (td["action"].abs() <= torch.tensor(list(cfg.env.u_max))).all()


def test_value_scale_multiplies_the_critic_output():
    cfg, env, _, critic1 = _setup("ra2c_x")
    _, critic100 = make_actor_critic(cfg.method, env, value_scale=100.0)
    critic100.load_state_dict(critic1.state_dict())  # same weights: only the fixed output factor differs
    td = env.reset()
    torch.testing.assert_close(critic100(td.clone())["state_value"], 100 * critic1(td.clone())["state_value"])


def test_tdmodule_writes_what_tensordictmodule_writes():
    """models.TDModule only skips TensorDict.from_any for tensor outputs: same entries, same values, same errors."""
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from dobnet_trl.models.networks import TDModule

    class TwoOut(torch.nn.Module):
        def forward(self, x):
            return x * 2.0, x.sum(-1, keepdim=True)

    td = TensorDict({"x": torch.randn(5, 3)}, batch_size=[5])
    for inplace in (True, False, "empty"):
        ours = TDModule(TwoOut(), in_keys=["x"], out_keys=["y", ("nested", "s")], inplace=inplace)(td.clone())
        theirs = TensorDictModule(TwoOut(), in_keys=["x"], out_keys=["y", ("nested", "s")], inplace=inplace)(td.clone())
        assert set(ours.keys(True, True)) == set(theirs.keys(True, True))
        for key in theirs.keys(True, True):
            assert torch.equal(ours[key], theirs[key]), key
    with pytest.raises(RuntimeError, match="returned 2 tensors"):
        TDModule(TwoOut(), in_keys=["x"], out_keys=["y"])(td.clone())
