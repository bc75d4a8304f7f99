"""The plan: every (method, scenario) of an invocation, its seeds' states (read from file names and markers only,
no torch) and the training tasks that complete them: a finished seed is skipped, an interrupted one resumed
(train.resume; an interrupted population's learners as that one process), the missing ones of a group train as one population process (train.learners=K) where the recipe
allows it, else one process per seed. launch_jobs turns the tasks into hydra multirun jobs (launch.py)."""

from __future__ import annotations

import argparse
import json
import re
import shlex
import sys
from pathlib import Path

from dobnet_trl.reproduce.common import (MARKER, RECIPES, TRAIN_BASE, Group, SeedState, Task, group_dir, seed_file)
from dobnet_trl.reproduce.launch import Job

GROUP_SUBDIR = "${method.name}-${disturbance.name}"  # runs/reproduce/<tag>/<method>-<scenario>, as group_dir
RESUME_SUBDIR = "${train.resume}"  # a resumed seed continues in its own folder (an absolute path)


def _checkpoint_frames(folder: Path) -> int:
    found = [int(m.group(1)) for p in folder.glob("checkpoint_*.pt") if (m := re.fullmatch(r"checkpoint_(\d+)\.pt",
                                                                                             p.name))]
    return max(found, default=0)


def seed_state(folder: Path, seed: int, frames: int) -> SeedState:
    """What one seed's folder holds, read from file names and the marker only (no torch)."""
    final, marker = folder / "final.pt", folder / MARKER
    if final.is_file() and marker.is_file():
        done = json.loads(marker.read_text())
        if int(done["frames"]) >= frames:
            return SeedState(seed, folder, "done", int(done["frames"]))
        return SeedState(seed, folder, "partial", int(done["frames"]))  # a smaller budget: extended by resuming
    if final.is_file():
        return SeedState(seed, folder, "final", _checkpoint_frames(folder))
    if any(folder.glob("checkpoint_*.pt")):
        return SeedState(seed, folder, "partial", _checkpoint_frames(folder))
    return SeedState(seed, None, "missing")


def population_dirs(group: Path) -> list[tuple[Path, list[int]]]:
    """Population run folders of a group, `pop-s0_1_2`, with their learners' seeds (learner_k: the k-th)."""
    found = []
    for p in sorted(group.glob("pop-s*")):
        if re.fullmatch(r"pop-s\d+(_\d+)*", p.name):
            found.append((p, [int(s) for s in p.name[len("pop-s"):].split("_")]))
    return found


def locate(group: Path, seed: int, frames: int) -> SeedState:
    """The seed's most advanced folder: its own run (s<seed>/) or a population's learner_k/; else its committed seed
    file. Why the latter: runs/ is not in git, so on a fresh clone (or after the run folders were deleted) the seeds
    shipped by an earlier invocation are the reproduction's record, and must not be trained again. The file's name
    carries the tag, i.e. the recipe, the frames and the environment count it was trained with."""
    candidates = [group / f"s{seed}"] + [pop / f"learner_{k}" for pop, seeds in population_dirs(group)
                                         for k, s in enumerate(seeds) if s == seed]
    rank = {"done": 3, "final": 2, "partial": 1, "missing": 0}
    states = [seed_state(c, seed, frames) for c in candidates if c.is_dir()]
    best = max(states, key=lambda s: (rank[s.status], s.frames), default=SeedState(seed, None, "missing"))
    committed = seed_file(group, seed)
    if best.status != "done" and committed.is_file():
        return SeedState(seed, None, "done", frames, checkpoint=committed)
    return best


def resumable_populations(partial: list[SeedState]) -> list[tuple[Path, list[int], int]]:
    """The population folders whose every learner is one of these partial seeds, at one frame count: each resumes
    as one process (train.resume=<pop folder>, docs/guide/population.md), K learners for the price of one
    process's overhead, as it first trained. (pop folder, its seeds, frames reached). A population with a learner
    that finished, was not asked for, or stands at other frames (a kill during the K writes: the resume would take
    the latest common checkpoint and lose the rest) resumes learner by learner instead."""
    by_pop: dict[Path, list[SeedState]] = {}
    for st in partial:
        if st.folder is not None and re.fullmatch(r"learner_\d+", st.folder.name):
            by_pop.setdefault(st.folder.parent, []).append(st)
    named = {pop: seeds for group in {pop.parent for pop in by_pop} for pop, seeds in population_dirs(group)}
    found = []
    for pop, members in by_pop.items():
        seeds = named.get(pop, [])
        expected = [pop / f"learner_{k}" for k in range(len(seeds))]
        if (len(members) > 1 and sorted(st.folder for st in members) == sorted(expected)
                and len({st.frames for st in members}) == 1 and not (pop / f"learner_{len(seeds)}").exists()):
            found.append((pop, seeds, members[0].frames))
    return found


def common_overrides(args: argparse.Namespace) -> list[str]:
    """The overrides every training task of the invocation shares: the recipe, csv logging, the frames."""
    envs = [f"env.num_envs={args.envs}"] if args.envs else []
    every = [f"train.checkpoint_every_frames={args.checkpoint_every}"] if getattr(args, "checkpoint_every", None) \
        else []
    return [*RECIPES[args.recipe], *TRAIN_BASE, *envs, f"train.total_frames={args.frames}", *every]


def train_command(task_overrides: dict[str, str], folder: Path, args: argparse.Namespace) -> list[str]:
    """The task as one plain command (what a user runs by hand; the multirun gives the same overrides)."""
    own = [f"{k}={v}" for k, v in task_overrides.items()]
    return [sys.executable, "-m", "dobnet_trl.train", *own[:2], *common_overrides(args), *own[2:],
            f"hydra.run.dir={folder}"]


def plan(args: argparse.Namespace) -> list[Group]:
    """Every (method, scenario): its seeds' states and the training tasks that complete them. Reads files only."""
    from dobnet_trl.config import compose, population_unsupported

    recipe = RECIPES[args.recipe]
    groups = []
    for scenario in args.scenarios:
        for method in args.methods:
            overrides = [f"+method={method}", f"disturbance={scenario}", *recipe]
            cfg = compose(overrides + ([f"env.num_envs={args.envs}"] if args.envs else []))
            num_envs = int(cfg.env.num_envs)
            t = cfg.train
            warm = None if not t.warm_start or t.get("warm_start_from") else {
                "teacher": str(t.warm_start), "rounds": int(t.warm_start_rounds), "epochs": int(t.warm_start_epochs),
                "minibatch_envs": int(t.warm_start_minibatch_envs),
                "polish_epochs": int(t.get("warm_start_polish_epochs", 0)), "steps": int(cfg.env.max_steps)}
            if args.frames == 0 and warm is None:
                raise SystemExit(f"reproduce.py: --frames 0 trains nothing for recipe {args.recipe!r}: only a recipe "
                                 "with a DAgger warm start (its clone is then the final policy) takes 0 RL frames")
            refused = population_unsupported(cfg)
            gdir = group_dir(args, method, scenario, num_envs)
            states = [locate(gdir, s, args.frames) for s in args.seeds]
            tasks = []
            own = {"+method": method, "disturbance": scenario}

            def task(kind: str, seeds: list[int], folder: Path, frames_left: int, keys: dict[str, str]) -> Task:
                keys = {**own, **keys}
                return Task(kind, method, scenario, seeds, folder, frames_left, num_envs, keys,
                            train_command(keys, folder, args))

            partial = [st for st in states if st.status == "partial"]
            whole = [] if getattr(args, "one_process_per_seed", False) else resumable_populations(partial)
            for pop, seeds, frames_done in whole:  # one process continues all K learners in place
                tasks.append(task("resume", seeds, pop, args.frames - frames_done, {"train.resume": str(pop)}))
            in_whole = {s for _, seeds, _ in whole for s in seeds}
            for st in partial:
                if st.seed not in in_whole:  # resumed alone, as an ordinary run continues
                    # the seed (and every other key) is the checkpoint's: the resume gives its folder only
                    tasks.append(task("resume", [st.seed], st.folder, args.frames - st.frames,
                                      {"train.resume": str(st.folder)}))
            missing = [st.seed for st in states if st.status == "missing"]
            if len(missing) > 1 and not refused and not getattr(args, "one_process_per_seed", False):
                folder = gdir / ("pop-s" + "_".join(map(str, missing)))
                tasks.append(task("population", missing, folder, args.frames, {
                    "seed": str(missing[0]), "train.learners": str(len(missing)),
                    "train.learners_seeds": f"[{','.join(map(str, missing))}]"}))
            else:
                for s in missing:
                    tasks.append(task("single", [s], gdir / f"s{s}", args.frames, {"seed": str(s)}))
            groups.append(Group(method, scenario, num_envs, str(cfg.train.algorithm), refused, states, tasks, warm))
    return groups


def launch_jobs(groups: list[Group]) -> list[Job]:
    """The plan's tasks as multirun jobs, each landing in its task's folder: runs/reproduce/<tag>/ is the sweep
    folder, <method>-<scenario>/s<seed> (or /pop-s0_1_2) the subdir; a resume continues in its own folder."""
    jobs = []
    for g in groups:
        for t in g.tasks:
            label = f"{t.kind} {t.method}-{t.scenario} seeds {t.seeds}"
            # runs/reproduce/<tag>/: above the group folder (a population learner's folder is one deeper)
            sweep_dir = t.folder.parents[2 if t.folder.parent.name.startswith("pop-s") else 1]
            if t.kind == "resume":
                subdir = RESUME_SUBDIR
            elif t.kind == "single":
                subdir = GROUP_SUBDIR + "/s${seed}"
            else:
                subdir = GROUP_SUBDIR + "/" + t.folder.name
            jobs.append(Job(t.overrides, t.folder, sweep_dir, subdir, label))
    return jobs


def print_plan(groups: list[Group], args: argparse.Namespace) -> None:
    from dobnet_trl.reproduce.estimate import estimate

    counts: dict[str, int] = {}
    for g in groups:
        for st in g.seeds:
            counts[st.status] = counts.get(st.status, 0) + 1
    print(f"[reproduce] recipe {args.recipe!r}: {RECIPES[args.recipe] or '(the default config, no overrides)'}")
    print(f"[reproduce] {len(groups)} method x scenario groups, {sum(len(g.seeds) for g in groups)} seed runs of "
          f"{args.frames:,} RL frames: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    for g in groups:
        mode = ("one process per seed (--one-process-per-seed)" if getattr(args, "one_process_per_seed", False)
                else "population" if not g.population_refused else
                f"one process per seed (train.learners refuses {', '.join(g.population_refused)})")
        states = ", ".join(f"s{st.seed} {st.status}" + (f" ({st.frames:,})" if st.frames else "") for st in g.seeds)
        print(f"  {g.method}-{g.scenario} [{g.algorithm}, {g.num_envs} envs, {mode}]: {states}")
        for t in g.tasks:
            print(f"    {t.kind} seeds {t.seeds}, {t.frames_left:,} frames each: "
                  f"{shlex.join(['python'] + t.cmd[1:])}")
    print("[reproduce] estimate:")
    for line in estimate(groups, args):
        print(f"  {line}")
