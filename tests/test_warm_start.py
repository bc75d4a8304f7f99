"""train.warm_start: DAgger from a classical teacher (dobnet_trl/training/warm_start.py), then RL with critic-only
updates."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.checkpoints import make_models
from dobnet_trl.config import compose
from dobnet_trl.models.plain_actor import FastPolicy
from dobnet_trl.train import TrainingError, load_checkpoint, make_env, train
from dobnet_trl.training.builders import make_loss, make_optimizer
from dobnet_trl.training.learner import Learner
from dobnet_trl.training.update import rl_update
from dobnet_trl.training.warm_start import TeacherMix, cloning_loss, make_teacher, set_log_std, warm_start

# total_frames 0 (the clone alone) unless a test gives its RL frames: these tests were written when that was the
# default; the distillation recipe (preset=distill) still has it
TINY = ["env.num_envs=4", "env.max_steps=20", "train.progress_bar=false", "logger=none", "disturbance=large",
        "train.total_frames=0"]
NO_WARM = ["train.warm_start=null"]  # the default recipe's DAgger stage, off where a test does not exercise it
WARM = ["train.warm_start=dobc", "train.warm_start_rounds=2", "train.warm_start_epochs=1",
        "train.warm_start_minibatch_envs=2", "train.warm_start_polish_epochs=0"]


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _setup(overrides=()):
    cfg = compose(["+method=dobnet_n64", *TINY, *overrides])
    torch.manual_seed(0)
    env = make_env(cfg)
    actor, critic = make_models(cfg, env)
    return cfg, env, actor, critic


def _study():
    """scripts/study.py as a module (its arms and clone recipes are tied to the presets and defaults here)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("study", Path(__file__).parent.parent / "scripts" / "study.py")
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    return study


def _teacher_rollout(cfg, env, policy, seed):
    env.set_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(int(cfg.env.max_steps), policy, break_when_any_done=False)


def test_mix_applies_the_teacher_where_asked_and_labels_every_step():
    cfg, _, actor, _ = _setup()
    env = make_env(cfg)
    teacher = make_teacher("dobc", cfg, env)
    env.append_transform(get_primers_from_module(teacher))
    mix = TeacherMix(FastPolicy(actor), teacher)
    mix.teacher_rows = torch.tensor([True, False, True, False])
    data = _teacher_rollout(cfg, env, mix, seed=3)
    applied = data["action"]
    torch.testing.assert_close(applied[mix.teacher_rows], data["teacher_action"][mix.teacher_rows])
    assert not torch.allclose(applied[~mix.teacher_rows], data["teacher_action"][~mix.teacher_rows])
    # the teacher driving alone: the same actions as the teacher rows of the mix (same seed, same episodes)
    env2 = make_env(cfg)
    alone = make_teacher("dobc", cfg, env2)
    env2.append_transform(get_primers_from_module(alone))
    ref = _teacher_rollout(cfg, env2, alone, seed=3)
    torch.testing.assert_close(ref["action"][mix.teacher_rows], applied[mix.teacher_rows])


def test_cloning_loss_is_zero_on_the_actors_own_actions_and_has_gradients():
    cfg, env, actor, _ = _setup()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(int(cfg.env.max_steps), FastPolicy(actor), break_when_any_done=False)
    u_max = env.action_spec.space.high.reshape(-1, 3)[0]
    data.set("teacher_action", data["action"])
    assert cloning_loss(actor, data, u_max).item() < 1e-10
    data.set("teacher_action", torch.zeros_like(data["action"]))
    loss = cloning_loss(actor, data, u_max)
    loss.backward()
    grads = [p.grad for p in actor.parameters() if p.grad is not None]
    assert loss.item() > 0 and grads and all(torch.isfinite(g).all() for g in grads)


def test_set_log_std_sets_the_exploration_std():
    cfg, env, actor, _ = _setup()
    set_log_std(actor, -2.0)
    td = FastPolicy(actor)(env.reset())
    torch.testing.assert_close(td["scale"], torch.full_like(td["scale"], torch.tensor(-2.0).exp().item()))


@pytest.mark.heavy
def test_dagger_moves_the_student_towards_the_teacher():
    cfg, env, actor, _ = _setup([*WARM, "train.warm_start_rounds=3", "train.warm_start_epochs=10",
                                 "train.warm_start_lr=3e-3"])
    # a fixed labelled set: the teacher's own episodes on other seeds
    probe_env = make_env(cfg)
    teacher = make_teacher("dobc", cfg, probe_env)
    probe_env.append_transform(get_primers_from_module(teacher))
    mix = TeacherMix(FastPolicy(actor), teacher)
    mix.teacher_rows = torch.ones(4, dtype=torch.bool)
    probe = _teacher_rollout(cfg, probe_env, mix, seed=99)
    for key in ("observer_hidden", "dynamics_hidden"):
        probe.set(key, torch.zeros_like(probe[key]))
    u_max = env.action_spec.space.high.reshape(-1, 3)[0]
    with torch.no_grad():
        before = cloning_loss(actor, probe, u_max).item()
    result = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None)
    with torch.no_grad():
        after = cloning_loss(actor, probe, u_max).item()
    assert result.rounds == 3 and result.frames == 3 * 4 * 20
    assert [h["round"] for h in result.history] == [1, 2, 3]
    assert result.history[0]["teacher_share"] == 1.0 and result.history[1]["teacher_share"] == 0.5
    assert after < 0.5 * before, (before, after)


def test_critic_only_update_leaves_the_actor_unchanged():
    cfg, env, actor, critic = _setup(["train.total_frames=80"])
    loss = make_loss(cfg, actor, critic)
    optimizer = make_optimizer(cfg, loss)
    with torch.no_grad():
        data = env.rollout(int(cfg.train.frames_per_env), FastPolicy(actor), break_when_any_done=False)
    actor_before = [p.detach().clone() for p in actor.parameters()]
    critic_before = [p.detach().clone() for p in critic.parameters()]
    rl_update(cfg, data.reshape(-1), Learner(cfg, actor, critic, loss, optimizer, 4, ["observer_hidden", "dynamics_hidden"]),
              critic_only=True)
    assert all(torch.equal(a, b) for a, b in zip(actor_before, actor.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, critic.parameters()))


def test_train_with_warm_start_records_it_in_the_checkpoint(tmp_path):
    cfg = compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=160", "train.warm_start_critic_updates=1",
                   f"train.run_dir={tmp_path}"])
    train(cfg)
    state = load_checkpoint(tmp_path / "final.pt")
    warm = state["warm_start"]
    assert warm["teacher"] == "dobc" and warm["rounds"] == 2 and warm["frames"] == 2 * 4 * 20
    assert len(warm["history"]) == 2
    assert state["frames"] == 160  # the RL budget is train.total_frames; the warm start's frames are extra
    clone = load_checkpoint(tmp_path / "checkpoint_000000000000.pt")  # the clone before RL
    assert clone["frames"] == 0 and clone["warm_start"]["rounds"] == 2
    assert not all(torch.equal(a, b) for a, b in zip(clone["actor"].values(), state["actor"].values()))


def test_resume_from_the_clone_goes_on_with_rl_without_a_second_warm_start(tmp_path, capsys):
    cfg = compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=80", f"train.run_dir={tmp_path}"])
    train(cfg)
    (tmp_path / "final.pt").unlink()
    capsys.readouterr()
    train(compose(["+method=dobnet_n64", f"train.resume={tmp_path / 'checkpoint_000000000000.pt'}",
                   "train.progress_bar=false", "logger=none"]))
    out = capsys.readouterr().out
    assert "warm start round" not in out
    state = load_checkpoint(tmp_path / "final.pt")
    assert state["frames"] == 80 and state["warm_start"]["teacher"] == "dobc"


@pytest.mark.parametrize("teacher", ["trajopt", "dobnet_n64", "nonsense"])
def test_unknown_teacher_is_refused_before_anything_is_written(tmp_path, teacher):
    run_dir = tmp_path / "run"
    with pytest.raises(TrainingError, match="train.warm_start must be null or one of"):
        train(compose(["+method=dobnet_n64", *TINY, f"train.warm_start={teacher}", f"train.run_dir={run_dir}"]))
    assert not run_dir.exists()


@pytest.mark.heavy
def test_warm_start_from_a_clone_loads_its_actor_and_record(tmp_path):
    first = tmp_path / "first"
    train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=80", f"train.run_dir={first}"]))
    clone = first / "checkpoint_000000000000.pt"
    second = tmp_path / "second"
    train(compose(["+method=dobnet_n64", *TINY, f"train.warm_start_from={clone}", "train.total_frames=160",
                   "train.warm_start_critic_updates=1", "train.actor_lr_scale=0.1", f"train.run_dir={second}"]))
    state = load_checkpoint(second / "final.pt")
    assert state["warm_start"]["from"] == str(clone) and state["warm_start"]["teacher"] == "dobc"
    assert state["warm_start"]["frames"] == 2 * 4 * 20
    # one critic-only update, then one update of both: the actor moved, from the clone's weights
    source = load_checkpoint(clone)["actor"]
    moved = [k for k in source if not torch.equal(source[k], state["actor"][k])]
    assert moved


def test_warm_start_from_replaces_the_dagger_warm_start(tmp_path, capsys):
    """A DAgger warm start (here dobc) is replaced by train.warm_start_from (no teacher runs)."""
    train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=0", f"train.run_dir={tmp_path / 'a'}"]))
    capsys.readouterr()
    clone = tmp_path / "a" / "final.pt"
    train(compose(["+method=dobnet_n64", *TINY, *WARM, f"train.warm_start_from={clone}", "train.total_frames=80",
                   "train.warm_start_critic_updates=1", f"train.run_dir={tmp_path / 'b'}"]))
    out = capsys.readouterr().out
    assert "DAgger" not in out and f"warm start from {clone}" in out
    state = load_checkpoint(tmp_path / "b" / "final.pt")
    assert state["warm_start"]["from"] == str(clone) and not (tmp_path / "b" / "checkpoint_000000000000.pt").exists()


def test_actor_lr_scale_gives_the_actor_its_own_rate_through_the_schedule():
    cfg, env, actor, critic = _setup(["train.actor_lr_scale=0.1", "train.lr=1e-3", "train.aux_disturbance_coeff=0"])
    optimizer = make_optimizer(cfg, make_loss(cfg, actor, critic))
    groups = optimizer.param_groups
    assert [g["lr"] for g in groups] == pytest.approx([1e-4, 1e-3])
    assert {id(p) for p in groups[0]["params"]} == {id(p) for p in actor.parameters()}
    assert {id(p) for p in groups[1]["params"]} == {id(p) for p in critic.parameters()}


@pytest.mark.heavy
def test_preset_warm_mpc_is_the_measured_two_stage_recipe():
    """preset=warm_mpc in one run = the study's DAgger arm's warm-start keys + the fine-tuning arm's RL keys."""
    study = _study()
    clone_arm, finetune = study.ARMS[study.CLONE_ARM], study.ARMS["warm_mpc_finetune"]
    expected = {**{k: v for k, v in clone_arm.items() if k.startswith("train.warm_start")},
                **{k: v for k, v in finetune.items()
                   # the fine-tuning arm replaces the warm start by its clone (warm_start_from)
                   if k not in ("train.warm_start", "train.warm_start_from", "train.checkpoint_every_frames")}}
    cfg = compose(["+method=dobnet_n64", "preset=warm_mpc"])
    default = compose(["+method=dobnet_n64", "preset=distill"])  # the DAgger recipe's env count
    for key, value in expected.items():
        got = OmegaConf.select(cfg, key)
        want = OmegaConf.select(compose(["+method=dobnet_n64", f"{key}={value}"]), key)
        assert got == want, (key, got, want)
    assert cfg.env.num_envs == default.env.num_envs == 64


def test_preset_distill_is_the_studys_default_clone():
    """preset=distill's recipe = the study's clone DEFAULT_CLONE (preset=warm_mpc + its keys) with no RL frames:
    the numbers measured for that clone are the preset's."""
    study = _study()
    clone = compose(["+method=dobnet_n64", "preset=warm_mpc",
                     *(f"{k}={v}" for k, v in study.CLONES[study.DEFAULT_CLONE].items())])
    default = compose(["+method=dobnet_n64", "preset=distill"])
    warm_keys = [k for k in default.train if k.startswith("warm_start")]
    assert len(warm_keys) > 10
    for key in warm_keys + ["actor_lr_scale", "entropy_coeff"]:  # the DAgger stage, and the RL keys after it
        assert default.train[key] == clone.train[key], key
    assert default.train.warm_start == "predictive_mpc" and default.train.total_frames == 0
    assert default.env.num_envs == clone.env.num_envs == study.NUM_ENVS == 64


@pytest.mark.heavy  # ~3-4 s idle: the fast tier's margin under CI's 4 min
def test_study_finetune_runs_preset_distills_gentle_ppo_with_the_anchor_asked_for(tmp_path):
    """study.py finetune: preset=distill's RL stage (not the pure-RL default's A2C) after the clone, and the
    anchor keys with their folder name (_anchorL: the frozen clone; _tanchorL: a teacher labels)."""
    study = _study()
    plain = study.finetune_overrides("r60p30", 1, "large", 1_000_000)
    teacher = study.finetune_overrides("r60p30", 1, "large", 1_000_000, 2.0, "predictive_mpc")
    for keys in (plain, teacher):
        cfg = compose([f"{k}={v}" for k, v in keys.items() if k != "train.warm_start_from"])
        distill = compose(["+method=dobnet_n64", "preset=distill"])
        for key in ("algorithm", "lr", "actor_lr_scale", "entropy_coeff", "warm_start_critic_updates"):
            assert cfg.train[key] == distill.train[key], key
        assert cfg.train.total_frames == 1_000_000 and cfg.seed == 1
    assert compose([f"{k}={v}" for k, v in plain.items() if k != "train.warm_start_from"]).train.anchor_coeff == 0
    cfg = compose([f"{k}={v}" for k, v in teacher.items() if k != "train.warm_start_from"])
    assert cfg.train.anchor_coeff == 2.0 and cfg.train.anchor_teacher == "predictive_mpc"
    assert study.finetune_name("r60p30", 1_000_000) == "r60p30_rl1M"
    assert study.finetune_name("r60p30", 1_000_000, 2.0) == "r60p30_rl1M_anchor2"
    assert study.finetune_name("r60p30", 1_000_000, 5.0, "predictive_mpc") == "r60p30_rl1M_tanchor5"
    for suffix, keys in study.FINETUNE_SUFFIXES.items():  # every measured suffix's keys pass the schema
        cfg = compose([f"{k}={v}" for k, v in plain.items() if k != "train.warm_start_from"] + keys.split())
        assert cfg.train.total_frames == 1_000_000, suffix


@pytest.mark.heavy
def test_sigint_inside_a_warm_start_round_saves_it_and_train_resume_continues_it(tmp_path, monkeypatch, capsys):
    import os
    import signal

    import dobnet_trl.training.warm_start as ws
    from dobnet_trl.checkpoints import TrainingInterrupted

    real, sent = ws.cloning_loss, []

    def interrupting_loss(*args):
        if not sent:  # Ctrl-C in the middle of round 1
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args)

    whole = tmp_path / "whole"
    train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.warm_start_rounds=3", f"train.run_dir={whole}"]))
    run = tmp_path / "run"
    monkeypatch.setattr(ws, "cloning_loss", interrupting_loss)
    with pytest.raises(TrainingInterrupted) as err:
        train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.warm_start_rounds=3", f"train.run_dir={run}"]))
    assert err.value.exit_code == 128 + signal.SIGINT
    out = capsys.readouterr().out
    # the stop came inside round 1's fit: the state at the round's start is saved, at once
    assert "during the warm start after round 0 of 3" in out
    assert f"Resume with: python -m dobnet_trl.train +method=dobnet_n64 train.resume={run}" in out
    assert [p.name for p in run.glob("*.pt")] == ["warm_start_progress.pt"]  # no clone from part of the rounds
    monkeypatch.setattr(ws, "cloning_loss", real)
    train(compose(["+method=dobnet_n64", f"train.resume={run}"]))  # the printed command: the run's own config
    assert "continuing from" in capsys.readouterr().out
    clone, expected = load_checkpoint(run / "final.pt"), load_checkpoint(whole / "final.pt")
    assert clone["warm_start"]["rounds"] == 3 and not (run / "warm_start_progress.pt").exists()
    for key, value in expected["actor"].items():  # the uninterrupted run's clone, bit for bit
        assert torch.equal(clone["actor"][key], value), key


def test_polish_epochs_anneal_to_zero_and_lower_the_cloning_loss():
    """The polish: extra passes over all rounds' data after the last round, the learning rate annealed to 0;
    recorded per epoch in the history, and the last epoch's loss below the last round's."""
    cfg, env, actor, _ = _setup([*WARM, "train.warm_start_rounds=2", "train.warm_start_epochs=1",
                                 "train.warm_start_polish_epochs=6", "train.warm_start_lr=3e-3"])
    result = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None)
    rounds = [h for h in result.history if "round" in h]
    polish = [h for h in result.history if "polish_epoch" in h]
    assert len(rounds) == 2 and [h["polish_epoch"] for h in polish] == [1, 2, 3, 4, 5, 6]
    assert result.frames == 2 * 4 * 20  # the polish runs no episodes
    assert polish[-1]["loss"] < rounds[-1]["loss"], (rounds[-1], polish[-1])


def test_negative_polish_epochs_are_refused():
    cfg, env, actor, _ = _setup([*WARM, "train.warm_start_polish_epochs=-1"])
    with pytest.raises(ValueError, match="warm_start_polish_epochs"):
        warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None)


def test_zero_rl_frames_after_a_warm_start_ship_the_clone_as_final(tmp_path):
    """train.total_frames=0 with a warm start: the clone alone, final.pt at 0 RL frames with the clone's actor;
    extending it (resume with more frames) then runs RL from the clone."""
    cfg = compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=0", f"train.run_dir={tmp_path}"])
    train(cfg)
    final, clone = load_checkpoint(tmp_path / "final.pt"), load_checkpoint(tmp_path / "checkpoint_000000000000.pt")
    assert final["frames"] == 0 and final["warm_start"]["rounds"] == 2
    assert all(torch.equal(a, b) for a, b in zip(clone["actor"].values(), final["actor"].values()))
    train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=80", f"train.resume={tmp_path}"]))
    extended = load_checkpoint(tmp_path / "final.pt")
    assert extended["frames"] == 80 and extended["warm_start"]["rounds"] == 2


def test_zero_rl_frames_without_a_warm_start_are_refused(tmp_path):
    with pytest.raises(TrainingError, match="total_frames must be >= 1"):
        train(compose(["+method=dobnet_n64", *TINY, *NO_WARM, "train.total_frames=0",
                       f"train.run_dir={tmp_path / 'run'}"]))
    assert not (tmp_path / "run").exists()


def test_the_stability_verdict_reads_the_checkpoints_after_10M_against_the_best():
    study = _study()
    curve = {2_000_000: 0.60, 6_000_000: 0.30, 12_000_000: 0.55, 20_000_000: 0.40}
    v = study.stability_verdict(curve)
    assert (v["best"], v["best_frames"], v["worst_after"], v["worst_after_frames"]) == (0.30, 6_000_000, 0.55,
                                                                                       12_000_000)
    assert v["passed"] and v["checkpoints_after"] == 2 and v["ratio"] == pytest.approx(0.55 / 0.30)
    assert not study.stability_verdict({**curve, 30_000_000: 0.61})["passed"]  # 0.61 > 2 x 0.30
    assert not study.stability_verdict({2_000_000: 0.5})["passed"]  # nothing after 10 M yet: not passed
    # the run is the paper's A2C at its 16 agents plus the stabiliser, as one population of the seeds
    keys = study.stability_overrides([0, 1, 2], 50_000_000)
    assert keys["preset"] == "paper_stable" and keys["train.learners"] == "3"
    assert keys["train.learners_seeds"] == "[0,1,2]" and "env.num_envs" not in keys  # preset=paper's 16


def test_an_interrupted_stability_run_resumes_as_one_population(tmp_path):
    """study.py stability continues an interrupted population in its folder (train.resume=<folder>), starts one
    where there is none, and trains nothing once every learner has its final.pt."""
    study = _study()
    assert study.stability_resume_overrides(tmp_path, 50_000_000) is None  # nothing there: a fresh run
    for k in range(3):
        (tmp_path / f"learner_{k}").mkdir()
        (tmp_path / f"learner_{k}" / "checkpoint_000032088000.pt").write_bytes(b"x")
    keys = study.stability_resume_overrides(tmp_path, 50_000_000)
    assert keys["train.resume"] == str(tmp_path) and keys["train.total_frames"] == "50000000"
    assert not any(k.startswith(("train.learners", "preset")) for k in keys)  # from the checkpoints
    for k in range(3):
        (tmp_path / f"learner_{k}" / "final.pt").write_bytes(b"x")
    assert study.stability_resume_overrides(tmp_path, 50_000_000) is None


def test_paper_stable_is_the_papers_setting_plus_the_stabiliser_only():
    from dobnet_trl.config import compose

    paper = compose(["+method=dobnet_n64", "preset=paper"])
    stable = compose(["+method=dobnet_n64", "preset=paper_stable"])
    changed = {k: stable.train[k] for k in stable.train if stable.train[k] != paper.train[k]}
    assert changed == {"normalize_advantage": True, "clip_grad": "separate", "lr_schedule": "linear",
                       "critic_preview_steps": [0, 5, 10, 20, 40], "actor_lr_scale": 0.05}
    assert stable.env == paper.env and stable.env.num_envs == 16
    assert (paper.train.optimizer, paper.train.lr, paper.train.entropy_coeff) == ("rmsprop", 7e-4, 0.01)


@pytest.mark.heavy  # ~3-4 s idle: the fast tier's margin under CI's 4 min
def test_clones_of_two_seeds_go_on_with_rl_as_one_population(tmp_path, capsys):
    """K finished clones (0 RL frames) resume as one population (train.resume=[K clones]): no second warm start,
    each learner starts from its own clone and keeps its warm-start record, and the critic-only first updates
    of an ordinary run come with it (the recipe's 200: after one update the actor is still exactly the clone)."""
    clones = []
    for seed in (0, 1):
        # without the auxiliary loss, which a population does not continue (population_unsupported)
        train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.total_frames=0", f"seed={seed}",
                       "train.aux_disturbance_coeff=0", f"train.run_dir={tmp_path / f's{seed}'}"]))
        clones.append(tmp_path / f"s{seed}" / "final.pt")
    capsys.readouterr()
    train(compose(["+method=dobnet_n64", f"train.resume=[{clones[0]},{clones[1]}]", "train.total_frames=80",
                   "train.progress_bar=false", "logger=none",
                   f"train.run_dir={tmp_path / 'rl'}"]))
    out = capsys.readouterr().out
    assert "warm start round" not in out and "2 learners (seeds [0, 1]" in out
    for k, clone in enumerate(clones):
        source, state = load_checkpoint(clone), load_checkpoint(tmp_path / "rl" / f"learner_{k}")
        assert state["frames"] == 80  # and its own DAgger record (json: the records hold NaN distances)
        assert json.dumps(state["warm_start"], sort_keys=True) == json.dumps(source["warm_start"], sort_keys=True)
        assert all(torch.equal(state["actor"][n], v) for n, v in source["actor"].items())
        assert any(not torch.equal(state["critic"][n], v) for n, v in source["critic"].items())


def _same_history(a: list[dict], b: list[dict]) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # NaN-aware (both print NaN)


@pytest.mark.heavy
def test_an_interrupted_warm_start_continues_from_its_progress_file_to_the_same_clone(tmp_path):
    """A stop after round 2 of 3 saves the DAgger state; a second call continues from it and ends with the
    uninterrupted warm start's clone, loss history and RNG state, bit for bit."""
    overrides = [*WARM, "train.warm_start_rounds=3", "train.warm_start_polish_epochs=2"]
    cfg, _, actor, _ = _setup(overrides)
    whole = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None)
    expected, rng = {k: v.clone() for k, v in actor.state_dict().items()}, torch.get_rng_state()

    progress = tmp_path / "warm_start_progress.pt"
    cfg, _, actor, _ = _setup(overrides)
    seen: list[str] = []
    part = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), stop=lambda: any("round 2/3" in m for m in seen),
                      say=seen.append, progress=progress)
    assert part.rounds == 2 and progress.is_file() and not any("warm start polish" in m for m in seen)
    cfg, _, actor, _ = _setup(overrides)
    torch.manual_seed(12345)  # whatever the RNG is now: the file brings the interrupted run's back
    rest = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None, progress=progress)
    for key, value in expected.items():
        assert torch.equal(actor.state_dict()[key], value), key
    assert torch.equal(torch.get_rng_state(), rng)
    assert rest.frames == whole.frames and rest.rounds == 3 and _same_history(rest.history, whole.history)

    other = compose(["+method=dobnet_n64", *TINY, *overrides, "train.warm_start_lr=2e-3"])
    with pytest.raises(TrainingError, match="DAgger progress of another configuration"):
        warm_start(other, actor, lambda **kw: make_env(other, **kw), say=lambda _: None, progress=progress)
    # another scenario or vehicle once continued silently, mixing both configs' episodes in one clone (issue 30)
    for change, named in (("disturbance=small", "disturbance.name: 'large' there, 'small' now"),
                          ("env.u_max=[60,60,60]", "env.u_max"), ("train.disturbance_bias=0.2", "disturbance_bias")):
        other = compose(["+method=dobnet_n64", *TINY, *overrides, change])
        with pytest.raises(TrainingError, match=re.escape(named)):
            warm_start(other, actor, lambda **kw: make_env(other, **kw), say=lambda _: None, progress=progress)


def test_a_population_warm_start_stopped_in_its_polish_continues_to_the_same_clones(tmp_path):
    from dobnet_trl.training.population import Population

    cfg = compose(["+method=ra2c_xu", *TINY, *WARM, "train.warm_start_polish_epochs=2"])
    pop = Population(cfg, 2, [0, 1])
    whole = pop.warm_start(say=lambda _: None)
    expected = {k: v.clone() for k, v in pop.actor.state_dict().items()}
    progress = tmp_path / "warm_start_progress.pt"
    pop = Population(cfg, 2, [0, 1])
    seen: list[str] = []
    pop.warm_start(stop=lambda: any("polish epoch 1/2" in m for m in seen), say=seen.append, progress=progress)
    assert progress.is_file()
    pop = Population(cfg, 2, [0, 1])
    rest = pop.warm_start(say=lambda _: None, progress=progress)
    for key, value in expected.items():
        assert torch.equal(pop.actor.state_dict()[key], value), key
    assert [_same_history(a.history, b.history) for a, b in zip(rest, whole)] == [True, True]


@pytest.mark.heavy  # ~3-4 s idle: the fast tier's margin under CI's 4 min
def test_a_stop_inside_a_rollout_answers_within_a_step_and_the_continuation_is_the_same_clone(tmp_path):
    """A stop in the middle of round 2's episodes: the rollout stops at its next step, the state at the round's
    start is saved, and the continuation redoes round 2, ending with the uninterrupted clone bit for bit."""
    overrides = [*WARM, "train.warm_start_rounds=3", "train.warm_start_polish_epochs=1"]
    cfg, _, actor, _ = _setup(overrides)
    whole = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None)
    expected = {k: v.clone() for k, v in actor.state_dict().items()}
    seen: list[str] = []
    polls: list[int] = []

    def stop() -> bool:  # true from the 5th poll after round 1 ended: inside round 2's rollout (20 steps)
        if any("round 1/3" in m for m in seen):
            polls.append(1)
        return len(polls) >= 5

    progress = tmp_path / "warm_start_progress.pt"
    cfg, _, actor, _ = _setup(overrides)
    part = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), stop=stop, say=seen.append, progress=progress)
    assert part.rounds == 1 and len(polls) == 5  # not one poll more: it stopped at once
    assert load_checkpoint(progress)["rounds_done"] == 1
    cfg, _, actor, _ = _setup(overrides)
    rest = warm_start(cfg, actor, lambda **kw: make_env(cfg, **kw), say=lambda _: None, progress=progress)
    for key, value in expected.items():
        assert torch.equal(actor.state_dict()[key], value), key
    assert rest.rounds == 3 and _same_history(rest.history, whole.history)


def test_a_warm_start_logs_its_rounds_and_polish_and_rl_follows_on_the_same_axis(tmp_path):
    run = tmp_path / "run"
    train(compose(["+method=dobnet_n64", *TINY, *WARM, "train.warm_start_polish_epochs=1", "logger=csv",
                   "train.total_frames=160", f"train.run_dir={run}"]))
    scalars = {p.stem: p for p in run.rglob("*.csv")}
    for name in ("cloning_loss", "student_distance_101_200", "teacher_share", "polish_loss"):
        assert name in scalars, sorted(scalars)
    loss = [line.split(",") for line in scalars["cloning_loss"].read_text().split()]
    assert [int(float(step)) for step, _ in loss] == [80, 160]  # DAgger frames: 2 rounds x 4 envs x 20 steps
    rewards = [line.split(",") for line in scalars["episode_reward"].read_text().split()]
    assert min(int(float(step)) for step, _ in rewards) > 160  # RL's steps come after the warm start's



def test_study_wall_clock_of_a_clone_without_rl_frames_is_unknown_not_a_division_by_zero(tmp_path):
    study = _study()
    (tmp_path / "train.log").write_text("[2026-12-23 19:00:00,000] [train] done: 0 frames (0 frames/s), mean\n")
    assert study.wall_clock(tmp_path) is None
    (tmp_path / "train.log").write_text("[2026-12-23 19:00:00,000] [train] done: 1,000 frames (500 frames/s), m\n")
    assert study.wall_clock(tmp_path) == 2.0


def test_study_table_counts_a_clones_warm_start_in_its_wall_clock_and_a_fine_tunings_rl_stage(tmp_path):
    import json

    study = _study()
    metrics = {"distance": {"steps_101_200": {"median": 0.1}}, "converged_radius": {"median": 0.3},
               "median_ratio_to_oracle": 2.0, "return_mean": -48.0}
    costs = {"clone": {"seconds": 6000.0, "rl_frames": 1280, "wall_s": 0.4},   # "done: 1,280 frames": one update
             "finetune": {"seconds": 6000.0, "rl_frames": 1_000_960, "wall_s": 500.0}}  # the clone's seconds inherited
    folders = []
    for name, cost in costs.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "s0.json").write_text(json.dumps(metrics))
        (tmp_path / name / "s0-train.json").write_text(json.dumps(cost))
        folders.append(("large", name, tmp_path / name))
    clone, finetune = study.seed_rows(folders)
    assert clone.rstrip(" |").endswith("6000 s") and finetune.rstrip(" |").endswith("500 s")
