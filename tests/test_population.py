"""The population (dobnet_trl/training/population.py, stacked.py): K learners stacked into one network equal the K
ordinary networks they were built from, step by step, over sequences with episode starts inside them, and in their gradients."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from omegaconf import OmegaConf
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode

from dobnet_trl import train as T
from dobnet_trl.checkpoints import FINAL_NAME, TrainingError, actor_from_checkpoint, critic_preview_steps, make_models
from dobnet_trl.models.networks import hidden_keys, make_actor_critic
from dobnet_trl.training.builders import make_loss, make_optimizer
from dobnet_trl.training.checks import learner_learning_rates
from dobnet_trl.training.learner import Learner
from dobnet_trl.training.population import Population
from dobnet_trl.training.stacked import (PopulationPolicy, learner_rows, learner_slice, make_population,
                                         parameter_pairs, population_net, unstack)
from dobnet_trl.training.update import rl_update, zero_hidden_at_episode_starts

K, N = 3, 2
ATOL = 1e-5
WEIGHT_ATOL = 1e-5


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


# The RL keys these tests were written for (the default recipe's fine-tuning stage has a 10x slower actor and no
# entropy bonus; a case of test_population_update_equals_each_learners_own_update covers the slower actor)
# (and none of the pure-RL default's training aids: the population refuses the auxiliary loss; the distance
# reward and the training push have their own case below)
# PPO as preset=ppo trains it, but at the default rate and env count (a resume that does not repeat them must not
# see them as conflicting overrides)
PPO_KEYS = ["train.algorithm=ppo", "train.optimizer=adam", "train.value_scale=10.0"]
PLAIN_RL = ["train.actor_lr_scale=1.0", "train.entropy_coeff=0.01", "train.total_frames=5000000",
            "train.aux_disturbance_coeff=0", "train.distance_reward=0", "train.disturbance_bias=0"]


@pytest.fixture
def make_cfg(make_cfg):
    """conftest's make_cfg with the PPO keys these tests were written for (a test passes its own preset or keys
    after, which win) and no DAgger warm start (a test that wants one passes train.warm_start=...)."""
    return lambda *overrides: make_cfg("train.warm_start=null", *PPO_KEYS, *PLAIN_RL, *overrides)


def _setup(make_cfg, method: str = "dobnet_n64", max_steps: int = 200):
    cfg = make_cfg(f"+method={method}", f"env.num_envs={N}", f"env.max_steps={max_steps}", "logger=none")
    env = T.make_env(cfg, num_envs=K * N)
    singles = []
    for k in range(K):
        torch.manual_seed(100 + k)
        singles.append(make_models(cfg, env))
    actor, critic = make_population([a for a, _ in singles], [c for _, c in singles], env.action_spec)
    return cfg, env, singles, actor, critic


def _rollout(env, actor, steps: int):
    """Random-exploration rollout of the population policy (max_steps short: episode starts inside it)."""
    torch.manual_seed(7)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return env.rollout(steps, PopulationPolicy(actor), break_when_any_done=False)


@pytest.mark.parametrize("method", ["dobnet_n64", "ra2c_xu", "a2c"])
def test_population_step_equals_each_learner(make_cfg, method):
    cfg, env, singles, actor, critic = _setup(make_cfg, method, max_steps=4)
    td = _rollout(env, actor, 9)
    assert td["is_init"][:, 4].all()  # a reset inside the rollout: the hidden state restarts there
    policy = PopulationPolicy(actor)
    for t in range(td.shape[1]):
        step = td[:, t].exclude("next", "action", "loc", "scale", "force_loc", "force_scale")
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = policy(step.clone())
            for k, (a, c) in enumerate(singles):
                rows = learner_rows(k, N)
                ref = a(step[rows].clone())
                for key in ["force_loc", "force_scale", "action"] + [("next", h) for h in hidden_keys(cfg.method)]:
                    torch.testing.assert_close(out[key][rows], ref[key], atol=ATOL, rtol=1e-5)
                # the critic, as compute_advantages calls it
                v = critic(step.select(*critic.in_keys).clone())["state_value"][rows]
                torch.testing.assert_close(v, c(step[rows].select(*c.in_keys).clone())["state_value"],
                                           atol=ATOL * 10, rtol=1e-5)


@pytest.mark.parametrize("method", ["dobnet_n64", "ra2c_xu"])
def test_population_sequence_and_gradients_equal_each_learner(make_cfg, method):
    """Recurrent mode over [K * N, T] with episode starts mid-sequence (what the losses see): the same
    distribution parameters as TorchRL's GRUModules of each learner, and learner k's gradients are the single
    model's gradients of the same loss."""
    cfg, env, singles, actor, critic = _setup(make_cfg, method, max_steps=5)
    td = _rollout(env, actor, 12)
    h_keys = hidden_keys(cfg.method)
    zero_hidden_at_episode_starts(td, h_keys)
    assert td["is_init"][:, 5].all() and td["is_init"][:, 10].all()
    with set_recurrent_mode(True):
        pop_dist = actor.get_dist(td.select(*actor.in_keys).clone())
    action = td["action"]
    # per-learner mean: what the population loss sums over learners
    pop_loss = -pop_dist.log_prob(action).reshape(K, -1).mean(1).sum()
    pop_loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in population_net(actor).parameters())
    for k, (a, c) in enumerate(singles):
        rows = learner_rows(k, N)
        with set_recurrent_mode(True):
            dist = a.get_dist(td[rows].select(*a.in_keys).clone())
        torch.testing.assert_close(pop_dist.base_dist.loc[rows], dist.base_dist.loc, atol=ATOL, rtol=1e-5)
        torch.testing.assert_close(pop_dist.base_dist.scale[rows], dist.base_dist.scale, atol=ATOL, rtol=1e-5)
        (-dist.log_prob(action[rows]).mean()).backward()
        pairs = [pair for pair in parameter_pairs(actor, critic, a, c) if pair[1].grad is not None]
        assert len(pairs) == len(list(a.parameters()))  # every actor parameter, none of the critic's
        for stacked, single, transposed in pairs:
            torch.testing.assert_close(learner_slice(stacked.grad, k, transposed), single.grad, atol=1e-4, rtol=1e-4)


def test_unstack_gives_back_each_learner(make_cfg):
    cfg, env, singles, actor, critic = _setup(make_cfg)
    with torch.no_grad():  # move the population's weights so that the copy is visible
        for p in list(actor.parameters()) + list(critic.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    for k in range(K):
        a, c = make_actor_critic(cfg.method, env, obs_scale=cfg.train.obs_scale,
                                 value_scale=float(cfg.train.value_scale),
                                 critic_preview_steps=critic_preview_steps(cfg))
        unstack(actor, critic, k, a, c)
        td = _rollout(env, actor, 3)[:, -1].exclude("next")
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            ref = PopulationPolicy(actor)(td.clone())[learner_rows(k, N)]
            got = a(td[learner_rows(k, N)].clone())
            torch.testing.assert_close(got["force_loc"], ref["force_loc"], atol=ATOL, rtol=1e-5)
            v = critic(td.select(*critic.in_keys).clone())["state_value"][learner_rows(k, N)]
            torch.testing.assert_close(c(td[learner_rows(k, N)].clone())["state_value"], v, atol=1e-4, rtol=1e-5)
        # an ordinary state dict: what per-learner checkpoints store and evaluate loads
        assert set(a.state_dict()) == set(singles[k][0].state_dict())


LRS = [1e-3, 3e-3, 5e-4]  # per-learner rates (train.lr=[...]): learner 0's is the optimizer's, the others scale it


@pytest.mark.parametrize("overrides,lrs", [
    ((), None),  # the default recipe: PPO, Adam, separate clipping, advantage normalisation
    (("train.algorithm=a2c", "train.optimizer=rmsprop", "train.clip_grad=joint", "train.reward_scale=0.1",
      "train.max_grad_norm=1e3"), None),
    ((), LRS),
    (("train.actor_lr_scale=0.1",), None),  # the distillation recipe's fine-tuning stage: the actor at 0.1 x lr
    (("train.algorithm=a2c", "train.optimizer=rmsprop", "train.actor_lr_scale=0.5"), LRS),
    (("train.distance_reward=1.0", "train.disturbance_bias=0.25"), None),  # the pure-RL default's two aids it takes
])
def test_population_update_equals_each_learners_own_update(make_cfg, overrides, lrs):
    """Learner k's update (weights after it, losses, gradient norm) is training.update.rl_update's (one Learner) on its rows of the
    batch from the same weights and seed, also with a learning rate per learner (the ordinary run's train.lr =
    lrs[k]). Tolerance: RMSprop's first step moves each weight by ~10 x lr whatever its gradient, so
    float-rounding differences of tiny gradients show up at ~1e-6 in the weights."""
    n = 4
    cfg = make_cfg("+method=dobnet_n64", f"env.num_envs={n}", "env.max_steps=4", "logger=none",
                   "train.ppo_minibatches=2", "train.ppo_epochs=2", *overrides)
    pop = Population(cfg, K, [100 + k for k in range(K)], num_envs=n, lrs=lrs)
    singles = copy.deepcopy(pop.singles)  # the starting weights (pop.learner(k) overwrites its templates)
    data = _rollout(pop.env, pop.actor, 6)
    assert data["is_init"][:, 4].all()
    pop.generators = [torch.Generator().manual_seed(1000 + k) for k in range(K)]
    _, means, norms = pop.update(data.clone())
    h_keys = hidden_keys(cfg.method)
    for k, (a, c) in enumerate(singles):
        if lrs is not None:
            cfg.train.lr = lrs[k]
        single_loss = make_loss(cfg, a, c)
        single_opt = make_optimizer(cfg, single_loss)
        before = {name: p.detach().clone() for name, p in a.named_parameters()}
        torch.manual_seed(1000 + k)  # the ordinary run draws its minibatches from the global RNG
        _, loss_td, norm = rl_update(cfg, data[learner_rows(k, n)].clone(),
                                     Learner(cfg, a, c, single_loss, single_opt, n, h_keys))
        for key, value in means.items():
            torch.testing.assert_close(value[k], loss_td[key], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(norms[k], norm, atol=1e-3, rtol=1e-4)
        fresh_a, fresh_c = pop.learner(k)
        moved = 0.0
        for (name, p), (_, q) in zip(a.named_parameters(), fresh_a.named_parameters()):
            torch.testing.assert_close(q, p, atol=WEIGHT_ATOL, rtol=1e-5)
            moved = max(moved, float((p.detach() - before[name]).abs().max()))
        # the update moved the weights far more than the tolerance (10x at the 0.1 x actor rate)
        assert moved > 100 * WEIGHT_ATOL * float(cfg.train.actor_lr_scale)
        for p, q in zip(c.parameters(), fresh_c.parameters()):
            torch.testing.assert_close(q, p, atol=WEIGHT_ATOL, rtol=1e-5)
        # the learner's checkpointed optimizer state carries its own rate(s), group by group
        saved = [g["lr"] for g in pop.learner_optimizer_state(k)["param_groups"]]
        assert saved == pytest.approx([g["lr"] for g in single_opt.param_groups], rel=1e-12)


def test_learner_starts_from_the_ordinary_runs_weights(make_cfg):
    """Learner k's initial weights are those train._train builds for seed=seeds[k] (manual_seed, make_env, models)."""
    cfg = make_cfg("+method=dobnet_n64", f"env.num_envs={N}", "logger=none")
    pop = Population(cfg, 2, [5, 9], num_envs=N)
    for k, seed in enumerate([5, 9]):
        torch.manual_seed(seed)
        env = T.make_env(cfg)
        actor, critic = make_models(cfg, env)
        a, c = pop.learner(k)
        for ref, got in ((actor, a), (critic, c)):
            for (name, p), (_, q) in zip(ref.state_dict().items(), got.state_dict().items()):
                assert torch.equal(p, q), name


def test_gru_recurrence_backward_matches_autograd_with_partial_restarts():
    """The written-out BPTT of _GRURecurrence against autograd through the plain step loop, in float64, with
    episode starts in some envs only (the training batches' resets are all at once; a resumed run's are not)."""
    from dobnet_trl.training.stacked import StackedGRU

    torch.manual_seed(0)
    k, b, t_len, h = 3, 5, 7, 4
    gru = StackedGRU([torch.nn.GRU(2, h, batch_first=True) for _ in range(k)]).double()
    x = torch.randn(k, b, t_len, 2, dtype=torch.float64, requires_grad=True)
    stored = torch.randn(k, b, t_len, h, dtype=torch.float64)
    starts = torch.rand(k, b, t_len) < 0.3
    y = gru.sequence(x, stored, starts)
    weight = torch.randn_like(y)
    grads = torch.autograd.grad((y * weight).sum(), [x, *gru.parameters()])
    # reference: autograd through the cell, step by step
    ref_h, ys = stored[:, :, 0], []
    for t in range(t_len):
        if t:
            ref_h = torch.where(starts[:, :, t, None], stored[:, :, t], ref_h)
        ref_h = gru(x[:, :, t], ref_h)
        ys.append(ref_h)
    ref_y = torch.stack(ys, 2)
    ref_grads = torch.autograd.grad((ref_y * weight).sum(), [x, *gru.parameters()])
    torch.testing.assert_close(y, ref_y)
    for got, ref in zip(grads, ref_grads):
        torch.testing.assert_close(got, ref)


@pytest.mark.parametrize("lrs", [None, [7e-4, 2.1e-3]])
def test_train_learners_first_update_equals_ordinary_update_and_writes_learner_checkpoints(make_cfg, tmp_path, lrs):
    """`train.learners=2` end to end: one update per learner (total_frames = one batch), checkpoints in
    learner_k/ that load as ordinary ones; learner k's weights after it are an ordinary learner's (seed
    seeds[k], and train.lr=lrs[k] for `train.lr=[...]`: the reference builds its optimizer from the config the
    checkpoint records) after rl_update on learner k's rows of the same first batch."""
    seeds = [3, 11]
    n, steps = 4, 20
    overrides = ["+method=dobnet_n64", f"env.num_envs={n}", "env.max_steps=20", f"train.total_frames={n * steps}",
                 "train.progress_bar=false", "logger=csv", "train.learners=2", f"train.learners_seeds={seeds}",
                 "train.ppo_epochs=1", f"train.run_dir={tmp_path}"] + ([f"train.lr={lrs}"] if lrs else [])
    cfg = make_cfg(*overrides)
    result = T.train(cfg)
    assert result == result  # every learner's episodes end within the batch: a finite mean return
    # the same first batch, rebuilt as train_population builds it
    cfg = make_cfg(*overrides)
    pop = Population(cfg, 2, seeds, num_envs=n, env_seed=int(cfg.seed))
    singles = copy.deepcopy(pop.singles)
    torch.manual_seed(int(cfg.seed))
    collector = pop.collector(total_frames=pop.frames_per_batch)
    data = next(iter(collector))
    collector.shutdown()
    for k, (actor, critic) in enumerate(singles):
        state = T.load_checkpoint(tmp_path / f"learner_{k}")
        assert state["frames"] == n * steps and state["cfg"]["seed"] == seeds[k]
        assert state["cfg"]["train"]["learners"] == 1 and state["population"]["learner"] == k
        assert state["cfg"]["train"]["lr"] == (lrs[k] if lrs else cfg.train.lr)
        ordinary_cfg = OmegaConf.create(state["cfg"])  # the ordinary run learner k is the equal of
        loss = make_loss(ordinary_cfg, actor, critic)
        optimizer = make_optimizer(ordinary_cfg, loss)
        torch.manual_seed(seeds[k])  # the ordinary run's minibatch permutations
        rl_update(cfg, data[learner_rows(k, n)].clone(),
                  Learner(cfg, actor, critic, loss, optimizer, n, hidden_keys(cfg.method)))
        for name, value in actor.state_dict().items():
            torch.testing.assert_close(state["actor"][name], value, atol=WEIGHT_ATOL, rtol=1e-5)
        for name, value in critic.state_dict().items():
            torch.testing.assert_close(state["critic"][name], value, atol=WEIGHT_ATOL, rtol=1e-5)
        # the learner's optimizer state is the ordinary optimizer's after the same update
        ordinary = optimizer.state_dict()["state"]
        assert state["optimizer"]["state"].keys() == ordinary.keys()
        for i, entry in ordinary.items():
            for key in ("exp_avg", "exp_avg_sq"):
                torch.testing.assert_close(state["optimizer"]["state"][i][key], entry[key], atol=1e-6, rtol=1e-4)
        loaded, _ = actor_from_checkpoint(state)  # what evaluate and export do with it
        assert all(torch.equal(loaded.state_dict()[name], v) for name, v in state["actor"].items())
    assert any((tmp_path).rglob("learner_1/train/episode_reward.csv"))
    if lrs:  # learner 1 resumes as an ordinary run at its own rate (its checkpoint's config and optimizer state)
        T.train(make_cfg("+method=dobnet_n64", f"train.resume={tmp_path / 'learner_1' / FINAL_NAME}",
                         f"train.total_frames={2 * n * steps}", f"train.run_dir={tmp_path / 'resumed'}"))
        state = T.load_checkpoint(tmp_path / "resumed")
        assert state["frames"] == 2 * n * steps and state["cfg"]["train"]["learners"] == 1
        assert state["cfg"]["train"]["lr"] == lrs[1]
        # the linear schedule's rate at the second batch's start, from learner 1's own base rate
        assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(lrs[1] / 2)


def test_train_learners_refuses_what_it_does_not_support(make_cfg, tmp_path):
    base = ["+method=dobnet_n64", "env.num_envs=2", "train.learners=2", "logger=none", f"train.run_dir={tmp_path}"]
    with pytest.raises(TrainingError, match="collector=multi"):
        T.train(make_cfg(*base, "collector=multi"))
    with pytest.raises(TrainingError, match="learners_seeds"):
        T.train(make_cfg(*base, "train.learners_seeds=[1,1]"))


# A population run of 2 learners small enough for a test: 4 envs each, 20-step episodes, checkpoints every 2 updates
RESUMABLE = ["+method=dobnet_n64", "env.num_envs=4", "env.max_steps=20", "train.checkpoint_every_frames=160",
             "train.progress_bar=false", "logger=none", "train.learners=2", "train.learners_seeds=[3,11]"]


def _learner_states(run_dir: Path, name: str = FINAL_NAME) -> list[dict]:
    return [T.load_checkpoint(run_dir / f"learner_{k}" / name) for k in range(2)]


def _assert_same_learners(a: list[dict], b: list[dict]) -> None:
    for x, y in zip(a, b):
        assert x["frames"] == y["frames"] and x["updates"] == y["updates"]
        for part in ("actor", "critic"):
            for name, value in x[part].items():
                torch.testing.assert_close(y[part][name], value, atol=1e-6, rtol=1e-6, msg=f"{part} {name}")
        for i, entry in x["optimizer"]["state"].items():
            for key, value in entry.items():
                torch.testing.assert_close(y["optimizer"]["state"][i][key], value, atol=1e-6, rtol=1e-5)
        assert x["optimizer"]["param_groups"][0]["lr"] == pytest.approx(y["optimizer"]["param_groups"][0]["lr"])
        torch.testing.assert_close(x["population"]["env_rng"], y["population"]["env_rng"])
        assert x["recent_rewards"] == pytest.approx(y["recent_rewards"])


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
@pytest.mark.parametrize("recipe", [[], ["preset=paper_stable"]], ids=["ppo-adam", "a2c-rmsprop-lr-factors"])
def test_population_resumed_from_its_checkpoints_matches_the_uninterrupted_run(make_cfg, tmp_path, recipe):
    """K learners stopped at a checkpoint and resumed (train.resume=[their K checkpoints], into a new folder)
    end with the weights, optimizer state, shared env RNG and recent returns of the run that went on: weights,
    optimizer slices, minibatch generators, the shared env and torch RNG, and the step count all come back. The
    A2C case has two learning rates (the stepped rate factors) and the linear schedule."""
    extra = recipe + (["train.lr=[7e-4,2.1e-3]", "train.frames_per_env=20"] if recipe else [])
    T.train(make_cfg(*RESUMABLE, *extra, "train.total_frames=480", f"train.run_dir={tmp_path / 'a'}"))
    middle = [tmp_path / "a" / f"learner_{k}" / "checkpoint_000000000160.pt" for k in range(2)]
    T.train(make_cfg(*RESUMABLE, *extra, "train.total_frames=480", f"train.run_dir={tmp_path / 'b'}",
                     f"train.resume=[{middle[0]},{middle[1]}]"))
    _assert_same_learners(_learner_states(tmp_path / "a"), _learner_states(tmp_path / "b"))
    state = T.load_checkpoint(tmp_path / "b" / "learner_1")
    assert state["cfg"]["train"]["lr"] == (2.1e-3 if recipe else state["cfg"]["train"]["lr"])
    assert state["cfg"]["seed"] == 11 and state["population"]["seeds"] == [3, 11]


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_population_folder_resumes_in_place_and_an_extension_keeps_every_checkpoint(make_cfg, tmp_path, capsys):
    """train.resume=<population run folder> without train.learners: each learner continues from its latest
    checkpoint in its own learner_k/; extending a finished run turns each final.pt into checkpoint_<frames>.pt, so
    nothing written before is lost."""
    run = tmp_path / "run"
    T.train(make_cfg(*RESUMABLE, "train.total_frames=160", f"train.run_dir={run}"))
    first = _learner_states(run)
    T.train(make_cfg("+method=dobnet_n64", "train.warm_start=null", *PPO_KEYS, *PLAIN_RL[:2], "train.total_frames=320",
                     "logger=none", "train.progress_bar=false", f"train.resume={run}"))
    assert "in place" in capsys.readouterr().out
    for k in range(2):
        names = sorted(p.name for p in (run / f"learner_{k}").glob("*.pt"))
        assert names == ["checkpoint_000000000160.pt", "final.pt"]
        kept = T.load_checkpoint(run / f"learner_{k}" / "checkpoint_000000000160.pt")
        assert all(torch.equal(kept["actor"][n], v) for n, v in first[k]["actor"].items())
    final = _learner_states(run)
    assert [s["frames"] for s in final] == [320, 320] and [s["cfg"]["seed"] for s in final] == [3, 11]
    # a new run over it with train.overwrite=true moves every learner's checkpoints and the .hydra/ aside first
    (run / ".hydra").mkdir()  # what a CLI run writes there (in-process runs write none)
    (run / ".hydra" / "config.yaml").write_text("the first run's config")
    T.train(make_cfg(*RESUMABLE, "train.total_frames=160", "train.overwrite=true", f"train.run_dir={run}"))
    for k in range(2):
        (aside,) = (run / f"learner_{k}").glob("replaced-*")
        assert sorted(p.name for p in aside.iterdir()) == ["checkpoint_000000000160.pt", "final.pt"]
        assert T.load_checkpoint(aside / "final.pt")["frames"] == 320
    assert any((aside / ".hydra").is_dir() for aside in run.glob("replaced-*"))


@pytest.mark.heavy
def test_population_resume_refuses_checkpoints_that_are_not_one_runs_learners(make_cfg, tmp_path):
    """Learners from different points or runs are refused with the files named, before any folder is written;
    K ordinary runs of one config resume as one population (their own episodes are not replayed)."""
    ordinary = []
    for seed, frames in [(0, 160), (1, 160), (2, 80)]:
        folder = tmp_path / f"s{seed}"
        T.train(make_cfg(*RESUMABLE[:-2], f"seed={seed}", f"train.total_frames={frames}",
                         f"train.run_dir={folder}"))
        ordinary.append(folder / FINAL_NAME)
    out = tmp_path / "out"
    with pytest.raises(TrainingError, match=r"different points .*s2/final.pt \(80 frames"):
        T.train(make_cfg("+method=dobnet_n64", f"train.resume=[{ordinary[0]},{ordinary[2]}]",
                         f"train.run_dir={out}"))
    T.train(make_cfg(*RESUMABLE[:-2], "env.num_envs=2", "seed=5", "train.total_frames=160",
                     f"train.run_dir={tmp_path / 'other'}"))
    with pytest.raises(TrainingError, match=r"not a learner of the same run .*env.num_envs: 2"):
        T.train(make_cfg("+method=dobnet_n64", f"train.resume=[{ordinary[0]},{tmp_path / 'other' / FINAL_NAME}]",
                         f"train.run_dir={out}"))
    with pytest.raises(TrainingError, match="names one checkpoint"):
        T.train(make_cfg("+method=dobnet_n64", f"train.resume=[{ordinary[0]}]", f"train.run_dir={out}"))
    assert not out.exists()
    T.train(make_cfg("+method=dobnet_n64", f"train.resume=[{ordinary[0]},{ordinary[1]}]", "train.total_frames=240",
                     f"train.run_dir={out}"))
    final = _learner_states(out)
    assert [s["frames"] for s in final] == [240, 240] and [s["cfg"]["seed"] for s in final] == [0, 1]


@pytest.mark.parametrize("overrides,pattern", [
    (["train.learners=1", "train.lr=[7e-4,2.1e-3]"], r"train.lr=\[0.0007, 0.0021\] lists one rate per learner, "
                                                     r"but train.learners=1"),
    (["train.learners=3", "train.lr=[7e-4,2.1e-3]"], r"train.lr has 2 rates for train.learners=3"),
    (["train.learners=2", "train.lr=[7e-4,2.0]"], r"train.lr=2 is above"),  # each rate is checked
])
def test_list_learning_rates_are_refused_before_anything_is_written(make_cfg, tmp_path, overrides, pattern):
    with pytest.raises(TrainingError, match=pattern):
        T.train(make_cfg("+method=dobnet_n64", "env.num_envs=2", "logger=none", f"train.run_dir={tmp_path / 'run'}",
                         *overrides))
    assert not list(tmp_path.iterdir())


@pytest.mark.heavy
def test_cli_refuses_a_list_rate_for_one_learner_without_leaving_a_folder(tmp_path):
    """Under hydra (which makes its run folder before train runs) the refusal leaves no folder either."""
    import os
    import subprocess
    import sys

    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "+method=dobnet_n64", "train.lr=[7e-4,2.1e-3]",
                           "logger=none", f"hydra.run.dir={run_dir}"], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode != 0 and "lists one rate per learner, but train.learners=1" in proc.stderr
    assert not run_dir.exists()


def test_one_listed_rate_is_every_learners(make_cfg, tmp_path):
    """train.lr=[x]: x for every learner, and with train.learners=1 an ordinary run at x."""
    assert learner_learning_rates(make_cfg("train.learners=3", "train.lr=[2e-3]").train) == [2e-3] * 3
    T.train(make_cfg("+method=a2c", "env.num_envs=2", "env.max_steps=20", "train.total_frames=40", "logger=none",
                     "train.progress_bar=false", "train.lr=[2e-3]", f"train.run_dir={tmp_path}"))
    state = T.load_checkpoint(tmp_path)
    assert state["cfg"]["train"]["lr"] == 2e-3 and state["optimizer"]["param_groups"][0]["lr"] == 2e-3


def _source_checkpoint(make_cfg, tmp_path: Path):
    """A fresh DOB-Net n=64 actor and critic saved as a 1,000-frame checkpoint to start from: (actor, path)."""
    source_cfg = make_cfg("+method=dobnet_n64", f"env.num_envs={N}", "logger=none")
    torch.manual_seed(42)
    actor, critic = make_models(source_cfg, T.make_env(source_cfg))
    source = tmp_path / "source.pt"
    torch.save({"cfg": OmegaConf.to_container(source_cfg, resolve=True), "method": "dobnet_n64", "frames": 1000,
                "actor": actor.state_dict(), "critic": critic.state_dict()}, source)
    return actor, source


def test_train_learners_warm_start_from_one_actor(make_cfg, tmp_path):
    """train.warm_start_from with train.learners: every learner starts from the checkpoint's actor; with a
    critic-only first update (warm_start_critic_updates) its actor is still exactly that actor afterwards."""
    actor, source = _source_checkpoint(make_cfg, tmp_path)
    cfg = make_cfg("+method=dobnet_n64", f"env.num_envs={N}", "env.max_steps=20", f"train.total_frames={N * 20}",
                   "train.progress_bar=false", "logger=none", "train.learners=2", f"train.warm_start_from={source}",
                   "train.warm_start_critic_updates=1", f"train.run_dir={tmp_path / 'run'}")
    T.train(cfg)
    critics = []
    for k in range(2):
        state = T.load_checkpoint(tmp_path / "run" / f"learner_{k}")
        assert state["warm_start"]["from"] == str(source) and state["warm_start"]["from_frames"] == 1000
        for name, value in actor.state_dict().items():
            assert torch.equal(state["actor"][name], value), name
        critics.append(state["critic"])
    assert any(not torch.equal(critics[0][n], critics[1][n]) for n in critics[0])  # own seeds, own critics



@pytest.mark.parametrize("learners", [1, 2])
def test_warm_start_from_log_std_replaces_the_sources_exploration_noise(make_cfg, tmp_path, learners):
    """train.warm_start_from_log_std: the loaded actor's log std set, every other weight the source's (a
    critic-only first update keeps the actor as started), one learner or a population."""
    actor, source = _source_checkpoint(make_cfg, tmp_path)
    cfg = make_cfg("+method=dobnet_n64", f"env.num_envs={N}", "env.max_steps=20", f"train.total_frames={N * 20}",
                   "train.progress_bar=false", "logger=none", f"train.learners={learners}",
                   f"train.warm_start_from={source}", "train.warm_start_from_log_std=-1.5",
                   "train.warm_start_critic_updates=1", f"train.run_dir={tmp_path / 'run'}")
    T.train(cfg)
    folder = tmp_path / "run" / ("learner_1" if learners > 1 else "")
    state = T.load_checkpoint(folder)
    for name, value in actor.state_dict().items():
        if name.endswith("state_independent_scale"):
            assert torch.equal(state["actor"][name], torch.full_like(value, -1.5)), name
        else:
            assert torch.equal(state["actor"][name], value), name


def test_warm_start_from_log_std_needs_an_actor_to_load(make_cfg, tmp_path):
    cfg = make_cfg("+method=dobnet_n64", "train.warm_start_from_log_std=-1.5", f"train.run_dir={tmp_path / 'r'}")
    with pytest.raises(TrainingError, match="train.warm_start_from_log_std=-1.5.*none is named"):
        T.train(cfg)
    assert not (tmp_path / "r").exists()


def _welch_t(a: list[float], b: list[float]) -> float:
    from statistics import mean, variance

    return (mean(a) - mean(b)) / (variance(a) / len(a) + variance(b) / len(b)) ** 0.5


@pytest.mark.heavy  # a population of 3 and 3 ordinary runs, each evaluated: ~24 s
def test_learners_reach_the_quality_distribution_of_separate_runs(make_cfg, tmp_path):
    """K = 3 learners in one process against the same 3 seeds as ordinary runs, each final checkpoint evaluated by
    dobnet_trl.evaluate on the same seeded episodes. Learner k starts from exactly run k's weights (the shipped
    clone's actor via train.warm_start_from, the seed's critic), but the two see different episodes and action
    noise (one population env and RNG), so after the first update they agree in distribution only, not to float
    tolerance. The regime: 10 actor updates after 2 critic-only ones at train.lr=1e-3 pull the clone off its
    quality (the fresh critic's advantages are noise: why warm_start_critic_updates defaults to 50), a large and
    seed-dependent change (measured: return -49 -> -160 .. -380, about 100 apart between seeds).
    Per metric (return, late distance, converged radius), with Welch's t over two groups of 3 (about 4 degrees of
    freedom: |t| < 3 is roughly the two-sided 95 % band): the population's learners are consistent with the
    separate runs (|t| < 3), and both groups are far from the source (|t| > 3 against it). So the band is tighter
    than the change training makes: a population whose learners did not train, or trained at another rate, fails."""
    from statistics import mean, stdev

    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.evaluate import evaluate

    seeds, n, updates = [0, 1, 2], 8, 12
    # a fixed clone (the 40-round default's seed 2, shipped until session 6), not whichever model is shipped now:
    # the band below was sized on its regime (a better clone can land nearer to where the updates pull it)
    source = Path(__file__).resolve().parent.parent / "pretrained" / "seeds" / "dobnet_n64-large-s2-dagger.pt"
    base = ["+method=dobnet_n64", f"env.num_envs={n}", f"train.total_frames={n * 20 * updates}", "logger=none",
            "train.progress_bar=false", "train.lr=1e-3", "train.lr_schedule=constant",
            f"train.warm_start_from={source}", "train.warm_start_critic_updates=2"]
    T.train(make_cfg(*base, "train.learners=3", f"train.learners_seeds={seeds}", f"train.run_dir={tmp_path / 'pop'}"))
    for s in seeds:
        T.train(make_cfg(*base, f"seed={s}", f"train.run_dir={tmp_path / f'run{s}'}"))

    def metrics(checkpoint: Path) -> dict:
        cfg = compose(["+method=dobnet_n64", "disturbance=large", f"checkpoint={checkpoint}", "episodes=16",
                       "seed=1000", "save_arrays=false"], config_name="evaluate")
        return evaluate(cfg)[0]

    reference = metrics(source)
    population = [metrics(tmp_path / "pop" / f"learner_{k}" / FINAL_NAME) for k in range(3)]
    separate = [metrics(tmp_path / f"run{s}" / FINAL_NAME) for s in seeds]
    assert len({m["realisation_sha256"] for m in [reference, *population, *separate]}) == 1  # the same episodes
    for name, read in [("return_mean", lambda m: m["return_mean"]),
                       ("distance 101-200", lambda m: m["distance"]["steps_101_200"]["median"]),
                       ("converged radius", lambda m: m["converged_radius"]["median"])]:
        pop, sep, ref = [read(m) for m in population], [read(m) for m in separate], read(reference)
        assert abs(_welch_t(pop, sep)) < 3, (name, pop, sep)
        for group in (pop, sep):
            assert abs(mean(group) - ref) > 3 * stdev(group) / len(group) ** 0.5, (name, ref, group)
