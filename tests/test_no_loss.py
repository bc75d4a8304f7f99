"""Nothing lost, nothing stale, round two (issue 30): one writer per run folder and per out= file (locks held by a
live process, released on exit, stale ones cleared with a line), resumes that do what they were given or refuse,
comparisons that never reuse a result of other settings, and one-line errors for bad input."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dobnet_trl import checkpoints, files
from dobnet_trl.config import compose
from dobnet_trl.evaluation import evaluate as ev
from dobnet_trl.evaluation.compare import run_comparison
from dobnet_trl.train import TrainingError, check_overrides, train

REPO = Path(__file__).resolve().parent.parent
TINY = ["+method=a2c", "preset=a2c", "env.num_envs=4", "env.max_steps=20", "train.total_frames=240",
        "train.checkpoint_every_frames=160", "train.progress_bar=false", "logger=none"]


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    torch.set_num_threads(1)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def finished(tmp_path) -> Path:
    run = tmp_path / "run"
    train(compose(TINY + [f"train.run_dir={run}"]))
    return run


def _dead_pid() -> int:
    """A pid no process has now (a child that has exited and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


# ---------------------------------------------------------------------------------------------------- the lock


def test_a_held_lock_is_refused_naming_its_holder_and_a_dead_holders_lock_is_cleared(tmp_path):
    path = tmp_path / files.LOCK_NAME
    held = files.FileLock(path, "run folder R").acquire()
    assert path.read_text().strip() == str(os.getpid())
    with pytest.raises(files.LockHeld, match=rf"run folder R is in use by another process \(pid {os.getpid()}"):
        files.FileLock(path, "run folder R").acquire()
    held.release()
    assert not path.exists()  # released: the lock file goes with it
    path.write_text(f"{_dead_pid()}\n")  # what a SIGKILLed holder leaves: a file nobody has locked
    said: list[str] = []
    with files.FileLock(path, "run folder R", say=said.append):
        assert said and "cleared a stale lock of process" in said[0] and "no longer running" in said[0]
    assert not path.exists()


def test_a_second_training_in_a_folder_in_use_is_refused_and_writes_nothing(tmp_path):
    run = tmp_path / "run"
    with files.FileLock(run / files.LOCK_NAME, "held by the test"):
        with pytest.raises(TrainingError, match="is in use by another process"):
            train(compose(TINY + [f"train.run_dir={run}", "seed=1"]))
        assert sorted(p.name for p in run.iterdir()) == [files.LOCK_NAME]
    train(compose(TINY + [f"train.run_dir={run}", "seed=1"]))  # released: the same start now runs
    assert (run / "final.pt").is_file() and not (run / files.LOCK_NAME).exists()


def test_an_evaluation_of_an_out_file_in_use_is_refused(tmp_path):
    out = tmp_path / "S.json"
    cfg = compose(["+method=rise", "episodes=2", "seed=5", f"out={out}"], config_name="evaluate")
    with files.FileLock(files.lock_path_for(out), "held by the test"):
        with pytest.raises(FileExistsError, match="is in use by another process"):
            ev.run_evaluation(cfg, quiet=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    ev.run_evaluation(cfg, quiet=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S.json", "S.npz"]


@pytest.mark.heavy
def test_two_trainings_started_together_in_one_folder_keep_the_first_ones_checkpoints(tmp_path):
    """Issue 30, item 2, as a user meets it: two CLI runs, one hydra.run.dir."""
    run = tmp_path / "D"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    cmd = [sys.executable, "-m", "dobnet_trl.train", "+method=a2c", "env.num_envs=8", "logger=none",
           "train.progress_bar=false", "train.total_frames=64000", "train.checkpoint_every_frames=3200",
           f"hydra.run.dir={run}"]
    first = subprocess.Popen(cmd + ["seed=3"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    while not (run / files.LOCK_NAME).exists() and time.time() < deadline:
        time.sleep(0.1)
    second = subprocess.run(cmd + ["seed=1"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    out, _ = first.communicate(timeout=600)
    assert first.returncode == 0, out
    assert second.returncode == 1 and "is in use by another process" in second.stderr
    assert second.stderr.count("\n") == 1  # one line
    state = checkpoints.load_checkpoint(run / "final.pt")
    assert state["cfg"]["seed"] == 3 and state["frames"] == 64000
    assert not (run / files.LOCK_NAME).exists()


# ---------------------------------------------------------------------------------------------------- resumes


def test_resuming_a_finished_run_without_more_frames_is_refused_and_keeps_it(finished):
    before = {p.name: _sha(p) for p in finished.glob("*.pt")}
    for total in (240, 160):
        with pytest.raises(TrainingError, match=r"already holds 240 frames and train.total_frames=\d+: nothing to "
                                                r"train.*train.total_frames above 240"):
            train(compose(TINY + [f"train.resume={finished}", f"train.total_frames={total}"]))
    assert {p.name: _sha(p) for p in finished.glob("*.pt")} == before
    assert not list(finished.glob("replaced-*"))


def test_a_population_refuses_to_resume_a_one_learner_run(finished, tmp_path):
    with pytest.raises(TrainingError, match="is a one-learner run.*train.learners=2.*train.warm_start_from="):
        train(compose(TINY + [f"train.resume={finished}", "train.learners=2", "train.total_frames=480"]))


def test_resume_of_a_missing_path_or_an_empty_run_folder_is_one_clear_error(tmp_path):
    with pytest.raises(TrainingError, match="no such file or folder"):
        train(compose(TINY + [f"train.resume={tmp_path / 'nonexistent'}"]))
    killed = tmp_path / "killed"  # a run killed before its first checkpoint
    (killed / ".hydra").mkdir(parents=True)
    (killed / "train.log").write_text("[...] a2c on disturbance=large ...\n")
    with pytest.raises(TrainingError, match="holds no checkpoint .* nothing to resume"):
        train(compose(TINY + [f"train.resume={killed}"]))


# ---------------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("override,message", [
    ("env.u_max=[1e30,1e30,1e30]", "env.u_max must be at most"), ("env.mass=-1", "env.mass must be > 0"),
    ("env.num_envs=0", "env.num_envs must be an integer >= 1"), ("env.dt=0", "env.dt must be > 0"),
    # an integer (1e30, a float, is refused at composition: tests/test_schema.py), yet no frames budget
    ("train.total_frames=100_000_000_000_000_000", "train.total_frames must be a whole number of frames up to"),
    ("train.warm_start_from=/nonexistent.pt", "train.warm_start_from=/nonexistent.pt: no such file"),
])
def test_a_config_that_cannot_run_is_refused_before_any_folder(tmp_path, override, message):
    run = tmp_path / "run"
    with pytest.raises(TrainingError, match=message.replace("[", r"\[").replace(".", r"\.")):
        train(compose(TINY + [f"train.run_dir={run}", override]))
    assert not run.exists()


def test_a_run_folder_that_is_a_file_is_refused_before_hydra_runs(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("mine")
    with pytest.raises(TrainingError, match="a_file is a file, not a folder"):
        check_overrides(["+method=a2c", f"hydra.run.dir={blocker}"])
    with pytest.raises(TrainingError, match="is a file, not a folder"):
        train(compose(TINY + [f"train.run_dir={blocker}"]))
    assert blocker.read_text() == "mine"


def test_a_full_disk_during_a_checkpoint_says_so_with_the_last_good_checkpoint_and_the_resume(tmp_path, monkeypatch):
    run = tmp_path / "run"
    real_save, calls = torch.save, []

    def save(state, path, *args, **kwargs):
        calls.append(path)
        if len(calls) > 1:  # the first checkpoint is written; the next one meets a full disk, as torch reports it
            Path(path).write_bytes(b"partial")
            raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 512 vs 448 "
                               "basic_ios::clear: iostream error")
        return real_save(state, path, *args, **kwargs)

    class Usage:
        free = 2 ** 20

    monkeypatch.setattr(checkpoints.torch, "save", save)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: Usage)
    with pytest.raises(TrainingError) as err:
        train(compose(TINY + [f"train.run_dir={run}", "train.total_frames=480"]))
    message = str(err.value)
    good = run / "checkpoint_000000000160.pt"
    for part in ("could not write checkpoint", "no space left on the device (ENOSPC", "1.0 MiB left",
                 f"the last good checkpoint is {good}", "resume with:", f"train.resume={run}"):
        assert part in message, (part, message)
    assert good.is_file() and checkpoints.load_checkpoint(good)["frames"] == 160
    assert not [p for p in run.iterdir() if ".tmp" in p.name]  # the partial write is gone


# ---------------------------------------------------------------------------------------------------- compare


def _compare(out_dir: Path, *extra: str) -> dict:
    cfg = compose(["methods=[dobc]", "episodes=3", "seed=5", f"out_dir={out_dir}", *extra], config_name="compare")
    return run_comparison(cfg)


@pytest.mark.heavy
def test_compare_reuses_a_result_only_for_the_same_vehicle_and_method_settings(tmp_path, capsys):
    out = tmp_path / "cmp"
    _compare(out)
    default = json.loads((out / "dobc.json").read_text())
    assert "settings_sha256" in default
    _compare(out)
    assert "dobc: reusing" in capsys.readouterr().out
    for extra in ('extra_overrides=["method.wn=0.5"]', "env.u_max=[60,60,60]", "env.mass=200"):
        with pytest.raises(FileExistsError, match="other vehicle, scenario or method settings"):
            _compare(out, extra)
    assert json.loads((out / "dobc.json").read_text()) == default
    # and the changed settings reach the evaluations (env.u_max once left every method on the default vehicle)
    weak = tmp_path / "weak"
    _compare(weak, "env.u_max=[60,60,60]")
    d = lambda folder: json.loads((folder / "dobc.json").read_text())["distance"]["steps_101_200"]["median"]  # noqa
    assert d(weak) != d(out)
    # a JSON written before settings were fingerprinted (the shipped results) counts as the defaults' result
    legacy = {k: v for k, v in default.items() if k != "settings_sha256"}
    (out / "dobc.json").write_text(json.dumps(legacy))
    _compare(out)
    assert "dobc: reusing" in capsys.readouterr().out
    with pytest.raises(FileExistsError, match="records no settings fingerprint"):
        _compare(out, "env.mass=200")


@pytest.mark.heavy
def test_evaluate_refusals_are_one_error_line(finished, tmp_path):
    """Issue 30 item 11 and issue 31 item 4: hydra tracebacks of 12-36 lines became one `evaluate: error:` line."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    blocker = tmp_path / "file.pt"
    blocker.write_text("x")
    cases = [
        ([f"out={blocker}/x.json"], "is a file, not a folder"),
        ([f"checkpoint={finished / 'final.pt'}"], "holds method 'a2c', not 'dobnet_n64'"),
        ([f"checkpoint={tmp_path / 'missing.pt'}"], "does not exist"),
        (["disturbance=recorded", f"disturbance.path={tmp_path / 'missing.csv'}"], "file not found"),
    ]
    for extra, message in cases:
        method = "+method=rise" if "disturbance=recorded" in extra or "out=" in extra[0] else "+method=dobnet_n64"
        done = subprocess.run([sys.executable, "-m", "dobnet_trl.evaluate", method, "episodes=2", *extra],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 1, (extra, done.stderr)
        assert done.stderr.startswith("evaluate: error:") and message in done.stderr, (extra, done.stderr)
        assert done.stderr.strip().count("\n") == 0, done.stderr
    done = subprocess.run([sys.executable, "-m", "dobnet_trl.evaluate", "+method=nosuch"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and done.stderr.startswith("evaluate: error: unknown method 'nosuch'")
    ok = subprocess.run([sys.executable, "-m", "dobnet_trl.evaluate", "+method=rise", "episodes=2"], cwd=tmp_path,
                        env=env, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0 and "rise on large" in ok.stdout
    assert not (tmp_path / "outputs").exists()  # issue 31, item 6: no empty outputs/evaluate/<time>/ left behind
