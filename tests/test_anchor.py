"""The imitation anchor during RL (train.anchor_*, dobnet_trl/training/anchor.py): its labels are the reference's
own actions along the collected trajectories, its loss pulls the actor towards them, lambda decays to its floor,
it resumes bit for bit, and bad settings are refused by name before any folder."""

from __future__ import annotations

import pytest
import torch

from dobnet_trl.checkpoints import TrainingError, load_checkpoint, make_method_env, make_models
from dobnet_trl.config import compose
from dobnet_trl.models.plain_actor import FastPolicy
from dobnet_trl.train import train
from dobnet_trl.training.anchor import LABEL_KEY, anchor_coefficient, anchored_policy, make_anchor
from dobnet_trl.training.builders import make_collector
from dobnet_trl.training.update import zero_hidden_at_episode_starts
from dobnet_trl.models.networks import hidden_keys

TINY = ["train.warm_start=null", "env.num_envs=4", "env.max_steps=30", "train.total_frames=480",
        "train.checkpoint_every_frames=160", "train.progress_bar=false", "logger=none", "train.algorithm=ppo",
        "train.ppo_epochs=2", "train.ppo_minibatches=2"]


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


def _batches(cfg, count: int):
    env = make_method_env(cfg)
    actor, _ = make_models(cfg, env)
    collector = make_collector(cfg, env, actor, total_frames=count * env.batch_size[0] * int(cfg.train.frames_per_env))
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return env, actor, batches


@pytest.mark.parametrize("method", ["dobnet_n64", "a2c"])
def test_a_reference_equal_to_the_actor_labels_its_own_deterministic_actions_across_batches(method):
    # 30-step episodes in 20-step batches: the second batch continues episodes of the first, so a reference state
    # not carried from batch to batch (or one not reset at an episode start) gives a non-zero error there
    cfg = compose([f"+method={method}", *TINY, "train.anchor_coeff=1.0", "train.warm_start_from=null"])
    torch.manual_seed(0)
    env, actor, batches = _batches(cfg, 3)
    anchor = make_anchor(cfg, actor, env, hidden_keys(cfg.method))
    anchor.freeze_reference()
    for data in batches:
        zero_hidden_at_episode_starts(data, hidden_keys(cfg.method))
        anchor.label(data)
        assert data[LABEL_KEY].shape == data["action"].shape
        assert anchor.loss(data).item() < 1e-10
    # a changed actor: the same labels, a positive loss, and a gradient on the actor alone
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    loss = anchor.loss(batches[-1])
    assert loss.item() > 1e-6
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    assert all(p.grad is None for p in anchor.reference.parameters())


def test_a_teacher_labels_the_states_the_student_visits_and_leaves_its_actions_alone():
    cfg = compose(["+method=dobnet_n64", *TINY, "train.anchor_coeff=1.0", "train.anchor_teacher=dobc"])
    plain = compose(["+method=dobnet_n64", *TINY])
    torch.manual_seed(0)
    _, _, labelled = _batches(cfg, 2)
    torch.manual_seed(0)
    _, _, unlabelled = _batches(plain, 2)
    for a, b in zip(labelled, unlabelled):
        torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)  # the student acted, same draws
        label = a[LABEL_KEY]
        assert torch.isfinite(label).all() and not torch.equal(label, a["action"])
        u_max = torch.tensor(list(cfg.env.u_max))
        assert (label.abs() <= u_max + 1e-5).all()  # a classical controller saturates at the thrust limit


def test_a_privileged_teacher_reads_the_true_state_while_the_student_reads_its_sensors():
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from dobnet_trl.envs.perturb import TRUE_OBSERVATION
    from dobnet_trl.training.warm_start import TeacherMix

    student = TensorDictModule(lambda o: -o[..., :3], in_keys=["observation"], out_keys=["action"])
    teacher = TensorDictModule(lambda o: 2 * o[..., :3], in_keys=["observation"], out_keys=["action"])
    sensed, true = torch.randn(5, 6), torch.randn(5, 6)
    for privileged, seen_by_teacher in ((True, true), (False, sensed)):
        mix = TeacherMix(student, teacher, true_state=privileged)
        mix.teacher_rows = torch.zeros(5, dtype=torch.bool)
        td = mix(TensorDict({"observation": sensed.clone(), TRUE_OBSERVATION: true.clone()}, [5]))
        torch.testing.assert_close(td["teacher_action"], 2 * seen_by_teacher[:, :3], rtol=0, atol=0)
        torch.testing.assert_close(td["action"], -sensed[:, :3], rtol=0, atol=0)  # the student on its sensors
        torch.testing.assert_close(td["observation"], sensed, rtol=0, atol=0)  # the rollout keeps the sensors


@pytest.mark.parametrize("extra, privileged", [
    (["train.domain_randomization.position_noise=0.3", "train.domain_randomization.delay_steps=2"], True),
    (["train.domain_randomization.position_noise=0.3", "train.teacher_true_state=false"], False),
    (["train.domain_randomization.mass_scale=[0.8,1.2]"], False),  # the sensors are not corrupted: nothing to hide
    ([], False)])
def test_the_anchors_teacher_reads_the_true_state_only_where_the_sensors_lie(extra, privileged):
    overrides = ["+method=dobnet_n64", *TINY, "train.anchor_coeff=1.0", "train.anchor_teacher=dobc", *extra]
    cfg = compose(overrides)
    env = make_method_env(cfg)
    actor, _ = make_models(cfg, env)
    assert anchored_policy(cfg, FastPolicy(actor), env).true_state is privileged
    if not privileged:
        return
    # the same collection with the teacher on the sensors: the same student actions, other labels
    torch.manual_seed(0)
    _, _, truth = _batches(cfg, 2)
    torch.manual_seed(0)
    _, _, sensed = _batches(compose([*overrides, "train.teacher_true_state=false"]), 2)
    for a, b in zip(truth, sensed):
        torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)
        assert torch.isfinite(a[LABEL_KEY]).all() and not torch.allclose(a[LABEL_KEY], b[LABEL_KEY])


def test_the_anchored_policy_is_the_plain_one_without_a_teacher():
    cfg = compose(["+method=a2c", *TINY, "train.anchor_coeff=1.0", "train.warm_start_from=null"])
    env = make_method_env(cfg)
    actor, _ = make_models(cfg, env)
    policy = FastPolicy(actor)
    assert anchored_policy(cfg, policy, env) is policy


def test_lambda_decays_linearly_to_its_floor():
    cfg = compose(["+method=a2c", "train.anchor_coeff=2.0", "train.anchor_floor=0.5", "train.anchor_decay_frames=100"])
    assert [anchor_coefficient(cfg, f) for f in (0, 50, 100, 1000)] == [2.0, 1.25, 0.5, 0.5]
    constant = compose(["+method=a2c", "train.anchor_coeff=2.0"])
    assert anchor_coefficient(constant, 10**9) == 2.0


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_an_anchored_fine_tuning_logs_its_term_and_resumes_bit_for_bit(tmp_path):
    tiny = [*TINY, "env.max_steps=20"]  # checkpoints fall on episode boundaries: every 160 frames
    base = ["+method=dobnet_n64", *tiny, "train.total_frames=160"]
    train(compose(base + [f"train.run_dir={tmp_path / 'clone'}"]))
    clone = tmp_path / "clone" / "final.pt"
    args = ["+method=dobnet_n64", *tiny, f"train.warm_start_from={clone}", "train.anchor_coeff=1.0",
            "train.anchor_floor=0.1", "train.anchor_decay_frames=320", "train.warm_start_critic_updates=2",
            "logger=csv", "train.log_every_updates=1"]
    train(compose(args + [f"train.run_dir={tmp_path / 'a'}"]))
    train(compose(args + [f"train.run_dir={tmp_path / 'b'}",
                          f"train.resume={tmp_path / 'a' / 'checkpoint_000000000160.pt'}"]))
    a, b = load_checkpoint(tmp_path / "a" / "final.pt"), load_checkpoint(tmp_path / "b" / "final.pt")
    reference = load_checkpoint(clone)["actor"]
    for k in reference:  # the reference is the actor RL started from, unchanged by the run
        torch.testing.assert_close(a["anchor_reference"][k], reference[k], rtol=0, atol=0)
    for k in a["actor"]:
        torch.testing.assert_close(a["actor"][k], b["actor"][k], rtol=0, atol=1e-6)
    logged = list((tmp_path / "a").rglob("loss_anchor.csv"))
    assert logged and logged[0].read_text().strip()


@pytest.mark.parametrize("overrides, message", [
    (["train.anchor_coeff=1.0"], "anchors the actor to itself"),
    (["train.anchor_coeff=1.0", "train.anchor_teacher=lqr"], "train.anchor_teacher must be null"),
    (["train.anchor_coeff=1.0", "train.anchor_floor=2.0", "train.anchor_teacher=rise"], "must not exceed"),
    (["train.anchor_coeff=-1"], "must be finite and >= 0"),
    (["train.anchor_coeff=1.0", "train.anchor_teacher=rise", "train.learners=2"], "does not support"),
])
def test_bad_anchor_settings_are_refused_with_their_name(tmp_path, overrides, message):
    cfg = compose(["+method=dobnet_n64", *TINY, *overrides, f"train.run_dir={tmp_path / 'r'}"])
    with pytest.raises(TrainingError, match=message):
        train(cfg)
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())
