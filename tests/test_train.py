"""Training: every learned method trains a few hundred frames (wandb offline run + checkpoint), resume equality,
run-folder protection, NaN stop, config errors, and one real CLI run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dobnet_trl.config import METHODS, compose, methods_of_kind
from dobnet_trl.train import TrainingError, check_overrides, load_checkpoint, train

LEARNED = methods_of_kind("learned")
REPO = Path(__file__).resolve().parent.parent
# Tiny runs: 4 envs, 20-step episodes (one episode per update), 240 frames; checkpoints every 160 frames.
TINY = ["train.warm_start=null", "env.num_envs=4", "env.max_steps=20", "train.total_frames=240", "train.checkpoint_every_frames=160",
        "train.progress_bar=false"]


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    torch.set_num_threads(1)


def _params_close(a: dict, b: dict, atol=1e-6) -> float:
    assert a.keys() == b.keys()
    return max((a[k].float() - b[k].float()).abs().max().item() for k in a)


@pytest.mark.heavy
@pytest.mark.parametrize("method", LEARNED)
def test_every_learned_method_trains_and_writes_wandb_run_and_checkpoint(method, tmp_path):
    cfg = compose([f"+method={method}", *TINY, f"train.run_dir={tmp_path}"])
    reward = train(cfg)
    assert reward == reward  # finite mean episode reward (episodes end every update)
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].glob("*.wandb"))
    assert (tmp_path / "checkpoint_000000000160.pt").is_file() and (tmp_path / "final.pt").is_file()
    state = load_checkpoint(tmp_path)  # a run folder resolves to its final.pt; weights_only=True inside
    assert state["frames"] == 240 and state["method"] == method and state["cfg"]["method"]["name"] == method
    assert {"actor", "critic", "optimizer", "env_rng", "torch_rng", "updates"} <= state.keys()
    initial = load_checkpoint(tmp_path / "checkpoint_000000000160.pt")
    assert _params_close(initial["actor"], state["actor"]) > 0  # it learned something between the two


@pytest.mark.heavy
def test_resume_matches_uninterrupted_run(tmp_path):
    """An uninterrupted run vs the same run resumed from its first checkpoint: identical parameters."""
    base = ["+method=dobnet_n3", "train.warm_start=null", "env.num_envs=4", "env.max_steps=40",
            "train.checkpoint_every_frames=160",
            "train.total_frames=480", "logger=none", "train.progress_bar=false"]
    train(compose(base + [f"train.run_dir={tmp_path / 'a'}"]))
    train(compose(base + [f"train.run_dir={tmp_path / 'b'}",
                          f"train.resume={tmp_path / 'a' / 'checkpoint_000000000160.pt'}"]))
    a, b = load_checkpoint(tmp_path / "a" / "final.pt"), load_checkpoint(tmp_path / "b" / "final.pt")
    assert a["frames"] == b["frames"] == 480 and a["updates"] == b["updates"]
    assert _params_close(a["actor"], b["actor"]) < 1e-6
    assert _params_close(a["critic"], b["critic"]) < 1e-6
    torch.testing.assert_close(a["env_rng"], b["env_rng"])


def test_refuses_to_overwrite_checkpoints_of_an_existing_run(tmp_path):
    base = ["+method=a2c", *TINY, "logger=none", f"train.run_dir={tmp_path}"]
    train(compose(base))
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.pt")}
    with pytest.raises(TrainingError, match="refusing to overwrite"):
        train(compose(base + ["train.lr=1e-3"]))
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.pt")} == before


def test_nan_loss_stops_with_clear_error_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    import dobnet_trl.training.learner as L  # where the loop's learner builds its loss

    real = L.make_loss
    calls = {"n": 0}

    def poisoned(cfg, actor, critic):
        loss = real(cfg, actor, critic)
        forward = loss.forward

        def forward_nan(td):
            calls["n"] += 1
            out = forward(td)
            if calls["n"] > 2:  # updates 1-2 fine (checkpoint at 160 frames), then a NaN loss
                out["loss_critic"] = out["loss_critic"] * float("nan")
            return out

        loss.forward = forward_nan
        return loss

    monkeypatch.setattr(L, "make_loss", poisoned)
    with pytest.raises(TrainingError, match="non-finite loss.*checkpoint_000000000160.pt"):
        # preset=a2c: one loss call per update (PPO makes 16)
        train(compose(["+method=a2c", "preset=a2c", *TINY, "train.total_frames=400", "logger=none",
                       f"train.run_dir={tmp_path}"]))
    assert (tmp_path / "checkpoint_000000000160.pt").is_file() and not (tmp_path / "final.pt").exists()
    good = load_checkpoint(tmp_path / "checkpoint_000000000160.pt")
    assert all(torch.isfinite(v).all() for v in good["actor"].values())


def test_config_errors_list_valid_choices():
    with pytest.raises(TrainingError, match="valid choices: rise, dobc, a2c.*trajopt"):
        check_overrides(["+method=dobnet_n65"])
    with pytest.raises(TrainingError, match=r"did you mean 'train.lr'.*valid keys of train: total_frames"):
        check_overrides(["+method=a2c", "train.lrr=1e-3"])
    with pytest.raises(TrainingError, match="valid keys of env"):
        check_overrides(["env.num_env=4"])
    with pytest.raises(TrainingError, match="unknown disturbance 'huge'; valid choices: .*large"):
        check_overrides(["disturbance=huge"])
    with pytest.raises(TrainingError, match="unknown config key 'sweep'"):  # there is no sweep group
        check_overrides(["sweep=grid"])
    check_overrides(["+method=a2c", "train.lr=1e-3", "env.num_envs=4", "+train.new_key=1", "seed=3"])  # fine
    with pytest.raises(TrainingError, match="pass \\+method=NAME with NAME one of: " + ", ".join(METHODS)):
        train(compose(["train.run_dir=/nonexistent"]))


def test_threads_auto_and_bad_values(monkeypatch, tmp_path):
    from dobnet_trl.config import resolve_threads

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    assert resolve_threads(compose(["env.num_envs=1024"])) == 1  # the default: one thread (safe on a shared machine)
    assert resolve_threads(compose(["threads=auto", "env.num_envs=16"])) == 1  # small batches stay on one thread
    assert resolve_threads(compose(["threads=auto", "env.num_envs=256"])) == 3  # every core from 256 envs on
    assert resolve_threads(compose(["threads=2", "env.num_envs=16"])) == 2
    assert resolve_threads(compose(config_name="evaluate")) == 1  # published metrics: one thread
    for bad in ("threads=0", "threads=two", "threads=1.5"):
        with pytest.raises(TrainingError, match="threads must be an integer >= 1 or auto"):
            train(compose(["+method=a2c", bad, "logger=none", f"train.run_dir={tmp_path}"]))
    assert not list(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.heavy
def test_cli_trains_and_rejects_bad_input(tmp_path):
    """The real command line: one short training run, the same folder again (refused), an unknown method, --help."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "dobnet_trl.train", "+method=dobnet_n64", *TINY, f"hydra.run.dir={run}"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run / "final.pt").is_file() and list((run / "wandb").glob("offline-run-*"))
    assert "dobnet_n64 on disturbance=large" in (run / "train.log").read_text()  # the run's log, not empty
    recorded = {p.name: p.read_bytes() for p in (run / ".hydra").iterdir()}
    assert {"config.yaml", "overrides.yaml", "hydra.yaml"} <= recorded.keys()
    # The same folder again without train.resume: refused, checkpoints and the recorded config untouched.
    mtime = (run / "final.pt").stat().st_mtime_ns
    proc = subprocess.run(cmd + ["train.lr=1e-3"], cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode != 0 and "refusing to overwrite" in proc.stdout + proc.stderr
    assert (run / "final.pt").stat().st_mtime_ns == mtime
    assert {p.name: p.read_bytes() for p in (run / ".hydra").iterdir()} == recorded
    # (misspelled keys: test_config_errors_list_valid_choices, in-process; same code path)
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "+method=dobnet"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "valid choices: rise, dobc, a2c" in proc.stderr, proc.stderr
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "--help"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for word in ("method:", "disturbance:", "collector:", "logger:", "dobnet_n64"):
        assert word in proc.stdout


def test_non_learned_method_says_nothing_to_train(tmp_path, capsys, monkeypatch):
    cfg = compose(["+method=a2c", f"train.run_dir={tmp_path}"])
    from omegaconf import open_dict

    with open_dict(cfg):
        cfg.method.name, cfg.method.kind = "rise", "classical"
    import dobnet_trl.training.loop as T

    calls = []
    monkeypatch.setattr(T, "run_evaluation", lambda c: calls.append(c.method.name) or {"return_mean": -5.0})
    assert T.train(cfg) == -5.0
    assert calls == ["rise"] and "nothing to train" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.pt"))


def test_gradient_clipping_joint_and_separate():
    from dobnet_trl.checkpoints import make_method_env, make_models
    from dobnet_trl.training.builders import make_loss
    from dobnet_trl.training.update import clip_gradients

    for mode in ("joint", "separate"):
        cfg = compose(["+method=a2c", "env.num_envs=2", f"train.clip_grad={mode}", "train.max_grad_norm=0.5"])
        env = make_method_env(cfg)
        actor, critic = make_models(cfg, env)
        loss = make_loss(cfg, actor, critic)
        for p in loss.parameters():
            p.grad = torch.full_like(p, 10.0)
        clip_gradients(cfg, actor, critic, loss)
        norm = lambda ps: torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in ps]))  # noqa: E731
        if mode == "joint":
            assert abs(norm(list(loss.parameters())) - 0.5) < 1e-4
        else:
            assert abs(norm(list(actor.parameters())) - 0.5) < 1e-4 and abs(norm(list(critic.parameters())) - 0.5) < 1e-4


def test_train_on_classical_method_runs_its_evaluation(tmp_path):
    """`train +method=rise` (a sweep over all ten methods): no training, the evaluation's metrics in the run folder."""
    pytest.importorskip("dobnet_trl.evaluate")
    result = train(compose(["+method=rise", "+episodes=4", f"train.run_dir={tmp_path}"]))
    assert result == result and (tmp_path / "evaluation.json").is_file()
    assert not list(tmp_path.glob("*.pt"))
