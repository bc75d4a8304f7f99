"""A training process killed with SIGKILL after a checkpoint resumes from it, finishes, leaves earlier checkpoints
untouched, and ends where an uninterrupted run ends."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from dobnet_trl.config import compose
from dobnet_trl.train import load_checkpoint, train

REPO = Path(__file__).resolve().parent.parent
ARGS = ["+method=a2c", "env.num_envs=4", "env.max_steps=20", "train.checkpoint_every_frames=80",
        "train.total_frames=6400", "logger=none", "train.progress_bar=false"]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_sigkill_then_resume(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    cmd = [sys.executable, "-m", "dobnet_trl.train", *ARGS, f"hydra.run.dir={run}"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300  # generous: a loaded machine (CI, other jobs) starts python slowly
        while len(list(run.glob("checkpoint_*.pt"))) < 3:
            assert proc.poll() is None, f"training ended before it could be killed: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, "no checkpoints within 300 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "final.pt").exists()
    before = {p.name: _digest(p) for p in run.glob("checkpoint_*.pt")}  # complete files only (atomic writes)
    for name in before:
        load_checkpoint(run / name)
    latest = load_checkpoint(run)["frames"]
    assert 0 < latest < 6400

    # Resume in the same folder (train.resume=<folder>: its latest checkpoint).
    resumed = subprocess.run(cmd + [f"train.resume={run}"], cwd=REPO, env=env, capture_output=True, text=True,
                             timeout=180)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = load_checkpoint(run / "final.pt")
    assert final["frames"] == 6400
    assert {n: _digest(run / n) for n in before} == before  # nothing earlier rewritten or lost
    assert not list(run.glob("*.tmp*"))

    # ... and it ends exactly where an uninterrupted run with the same seed ends.
    torch.set_num_threads(1)
    train(compose(ARGS + [f"train.run_dir={tmp_path / 'straight'}"]))
    straight = load_checkpoint(tmp_path / "straight" / "final.pt")
    for key in straight["actor"]:
        torch.testing.assert_close(final["actor"][key], straight["actor"][key], rtol=0, atol=1e-6)
