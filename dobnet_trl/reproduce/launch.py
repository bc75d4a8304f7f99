"""Many training runs as hydra multiruns of dobnet_trl.train: the one way to run many jobs (reproduce.py, study.py,
rl_study.py). The launcher is hydra's: joblib on this machine (`hydra.launcher.n_jobs` at a time), submitit_local or
submitit_slurm on a cluster (`--launcher submitit_slurm`, plus `hydra.launcher.partition=...` and the like).

A multirun sweeps the cartesian product of its overrides, while a plan's jobs each have their own (method, scenario,
seed, run folder, resume). So the jobs are grouped into sweeps: two groups of jobs merge where they differ in the
values of one key only, until no two do (`sweeps`); each sweep lands every job in the folder its plan expects through
hydra.sweep.dir and a hydra.sweep.subdir built from the swept keys (`${method.name}-${disturbance.name}/s${seed}`;
a resume: `${train.resume}`, the run's own folder, where dobnet_trl.train continues it in place). The sweeps run one
after the other, each with the launcher's parallelism. No torch here."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LAUNCHERS = ("joblib", "submitit_local", "submitit_slurm")
_INTERPOLATION = re.compile(r"\$\{([^}]+)\}")


@dataclass
class Job:
    """One training run: its own overrides (key -> value; the ones all jobs share are given to `run`), the folder
    it must land in, and the hydra.sweep.dir / hydra.sweep.subdir that put it there (subdir: a template over the
    overrides, `${seed}`, `${method.name}` for `+method=`, ...; checked against `folder`)."""
    overrides: dict[str, str]
    folder: Path
    sweep_dir: Path
    subdir: str
    label: str = ""

    def __post_init__(self):
        where = os.path.join(str(self.sweep_dir), render(self.subdir, self.overrides))
        if os.path.abspath(where) != os.path.abspath(self.folder):
            raise ValueError(f"{self.label or self.overrides}: hydra.sweep.subdir {self.subdir!r} under "
                             f"{self.sweep_dir} is {where}, not the run folder {self.folder}")


@dataclass
class Sweep:
    """One multirun: the cartesian product of `values` (key -> values, in order), all with the same sweep dir and
    subdir template; `jobs`: the plan's jobs it runs (exactly the product)."""
    values: dict[str, list[str]]
    sweep_dir: Path
    subdir: str
    jobs: list[Job] = field(default_factory=list)

    def overrides(self) -> list[str]:
        return [f"{k}={','.join(v)}" for k, v in self.values.items()]


def render(template: str, overrides: dict[str, str]) -> str:
    """A subdir template with the job's values: `${key}`, and `${group.name}` for `+group=` / `group=`."""
    def value(match: re.Match) -> str:
        key = match.group(1)
        for k in (key, "+" + key, key[:-len(".name")] if key.endswith(".name") else None,
                  "+" + key[:-len(".name")] if key.endswith(".name") else None):
            if k and k in overrides:
                return str(overrides[k])
        raise KeyError(f"hydra.sweep.subdir {template!r}: {key} is not among the job's overrides {overrides}")

    return _INTERPOLATION.sub(value, template)


def sweeps(jobs: list[Job]) -> list[Sweep]:
    """The jobs as few cartesian sweeps: start with one sweep per job and merge two sweeps of the same keys, sweep
    dir and subdir whose values differ in one key only (their union is then the product of the merged values)."""
    blocks = [Sweep({k: [str(v)] for k, v in j.overrides.items()}, j.sweep_dir, j.subdir, [j]) for j in jobs]
    merged = True
    while merged:
        merged = False
        for i, a in enumerate(blocks):
            for b in blocks[i + 1:]:
                if (a.sweep_dir, a.subdir, list(a.values)) != (b.sweep_dir, b.subdir, list(b.values)):
                    continue
                differ = [k for k in a.values if set(a.values[k]) != set(b.values[k])]
                if len(differ) != 1 or set(a.values[differ[0]]) & set(b.values[differ[0]]):
                    continue
                a.values[differ[0]] += b.values[differ[0]]
                a.jobs += b.jobs
                blocks.remove(b)
                merged = True
                break
            if merged:
                break
    return blocks


def launcher_overrides(launcher: str, jobs: int) -> list[str]:
    """hydra/launcher=NAME and its parallelism: joblib's n_jobs, submitit's array_parallelism."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher {launcher!r}: one of {', '.join(LAUNCHERS)}")
    parallel = "n_jobs" if launcher == "joblib" else "array_parallelism"
    return [f"hydra/launcher={launcher}", f"hydra.launcher.{parallel}={jobs}"]


def multirun_command(sweep: Sweep, common: list[str], launcher: str = "joblib", jobs: int = 1,
                     hydra_overrides: list[str] = ()) -> list[str]:
    """The `python -m dobnet_trl.train --multirun ...` of one sweep: the shared overrides, the swept ones, the
    launcher, the sweep's folders, then `hydra_overrides` (e.g. hydra.launcher.partition=gpu)."""
    return [sys.executable, "-m", "dobnet_trl.train", "--multirun", *common, *sweep.overrides(),
            *launcher_overrides(launcher, jobs), f"hydra.sweep.dir={sweep.sweep_dir}",
            f"hydra.sweep.subdir={sweep.subdir}", *hydra_overrides]


def shown(cmd: list[str]) -> str:
    """A command as printed: `python` for this interpreter."""
    return shlex.join(["python" if c == sys.executable else c for c in cmd])


def run(jobs: list[Job], common: list[str], launcher: str = "joblib", parallel: int = 1,
        hydra_overrides: list[str] = (), tag: str = "launch") -> list[str]:
    """Run `jobs` as hydra multiruns, one sweep after the other (OMP_NUM_THREADS=1, wandb offline); returns the
    failed sweeps (a failed job fails its sweep once all its jobs ran; the plan of the next invocation says which
    are missing)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true",
           "PYTHONPATH": os.pathsep.join([str(REPO)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH")
                                                         else []))}
    failures = []
    for k, sweep in enumerate(sweeps(jobs)):
        cmd = multirun_command(sweep, common, launcher, parallel, hydra_overrides)
        sweep.sweep_dir.mkdir(parents=True, exist_ok=True)
        print(f"[{tag}] sweep {k + 1}: {len(sweep.jobs)} job(s) ({', '.join(j.label for j in sweep.jobs)}): "
              f"{shown(cmd)}", flush=True)
        proc = subprocess.run(cmd, cwd=REPO, env=env)
        if proc.returncode != 0:
            failures.append(f"sweep {k + 1} ({', '.join(j.label for j in sweep.jobs)}): rc {proc.returncode}")
            print(f"[{tag}] FAILED {failures[-1]}", flush=True)
        else:
            print(f"[{tag}] sweep {k + 1} done", flush=True)
    return failures


def folder_job(keys: dict[str, str], folder: Path, label: str) -> Job:
    """A run that must land in `folder` (its parent the sweep folder; its name the subdir, `s${seed}` where it is
    that), resumed in place where it holds checkpoints (an interrupted run, or a finished one extended to a larger
    budget: train.resume=<folder>, the seed then the checkpoint's). A population's folder (train.learners=K) holds
    its checkpoints in learner_k/: it resumes as the population, train.resume=<folder> (its K and seeds then the
    checkpoints')."""
    population = [folder / "learner_0"] if "train.learners" in keys else []
    if any(any(f.glob("checkpoint_*.pt")) or (f / "final.pt").is_file() for f in [folder, *population]):
        dropped = ("seed", "train.learners", "train.learners_seeds")
        keys = {**{k: v for k, v in keys.items() if k not in dropped}, "train.resume": str(folder)}
        return Job(keys, folder, folder.parent, "${train.resume}", label + " (resumed)")
    return Job(keys, folder, folder.parent, "s${seed}" if folder.name == f"s{keys.get('seed')}" else folder.name,
               label)


def add_options(parser, jobs_default: int | None = None) -> None:
    """The launcher options of a script's training command: --launcher, --hydra, --dry-run (and --jobs)."""
    if jobs_default is not None:
        parser.add_argument("--jobs", type=int, default=jobs_default,
                            help="runs at a time (the launcher's n_jobs / array_parallelism)")
    parser.add_argument("--launcher", default="joblib", choices=LAUNCHERS,
                        help="hydra's launcher of the training multirun (submitit_slurm: a SLURM cluster, "
                             "docs/guide/reproducing.md)")
    parser.add_argument("--hydra", nargs="+", default=[], metavar="KEY=VALUE",
                        help="more hydra.* overrides, e.g. hydra.launcher.partition=cpu")
    parser.add_argument("--dry-run", action="store_true", help="print the multirun commands; train nothing")


def run_options(jobs: list[Job], args, tag: str) -> list[str]:
    """`run` with a script's launcher options (add_options); --dry-run prints the multirun commands instead."""
    if args.dry_run:
        for sweep in sweeps(jobs):
            print(shown(multirun_command(sweep, [], args.launcher, args.jobs, args.hydra)))
        return []
    return run(jobs, [], args.launcher, args.jobs, args.hydra, tag=tag)
