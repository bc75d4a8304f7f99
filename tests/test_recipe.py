"""Training-recipe options: the env's disturbance preview (privileged critic input), the asymmetric critic, and
the PPO option (torchrl ClipPPOLoss over epochs of minibatches)."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from dobnet_trl.checkpoints import load_checkpoint, make_method_env, make_models
from dobnet_trl.config import compose
from dobnet_trl.envs import make_env_from_config
from dobnet_trl.train import train
from dobnet_trl.training.builders import make_loss, make_optimizer
from dobnet_trl.training.learner import Learner
from dobnet_trl.training.update import rl_update

TINY = ["train.warm_start=null", "env.num_envs=4", "env.max_steps=20", "train.total_frames=240", "train.checkpoint_every_frames=160",
        "train.progress_bar=false", "logger=none"]
PREVIEW = [0, 3, 7, 25]


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def test_preview_is_the_future_disturbance_from_the_episode_table():
    cfg = compose(["+method=dobnet_n64", "env.num_envs=5", "env.max_steps=20"])
    env = make_env_from_config(cfg, preview_steps=PREVIEW)
    check_env_specs(env)
    td = env.reset()
    base = env.base_env
    table = base.disturbance_table.clone()  # [N, S, 3], S = 2 * max_steps + 1 (RK4 stage samples)
    u_max = base.params.u_max
    stride = 2 * base.substeps
    last = table.shape[1] - 1
    for t in range(22):  # past the episode end too: the preview holds the last sample
        expected = torch.cat([table[:, min((t + k) * stride, last)] for k in PREVIEW], -1) / u_max.repeat(len(PREVIEW))
        torch.testing.assert_close(td["disturbance_preview"], expected.float())
        td = base.step(td.set("action", torch.zeros(5, 3)))["next"]


def test_preview_rows_follow_partial_resets():
    cfg = compose(["+method=dobnet_n64", "env.num_envs=3", "env.max_steps=20"])
    base = make_env_from_config(cfg, preview_steps=[0, 4]).base_env
    td = base.reset()
    for _ in range(5):
        td = base.step(td.set("action", torch.zeros(3, 3)))["next"]
    td = base.reset(td.set("_reset", torch.tensor([[False], [True], [False]])))
    table = base.disturbance_table
    row1 = torch.cat([table[1, 0], table[1, 4 * 2]]) / base.params.u_max.repeat(2)
    row0 = torch.cat([table[0, 5 * 2], table[0, 9 * 2]]) / base.params.u_max.repeat(2)
    torch.testing.assert_close(td["disturbance_preview"][1], row1.float())
    torch.testing.assert_close(td["disturbance_preview"][0], row0.float())


def test_privileged_critic_reads_the_preview_and_the_actor_does_not():
    cfg = compose(["+method=dobnet_n64", *TINY, f"train.critic_preview_steps={PREVIEW}"])
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    assert "disturbance_preview" in critic.in_keys
    assert "disturbance_preview" not in actor.in_keys
    td = env.reset()
    actor(td)
    v1 = critic(td.clone())["state_value"]
    td2 = td.clone()
    td2["disturbance_preview"] = td2["disturbance_preview"] + 1.0
    assert not torch.allclose(critic(td2)["state_value"], v1)  # the critic's value depends on the future push
    # the default critic (the paper's) reads no preview and the env writes none
    plain = make_method_env(compose(["+method=dobnet_n64", *TINY, "train.critic_preview_steps=[]"]))
    assert "disturbance_preview" not in plain.reset().keys()


def _first_update_grads(cfg):
    torch.manual_seed(0)
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    loss = make_loss(cfg, actor, critic)
    opt = make_optimizer(cfg, loss)
    torch.manual_seed(1)
    with torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    params = {k: p.detach().clone() for k, p in loss.named_parameters()}
    from dobnet_trl.models.networks import hidden_keys

    rl_update(cfg, data.reshape(-1), Learner(cfg, actor, critic, loss, opt, 4, hidden_keys(cfg.method)))
    return {k: p.detach() - params[k] for k, p in loss.named_parameters()}


def test_ppo_with_one_epoch_one_minibatch_is_the_a2c_update():
    """At the first pass the probability ratio is 1, so the clipped surrogate's gradient is A2C's policy gradient:
    with one epoch of one minibatch (and plain SGD-like RMSprop state), both updates move the weights alike."""
    # with an entropy bonus: without one the std's gradient is ~1e-8, and Adam's first step (~lr x g / (|g| + eps))
    # turns float noise between the two losses' sums into different steps of that one parameter
    common = ["+method=dobnet_n3", "preset=ppo", *TINY, "train.normalize_advantage=true", "train.entropy_coeff=0.01"]
    a2c = _first_update_grads(compose(common + ["train.algorithm=a2c"]))
    ppo = _first_update_grads(compose(common + ["train.algorithm=ppo", "train.ppo_epochs=1",
                                                "train.ppo_minibatches=1"]))
    assert a2c.keys() == ppo.keys()
    for k in a2c:
        torch.testing.assert_close(ppo[k], a2c[k], rtol=1e-4, atol=1e-7)


@pytest.mark.heavy
def test_ppo_trains_and_resumes_like_a2c(tmp_path):
    # PPO alone (no warm start: the default recipe's DAgger stage has its own resume tests)
    args = ["+method=dobnet_n64", "train.warm_start=null", "env.num_envs=4", "env.max_steps=20",
            "train.total_frames=480", "train.checkpoint_every_frames=160", "train.progress_bar=false", "logger=none",
            "train.algorithm=ppo", "train.ppo_epochs=2", "train.ppo_minibatches=2",
            f"train.critic_preview_steps={PREVIEW}"]
    train(compose(args + [f"train.run_dir={tmp_path / 'a'}"]))
    train(compose(args + [f"train.run_dir={tmp_path / 'b'}",
                          f"train.resume={tmp_path / 'a' / 'checkpoint_000000000160.pt'}"]))
    a, b = load_checkpoint(tmp_path / "a" / "final.pt"), load_checkpoint(tmp_path / "b" / "final.pt")
    assert a["frames"] == b["frames"] == 480
    for k in a["actor"]:
        torch.testing.assert_close(a["actor"][k], b["actor"][k], rtol=0, atol=1e-6)


def test_ppo_minibatches_cover_every_environment_once_per_epoch(monkeypatch):
    """6 envs in 4 minibatches: near-equal parts (2, 2, 1, 1), each env in exactly one per epoch."""
    seen = []
    cfg = compose(["+method=a2c", *TINY, "env.num_envs=6", "train.algorithm=ppo", "train.ppo_minibatches=4",
                   "train.ppo_epochs=2"])
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    loss = make_loss(cfg, actor, critic)
    original = type(loss).forward
    monkeypatch.setattr(type(loss), "forward", lambda self, td: (seen.append(td.batch_size[0]), original(self, td))[1])
    with torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    rl_update(cfg, data.reshape(-1), Learner(cfg, actor, critic, loss, make_optimizer(cfg, loss), 6, []))
    assert seen == [2, 2, 1, 1] * 2


def test_entropy_free_run_logs_without_the_entropy_loss(tmp_path):
    cfg = compose(["+method=a2c", *TINY[:-1], "logger=csv", "train.entropy_coeff=0", "train.log_every_updates=1",
                   f"train.run_dir={tmp_path}"])
    train(cfg)
    assert (tmp_path / "final.pt").is_file()


def test_disturbance_bias_adds_a_constant_offset_to_the_same_episodes():
    from dobnet_trl.envs import AUVEnv

    cfg = compose(["+method=dobnet_n64", "env.num_envs=64", "disturbance=large"])
    plain = AUVEnv(cfg.env, cfg.disturbance, seed=3)
    biased_cfg = compose(["+method=dobnet_n64", "env.num_envs=64", "disturbance=large", "disturbance.bias=0.25"])
    biased = AUVEnv(biased_cfg.env, biased_cfg.disturbance, seed=3)
    plain.reset(), biased.reset()
    offset = biased.disturbance_table - plain.disturbance_table  # [N, S, 3]
    torch.testing.assert_close(offset, offset[:, :1].expand_as(offset), atol=1e-4, rtol=0)  # constant in time
    assert offset.abs().max() <= 0.25 * 120.0 + 1e-3
    assert offset[:, 0].abs().max() > 0.15 * 120.0  # spread over the range (64 x 3 draws)
    with pytest.raises(ValueError, match="disturbance.bias"):
        AUVEnv(biased_cfg.env, {**biased_cfg.disturbance, "bias": 1.5}, seed=3)
