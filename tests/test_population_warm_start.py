"""The DAgger warm start of K learners in one process (Population.warm_start, train.learners with train.warm_start):
each learner's cloning step is its own, one learner equals the ordinary warm start, the clones resume for RL."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl import train as T
from dobnet_trl.checkpoints import make_models
from dobnet_trl.config import compose
from dobnet_trl.models.plain_actor import FastPolicy
from dobnet_trl.training.population import Population, population_cloning_step
from dobnet_trl.training.stacked import make_population
from dobnet_trl.training.warm_start import cloning_step, warm_start

# the population refuses the pure-RL default's auxiliary loss (train.learners > 1 runs without it)
TINY = ["env.num_envs=4", "env.max_steps=20", "train.progress_bar=false", "logger=none", "disturbance=large",
        "train.aux_disturbance_coeff=0", "train.disturbance_bias=0"]
WARM = ["train.warm_start=dobc", "train.warm_start_rounds=2", "train.warm_start_epochs=1",
        "train.warm_start_minibatch_envs=2", "train.warm_start_polish_epochs=1"]


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.mark.parametrize("method", ["dobnet_n64", "hwa2c_xu"])
def test_population_cloning_step_is_each_learners_own_step(method):
    """One stacked step on [K * M, T] = K ordinary cloning_steps, each on its learner's block: the losses, the
    (per-learner) clipped gradients and Adam's updates. The clip is active (max norm 0.05), so it is compared too."""
    k_count, m = 2, 3
    cfg = compose([f"+method={method}", *TINY])
    env = T.make_env(cfg, num_envs=k_count * m)
    singles = []
    for k in range(k_count):
        torch.manual_seed(10 + k)
        singles.append(make_models(cfg, env))
    pop_actor, _ = make_population([a for a, _ in singles], [c for _, c in singles], env.action_spec)  # copies
    torch.manual_seed(0)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        data = env.rollout(20, FastPolicy(singles[0][0]), break_when_any_done=False)
    data.set("teacher_action", torch.randn(data["action"].shape) * 50.0)
    u_max = env.action_spec.space.high.reshape(-1, 3)[0].to(torch.float32)
    expected = []
    for k, (actor, _) in enumerate(singles):
        optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
        expected.append(cloning_step(actor, optimizer, data[k * m:(k + 1) * m].clone(), u_max, 0.05))
    optimizer = torch.optim.Adam(pop_actor.parameters(), lr=1e-3)
    losses = population_cloning_step(pop_actor, optimizer, data.clone(), u_max, 0.05, k_count)
    assert losses == pytest.approx(expected, rel=1e-5)
    stepped, _ = make_population([a for a, _ in singles], [c for _, c in singles], env.action_spec)
    for (name, got), want in zip(pop_actor.named_parameters(), stepped.parameters()):
        assert torch.allclose(got, want, atol=1e-6), name


def test_one_learner_population_warm_start_is_the_ordinary_warm_start():
    """Population.warm_start with K = 1 draws the same episodes, teacher rows and minibatches as warm_start; only
    the stacked GRU and fused Adam round differently. So the clones and the loss histories agree closely."""
    cfg = compose(["+method=dobnet_n64", *TINY, *WARM, "seed=3"])
    torch.manual_seed(3)
    env = T.make_env(cfg)
    actor, _ = make_models(cfg, env)
    start = {key: value.clone() for key, value in actor.state_dict().items()}
    torch.manual_seed(99)
    single = warm_start(cfg, actor, lambda **kw: T.make_env(cfg, **kw), say=lambda _: None)
    pop = Population(cfg, 1, [3])
    pop.load_learner(0, actor_state=start)  # the ordinary run's initial actor
    torch.manual_seed(99)
    (result,) = pop.warm_start(say=lambda _: None)
    assert result.frames == single.frames == 2 * 4 * 20 and result.rounds == single.rounds == 2
    for got, want in zip(result.history, single.history):
        assert got.keys() == want.keys()
        assert got["loss"] == pytest.approx(want["loss"], rel=1e-4)
        for key in ("student_distance_101_200", "teacher_distance_101_200"):
            if key in want:
                assert got[key] == pytest.approx(want[key], rel=1e-4, nan_ok=True)
    clone, _ = pop.learner(0)
    for (name, got), want in zip(clone.state_dict().items(), actor.state_dict().values()):
        assert torch.allclose(got, want, atol=1e-4), name


def test_train_learners_with_a_warm_start_clones_each_learner_and_resumes_for_rl(tmp_path):
    """train.learners=2 with the DAgger warm start: each learner's clone at 0 frames (its own record, the shared
    wall-clock marked as shared); resuming the clones for RL ends where the uninterrupted run ends."""
    common = ["+method=dobnet_n64", *TINY, *WARM, "train.learners=2", "train.warm_start_critic_updates=1"]
    T.train(compose([*common, "train.total_frames=160", f"train.run_dir={tmp_path / 'whole'}"]))
    T.train(compose([*common, "train.total_frames=0", f"train.run_dir={tmp_path / 'clone'}"]))
    clones = [T.load_checkpoint(tmp_path / "clone" / f"learner_{k}" / "final.pt") for k in range(2)]
    for k, clone in enumerate(clones):
        assert clone["frames"] == 0 and clone["cfg"]["seed"] == k
        warm = clone["warm_start"]
        assert warm["teacher"] == "dobc" and warm["learners"] == 2 and warm["frames"] == 2 * 4 * 20
        assert [h.get("round", h.get("polish_epoch")) for h in warm["history"]] == [1, 2, 1]
        first = T.load_checkpoint(tmp_path / "whole" / f"learner_{k}" / "checkpoint_000000000000.pt")
        for key, value in first["actor"].items():  # the same clone in both runs
            assert torch.equal(value, clone["actor"][key]), key
    assert clones[0]["warm_start"]["history"] != clones[1]["warm_start"]["history"]  # each its own DAgger
    T.train(compose(["+method=dobnet_n64", f"train.resume={tmp_path / 'clone'}", "train.total_frames=160",
                     "train.progress_bar=false", "logger=none"]))
    for k in range(2):
        resumed = T.load_checkpoint(tmp_path / "clone" / f"learner_{k}" / "final.pt")
        whole = T.load_checkpoint(tmp_path / "whole" / f"learner_{k}" / "final.pt")
        assert resumed["frames"] == whole["frames"] == 160
        for key, value in whole["actor"].items():
            assert torch.equal(value, resumed["actor"][key]), key
        for key, value in whole["critic"].items():
            assert torch.equal(value, resumed["critic"][key]), key


@pytest.mark.heavy
def test_sigterm_during_a_populations_warm_start_saves_it_and_the_same_command_continues(tmp_path):
    """`python -m dobnet_trl.train ... train.learners=2` stopped by SIGTERM in its DAgger stage exits 128 + 15 with
    one message (the interruption is the same class under `python -m`, where train.py is __main__) and its progress
    saved; the same command then continues it to both learners' clones."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "dobnet_trl.train", "+method=dobnet_n64", *TINY, *WARM, "train.warm_start_rounds=40",
           "train.total_frames=0", "train.learners=2", f"hydra.run.dir={run}"]
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    repo = Path(__file__).parent.parent
    proc = subprocess.Popen(cmd, cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "warm start round 2/40" in line:
            proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=300) == 128 + signal.SIGTERM, "".join(lines)[-3000:]
    out = "".join(lines)
    assert out.count("interrupted by SIGTERM during the warm start") == 1 and "Traceback" not in out
    assert (run / "warm_start_progress.pt").is_file()
    done = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "continuing from" in done.stdout and not (run / "warm_start_progress.pt").exists()
    for k in range(2):
        assert T.load_checkpoint(run / f"learner_{k}" / "final.pt")["warm_start"]["rounds"] == 40
