"""A training process killed with SIGKILL resumes, finishes, leaves earlier checkpoints untouched, leaves no stray
temporary file, and ends exactly where an uninterrupted run ends. The kill lands at a known point (a checkpoint
hook in the child, tests/_hooked_train.py): inside a checkpoint write (half-written temporary, not renamed) and
just after one."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dobnet_trl.config import compose
from dobnet_trl.train import load_checkpoint, train

REPO = Path(__file__).resolve().parent.parent
HOOKED = REPO / "tests" / "_hooked_train.py"
TOTAL = 1600
ARGS = ["train.warm_start=null", "+method=a2c", "env.num_envs=4", "env.max_steps=20", "train.checkpoint_every_frames=80",
        f"train.total_frames={TOTAL}", "logger=none", "train.progress_bar=false"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> dict:
    """The uninterrupted run with the same seed."""
    run = tmp_path_factory.mktemp("straight")
    torch.set_num_threads(1)
    train(compose(ARGS + [f"train.run_dir={run}"]))
    return load_checkpoint(run / "final.pt")


def _run_until_killed(run: Path, stage: str, nth: int) -> str:
    """Start training in a child that blocks at the nth checkpoint write's `stage`; SIGKILL it there."""
    marker = run.parent / f"{run.name}.marker"
    cmd = [sys.executable, str(HOOKED), stage, str(nth), str(marker), *ARGS, f"hydra.run.dir={run}",
           "hydra.job.name=train"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300  # generous: a loaded machine (CI, other jobs) starts python slowly
        while not marker.exists():
            assert proc.poll() is None, f"training ended before it could be killed: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, "the hook was not reached within 300 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return marker.read_text()


@pytest.mark.heavy
@pytest.mark.parametrize("stage", ["written", "renamed"], ids=["inside-checkpoint-write", "after-checkpoint-write"])
def test_sigkill_then_resume(tmp_path, stage, straight):
    run = tmp_path / "run"
    where = Path(_run_until_killed(run, stage, nth=3))
    assert not (run / "final.pt").exists()
    stray = sorted(p.name for p in run.glob("*.tmp*"))
    if stage == "written":  # killed inside the third write: two complete checkpoints and a half-written temporary
        assert stray == [where.name] and where.name.startswith("checkpoint_000000000240.pt.tmp")
        assert sorted(p.name for p in run.glob("checkpoint_*.pt")) == [
            "checkpoint_000000000080.pt", "checkpoint_000000000160.pt"]
    else:  # killed just after it: three complete checkpoints, nothing stray
        assert stray == [] and where.name == "checkpoint_000000000240.pt"
    before = {p.name: _digest(p) for p in run.glob("checkpoint_*.pt")}  # complete files only (atomic writes)
    for name in before:
        load_checkpoint(run / name)
    latest = load_checkpoint(run)["frames"]
    assert latest == (160 if stage == "written" else 240)

    # Resume in the same folder (train.resume=<folder>: its latest checkpoint).
    cmd = [sys.executable, "-m", "dobnet_trl.train", *ARGS, f"hydra.run.dir={run}", f"train.resume={run}"]
    # timeout: generous, a machine loaded by other jobs took over 180 s here for this short run
    resumed = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    if stage == "written":
        assert f"removed 1 stale temporary file(s) of an interrupted checkpoint write in {run}: {where.name}" \
            in resumed.stdout
    final = load_checkpoint(run / "final.pt")
    assert final["frames"] == TOTAL
    assert {n: _digest(run / n) for n in before} == before  # nothing earlier rewritten or lost
    assert not list(run.glob("*.tmp*"))

    # ... and it ends exactly where the uninterrupted run with the same seed ends.
    for part in ("actor", "critic"):
        assert final[part].keys() == straight[part].keys()
        for key in straight[part]:
            assert torch.equal(final[part][key], straight[part][key]), (part, key)
