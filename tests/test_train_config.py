"""train's command-line and config checks: required keys, argument order, rates out of range."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dobnet_trl.config import compose
from dobnet_trl.train import TrainingError, check_overrides, train, validate_config

REPO = Path(__file__).resolve().parent.parent
# a run that ends at once, should a check be missing
TINY = ["train.warm_start=null", "env.num_envs=2", "env.max_steps=20", "train.total_frames=40", "train.progress_bar=false"]
# timeouts of minutes, not seconds: a shared, loaded machine makes an import take one
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}


def test_a_required_key_can_be_set_from_the_command_line():
    check_overrides(["+method=dobc", "disturbance=recorded", "disturbance.path=good.csv"])
    check_overrides(["disturbance.path=good.csv", "disturbance=recorded", "+method=a2c"])  # any order
    with pytest.raises(TrainingError, match=r"did you mean 'disturbance.path'"):
        check_overrides(["+method=dobc", "disturbance=recorded", "disturbance.pth=good.csv"])


@pytest.mark.heavy
def test_train_on_a_recorded_disturbance_end_to_end(tmp_path):
    record = tmp_path / "good.csv"
    record.write_text("time_s,fx_N,fy_N,fz_N\n" + "\n".join(f"{i * 0.05:.2f},{50.0},{-20.0},{10.0}" for i in range(400)) + "\n")
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "+method=dobc", "disturbance=recorded",
                           f"disturbance.path={record}", "logger=none", f"hydra.run.dir={run}"],
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((run / "evaluation.json").read_text())["disturbance"] == "recorded"


@pytest.mark.parametrize("argv", [["seed=1", "+method=foo"], ["train.lr=1e-3", "+method=foo"],
                                  ["logger=none", "+method=foo"], ["env.num_envs=4", "disturbance=huge"]])
def test_unknown_choices_are_reported_whatever_the_argument_order(argv):
    with pytest.raises(TrainingError, match=r"unknown (method 'foo'|disturbance 'huge'); valid choices"):
        check_overrides(argv)


@pytest.mark.heavy
def test_cli_unknown_method_after_a_key_is_a_short_error():
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "seed=1", "+method=foo"], cwd=REPO, env=ENV,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "unknown method 'foo'" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) <= 2


@pytest.mark.parametrize("override, pattern", [
    ("train.gamma=1.5", r"train.gamma must be in \(0, 1\]"), ("train.gamma=0", r"train.gamma must be in \(0, 1\]"),
    ("train.gae_lambda=1.01", r"train.gae_lambda must be in \[0, 1\]"),
    ("train.gae_lambda=-0.1", r"train.gae_lambda must be in \[0, 1\]"),
    ("train.lr=0", "train.lr must be > 0"), ("train.lr=-1e-3", "train.lr must be > 0"),
    ("train.lr=1e8", "weights blow up"), ("train.lr=nan", "must be finite"),
])
def test_rates_out_of_range_are_errors(tmp_path, override, pattern):
    with pytest.raises(TrainingError, match=pattern):
        train(compose(["+method=a2c", override, "logger=none", f"train.run_dir={tmp_path}", *TINY]))
    assert not list(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("lr", ["0.05", "1e-8"])
def test_unusual_learning_rates_warn(lr):
    with pytest.warns(UserWarning, match=f"train.lr={float(lr):g} is outside"):
        validate_config(compose(["+method=a2c", f"train.lr={lr}"]))


def test_the_shipped_configs_pass_without_a_warning(recwarn):
    for extra in ([], ["preset=paper"], ["train.lr=2.1e-3", "train.gae_lambda=0.95", "train.gamma=1"]):
        validate_config(compose(["+method=dobnet_n64", *extra]))
    assert not [w for w in recwarn if "train." in str(w.message)]


@pytest.mark.heavy
def test_cli_refused_config_value_is_one_error_line_without_a_traceback(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.train", "+method=a2c", "train.frames_per_env=0",
                           "logger=none", f"hydra.run.dir={run}"], cwd=REPO, env=ENV, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1
    assert "error: train.frames_per_env must be >= 1, got 0" in proc.stderr
    assert "Traceback" not in proc.stderr and "HYDRA_FULL_ERROR" not in proc.stderr, proc.stderr
