"""The pure-RL recipe options: the training-only distance reward, the auxiliary disturbance loss of DOB-Net's
embedding, and the KL-adaptive PPO learning rate (conf/config.yaml, docs/guide/training-recipe.md)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from dobnet_trl.checkpoints import TrainingError, load_checkpoint, make_method_env, make_models
from dobnet_trl.config import compose
from dobnet_trl.train import train
from dobnet_trl.training.aids import ReturnNormalizer
from dobnet_trl.training.builders import make_loss, make_optimizer
from dobnet_trl.training.update import adapt_learning_rate, shape_rewards

REPO = Path(__file__).resolve().parent.parent
TINY = ["train.warm_start=null", "env.num_envs=4", "env.max_steps=20", "train.total_frames=480",
        "train.checkpoint_every_frames=160", "train.progress_bar=false", "logger=none", "train.algorithm=ppo",
        "train.ppo_epochs=2", "train.ppo_minibatches=2"]


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _rollout(cfg):
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    with torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    return env, actor, critic, data


def test_distance_reward_subtracts_the_distance_to_the_target_then_scales():
    cfg = compose(["+method=a2c", *TINY, "train.distance_reward=0.5", "train.reward_scale=0.1"])
    _, _, _, data = _rollout(cfg)
    reward = data["next", "reward"].clone()
    distance = data["next", "observation"][..., :3].norm(dim=-1, keepdim=True)
    shape_rewards(cfg, data)
    torch.testing.assert_close(data["next", "reward"], (reward - 0.5 * distance) * 0.1)


def test_precision_reward_costs_one_minus_exp_of_the_distance_over_its_scale():
    cfg = compose(["+method=a2c", *TINY, "train.distance_reward=0.5", "train.precision_reward=2.0",
                   "train.precision_scale=0.05"])
    _, _, _, data = _rollout(cfg)
    reward = data["next", "reward"].clone()
    distance = data["next", "observation"][..., :3].norm(dim=-1, keepdim=True)
    shape_rewards(cfg, data)
    torch.testing.assert_close(data["next", "reward"],
                               reward - 0.5 * distance - 2.0 * (1 - torch.exp(-distance / 0.05)))
    # the term's shape: 0 on the target, c (1 - 1/e) at one scale, bounded by c far away; never a bonus
    cfg = compose(["+method=a2c", *TINY, "train.precision_reward=1.0", "train.precision_scale=0.1"])
    observation = torch.zeros(1, 3, 6)
    observation[0, 1, 0], observation[0, 2, 0] = 0.1, 50.0
    td = TensorDict({"next": {"reward": torch.zeros(1, 3, 1), "observation": observation}}, batch_size=[1, 3])
    shape_rewards(cfg, td)
    torch.testing.assert_close(td["next", "reward"].flatten(),
                               torch.tensor([0.0, -(1 - math.exp(-1.0)), -1.0]))


def test_without_a_distance_reward_the_rewards_are_the_envs():
    cfg = compose(["+method=a2c", *TINY, "train.distance_reward=0"])
    _, _, _, data = _rollout(cfg)
    reward = data["next", "reward"]
    shape_rewards(cfg, data)
    assert data["next", "reward"] is reward


def test_return_normalizer_divides_by_the_std_of_every_discounted_return_seen():
    gamma = 0.9
    reward = torch.tensor([[1.0, 2.0, -1.0, 0.5], [0.0, -3.0, 1.0, 2.0]]).unsqueeze(-1)  # [envs, time, 1]
    done = torch.zeros_like(reward, dtype=torch.bool)
    done[0, 1] = True  # env 0's episode ends after its second step
    norm = ReturnNormalizer(num_envs=2, gamma=gamma)
    seen = []
    for env in range(2):
        running = 0.0
        for step in range(4):
            running = running * gamma + float(reward[env, step])
            seen.append(running)
            if done[env, step]:
                running = 0.0
    out = norm(reward, done)
    std = torch.tensor(seen, dtype=torch.float64).var(unbiased=False).sqrt()
    torch.testing.assert_close(out, (reward / std).float())
    # a second batch continues env 1's return (not ended) and restarts env 0's
    second = torch.ones(2, 1, 1)
    norm(second, torch.zeros_like(second, dtype=torch.bool))
    torch.testing.assert_close(norm.running_return.squeeze(-1),
                               torch.tensor([(-1.0 * gamma + 0.5) * gamma + 1.0, seen[-1] * gamma + 1.0],
                                            dtype=torch.float64))
    seen += [float(norm.running_return[0]), float(norm.running_return[1])]
    torch.testing.assert_close(norm.var, torch.tensor(seen, dtype=torch.float64).var(unbiased=False))


def test_kl_adaptive_rate_moves_by_1_5_keeps_the_groups_ratio_and_its_bounds():
    cfg = compose(["+method=a2c", *TINY, "train.desired_kl=0.01", "train.lr_schedule=constant",
                   "train.actor_lr_scale=0.1", "train.lr=1e-3"])
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    optimizer = make_optimizer(cfg, make_loss(cfg, actor, critic))
    rates = lambda: [g["lr"] for g in optimizer.param_groups]  # noqa: E731
    assert rates() == pytest.approx([1e-4, 1e-3])
    adapt_learning_rate(cfg, optimizer, kl=0.05)  # > 2 x desired: slower
    assert rates() == pytest.approx([1e-4 / 1.5, 1e-3 / 1.5])
    adapt_learning_rate(cfg, optimizer, kl=0.01)  # inside the band: unchanged
    assert rates() == pytest.approx([1e-4 / 1.5, 1e-3 / 1.5])
    for _ in range(40):  # < desired / 2: faster, up to the base rate's bound 1e-2
        adapt_learning_rate(cfg, optimizer, kl=0.0)
    assert rates() == pytest.approx([1e-3, 1e-2])
    for _ in range(60):
        adapt_learning_rate(cfg, optimizer, kl=1.0)
    assert rates() == pytest.approx([1e-6, 1e-5])


def test_disturbance_readout_trains_the_observer_and_not_the_controller():
    cfg = compose(["+method=dobnet_n64", *TINY, "train.aux_disturbance_coeff=2.0"])
    _, actor, critic, data = _rollout(cfg)
    loss = make_loss(cfg, actor, critic)
    readout = loss.disturbance_readout
    # its read-out is in the optimizer (via the loss), the observer's weights are not duplicated there
    params = [p for g in make_optimizer(cfg, loss).param_groups for p in g["params"]]
    assert len({id(p) for p in params}) == len(params)
    assert any(p is readout.head.weight for p in params)
    value = readout(data.reshape(4, -1))
    assert value.ndim == 0 and torch.isfinite(value) and value > 0
    value.backward()
    named = dict(actor.named_parameters())
    observer = [n for n in named if "module.0.module.1" in n or "module.0.module.2" in n]
    assert observer and all(named[n].grad is not None and named[n].grad.abs().sum() > 0 for n in observer)
    untouched = [n for n in named if named[n].grad is None]
    assert untouched  # the dynamics GRU and the controller get no gradient from the auxiliary loss
    assert all(p.grad is None for p in critic.parameters())


def test_disturbance_readout_target_is_the_true_disturbance_in_thrust_limit_units():
    cfg = compose(["+method=dobnet_n3", *TINY, "train.aux_disturbance_coeff=1.0"])
    _, actor, critic, data = _rollout(cfg)
    readout = make_loss(cfg, actor, critic).disturbance_readout
    batch = data.reshape(4, -1)
    with torch.no_grad():
        readout.head.weight.zero_()
        readout.head.bias.zero_()
        target = batch["next", "disturbance"] / torch.tensor(cfg.env.u_max)
        assert readout(batch) == pytest.approx(float((target ** 2).mean()), rel=1e-5)


@pytest.mark.heavy
def test_training_with_every_option_logs_and_resumes_bit_for_bit(tmp_path):
    args = ["+method=dobnet_n64", *TINY, "train.distance_reward=1.0", "train.aux_disturbance_coeff=1.0",
            "train.desired_kl=0.01", "train.lr_schedule=constant", "train.normalize_return=true"]
    train(compose(args + [f"train.run_dir={tmp_path / 'a'}"]))
    train(compose(args + [f"train.run_dir={tmp_path / 'b'}",
                          f"train.resume={tmp_path / 'a' / 'checkpoint_000000000160.pt'}"]))
    a, b = load_checkpoint(tmp_path / "a" / "final.pt"), load_checkpoint(tmp_path / "b" / "final.pt")
    assert a["frames"] == b["frames"] == 480
    assert "disturbance_readout" in a and "return_normalizer" in a
    torch.testing.assert_close(a["return_normalizer"]["var"], b["return_normalizer"]["var"], rtol=0, atol=0)
    for k in a["actor"]:
        torch.testing.assert_close(a["actor"][k], b["actor"][k], rtol=0, atol=1e-6)
    assert a["optimizer"]["param_groups"][0]["lr"] == b["optimizer"]["param_groups"][0]["lr"]


@pytest.mark.parametrize("overrides, message", [
    (["+method=ra2c_xu", "train.aux_disturbance_coeff=1.0"], "has none"),
    (["+method=dobnet_n64", "train.desired_kl=0.01", "train.algorithm=a2c", "train.lr_schedule=constant"],
     "needs train.algorithm=ppo"),
    (["+method=dobnet_n64", "train.desired_kl=0.01", "train.lr_schedule=linear"], "train.lr_schedule=constant"),
    (["+method=dobnet_n64", "train.desired_kl=0"], "must be null"),
    (["+method=dobnet_n64", "train.distance_reward=-1"], "must be >= 0"),
    (["+method=dobnet_n64", "train.precision_reward=-1"], "train.precision_reward must be >= 0"),
    (["+method=dobnet_n64", "train.precision_scale=0"], "train.precision_scale must be > 0"),
    (["+method=dobnet_n64", "train.aux_disturbance_coeff=1.0", "train.learners=2"], "does not support"),
])
def test_bad_rl_options_are_refused_with_their_name(tmp_path, overrides, message):
    cfg = compose(TINY + overrides + [f"train.run_dir={tmp_path / 'r'}"])
    with pytest.raises(TrainingError, match=message):
        train(cfg)
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_the_main_commands_default_trains_by_rl_without_a_teacher():
    cfg = compose(["+method=dobnet_n64"])
    t = cfg.train
    assert t.warm_start is None and t.warm_start_from is None  # no teacher, no clone to start from
    assert t.algorithm in ("ppo", "a2c") and int(t.total_frames) > 0  # RL frames: the policy learns by RL
    assert cfg.method.name == "dobnet_n64" and cfg.method.arch == "dobnet"


def test_preset_distill_is_the_recipe_of_the_shipped_distilled_seeds():
    """preset=distill spells out the DAgger recipe the distilled reproduction was trained with: every train key
    that checkpoint recorded (and the env count) is the preset's."""
    state = load_checkpoint(REPO / "pretrained" / "seeds" / "dobnet_n64-large-s0-distill-0M-64envs.pt")
    cfg = compose(["+method=dobnet_n64", "preset=distill"])
    recorded = state["cfg"]["train"]
    skip = {"resume", "run_dir", "overwrite", "progress_bar", "log_every_updates", "learners", "learners_seeds",
            "total_frames"}  # run bookkeeping; total_frames: 0 RL frames (the seed ran one critic-only update)
    differ = {k: (v, cfg.train[k]) for k, v in recorded.items() if k not in skip and k in cfg.train
              and v != (list(cfg.train[k]) if hasattr(cfg.train[k], "__len__") and not isinstance(cfg.train[k], str)
                        else cfg.train[k])}
    assert differ == {}
    assert state["cfg"]["env"]["num_envs"] == cfg.env.num_envs == 64
    assert cfg.train.warm_start == "predictive_mpc" and int(cfg.train.total_frames) == 0


def test_the_shipped_rl_seeds_were_trained_by_the_main_commands_recipe():
    """pretrained/rl/dobnet_n64-large-s{0,1,2}.pt were trained with exactly what `python -m dobnet_trl.train
    +method=dobnet_n64` trains today (= preset=paper_stable): every training key of their stored config is the
    default's, and the keys they predate mean what their run did (train.ABSENT_MEANS, all off by default)."""
    from omegaconf import OmegaConf

    from dobnet_trl.config import flatten
    from dobnet_trl.training.resume import ABSENT_MEANS

    default = flatten(OmegaConf.to_container(compose(["+method=dobnet_n64"]), resolve=True))
    assert default == flatten(OmegaConf.to_container(compose(["+method=dobnet_n64", "preset=paper_stable"]),
                                                      resolve=True))
    bookkeeping = ("train.resume", "train.run_dir", "train.overwrite", "train.progress_bar", "train.log_every_updates",
                   "train.checkpoint_every_frames", "train.learners", "logger", "threads", "seed", "hydra")
    for seed in (0, 1, 2):
        state = load_checkpoint(REPO / "pretrained" / "rl" / f"dobnet_n64-large-s{seed}.pt")
        stored = {**ABSENT_MEANS, **flatten(state["cfg"])}
        differ = {k: (v, default.get(k)) for k, v in stored.items()
                  if not k.startswith(bookkeeping) and v != default.get(k)}
        assert differ == {}, seed
        assert state["cfg"]["seed"] == seed and state["frames"] >= int(default["train.total_frames"])
        assert state["warm_start"] is None  # no teacher, no clone


def test_the_training_push_reaches_the_training_env_only():
    from dobnet_trl.envs import make_env_from_config
    from dobnet_trl.envs.disturbances import BiasedDisturbance

    cfg = compose(["+method=dobnet_n64", "env.num_envs=3", "train.disturbance_bias=0.3"])
    train_env = make_method_env(cfg).base_env
    assert isinstance(train_env.disturbance, BiasedDisturbance) and train_env.disturbance.bias == 0.3
    assert cfg.disturbance.bias == 0.0  # the config itself is left as given
    evaluation_env = make_env_from_config(cfg, num_envs=3, seed=0).base_env
    assert not isinstance(evaluation_env.disturbance, BiasedDisturbance)
    with pytest.raises(TrainingError, match="both set the training push"):
        train(compose(["+method=dobnet_n64", *TINY, "train.disturbance_bias=0.3", "disturbance.bias=0.2"]))


def test_a_checkpoint_from_before_the_options_resumes_without_them(tmp_path):
    """A checkpoint whose config predates the pure-RL aids trained without them: its resume goes on without them,
    not with today's defaults (which switch them on)."""
    args = ["+method=dobnet_n64", *TINY, "train.distance_reward=0", "train.aux_disturbance_coeff=0",
            "train.disturbance_bias=0", "train.total_frames=160"]
    train(compose(args + [f"train.run_dir={tmp_path}"]))
    state = torch.load(tmp_path / "final.pt", weights_only=True)
    for key in ("distance_reward", "aux_disturbance_coeff", "disturbance_bias", "normalize_return", "desired_kl"):
        del state["cfg"]["train"][key]
    torch.save(state, tmp_path / "final.pt")
    train(compose(["+method=dobnet_n64", f"train.resume={tmp_path}", "train.total_frames=320",
                   "train.progress_bar=false", "logger=none"]))
    resumed = load_checkpoint(tmp_path / "final.pt")
    assert resumed["frames"] == 320 and "disturbance_readout" not in resumed
    t = resumed["cfg"]["train"]
    assert (t["distance_reward"], t["aux_disturbance_coeff"], t["disturbance_bias"], t["normalize_return"],
            t["desired_kl"]) == (0.0, 0.0, 0.0, False, None)


def test_resuming_with_an_aid_the_checkpoint_lacks_is_refused_with_its_name(tmp_path):
    args = ["+method=dobnet_n64", *TINY, "train.total_frames=160"]
    train(compose(args + [f"train.run_dir={tmp_path}"]))
    with pytest.raises(TrainingError, match=r"train.aux_disturbance_coeff=1.0 \(checkpoint: 0.0\)"):
        train(compose(["+method=dobnet_n64", f"train.resume={tmp_path}", "train.total_frames=320",
                       "train.aux_disturbance_coeff=1.0", "train.progress_bar=false", "logger=none"]))
    assert load_checkpoint(tmp_path / "final.pt")["frames"] == 160  # nothing written over


def test_warm_start_critic_starts_the_fine_tuning_from_the_source_runs_critic(tmp_path):
    """train.warm_start_critic (RL fine-tuning of an RL run): the critic comes from the source with the actor. At a
    vanishing rate, one update leaves it the source's; without the option the critic is a fresh one."""
    base = ["+method=a2c", *TINY, "train.algorithm=a2c"]
    train(compose(base + [f"train.run_dir={tmp_path / 'source'}"]))
    source = load_checkpoint(tmp_path / "source" / "final.pt")
    for flag in (True, False):
        run = tmp_path / f"tuned-{flag}"
        train(compose(base + [f"train.run_dir={run}", f"train.warm_start_from={tmp_path / 'source' / 'final.pt'}",
                              f"train.warm_start_critic={str(flag).lower()}", "train.total_frames=80", "seed=7",
                              "train.lr=1e-9", "train.warm_start_critic_updates=0"]))
        tuned = load_checkpoint(run / "final.pt")
        for key, value in source["actor"].items():
            torch.testing.assert_close(tuned["actor"][key], value, atol=1e-6, rtol=0)
        same = all(torch.allclose(tuned["critic"][k], v, atol=1e-6) for k, v in source["critic"].items())
        assert same is flag
    with pytest.raises(TrainingError, match="train.warm_start_critic=true"):  # by name, for a population
        train(compose(base + [f"train.run_dir={tmp_path / 'pop'}", "train.learners=2", "train.warm_start_critic=true",
                              f"train.warm_start_from={tmp_path / 'source' / 'final.pt'}"]))
