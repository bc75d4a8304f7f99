"""The training benchmark's plain-PyTorch yardstick computes what the project computes (same returns, advantages,
losses, gradients; the same training run update after update), and the latency variants agree on the action.
No timings are asserted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from benchmarks.bench import (
    LossConfig,
    PlainA2C,
    PlainAUV,
    PlainCritic,
    ProjectA2C,
    batch_from_tensordict,
    bench_env,
    bench_train,
    latency_variants,
    plain_a2c_loss,
)
from dobnet_trl.config import compose
from dobnet_trl.envs import AUVEnv
from dobnet_trl.models.plain_actor import PlainActor
from dobnet_trl.training import update as T

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture
def make_cfg():
    return lambda *overrides: compose(list(overrides))


def _cfg(make_cfg, method, num_envs=3, max_steps=200, *extra):
    # preset=a2c: the benchmark's plain loop re-implements the A2C recipe (the default is PPO since the study)
    return make_cfg(f"+method={method}", "preset=a2c", f"env.num_envs={num_envs}", f"env.max_steps={max_steps}",
                    "logger=none",
                    *extra)


TANH = ("method.distribution=tanh_normal",)
TANH_BOUNDED = ("method.distribution=tanh_normal", "method.loc_bound=3.0")


@pytest.mark.parametrize("method,max_steps,extra", [
    ("a2c", 200, ()), ("dobnet_n64", 200, ()), ("dobnet_n64", 7, ()), ("ra2c_xu", 7, ()), ("hwa2c_xu", 7, ()),
    ("a2c", 200, TANH), ("dobnet_n64", 7, TANH), ("dobnet_n64", 7, TANH_BOUNDED)])
def test_plain_loss_equals_a2closs_on_a_collected_batch(make_cfg, method, max_steps, extra):
    """max_steps 7: episodes end inside the 20-step batch (the plain GRU pass restarts at every is_init, as
    TorchRL's recurrent mode does); 200: one episode phase for all envs (one nn.GRU call per GRU). Both action
    heads: the Gaussian (analytic entropy) and the TanhNormal (Monte-Carlo entropy: same random numbers)."""
    cfg = _cfg(make_cfg, method, 3, max_steps, *extra)
    project = ProjectA2C(cfg, 3, seed=0)
    next(project.iterator)
    data = next(project.iterator).reshape(3, -1)  # the second batch: starts mid-episode (carried hidden states)
    project.close()
    T.zero_hidden_at_episode_starts(data, project.h_keys)
    if max_steps == 7:
        assert data["is_init"][:, 1:].any()
    actor, critic = PlainActor(project.actor), PlainCritic(project.critic)
    batch = batch_from_tensordict(data.clone(), actor, critic)

    with torch.no_grad():
        T.compute_advantages(data, project.critic, float(cfg.train.gamma), float(cfg.train.gae_lambda))
    torch.manual_seed(123)  # the Monte-Carlo entropy draws the same numbers in both
    out = project.loss_module(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    project.optimizer.zero_grad(set_to_none=True)
    total.backward()
    grads = [p.grad.clone() for p in project.loss_module.parameters()]

    torch.manual_seed(123)
    plain = plain_a2c_loss(actor, critic, batch, LossConfig(cfg.train))
    project.optimizer.zero_grad(set_to_none=True)
    plain["loss"].backward()
    plain_grads = [p.grad.clone() for p in project.loss_module.parameters()]

    tol = dict(rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(plain["state_value"], data["state_value"], **tol)
    torch.testing.assert_close(plain["next_state_value"], data["next", "state_value"], **tol)
    torch.testing.assert_close(plain["advantage"], data["advantage"], **tol)
    torch.testing.assert_close(plain["value_target"], data["value_target"], **tol)
    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
        torch.testing.assert_close(plain[key], out[key], **tol)
    torch.testing.assert_close(plain["loss"], total, **tol)
    assert len(grads) == len(plain_grads) > 0
    for g, h in zip(grads, plain_grads):
        torch.testing.assert_close(h, g, **tol)
    assert total.abs() > 1e-3 and plain["advantage"].abs().max() > 1e-3  # not trivially equal


@pytest.mark.parametrize("method,extra", [("a2c", ()), ("dobnet_n64", ()), ("dobnet_n64", TANH)])
def test_plain_loop_reproduces_the_project_training_run(make_cfg, method, extra):
    """Same seed: PlainAUV consumes the env's random numbers in the same order and the plain sampler the policy's,
    so three whole updates (episodes of 30 steps: resets inside the batches) give the same weights."""
    cfg = _cfg(make_cfg, method, 4, 30, *extra)
    project = ProjectA2C(cfg, 4, seed=0)
    plain = PlainA2C(cfg, 4, seed=0)
    before = [p.detach().clone() for p in project.loss_module.parameters()]
    torch.manual_seed(1)
    for _ in range(3):
        project.update()
    torch.manual_seed(1)
    for _ in range(3):
        plain.update()
    project.close()
    ours, theirs = list(project.loss_module.parameters()), plain.params_actor + plain.params_critic
    assert len(ours) == len(theirs)
    moved = max(float((a.detach() - b).abs().max()) for a, b in zip(ours, before))
    assert moved > 1e-4  # the updates did change the weights
    for a, b in zip(ours, theirs):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    assert project.last_reward == pytest.approx(plain.last_reward, rel=1e-5)


def test_bench_train_runs_and_reports_rows(make_cfg):
    rows = bench_train(lambda method, n: _cfg(make_cfg, method, n, 200), ["a2c"], [2], seconds=0.01, warmup=1,
                       repeats=1, log=lambda s: None)
    assert len(rows) == 1
    row = rows[0]
    assert row["method"] == "a2c" and row["num_envs"] == 2 and row["updates_per_round"] >= 1
    assert row["torchrl_frames_per_s"] > 0 and row["plain_frames_per_s"] > 0
    assert row["torchrl_over_plain"] == pytest.approx(row["torchrl_frames_per_s"] / row["plain_frames_per_s"])


def test_bench_train_k_column_times_a_population_beside_one_learner(make_cfg):
    """--learners 1 2: one row per K in the cell; K = 2 is the population (2 learners x num_envs), its frames/s
    counting both learners, beside the same plain learner; vs_one_learner relative to the K = 1 row."""
    rows = bench_train(lambda method, n: _cfg(make_cfg, method, n, 200), ["dobnet_n64"], [2], seconds=0.01, warmup=1,
                       repeats=1, log=lambda s: None, learners=[1, 2])
    assert [(r["learners"], r["num_envs"]) for r in rows] == [(1, 2), (2, 2)]
    one, two = rows
    assert one["plain_frames_per_s"] == two["plain_frames_per_s"] > 0  # one plain learner, timed once per cell
    assert one["vs_one_learner"] == 1.0
    assert two["vs_one_learner"] == pytest.approx(two["torchrl_frames_per_s"] / one["torchrl_frames_per_s"])


def test_plain_loop_is_the_same_dynamics_as_the_env(make_cfg):
    # PlainAUV must compute exactly what AUVEnv computes, or the env benchmark's ratio means nothing.
    cfg = make_cfg()
    env = AUVEnv(cfg.env, cfg.disturbance, num_envs=5, seed=3)
    plain = PlainAUV(AUVEnv(cfg.env, cfg.disturbance, num_envs=5, seed=3), seed=3, history=10)
    td = env.reset()
    gen = torch.Generator().manual_seed(9)
    for _ in range(230):  # past the end of the first episode: the per-row resets too
        action = (2 * torch.rand(5, 3, generator=gen) - 1) * 150.0  # beyond u_max: the clipping too
        td.set("action", action)
        step, td = env.step_and_maybe_reset(td)
        state, reward, done = plain.step(action)
        assert torch.equal(step["next", "observation"], state)
        assert torch.equal(step["next", "reward"], reward)
        assert torch.equal(step["next", "done"], done)
    rows = bench_env(cfg, [2], steps=3, repeats=1, warmup=1, log=lambda s: None)
    assert rows[0]["num_envs"] == 2 and rows[0]["torchrl_steps_per_s"] > 0


@pytest.mark.heavy
def test_the_documented_command_runs():
    """`python -m benchmarks.bench env ...` from the repository root (README, docs/guide/performance.md)."""
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench", "env", "--num-envs", "2", "--steps", "3",
                           "--repeats", "1", "--warmup", "1", "--no-plain-history"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "| 2 |" in proc.stdout


@pytest.mark.heavy
def test_clone_bench_measures_both_costs_and_writes_its_rows(tmp_path):
    """`python -m benchmarks.bench clone` (scripts/reproduce.py's DAgger estimate reads its JSON rows)."""
    out = tmp_path / "clone.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench", "clone", "--methods", "a2c", "ra2c_xu",
                           "--num-envs", "4", "--steps", "1", "--learners", "1", "2", "--json", str(out),
                           "env.max_steps=10", "train.warm_start_minibatch_envs=2"],
                          cwd=REPO, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [(r["method"], r["learners"]) for r in rows] == [("a2c", 1), ("a2c", 2), ("ra2c_xu", 1), ("ra2c_xu", 2)]
    for r in rows:
        assert (r["num_envs"], r["steps"], r["minibatch_envs"]) == (4, 10, 2)
        assert r["rollout_s_per_round"] > 0 and r["cloning_step_s"] > 0
        assert ("vs_one" in r) == (r["learners"] == 2)


def test_latency_variants_give_the_same_actions(make_cfg):
    """Every timed variant (TorchRL policy, plain module, exported program, ONNX) computes the same control step;
    the compiled ones are checked by test_compiled_latency_variants (slow)."""
    cfg = make_cfg("+method=dobnet_n64", "env.num_envs=1", "logger=none")
    variants = latency_variants(cfg, aoti=False, compile_=False, log=lambda s: None)
    assert {"TorchRL policy (eager, tensordict)", "plain module (eager)",
            "torch.export program (.module())"} <= set(variants)
    actions = {name: [torch.as_tensor(fn()).reshape(-1) for _ in range(3)] for name, fn in variants.items()}
    ref = actions["TorchRL policy (eager, tensordict)"]
    assert not torch.allclose(ref[0], ref[2])  # the recurrent state is fed back: the steps differ
    for name, got in actions.items():
        for a, b in zip(got, ref):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-3, msg=name)


@pytest.mark.slow
def test_compiled_latency_variants(make_cfg):
    cfg = make_cfg("+method=dobnet_n64", "env.num_envs=1", "logger=none")
    variants = latency_variants(cfg, onnx=False, log=lambda s: None)
    ref = variants["TorchRL policy (eager, tensordict)"]()
    for name in ("torch.compile (inductor)", "AOTInductor (exported, compiled .pt2)"):
        if name in variants:
            torch.testing.assert_close(torch.as_tensor(variants[name]()), ref, rtol=1e-4, atol=1e-3)
