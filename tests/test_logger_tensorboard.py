"""logger=tensorboard: an optional extra. Without the package a run is refused before its folder exists; with it
(skipped when absent), a tiny run writes event files that `plotting --runs` reads as the learning curve."""

from __future__ import annotations

import importlib.util

import pytest
import torch

from dobnet_trl.config import compose
from dobnet_trl.evaluation import runs
from dobnet_trl.train import TrainingError, train

TINY = ["+method=a2c", "preset=a2c", "env.num_envs=4", "env.max_steps=20", "train.total_frames=480",
        "train.checkpoint_every_frames=240", "train.progress_bar=false", "train.log_every_updates=1",
        "logger=tensorboard"]


def test_without_the_package_the_run_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    with pytest.raises(TrainingError, match=r'needs the tensorboard package: pip install -e "\.\[tensorboard\]"'):
        train(compose(TINY + [f"train.run_dir={tmp_path / 'run'}"]))
    assert not (tmp_path / "run").exists()


def test_unknown_backend_is_named(tmp_path):
    with pytest.raises(TrainingError, match="logger.backend must be one of wandb, csv, tensorboard, none; got 'tb'"):
        train(compose(TINY + ["logger.backend=tb", f"train.run_dir={tmp_path / 'run'}"]))


def test_a_run_logs_event_files_that_the_curves_read(tmp_path):
    pytest.importorskip("tensorboard")
    torch.set_num_threads(1)
    run = tmp_path / "run"
    train(compose(TINY + [f"train.run_dir={run}"]))
    assert list(run.glob("a2c-large-s0/events.out.tfevents.*"))
    rec = runs.read_run(run)
    assert rec.curve_source == "tensorboard" and rec.curve[0].tolist() == [80.0 * k for k in range(1, 7)]
