"""The training runs of scripts/reproduce.py, study.py and rl_study.py as hydra multiruns of dobnet_trl.train
(dobnet_trl/reproduce/launch.py): the sweeps built for a plan, and tiny joblib multiruns landing in the run folders
the plan expects, resumed after an interruption."""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dobnet_trl.reproduce import common, launch
from dobnet_trl.reproduce.plan import launch_jobs, plan

REPO = Path(__file__).resolve().parent.parent


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_script", REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def rp(tmp_path, monkeypatch):
    monkeypatch.setattr(common.PATHS, "root", tmp_path)
    return _script("reproduce")


def _products(sweep: launch.Sweep) -> set[tuple]:
    keys = list(sweep.values)
    return {tuple(zip(keys, combo)) for combo in itertools.product(*sweep.values.values())}


def test_a_fresh_plan_is_one_sweep_landing_in_the_plans_folders(rp, tmp_path):
    args = rp.parse_args(["--methods", "a2c", "dobnet_n64", "--scenarios", "small", "large", "--recipe", "ppo",
                          "--frames", "1000"])
    jobs = launch_jobs(plan(args))
    (sweep,) = launch.sweeps(jobs)
    assert sweep.values == {"+method": ["a2c", "dobnet_n64"], "disturbance": ["small", "large"], "seed": ["0"],
                            "train.learners": ["3"], "train.learners_seeds": ["[0,1,2]"]}
    assert sweep.sweep_dir == tmp_path / "runs" / "reproduce" / "ppo-1000-64envs"
    assert sweep.subdir == "${method.name}-${disturbance.name}/pop-s0_1_2"
    cmd = launch.multirun_command(sweep, rp.common_overrides(args), "joblib", 2)
    assert cmd[1:4] == ["-m", "dobnet_trl.train", "--multirun"]
    for part in ("preset=ppo", "logger=csv", "train.total_frames=1000", "+method=a2c,dobnet_n64",
                 "disturbance=small,large", "train.learners_seeds=[0,1,2]", "hydra/launcher=joblib",
                 "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep.sweep_dir}",
                 "hydra.sweep.subdir=${method.name}-${disturbance.name}/pop-s0_1_2"):
        assert part in cmd, part
    # one process per seed: the seeds are swept too
    args = rp.parse_args(["--methods", "a2c", "--scenarios", "small", "--recipe", "ppo", "--frames", "1000",
                          "--one-process-per-seed"])
    (sweep,) = launch.sweeps(launch_jobs(plan(args)))
    assert sweep.values["seed"] == ["0", "1", "2"] and sweep.subdir.endswith("/s${seed}")


def test_a_partly_done_plan_sweeps_exactly_its_tasks(rp, tmp_path):
    args = rp.parse_args(["--methods", "a2c", "dobnet_n64", "--scenarios", "small", "large", "--recipe", "ppo",
                          "--frames", "1000"])
    group = common.group_dir(args, "a2c", "small", 64)
    (group / "s1").mkdir(parents=True)
    (group / "s1" / "checkpoint_000000000640.pt").write_bytes(b"x")  # interrupted: resumed in place
    other = common.group_dir(args, "dobnet_n64", "large", 64)
    (other / "s1").mkdir(parents=True)
    (other / "s1" / "checkpoint_000000000640.pt").write_bytes(b"x")
    groups = plan(args)
    jobs = launch_jobs(groups)
    sweeps = launch.sweeps(jobs)
    # every job in exactly one sweep, every sweep exactly its jobs
    assert sorted(len(s.jobs) for s in sweeps) and sum(len(s.jobs) for s in sweeps) == len(jobs) == 6
    for sweep in sweeps:
        assert _products(sweep) == {tuple(j.overrides.items()) for j in sweep.jobs}
        for job in sweep.jobs:  # hydra's folder for the job is the plan's
            assert Path(os.path.join(sweep.sweep_dir, launch.render(sweep.subdir, job.overrides))) == job.folder
    resumes = [s for s in sweeps if "train.resume" in s.values]
    assert len(resumes) == 2 and all(s.subdir == "${train.resume}" for s in resumes)
    assert {v for s in resumes for v in s.values["train.resume"]} == {str(group / "s1"), str(other / "s1")}
    # the full populations (a2c-large, dobnet_n64-small) and the two-seed ones (a2c-small, dobnet_n64-large) are
    # no cartesian products of methods x scenarios: one sweep each
    pops = sorted(s.subdir.rsplit("/", 1)[1] for s in sweeps if "train.learners" in s.values)
    assert pops == ["pop-s0_1_2", "pop-s0_1_2", "pop-s0_2", "pop-s0_2"]


def test_sweeps_are_exact_products_of_any_job_set():
    import random

    rng = random.Random(0)
    for _ in range(20):
        combos = [c for c in itertools.product("abc", "xy", "012") if rng.random() < 0.5]
        jobs = [launch.Job({"+method": m, "disturbance": d, "seed": s}, Path(f"/r/{m}-{d}/s{s}"), Path("/r"),
                           "${method.name}-${disturbance.name}/s${seed}") for m, d, s in combos]
        sweeps = launch.sweeps(jobs)
        assert sorted(t for s in sweeps for t in _products(s)) == sorted(tuple(j.overrides.items()) for j in jobs)
        assert len(sweeps) <= len(jobs)
    with pytest.raises(ValueError, match="not the run folder"):
        launch.Job({"seed": "0"}, Path("/r/s1"), Path("/r"), "s${seed}")


def test_the_launcher_is_one_option():
    assert launch.launcher_overrides("joblib", 3) == ["hydra/launcher=joblib", "hydra.launcher.n_jobs=3"]
    assert launch.launcher_overrides("submitit_slurm", 4) == ["hydra/launcher=submitit_slurm",
                                                              "hydra.launcher.array_parallelism=4"]
    with pytest.raises(ValueError):
        launch.launcher_overrides("ray", 1)


def test_study_scripts_build_their_multiruns(tmp_path, monkeypatch):
    rl = _script("rl_study")
    monkeypatch.setattr(rl, "RUNS", tmp_path / "rl")
    (tmp_path / "rl" / "stable" / "s1").mkdir(parents=True)
    (tmp_path / "rl" / "stable" / "s1" / "checkpoint_000002000000.pt").write_bytes(b"x")
    sweeps = launch.sweeps(rl.launch_jobs(["parity", "stable"], [0, 1], 1000))
    assert [(s.sweep_dir.name, s.subdir, s.values.get("seed")) for s in sweeps] == [
        ("parity", "s${seed}", ["0", "1"]), ("stable", "s${seed}", ["0"]), ("stable", "${train.resume}", None)]
    assert sweeps[0].values["train.total_frames"] == ["1000"] and sweeps[0].values["+method"] == ["dobnet_n64"]
    study = _script("study")
    study.set_output_root(tmp_path / "out")
    job = launch.folder_job(study.train_overrides("base", 0, 1000, []), study.run_dir("base", 0, 1000), "base/s0")
    assert job.folder == tmp_path / "out" / "runs" / "study" / "large-0M-64envs" / "base" / "s0"
    assert job.subdir == "s${seed}" and job.overrides["train.algorithm"] == "a2c"
    (job.folder / "checkpoint_000000000640.pt").parent.mkdir(parents=True)
    (job.folder / "checkpoint_000000000640.pt").write_bytes(b"x")  # interrupted: resumed in its folder
    job = launch.folder_job(study.train_overrides("base", 0, 1000, []), study.run_dir("base", 0, 1000), "base/s0")
    assert job.overrides["train.resume"] == str(job.folder) and "seed" not in job.overrides
    stability = study.stability_overrides([0, 1, 2], 1000)
    assert launch.Job(stability, tmp_path / "pop", tmp_path, "pop").subdir == "pop"


def test_rl_study_trains_an_arms_seeds_as_one_population_and_finds_its_learners(tmp_path, monkeypatch):
    rl = _script("rl_study")
    monkeypatch.setattr(rl, "RUNS", tmp_path / "rl")
    (job,) = rl.launch_jobs(["stable"], [0, 1], 1000, population=True)
    pop = tmp_path / "rl" / "stable" / "pop-s0_1"
    assert job.folder == pop and job.subdir == "pop-s0_1" and job.sweep_dir == pop.parent
    assert job.overrides["train.learners"] == "2" and job.overrides["train.learners_seeds"] == "[0,1]"
    assert job.overrides["seed"] == "0" and "train.resume" not in job.overrides
    # interrupted: the population resumes in place, its K and seeds the checkpoints'
    for k in range(2):
        (pop / f"learner_{k}").mkdir(parents=True)
        (pop / f"learner_{k}" / "checkpoint_000000000640.pt").write_bytes(b"x")
    (job,) = rl.launch_jobs(["stable"], [0, 1], 1000, population=True)
    assert job.overrides["train.resume"] == str(pop) and job.subdir == "${train.resume}"
    assert not {"seed", "train.learners", "train.learners_seeds"} & set(job.overrides)
    # the evaluation finds each learner as its seed (and the ordinary runs beside)
    (tmp_path / "rl" / "parity" / "s3").mkdir(parents=True)
    found = [(f.relative_to(tmp_path / "rl"), arm, seed) for f, arm, seed in rl.seed_folders()]
    assert found == [(Path("parity/s3"), "parity", 3), (Path("stable/pop-s0_1/learner_0"), "stable", 0),
                     (Path("stable/pop-s0_1/learner_1"), "stable", 1)]
    (pop / "train.log").write_text("[2026-12-23 10:00:00,000] start\n")
    assert rl._started(pop / "learner_1") is not None  # the process's log, one folder up
    for k in range(2):
        (pop / f"learner_{k}" / "final.pt").write_bytes(b"x")
    assert rl.launch_jobs(["stable"], [0, 1], 1000, population=True) == []  # finished: skipped


# ------------------------------------------------------------------------------------------------ heavy: real runs
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}


def _frames(path: Path) -> int:
    import torch

    return int(torch.load(path, map_location="cpu", weights_only=True)["frames"])


@pytest.mark.heavy
def test_a_tiny_reproduction_trains_as_a_joblib_multirun_and_resumes(tmp_path):
    """1 method x 1 scenario x 2 seeds, one process per seed, 2 joblib jobs: each seed lands in its plan's folder;
    with its final.pt gone (as after a kill past its first checkpoint), the next invocation resumes it in place."""
    cmd = [sys.executable, str(REPO / "scripts" / "reproduce.py"), "--train-only", "--methods", "a2c", "--scenarios",
           "small", "--seeds", "0", "1", "--frames", "1600", "--envs", "4", "--recipe", "ppo",
           "--one-process-per-seed", "--checkpoint-every", "800", "--jobs", "2", "--output-root", str(tmp_path)]
    out = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "hydra/launcher=joblib hydra.launcher.n_jobs=2" in out.stdout
    group = tmp_path / "runs" / "reproduce" / "ppo-1600-4envs" / "a2c-small"
    for seed in (0, 1):
        assert _frames(group / f"s{seed}" / "final.pt") == 1600
        assert (group / f"s{seed}" / "checkpoint_000000000800.pt").is_file()
        assert (group / f"s{seed}" / ".hydra" / "config.yaml").is_file()
    assert sorted(p.name for p in group.iterdir()) == ["s0", "s1"]  # nothing else in the group folder
    (group / "s1" / "final.pt").unlink()
    out = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "s0 final (800), s1 partial (800)" in out.stdout and f"train.resume={group / 's1'}" in out.stdout
    assert _frames(group / "s1" / "final.pt") == 1600
    assert "resuming checkpoint_000000000800.pt" in (group / "s1" / "train.log").read_text()


@pytest.mark.heavy
def test_rl_study_runs_as_a_joblib_multirun(tmp_path):
    cmd = [sys.executable, str(REPO / "scripts" / "rl_study.py"), "--output-root", str(tmp_path), "run", "--arms",
           "parity", "--seeds", "0", "1", "--frames", "5120", "--jobs", "2"]
    out = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    for seed in (0, 1):
        assert _frames(tmp_path / "runs" / "rl-study" / "parity" / f"s{seed}" / "final.pt") == 5120
    again = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "parity s0: finished, skipped" in again.stdout and "sweep" not in again.stdout
