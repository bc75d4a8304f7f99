"""Hydra multirun sweeps (sweeps/): the grids, a tiny joblib sweep, a tiny submitit_local sweep, optuna (optional)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from dobnet_trl.config import METHODS, methods_of_kind

REPO = Path(__file__).resolve().parent.parent
SWEEPS = REPO / "sweeps"
TINY = ["train.warm_start=null", "disturbance=none", "seed=0", "env.num_envs=4", "env.max_steps=20", "train.total_frames=160",
        "train.progress_bar=false", "logger=none"]
LEARNED = methods_of_kind("learned")


def _sweep(config_name: str, out: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    cmd = [sys.executable, "-m", "dobnet_trl.train", "--config-dir", str(SWEEPS), "--config-name", config_name,
           "-m", *overrides, f"hydra.sweep.dir={out}"]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)


def test_sweep_grids_cover_methods_scenarios_and_seeds():
    grid = OmegaConf.load(SWEEPS / "all_methods.yaml").hydra.sweeper.params
    assert grid["+method"].split(",") == list(METHODS)
    assert grid.disturbance.split(",") == ["small", "large"] and len(str(grid.seed).split(",")) >= 3
    learned = OmegaConf.load(SWEEPS / "learned_methods.yaml").hydra.sweeper.params
    assert learned["+method"].split(",") == list(LEARNED)
    optuna = OmegaConf.load(SWEEPS / "optuna_dobnet.yaml")
    assert {"override hydra/sweeper": "optuna"} in [OmegaConf.to_container(d) for d in optuna.defaults
                                                     if not isinstance(d, str)]


@pytest.mark.heavy
def test_joblib_sweep_runs_jobs(tmp_path):
    proc = _sweep("learned_methods", tmp_path, "+method=a2c,ra2c_x", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "a2c-none-s0" / "final.pt").is_file() and (tmp_path / "ra2c_x-none-s0" / "final.pt").is_file()


@pytest.mark.heavy
def test_submitit_local_sweep_runs_jobs(tmp_path):
    """The cluster launcher's code path (submitit), run by submitit's local executor."""
    proc = _sweep("learned_methods", tmp_path, "hydra/launcher=submitit_local", "+method=dobnet_n3", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "dobnet_n3-none-s0" / "final.pt").is_file()


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="hydra-optuna-sweeper not installed (pip install -e '.[sweep]')")
def test_optuna_sweep_two_trials(tmp_path):
    proc = _sweep("optuna_dobnet", tmp_path, "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=1", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(list(tmp_path.glob("*/final.pt"))) == 2
    assert (tmp_path / "optimization_results.yaml").is_file()
