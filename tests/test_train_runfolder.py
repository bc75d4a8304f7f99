"""Run folders (issues 12 and 13): a resume keeps its checkpoint's config and refuses conflicting overrides,
continues in its own folder, overwrite sets the old run aside, a refused or failed start writes nothing (no
.hydra/ rewrite, no empty folder), unreadable checkpoints name the file, train.log holds the run's log, SIGINT
checkpoints and prints a working resume command, wandb records the interruption and the sync command."""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dobnet_trl import checkpoints
from dobnet_trl.training import console, learner
from dobnet_trl.config import compose
from dobnet_trl.train import CheckpointError, TrainingError, TrainingInterrupted, load_checkpoint, train

REPO = Path(__file__).resolve().parent.parent
TINY = ["+method=a2c", "preset=a2c", "env.num_envs=4", "env.max_steps=20", "train.total_frames=240",
        "train.checkpoint_every_frames=160", "train.progress_bar=false", "logger=none"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    torch.set_num_threads(1)


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "train.log"}


@pytest.fixture
def finished(tmp_path) -> Path:
    run = tmp_path / "run"
    train(compose(TINY + [f"train.run_dir={run}"]))
    return run


def test_resume_refuses_overrides_that_conflict_with_the_checkpoint(finished, tmp_path):
    before = _digests(finished)
    overrides = ["train.lr=1e-2", "env.num_envs=32", "disturbance=small", "seed=99", f"train.resume={finished}"]
    with pytest.raises(TrainingError, match="conflict with the config") as err:
        train(compose(TINY + overrides))
    message = str(err.value)
    for part in ("train.lr=0.01 (checkpoint: 0.0007)", "env.num_envs=32 (checkpoint: 4)", "seed=99 (checkpoint: 0)",
                 "disturbance=small (checkpoint: large)", "may change on resume: train.total_frames"):
        assert part in message
    assert "disturbance.periods" not in message  # a changed group option is named once
    assert _digests(finished) == before and sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_resume_runs_the_checkpoints_config_in_place_and_records_it(finished):
    first = _digests(finished)["checkpoint_000000000160.pt"]
    # Only the method, the folder and a longer run: everything else comes from the checkpoint, not the defaults.
    train(compose(["+method=a2c", f"train.resume={finished}", "train.total_frames=400", "logger=none",
                   "train.progress_bar=false"]))
    final = load_checkpoint(finished / "final.pt")
    cfg = final["cfg"]
    assert final["frames"] == 400
    assert (cfg["env"]["num_envs"], cfg["env"]["max_steps"], cfg["train"]["lr"]) == (4, 20, 7e-4)
    assert cfg["train"]["total_frames"] == 400 and cfg["train"]["resume"] == str(finished)
    assert all(g["lr"] == cfg["train"]["lr"] for g in final["optimizer"]["param_groups"])
    # The old final.pt (240 frames) is kept as a checkpoint of its frames; nothing earlier rewritten.
    assert load_checkpoint(finished / "checkpoint_000000000240.pt")["frames"] == 240
    assert _digests(finished)["checkpoint_000000000160.pt"] == first
    log = (finished / "train.log").read_text()
    assert "resuming final.pt (240 frames) in place" in log and "is now checkpoint_000000000240.pt" in log


def test_resuming_an_older_checkpoint_in_place_sets_the_later_ones_aside(finished, tmp_path):
    old_final = _digests(finished)["final.pt"]
    train(compose(TINY + [f"train.resume={finished / 'checkpoint_000000000160.pt'}"]))
    (backup,) = finished.glob("replaced-*")
    assert sorted(p.name for p in backup.iterdir()) == ["final.pt"] and _digests(backup)["final.pt"] == old_final
    again, first = load_checkpoint(finished / "final.pt"), torch.load(backup / "final.pt", weights_only=True)
    for key in first["actor"]:  # resumed at an episode boundary: the same run
        assert torch.equal(again["actor"][key], first["actor"][key])
    # Resuming into another run's folder is refused (it would mix two runs' checkpoints).
    other = tmp_path / "other"
    train(compose(TINY + [f"train.run_dir={other}"]))
    with pytest.raises(TrainingError, match="holds checkpoints of another run"):
        train(compose(TINY + [f"train.resume={finished}", f"train.run_dir={other}"]))


def test_overwrite_sets_the_old_run_aside(finished, monkeypatch):
    old_final = _digests(finished)["final.pt"]

    def crash(*args, **kwargs):
        raise RuntimeError("crashed early")

    monkeypatch.setattr(learner, "make_collector", crash)
    with pytest.raises(RuntimeError, match="crashed early"):
        train(compose(TINY + [f"train.run_dir={finished}", "seed=1", "train.overwrite=true"]))
    assert not list(finished.glob("*.pt"))  # resume / evaluate can no longer pick the old seed's final.pt
    with pytest.raises(FileNotFoundError):
        load_checkpoint(finished)
    (backup,) = finished.glob("replaced-*")
    assert _digests(backup)["final.pt"] == old_final and (backup / "checkpoint_000000000160.pt").is_file()
    assert f"train.overwrite=true: moved checkpoint_000000000160.pt, final.pt to {backup}" in \
        (finished / "train.log").read_text()


def test_unreadable_checkpoints_are_clear_errors_naming_the_file(finished, tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=f"checkpoint {re.escape(str(empty))} is empty"):
        load_checkpoint(empty)
    data = (finished / "final.pt").read_bytes()
    (finished / "final.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=f"cannot read checkpoint {re.escape(str(finished / 'final.pt'))}"):
        load_checkpoint(finished)
    with pytest.raises(CheckpointError, match=re.escape(str(finished / "final.pt"))):
        train(compose(TINY + [f"train.resume={finished}"]))


def test_train_log_holds_the_runs_log(tmp_path):
    train(compose(TINY + [f"train.run_dir={tmp_path}"]))
    log = (tmp_path / "train.log").read_text()
    assert "a2c on disturbance=large: 4 envs x 20 steps per update" in log and "done: 240 frames" in log
    # detached after the run (pytest adds handlers of its own)
    assert not [h for h in console.RUN_LOG.handlers if getattr(h, "baseFilename", "").startswith(str(tmp_path))]


@pytest.mark.heavy  # ~3-4 s idle: the fast tier's margin under CI's 4 min
def test_wandb_records_the_interruption_and_prints_the_sync_command(tmp_path, monkeypatch, capsys):
    import wandb

    finished_with = []
    real_finish = wandb.sdk.wandb_run.Run.finish

    def finish(self, exit_code=None, **kwargs):
        finished_with.append((exit_code, self.summary.get("interrupted")))
        return real_finish(self, exit_code=exit_code, **kwargs)

    monkeypatch.setattr(wandb.sdk.wandb_run.Run, "finish", finish)
    cfg = TINY[:-1] + ["logger=wandb", "train.total_frames=800", "train.checkpoint_every_frames=80"]
    train(compose(cfg + [f"train.run_dir={tmp_path / 'a'}"]))
    out = capsys.readouterr().out
    (sync,) = re.findall(r"upload it with: wandb sync (\S+)", out)
    assert Path(sync).is_dir() and Path(sync).parent == tmp_path / "a" / "wandb"

    def interrupt(stage, path):  # SIGINT to ourselves right after the first checkpoint
        if stage == "renamed" and path.name == "checkpoint_000000000080.pt":
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(checkpoints, "checkpoint_write_hook", interrupt)
    with pytest.raises(TrainingInterrupted) as err:
        train(compose(cfg + [f"train.run_dir={tmp_path / 'b'}"]))
    assert err.value.exit_code == 128 + signal.SIGINT
    assert finished_with == [(0, None), (128 + signal.SIGINT, True)]
    assert "wandb sync" in capsys.readouterr().out


@pytest.mark.heavy
def test_cli_sigint_checkpoints_and_its_resume_command_finishes_in_place(tmp_path):
    run = tmp_path / "run"
    args = [a for a in TINY if not a.startswith("train.total_frames")] + ["train.total_frames=400000"]
    cmd = [sys.executable, "-m", "dobnet_trl.train", *args, f"hydra.run.dir={run}"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not list(run.glob("checkpoint_*.pt")):
            assert proc.poll() is None, f"training ended before it could be interrupted: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, "no checkpoint within 300 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGINT, err[-3000:]
    assert "Traceback" not in out + err
    (line,) = [ln for ln in out.splitlines() if "interrupted by SIGINT" in ln]
    saved = Path(re.search(r"checkpoint (\S+) \(", line).group(1))
    state = load_checkpoint(saved)
    assert saved.parent == run and 0 < state["frames"] < 400000 and not (run / "final.pt").exists()
    assert line.removeprefix("[train] ") in (run / "train.log").read_text()
    resume = shlex.split(line.split("Resume with: ", 1)[1])
    assert resume[:3] == ["python", "-m", "dobnet_trl.train"]
    # The printed command as it is (in place, the checkpoint's config); a shorter total to finish quickly.
    total = state["frames"] + 160
    done = subprocess.run([sys.executable, *resume[1:], f"train.total_frames={total}"], cwd=tmp_path, env=ENV,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "in place" in done.stdout
    assert load_checkpoint(run / "final.pt")["frames"] >= total
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no second (timestamped) folder

    # A failed resume (a conflicting override) leaves no folder behind either, and rewrites nothing.
    before = _digests(run)
    bad = subprocess.run([sys.executable, *resume[1:], "train.lr=1"], cwd=tmp_path, env=ENV, capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode != 0 and "conflict with the config" in bad.stdout + bad.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"] and _digests(run) == before
