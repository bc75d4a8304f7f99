"""The full reproduction (issue 16): every learned method x both training scenarios x 3 seeds with one recipe
(the default: the DAgger clone, no RL frames; the RL recipes at the paper's 50 M frames), evaluated on the
comparison's realisations, the seed chosen by training data shipped, tables, figures and the paper's claims one
by one.

    python scripts/reproduce.py --dry-run                 # the plan, what is done / missing, the estimated time
    python scripts/reproduce.py --jobs 2                  # train what is missing, evaluate, ship, report
    python scripts/reproduce.py --recipe warm_mpc --methods dobnet_n64 --seeds 0 1 --frames 5000000
    python scripts/reproduce.py --report-only             # tables, figures, docs/reproduction.md from what exists

Stages, each resumable: (1) train: a finished seed (final.pt with the frames asked for) is skipped, an interrupted one
resumed with train.resume, missing seeds of one method and scenario train as one population process
(train.learners=K, docs/guide/population.md) where the recipe allows it, else one process per seed; (2) evaluate every
final checkpoint (100 episodes, seed 1000, oracle ratio against results/<scenario>/trajopt.json; large-trained models
also on `collected`), reusing evaluations of the same checkpoint and realisations; (3) select per method and scenario
the seed with the best training return (a clone without RL frames: the lowest final cloning loss; never the
evaluation) and ship it to pretrained/{method}-{scenario}.pt, every final to pretrained/seeds/ (an existing different
file is kept unless --replace-shipped); (4) report: tables, figures and docs/reproduction.md.

Runs go to runs/reproduce/<tag>/ (not in git), results to results/reproduce/<tag>/; <tag> = recipe-frames-envs.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run as a script from a checkout: this checkout's package

# The training recipe: hydra overrides on top of `+method=M disturbance=S`. "default" is the project's default config
# (conf/config.yaml, no extra overrides); the others are named alternatives (--recipe NAME). Edit here.
RECIPES: dict[str, list[str]] = {
    "default": [],                     # the project's default config (conf/config.yaml): the paper's A2C + stabiliser
    "distill": ["preset=distill"],     # DAgger clone of the predictive MPC, no RL frames (the default until the RL one)
    "ppo": ["preset=ppo"],             # PPO from scratch, the default before the warm start
    "warm_mpc": ["preset=warm_mpc"],   # DAgger from the predictive MPC, then gentle PPO (docs/guide/warm-start.md)
    "a2c": ["preset=a2c"],             # this project's A2C recipe before the recipe study
    "paper": ["preset=paper"],         # the paper's A2C at 16 agents
}

METHODS = ["a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64"]
SCENARIOS = ["small", "large"]
SEEDS = [0, 1, 2]
FRAMES = 50_000_000  # the paper: 16 agents x 43.4 h of 0.05 s steps
# RL frames per seed when --frames is not given: the paper's budget for the RL recipes (the default's is its
# conf/config.yaml train.total_frames; tests/test_reproduce.py ties the two); the distillation recipe is the DAgger
# clone with no RL after it (RL after the clone measured worse, docs/guide/warm-start.md).
RECIPE_FRAMES: dict[str, int] = {"default": FRAMES, "distill": 0, "ppo": FRAMES, "warm_mpc": FRAMES,
                                  "a2c": FRAMES, "paper": FRAMES}
EVALUATION = ["episodes=100", "seed=1000"]  # the comparison's realisations (docs/results.md)
ALSO_EVALUATED_ON = {"large": ["collected"]}  # large-trained models also face the measured records
CLASSICAL = ["rise", "dobc", "predictive_mpc", "trajopt"]
RUNS = REPO / "runs" / "reproduce"
RESULTS = REPO / "results" / "reproduce"
PRETRAINED = REPO / "pretrained"
CLAIMS_DOC = REPO / "docs" / "reproduction.md"
SHIPPED_CLAIMS_MARK = "from the shipped models"  # in the claims page's first paragraph when it judges those
README = REPO / "README.md"
# A reproduction's README table lies between these two lines (its tag: recipe-frames-envs); every report of that
# reproduction rewrites it, a partial one with the methods that are done (its seeds column says how many)
README_BEGIN = ("<!-- results table {tag}: written by `python scripts/reproduce.py` (results/reproduce/{tag}/), "
                "do not edit -->")
README_END = "<!-- end of the results table {tag} -->"
BENCH = REPO / "results" / "bench" / "train_cpu_1thread.json"
CLONE_BENCH = REPO / "results" / "bench" / "clone_cpu_1thread.json"  # python -m benchmarks.bench clone --json ...
CONTROL_COST = REPO / "results" / "bench" / "control_cost.json"
STUDY_TABLE = REPO / "results" / "study" / "table.md"
# scripts/study.py's arm whose keys are preset=ppo's (the pure-RL PPO recipe): calibrates a PPO recipe's estimate
STUDY_DEFAULT_ARM = "ppo_privileged_stable"
MARKER = "reproduce_final.json"  # beside a verified final.pt: its frames and reward, so a dry run needs no torch
TRAIN_BASE = ["logger=csv", "train.progress_bar=false"]  # csv: dense curves without wandb


def _rel(path: Path) -> str:
    """A path as printed: relative to the checkout where it lies inside it."""
    try:
        return str(Path(path).relative_to(REPO))
    except ValueError:
        return str(path)


# ------------------------------------------------------------------------------------------------------ plan
@dataclass
class SeedState:
    seed: int
    folder: Path | None      # where its checkpoints are (None: nothing yet)
    status: str              # "done" (verified), "final" (final.pt, frames read at run time), "partial", "missing"
    frames: int = 0          # frames reached (done / partial)
    checkpoint: Path | None = None  # the final checkpoint when it is not folder/final.pt (a committed seed file)

    @property
    def final(self) -> Path | None:
        """The seed's final checkpoint: its run's final.pt, or the committed pretrained/seeds/ file."""
        if self.checkpoint is not None:
            return self.checkpoint
        return None if self.folder is None else self.folder / "final.pt"


@dataclass
class Task:
    kind: str                # "population", "single" or "resume"
    method: str
    scenario: str
    seeds: list[int]
    folder: Path
    frames_left: int         # per learner
    num_envs: int
    cmd: list[str] = field(default_factory=list)


@dataclass
class Group:
    method: str
    scenario: str
    num_envs: int
    algorithm: str
    population_refused: list[str]   # the recipe options train.learners > 1 refuses (config.population_unsupported)
    seeds: list[SeedState]
    tasks: list[Task]
    warm_start: dict | None = None  # the recipe's DAgger stage (teacher, rounds, epochs, ...), or None


def tag(args: argparse.Namespace, num_envs: int) -> str:
    frames = f"{args.frames // 1_000_000}M" if args.frames % 1_000_000 == 0 else str(args.frames)
    return f"{args.recipe}-{frames}-{num_envs}envs"


def group_dir(args: argparse.Namespace, method: str, scenario: str, num_envs: int) -> Path:
    return RUNS / tag(args, num_envs) / f"{method}-{scenario}"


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


def seed_file(group: Path, seed: int) -> Path:
    """The committed copy of a seed's final checkpoint (ship): pretrained/seeds/{method}-{scenario}-s{seed}-{tag}.pt,
    for the group folder runs/reproduce/{tag}/{method}-{scenario}."""
    return PRETRAINED / "seeds" / f"{group.name}-s{seed}-{group.parent.name}.pt"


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


def train_command(method: str, scenario: str, recipe: list[str], args: argparse.Namespace, extra: list[str]
                  ) -> list[str]:
    envs = [f"env.num_envs={args.envs}"] if args.envs else []
    return [sys.executable, "-m", "dobnet_trl.train", f"+method={method}", f"disturbance={scenario}", *recipe,
            *TRAIN_BASE, *envs, f"train.total_frames={args.frames}", *extra]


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
            for st in states:
                if st.status == "partial":  # resumed alone: a population cannot resume (docs/guide/population.md)
                    tasks.append(Task("resume", method, scenario, [st.seed], st.folder, args.frames - st.frames,
                                      num_envs, train_command(method, scenario, recipe, args, [
                                          f"seed={st.seed}", f"train.resume={st.folder}",
                                          f"hydra.run.dir={st.folder}"])))
            missing = [st.seed for st in states if st.status == "missing"]
            if len(missing) > 1 and not refused:
                folder = gdir / ("pop-s" + "_".join(map(str, missing)))
                tasks.append(Task("population", method, scenario, missing, folder, args.frames, num_envs,
                                  train_command(method, scenario, recipe, args, [
                                      f"seed={missing[0]}", f"train.learners={len(missing)}",
                                      f"train.learners_seeds=[{','.join(map(str, missing))}]",
                                      f"hydra.run.dir={folder}"])))
            else:
                for s in missing:
                    folder = gdir / f"s{s}"
                    tasks.append(Task("single", method, scenario, [s], folder, args.frames, num_envs,
                                      train_command(method, scenario, recipe, args,
                                                    [f"seed={s}", f"hydra.run.dir={folder}"])))
            groups.append(Group(method, scenario, num_envs, str(cfg.train.algorithm), refused, states, tasks, warm))
    return groups


# -------------------------------------------------------------------------------------------------- estimate
def _interp_log(points: list[tuple[int, float]], x: int) -> float:
    """frames/s at x environments from measured (envs, frames/s), linear in log-log; flat beyond the ends."""
    import math

    points = sorted(points)
    if x <= points[0][0]:
        return points[0][1]
    if x >= points[-1][0]:
        return points[-1][1]
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= x <= x1:
            t = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
            return math.exp(math.log(y0) + t * (math.log(y1) - math.log(y0)))
    raise AssertionError("unreachable")


def bench_speeds() -> dict[str, list[tuple[int, float]]]:
    rows = json.loads(BENCH.read_text())["rows"]
    speeds: dict[str, list[tuple[int, float]]] = {}
    for r in rows:
        if "method" in r:
            speeds.setdefault(r["method"], []).append((int(r["num_envs"]), float(r["torchrl_frames_per_s"])))
    return speeds


# The bench measured three architectures; the others run the same kind of network (an MLP on a window, a GRU)
SPEED_PROXY = {"hwa2c_x": "a2c", "hwa2c_xu": "a2c", "ra2c_x": "ra2c_xu", "dobnet_n3": "dobnet_n64"}


def study_ppo_factors(speeds: dict[str, list[tuple[int, float]]]) -> tuple[list[tuple[int, float]], str] | None:
    """The default PPO recipe's measured frames/s per core (results/study/table.md, dobnet_n64) over the A2C
    bench's at the same environment count: the calibration of a PPO recipe's estimate, low and high (the study ran
    3-5 runs on the 2 cores, as its table says: per core, the measured speed x runs / cores), and its source."""
    if not STUDY_TABLE.is_file():
        return None
    text = STUDY_TABLE.read_text()
    shared = re.search(r"measured with (\d+)-(\d+) runs sharing the (\d+) cores", text)
    if shared is None:
        return None
    low, high, cores = (int(g) for g in shared.groups())
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) >= 7 and cells[1] == STUDY_DEFAULT_ARM and (m := re.fullmatch(r"\w+-(\d+)M-(\d+)envs", cells[0])):
            frames, envs = int(m.group(1)) * 1_000_000, int(m.group(2))
            wall = float(cells[-1].rstrip(" s"))
            bench = _interp_log(speeds["dobnet_n64"], envs)
            factors = [(runs, frames / wall * runs / cores / bench) for runs in (low, high)]
            return factors, (f"{_rel(STUDY_TABLE)}: arm {STUDY_DEFAULT_ARM} (= preset=ppo), "
                             f"{cells[0]}, {wall:.0f} s per run = {frames / wall:,.0f} frames/s with {low}-{high} "
                             f"runs sharing {cores} cores, {factors[0][1]:.3f}-{factors[1][1]:.3f} x the bench per core")
    return None


def task_seconds(task: Task, speeds: dict[str, list[tuple[int, float]]], factor: float) -> float:
    """A population of K learners x N envs runs like one learner of K x N envs (docs/guide/population.md: 4 x 256 at
    0.97-1.00x of 1 x 1024), so its K x frames take K x frames / speed(K x N)."""
    k = len(task.seeds)
    speed = _interp_log(speeds[SPEED_PROXY.get(task.method, task.method) if task.method not in speeds
                               else task.method], k * task.num_envs)
    return k * max(task.frames_left, 0) / (speed * factor)


def clone_speeds() -> dict[str, dict] | None:
    """The measured DAgger costs per method (results/bench/clone_cpu_1thread.json), or None if not measured."""
    if not CLONE_BENCH.is_file():
        return None
    return {r["method"]: r for r in json.loads(CLONE_BENCH.read_text())["rows"] if r.get("learners", 1) == 1}


def clone_seconds(method: str, num_envs: int, warm: dict, speeds: dict[str, dict]) -> float:
    """One DAgger warm start (dobnet_trl/training/warm_start.py): every round one rollout of all environments (scaled
    linearly from the measured env count and episode length) and `epochs` passes over all rounds' episodes so far,
    then `polish_epochs` passes over all of them, in minibatches of `minibatch_envs` episodes."""
    import math

    row = speeds[method]
    rounds, mb = warm["rounds"], warm["minibatch_envs"]
    rollout = row["rollout_s_per_round"] * (num_envs / row["num_envs"]) * (warm["steps"] / row["steps"])
    step = row["cloning_step_s"] * (mb / row["minibatch_envs"]) * (warm["steps"] / row["steps"])
    steps = warm["epochs"] * sum(math.ceil(num_envs * r / mb) for r in range(1, rounds + 1))
    steps += warm["polish_epochs"] * math.ceil(num_envs * rounds / mb)
    return rounds * rollout + steps * step


# K DAgger clones in one process (train.learners=K, Population.warm_start) cost 1 + 0.25 (K - 1) times one clone.
# Measured (python -m benchmarks.bench clone --learners 1 3): see docs/guide/warm-start.md, Cost.
POPULATION_CLONE_COST_PER_EXTRA_LEARNER = 0.25


def population_clone_factor(learners: int) -> float:
    """The process time of `learners` DAgger clones in one process, in units of one clone's."""
    return 1.0 + POPULATION_CLONE_COST_PER_EXTRA_LEARNER * (learners - 1)


def measured_clone_seconds(out_root: Path) -> dict[str, list[float]]:
    """method -> the DAgger wall-clock of its finished clones of this recipe, as training.json records them
    (each run measured its own, on the machine and under the load it had), for the estimate's calibration. A
    population's clones count as one clone of a process of its own (its share x K / population_clone_factor(K))."""
    path = out_root / "training.json"
    if not path.is_file():
        return {}
    found: dict[str, list[float]] = {}
    for per_method in json.loads(path.read_text()).values():
        for method, record in per_method.items():
            found.setdefault(method, []).extend(
                float(r["dagger_seconds"]) * int(r.get("dagger_learners", 1))
                / population_clone_factor(int(r.get("dagger_learners", 1)))
                for r in record.get("seeds", []) if r.get("dagger_seconds"))
    return {m: v for m, v in found.items() if v}


def schedule(durations: list[float], jobs: int, cores: int) -> float:
    """Wall-clock of running these one-thread processes `jobs` at a time, longest first (LPT); more jobs than
    cores share them."""
    slots = [0.0] * jobs
    for d in sorted(durations, reverse=True):
        i = slots.index(min(slots))
        slots[i] += d
    return max(slots, default=0.0) * max(1.0, jobs / cores)


# Measured: `python -m dobnet_trl.evaluate +method=dobnet_n64 disturbance=large episodes=100 seed=1000 ...` took
# 4.0 s of wall-clock, of which the policy's 200 batch-100 control steps are 0.4 s: the rest is the process's
# start (imports, hydra, the environment) and the metrics.
EVALUATION_OVERHEAD_S = 3.6


def evaluation_seconds(count: int) -> float:
    """One 100-episode evaluation of a learned model: 200 steps at the measured batch-100 control step of
    DOB-Net n=64 (results/bench/control_cost.json; the others are smaller networks) plus the process's start."""
    cost = json.loads(CONTROL_COST.read_text())["dobnet_n64"]["100"]["ms_per_step_mean"]
    return count * (200 * cost / 1000.0 + EVALUATION_OVERHEAD_S)


def estimate(groups: list[Group], args: argparse.Namespace) -> list[str]:
    speeds = bench_speeds()
    tasks = [t for g in groups for t in g.tasks]
    cores = os.cpu_count() or 1
    ppo = any(g.algorithm == "ppo" and any(t.frames_left > 0 for t in g.tasks) for g in groups)  # RL to estimate
    lines = [f"source: {_rel(BENCH)} (training frames/s per method and environment count, one torch "
             f"thread, A2C update, process clock; interpolated log-log in the environment count; "
             f"{', '.join(f'{m} as {p}' for m, p in SPEED_PROXY.items())}); population K x N as one learner of "
             f"K x N envs; {args.jobs} job(s) on {cores} core(s)"]
    cal = study_ppo_factors(speeds) if ppo else None
    variants = [("at the bench speed", 1.0)] + ([(f"calibrated on the PPO study (if {r} runs shared the cores)", f)
                                                 for r, f in cal[0]] if cal else [])
    clones = clone_speeds()
    warm_tasks = [(g, t) for g in groups for t in g.tasks if g.warm_start and t.kind != "resume"]

    def dagger_seconds(g: Group, t: Task) -> float:  # a resumed run is past its warm start
        if not (clones and g.warm_start and t.kind != "resume"):
            return 0.0
        return population_clone_factor(len(t.seeds)) * clone_seconds(t.method, t.num_envs, g.warm_start, clones)

    # Calibration on this recipe's finished clones: a method's own median wall-clock where it has finished seeds,
    # else the bench's estimate times the median ratio (measured / bench) over the methods that have
    from statistics import median

    measured = measured_clone_seconds(results_dir(args, groups)) if clones and warm_tasks else {}
    bench_of = {g.method: clone_seconds(g.method, g.num_envs, g.warm_start, clones)
                for g in groups if g.warm_start and clones}
    ratios = [median(v) / bench_of[m] for m, v in measured.items() if m in bench_of]
    ratio = median(ratios) if ratios else None

    def measured_dagger_seconds(g: Group, t: Task) -> float:
        if not dagger_seconds(g, t):
            return 0.0
        own = measured.get(t.method)
        return population_clone_factor(len(t.seeds)) * (median(own) if own else bench_of[t.method] * ratio)

    if warm_tasks:
        lines.append(f"DAgger stage: {sum(len(t.seeds) for _, t in warm_tasks)} warm start(s) in "
                     f"{len(warm_tasks)} process(es), " + (
            f"{sum(dagger_seconds(g, t) for g, t in warm_tasks):,.0f} s of process time from {_rel(CLONE_BENCH)} "
            "(one round's rollout and one cloning step per method; rounds x rollout + cloning steps x step; K "
            f"clones in one process {POPULATION_CLONE_COST_PER_EXTRA_LEARNER:g} more per extra learner, measured)"
            if clones else f"not estimated: {_rel(CLONE_BENCH)} is missing (python -m benchmarks.bench clone "
            f"--json {_rel(CLONE_BENCH)})"))
        if ratio is not None:
            runs = sum(len(v) for v in measured.values())
            lines.append(
                f"  measured: {runs} finished clone(s) of this recipe took "
                + ", ".join(f"{m} {median(v):,.0f} s" for m, v in sorted(measured.items()))
                + f" (median per method; training.json), {ratio:.2f}x the bench's estimate (median over methods): "
                f"{sum(measured_dagger_seconds(g, t) for g, t in warm_tasks):,.0f} s for the missing ones (a "
                "method's own median where it has one, else the bench x that ratio)")
    rows = [(name, factor, dagger_seconds) for name, factor in variants]
    if ratio is not None:
        rows.append(("calibrated on the finished clones", 1.0, measured_dagger_seconds))
    for name, factor, dagger in rows:
        per = [task_seconds(t, speeds, factor if g.algorithm == "ppo" else 1.0) + dagger(g, t)
               for g in groups for t in g.tasks]
        wall = schedule(per, args.jobs, cores)
        lines.append(f"training {name}: {sum(per):,.0f} s of process time, {wall:,.0f} s wall-clock "
                     f"({wall / 3600:.1f} h) for {len(tasks)} process(es)")
    if ppo:
        lines.append("  the recipe trains with PPO (several minibatch passes per batch), which the bench did not "
                     "measure: the bench speed is a lower bound on the time"
                     + (f"; calibration: {cal[1]}" if cal else ""))
    evals = sum(len(g.seeds) * (1 + len(ALSO_EVALUATED_ON.get(g.scenario, []))) for g in groups)
    lines.append(f"evaluation: {evals} evaluations, about {evaluation_seconds(evals):,.0f} s "
                 f"(from {_rel(CONTROL_COST)} and a measured {EVALUATION_OVERHEAD_S:g} s per evaluation process)")
    return lines


def print_plan(groups: list[Group], args: argparse.Namespace) -> None:
    counts: dict[str, int] = {}
    for g in groups:
        for st in g.seeds:
            counts[st.status] = counts.get(st.status, 0) + 1
    print(f"[reproduce] recipe {args.recipe!r}: {RECIPES[args.recipe] or '(the default config, no overrides)'}")
    print(f"[reproduce] {len(groups)} method x scenario groups, {sum(len(g.seeds) for g in groups)} seed runs of "
          f"{args.frames:,} RL frames: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    for g in groups:
        mode = ("population" if not g.population_refused else
                f"one process per seed (train.learners refuses {', '.join(g.population_refused)})")
        states = ", ".join(f"s{st.seed} {st.status}" + (f" ({st.frames:,})" if st.frames else "") for st in g.seeds)
        print(f"  {g.method}-{g.scenario} [{g.algorithm}, {g.num_envs} envs, {mode}]: {states}")
        for t in g.tasks:
            print(f"    {t.kind} seeds {t.seeds}, {t.frames_left:,} frames each: "
                  f"{shlex.join(['python'] + t.cmd[1:])}")
    print("[reproduce] estimate:")
    for line in estimate(groups, args):
        print(f"  {line}")


# ---------------------------------------------------------------------------------------------------- train
def run_tasks(groups: list[Group], args: argparse.Namespace) -> list[str]:
    """Run the training tasks `--jobs` at a time (each one process, one torch thread); returns the failures."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "PYTHONPATH": str(REPO)}
    pending = [t for g in groups for t in g.tasks]
    running: list[tuple[Task, subprocess.Popen, Any, float]] = []
    failures = []
    while pending or running:
        while pending and len(running) < args.jobs:
            task = pending.pop(0)
            task.folder.mkdir(parents=True, exist_ok=True)
            log = open(task.folder / "reproduce.log", "a")
            print(f"[reproduce] start {task.kind} {task.method}-{task.scenario} seeds {task.seeds}", flush=True)
            running.append((task, subprocess.Popen(task.cmd, cwd=REPO, env=env, stdout=log, stderr=log), log,
                            time.time()))
        time.sleep(5)
        for item in list(running):
            task, proc, log, start = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            what = f"{task.kind} {task.method}-{task.scenario} seeds {task.seeds}"
            if proc.returncode != 0:
                failures.append(f"{what}: rc {proc.returncode}, see {task.folder / 'reproduce.log'}")
                print(f"[reproduce] FAILED {failures[-1]}", flush=True)
            else:
                print(f"[reproduce] done {what} in {time.time() - start:,.0f} s", flush=True)
    return failures


def verify_finals(groups: list[Group], args: argparse.Namespace) -> dict[tuple[str, str], dict[int, dict]]:
    """Each seed's final checkpoint with its training record (frames, reward, recipe), markers written; a
    final.pt short of the frames asked for is left out (resumed next time)."""
    from dobnet_trl import files
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.evaluation.reproduction import recipe_signature, training_distance

    finals: dict[tuple[str, str], dict[int, dict]] = {}
    adopted = read_adopted(results_dir(args, groups))
    for g in groups:
        gdir = group_dir(args, g.method, g.scenario, g.num_envs)
        for seed in args.seeds:
            st = locate(gdir, seed, args.frames)
            if st.final is None or not st.final.is_file():
                continue
            state = load_checkpoint(st.final)
            frames = int(state["frames"])
            if frames < args.frames:
                continue
            reward = state.get("reward_mean")
            history = (state.get("warm_start") or {}).get("history") or [{}]
            seconds = (state.get("warm_start") or {}).get("seconds")
            learners = int((state.get("warm_start") or {}).get("learners", 1))
            record = {"seed": seed, "frames": frames, "reward": None if reward is None else float(reward),
                      "clone_loss": history[-1].get("loss"),
                      "training_distance": training_distance(state.get("warm_start")),
                      # the DAgger stage's wall-clock as the run measured it: what calibrates the estimate; K
                      # clones in one process share its wall-clock, 1/K each (so the compute table's sum holds)
                      "dagger_seconds": None if seconds is None else round(float(seconds) / learners, 1),
                      "dagger_learners": learners,
                      "recipe": recipe_signature(state["cfg"], frames, state.get("warm_start")),
                      "checkpoint": str(st.final)}
            if _rel(st.final) in adopted:
                record["adopted_from"] = adopted[_rel(st.final)]["from"]
            if st.checkpoint is None and not (st.folder / MARKER).is_file():
                files.write_atomic(st.folder / MARKER, files.json_writer({"frames": frames, "reward": record["reward"]}))
            finals.setdefault((g.method, g.scenario), {})[seed] = record
    return finals


# ---------------------------------------------------------------------------------------------------- adopt
ADOPTED = "adopted.json"  # results/reproduce/<tag>/: committed seed file -> where it was adopted from
# Config keys that change nothing a checkpoint holds (display, logging, run-folder bookkeeping): adoption ignores them
NON_BEHAVIOURAL = {"logger", "threads", "train.progress_bar", "train.log_every_updates", "train.run_dir",
                   "train.resume", "train.overwrite", "train.checkpoint_every_frames"}


def read_adopted(out_root: Path) -> dict[str, dict]:
    path = out_root / ADOPTED
    return json.loads(path.read_text()) if path.is_file() else {}


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}
    return {prefix[:-1]: tree}


def adoption_mismatches(state: dict, expected: dict, frames: int) -> list[str]:
    """Why a checkpoint is not the final of the run this reproduction would train (empty: it is).

    Every config key must equal the reproduction's (resolved), except the ones that change nothing trained
    (NON_BEHAVIOURAL) and train.total_frames: for the clone recipe (0 RL frames) the checkpoint may have run up to
    train.warm_start_critic_updates critic-only updates after the clone (the study's clones ran one), which leave the
    actor, i.e. the policy that is evaluated and shipped, the clone's; an RL recipe's checkpoint must hold exactly
    `frames` frames."""
    from dobnet_trl.training.resume import ABSENT_MEANS  # a key newer than the checkpoint: what its run did without it

    got, want = {**ABSENT_MEANS, **_flat(state["cfg"])}, _flat(expected)
    skip = NON_BEHAVIOURAL | {"train.total_frames"}
    reasons = [f"{k}: {got.get(k, '<absent>')!r} (reproduction: {want.get(k, '<absent>')!r})"
               for k in sorted(set(got) | set(want)) if k not in skip and k.split(".")[0] not in ("hydra",)
               and not any(k.startswith(n + ".") for n in NON_BEHAVIOURAL) and got.get(k) != want.get(k)]
    held = int(state["frames"])
    if frames == 0:
        t = expected["train"]
        critic_only = int(t["warm_start_critic_updates"]) * int(expected["env"]["num_envs"]) * int(t["frames_per_env"])
        if not t.get("warm_start"):
            reasons.append("the recipe has no warm start: only a clone (0 RL frames) can be adopted this way")
        elif held > critic_only:
            reasons.append(f"{held:,} RL frames after the clone: more than the {critic_only:,} of the critic-only "
                           "updates, so the actor is no longer the clone's")
    elif held != frames:
        reasons.append(f"{held:,} frames (reproduction: {frames:,})")
    return reasons


def adopt(paths: list[Path], args: argparse.Namespace) -> None:
    """Take finished checkpoints trained elsewhere (e.g. scripts/study.py's clones) as this reproduction's seeds:
    each must be exactly the run the reproduction would train (adoption_mismatches); it is copied to its committed
    seed file (pretrained/seeds/, as ship names it) and recorded in results/reproduce/<tag>/adopted.json. Refused
    with the reasons otherwise; an existing different seed file is never replaced."""
    from omegaconf import OmegaConf

    from dobnet_trl import files
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.config import compose

    recipe = RECIPES[args.recipe]
    errors, todo = [], []
    for path in paths:
        state = load_checkpoint(path)
        cfg = state["cfg"]
        method, scenario, seed = cfg["method"]["name"], cfg["disturbance"]["name"], int(cfg["seed"])
        where = f"--adopt {path} ({method}-{scenario} s{seed})"
        if method not in args.methods or scenario not in args.scenarios or seed not in args.seeds:
            errors.append(f"{where}: not among this invocation's --methods / --scenarios / --seeds")
            continue
        expected = OmegaConf.to_container(compose(
            [f"+method={method}", f"disturbance={scenario}", *recipe, *TRAIN_BASE,
             *([f"env.num_envs={args.envs}"] if args.envs else []), f"train.total_frames={args.frames}",
             f"seed={seed}"]), resolve=True)
        if reasons := adoption_mismatches(state, expected, args.frames):
            errors.append(f"{where}: not the reproduction's run: " + "; ".join(reasons))
            continue
        group = group_dir(args, method, scenario, int(expected["env"]["num_envs"]))
        dst = seed_file(group, seed)
        if dst.is_file() and dst.read_bytes() != Path(path).read_bytes():
            errors.append(f"{where}: {_rel(dst)} exists and differs (delete it first to adopt)")
            continue
        todo.append((Path(path), dst, group, int(state["frames"])))
    if errors:
        raise SystemExit("reproduce.py: nothing adopted:\n  " + "\n  ".join(errors))
    for src, dst, group, frames in todo:
        out_root = RESULTS / group.parent.name
        record = read_adopted(out_root)
        record[_rel(dst)] = {"from": _rel(src), "frames": frames}
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.is_file():
            files.write_atomic(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))
        out_root.mkdir(parents=True, exist_ok=True)
        files.write_atomic(out_root / ADOPTED, files.json_writer(record))
        print(f"[reproduce] adopted {_rel(src)} -> {_rel(dst)}", flush=True)


# ------------------------------------------------------------------------------------------------- evaluate
def results_dir(args: argparse.Namespace, groups: list[Group]) -> Path:
    envs = sorted({g.num_envs for g in groups})
    return RESULTS / tag(args, envs[0]) if len(envs) == 1 else RESULTS / f"{tag(args, 0).rsplit('-', 1)[0]}-mixed"


def evaluate_finals(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Every final on its scenario (and `collected` for large-trained ones), the oracle ratio attached; an
    evaluation of the same checkpoint on the same realisations is reused; the classical methods' arrays for the
    figures too (their tables come from results/<scenario>/)."""
    import hashlib

    import torch

    from dobnet_trl.evaluation.compare import realisation_sha256, stale_reasons
    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.evaluate import run_evaluation

    torch.set_num_threads(1)
    scenarios = sorted({ev for (_, s) in finals for ev in [s] + ALSO_EVALUATED_ON.get(s, [])})
    shas = {ev: realisation_sha256(compose([f"disturbance={ev}", *EVALUATION], config_name="evaluate"))
            for ev in scenarios}
    jobs = [(m, ev, s, rec["checkpoint"]) for (m, train_s), seeds in finals.items() for s, rec in seeds.items()
            for ev in [train_s] + ALSO_EVALUATED_ON.get(train_s, [])]
    jobs += [(m, ev, None, None) for ev in scenarios for m in CLASSICAL]
    for method, ev, seed, ckpt in jobs:
        out = out_root / "evals" / ev / (f"{method}-s{seed}.json" if seed is not None else f"classical/{method}.json")
        expected: dict[str, Any] = {"method": method, "disturbance": ev, "episodes": 100, "seed": 1000,
                                    "realisation_sha256": shas[ev]}
        if ckpt is not None:
            expected["checkpoint_sha256"] = hashlib.sha256(Path(ckpt).read_bytes()).hexdigest()
        if out.is_file() and out.with_suffix(".npz").is_file() and not stale_reasons(json.loads(out.read_text()),
                                                                                     expected):
            continue
        oracle = REPO / "results" / ev / "trajopt.json"
        overrides = [f"+method={method}", f"disturbance={ev}", *EVALUATION, f"out={out}", "overwrite=true"]
        overrides += [f"oracle={oracle}"] if method != "trajopt" else []
        overrides += [f"checkpoint={ckpt}"] if ckpt else []
        out.parent.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(1000)  # as compare does before each method
        metrics = run_evaluation(compose(overrides, config_name="evaluate"), quiet=True)
        print(f"[reproduce] evaluated {method}{'' if seed is None else f' s{seed}'} on {ev}: median d 101-200 "
              f"{metrics['distance']['steps_101_200']['median']:.3f} m -> {_rel(out)}", flush=True)


# The constant-push test (dobnet_trl.evaluation.evaluate.constant_push_error): 0.5 x u_max on x, 16 episodes, seed 1000
PUSH = {"axis": 0, "fraction": 0.5, "episodes": 16, "seed": 1000}
PUSH_CLASSICAL = ["rise", "dobc"]  # the baselines for scale (the oracle reads the future; the MPC predicts it)


def evaluate_pushes(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Every final's steady error under a constant push (evals/push/<scenario>/<method>-s<seed>.json), and RISE's
    and DOBC's once (evals/push/classical/); a record of the same checkpoint and test is reused."""
    import hashlib

    import torch

    from dobnet_trl import files
    from dobnet_trl.evaluation.evaluate import constant_push_error

    torch.set_num_threads(1)
    jobs = [(m, rec["checkpoint"], out_root / "evals" / "push" / s / f"{m}-s{seed}.json")
            for (m, s), seeds in finals.items() for seed, rec in seeds.items()]
    jobs += [(m, None, out_root / "evals" / "push" / "classical" / f"{m}.json") for m in PUSH_CLASSICAL]
    for method, ckpt, out in jobs:
        expected = {"method": method, **PUSH,
                    "checkpoint_sha256": hashlib.sha256(Path(ckpt).read_bytes()).hexdigest() if ckpt else None}
        if out.is_file() and all(json.loads(out.read_text()).get(k) == v for k, v in expected.items()):
            continue
        error = constant_push_error(method, ckpt, axis=PUSH["axis"], fraction=PUSH["fraction"],
                                    episodes=PUSH["episodes"], seed=PUSH["seed"])
        out.parent.mkdir(parents=True, exist_ok=True)
        files.write_atomic(out, files.json_writer({**expected, "steady_error_m": error}))
        print(f"[reproduce] constant push {method}{'' if ckpt is None else ' ' + Path(ckpt).name}: steady error "
              f"{100 * error:.2f} cm -> {_rel(out)}", flush=True)


def median_span(values: list[float], fmt: str) -> str:
    """'median [min-max]' of `values`, each formatted with `fmt` (a table cell over seeds)."""
    import statistics

    low, high = min(values), max(values)
    return f"{format(statistics.median(values), fmt)} [{format(low, fmt)}-{format(high, fmt)}]"


def push_errors_cm(out_root: Path, method: str, scenario: str | None = None,
                   training: dict[str, dict[str, list[dict]]] | None = None) -> list[float]:
    """The recorded steady errors under the constant push, in cm: a classical method's one (scenario None), or
    one per seed of `training[scenario][method]` that has a record (evaluate_pushes writes them)."""
    folder = out_root / "evals" / "push"
    if scenario is None:
        paths = [folder / "classical" / f"{method}.json"]
    else:
        seeds = [r["seed"] for r in (training or {}).get(scenario, {}).get(method, [])]
        paths = [folder / scenario / f"{method}-s{seed}.json" for seed in seeds]
    return [100 * json.loads(p.read_text())["steady_error_m"] for p in paths if p.is_file()]


def push_markdown(out_root: Path, training: dict[str, dict[str, list[dict]]]) -> str:
    """The table of the steady errors under the constant push: per training scenario and method the median over
    the seeds in `training` [min-max], in cm; RISE and DOBC for scale."""
    from dobnet_trl.evaluation.plotting import LABELS

    rows = []
    for method in PUSH_CLASSICAL:
        for error in push_errors_cm(out_root, method):
            rows.append(f"| - | {LABELS.get(method, method)} | - | {error:.2f} |")
    for scenario in SCENARIOS:
        for method in METHODS:
            if errors := sorted(push_errors_cm(out_root, method, scenario, training)):
                rows.append(f"| {scenario} | {LABELS.get(method, method)} | {len(errors)} | "
                            f"{median_span(errors, '.2f')} |")
    if not rows:
        return ""
    return "\n".join([
        "### Steady error under a constant push", "",
        f"A constant {PUSH['fraction']:g} x u_max push on x (`disturbance=recorded` on a constant record, "
        f"{PUSH['episodes']} episodes, seed {PUSH['seed']}; `dobnet_trl.evaluation.evaluate.constant_push_error`): "
        "the median over episodes of the mean distance over the last 50 of 200 steps. A controller with integral action or a "
        "disturbance estimate holds it near 0; a memoryless one keeps an offset.", "",
        "| trained on | method | seeds | steady error [cm], median [min-max] |", "|---|---|---|---|", *rows])


# ----------------------------------------------------------------------------------------------------- ship
def ship(finals: dict[tuple[str, str], dict[int, dict]], args: argparse.Namespace, out_root: Path) -> list[str]:
    """pretrained/{method}-{scenario}.pt: the seed with the best training return (a clone without RL: the lowest
    final cloning loss); pretrained/seeds/: every final.
    Returns the shipped files left alone because they differ (without --replace-shipped)."""
    from dobnet_trl import files
    from dobnet_trl.evaluation.reproduction import select_seed

    kept = []
    # training.json keeps the groups this invocation did not see (`--methods a2c` must not drop hwa2c_x's record)
    selection = json.loads((out_root / "training.json").read_text()) if (out_root / "training.json").is_file() else {}
    recipe_tag = out_root.name
    for (method, scenario), found in sorted(finals.items()):
        # seeds recorded earlier and not seen now (`--seeds 0`) stay in, while their committed file exists
        earlier = selection.get(scenario, {}).get(method, {}).get("seeds", [])
        seeds = {int(r["seed"]): {**r, "checkpoint": str(REPO / r["checkpoint"])} for r in earlier
                 if int(r["seed"]) not in found and (REPO / r["checkpoint"]).is_file()}
        seeds = dict(sorted({**seeds, **found}.items()))
        chosen, by = select_seed(seeds)
        committed = {s: seed_file(RUNS / recipe_tag / f"{method}-{scenario}", s) for s in seeds}
        # the record names the committed seed file (what a clone of the repository can load), not the run folder
        selection.setdefault(scenario, {})[method] = {
            "chosen_seed": chosen, "by": by,
            "seeds": [{**r, "checkpoint": _rel(committed[s])} for s, r in seeds.items()]}
        copies = [(Path(seeds[chosen]["checkpoint"]), PRETRAINED / f"{method}-{scenario}.pt")]
        copies += [(Path(r["checkpoint"]), committed[s]) for s, r in seeds.items()]
        for src, dst in copies:
            if dst.is_file() and dst.read_bytes() == src.read_bytes():
                continue
            if dst.is_file() and not args.replace_shipped:
                kept.append(_rel(dst))
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            files.write_atomic(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))
            print(f"[reproduce] shipped {_rel(src)} -> {_rel(dst)}")
    out_root.mkdir(parents=True, exist_ok=True)
    files.write_atomic(out_root / "training.json", files.json_writer(selection))
    return kept


# --------------------------------------------------------------------------------------------------- report
def export_curves(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Each seed's training curve as curves/{method}-{scenario}-s{seed}.csv (frames,value), so that the figures
    rebuild from results/ alone: the population's csv column of that learner, then its resumed run's own."""
    import numpy as np

    from dobnet_trl import files
    from dobnet_trl.evaluation.runs import read_run

    for (method, scenario), seeds in finals.items():
        for seed, rec in seeds.items():
            folder = Path(rec["checkpoint"]).parent
            if Path(rec["checkpoint"]).name != "final.pt":
                continue  # a committed seed file (no run folder here): its curve was exported when it trained
            rows = []
            if folder.name.startswith("learner_"):
                for csv in folder.parent.glob(f"*/scalars/{folder.name}/train/episode_reward.csv"):
                    data = np.loadtxt(csv, delimiter=",", ndmin=2)
                    rows += [tuple(r[:2]) for r in data]
            run = read_run(folder)
            if not rows or run.curve_source == "csv":  # its checkpoints' sparse means only where no csv exists
                rows += list(zip(*run.curve))
            table = np.array(sorted(set(rows))) if rows else np.zeros((0, 2))
            out = out_root / "curves" / f"{method}-{scenario}-s{seed}.csv"
            out.parent.mkdir(parents=True, exist_ok=True)
            files.write_atomic(out, lambda tmp, t=table: np.savetxt(tmp, t, delimiter=",", fmt="%.6g"))


def export_clone_curves(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Each DAgger seed's curve, from its checkpoint's warm-start record (so also for a committed seed file): the
    student's median distance over steps 101-200 after each round, against the frames so far, as
    clone_curves/{method}-{scenario}-s{seed}.csv (frames,distance). A clone has no RL episodes, so this is its
    learning curve."""
    import numpy as np

    from dobnet_trl import files
    from dobnet_trl.checkpoints import load_checkpoint

    for (method, scenario), seeds in finals.items():
        for seed, rec in seeds.items():
            history = (load_checkpoint(rec["checkpoint"]).get("warm_start") or {}).get("history") or []
            rows = [(h["frames"], h["student_distance_101_200"]) for h in history
                    if "round" in h and h.get("student_distance_101_200") == h.get("student_distance_101_200")]
            if not rows:
                continue
            out = out_root / "clone_curves" / f"{method}-{scenario}-s{seed}.csv"
            out.parent.mkdir(parents=True, exist_ok=True)
            table = np.array(rows, dtype=float)
            files.write_atomic(out, lambda tmp, t=table: np.savetxt(tmp, t, delimiter=",", fmt="%.6g"))


def shipped_view() -> dict:
    """Today's numbers: the single-seed shipped models' evaluations in results/{small,large,collected}/ and their
    checkpoints' training records."""
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.evaluation.reproduction import (CLASSICAL as CLASSICAL_ROWS, LEARNED, recipe_signature,
                                                    training_distance, view_from_folders)

    training: dict[str, dict[str, list[dict]]] = {}
    for scenario in SCENARIOS:
        for m in LEARNED:
            path = PRETRAINED / f"{m}-{scenario}.pt"
            if path.is_file():
                state = load_checkpoint(path)
                training.setdefault(scenario, {})[m] = [{
                    "seed": int(state["cfg"].get("seed", 0)), "frames": int(state["frames"]),
                    "reward": None if state.get("reward_mean") is None else float(state["reward_mean"]),
                    "training_distance": training_distance(state.get("warm_start")),
                    "recipe": recipe_signature(state["cfg"], int(state["frames"]), state.get("warm_start"))}]
    dirs = {s: REPO / "results" / s for s in ("small", "large", "collected")}
    return view_from_folders(dirs, training, list(LEARNED) + list(CLASSICAL_ROWS),
                             "the shipped models (pretrained/{method}-{scenario}.pt, one seed each, unequal "
                             "budgets), evaluated in results/small, results/large and results/collected")


def reproduction_view(out_root: Path) -> dict:
    from dobnet_trl.evaluation.reproduction import LEARNED, view_from_folders

    selection = json.loads((out_root / "training.json").read_text())
    training = {s: {m: v["seeds"] for m, v in per.items()} for s, per in selection.items()}
    dirs = {s: out_root / "evals" / s for s in ("small", "large", "collected") if (out_root / "evals" / s).is_dir()}
    view = view_from_folders(dirs, training, LEARNED, f"this reproduction ({_rel(out_root)})")
    for s in dirs:  # the classical rows: their committed evaluations (results/<scenario>/)
        classical = view_from_folders({s: REPO / "results" / s}, {}, CLASSICAL, "")["metrics"].get(s, {})
        view["metrics"].setdefault(s, {}).update(classical)
    return view


def tables_markdown(view: dict, out_root: Path | None = None) -> str:
    from dobnet_trl.evaluation.reproduction import seed_table

    names = {"small": "Small simulated disturbances", "large": "Large simulated disturbances",
             "collected": "Collected disturbances (models trained on large)"}
    parts = []
    for s in ("large", "small", "collected"):
        if s in view["metrics"]:
            parts += [f"### {names[s]}", "", seed_table(view["metrics"][s]), ""]
    push = push_markdown(out_root, view["training"]) if out_root is not None else ""
    compute = compute_markdown(view["training"])
    return "\n".join(parts + ([push, ""] if push else []) + ([compute, ""] if compute else []))


def compute_markdown(training: dict[str, dict[str, list[dict]]]) -> str:
    """The compute the finished runs recorded: per method and scenario the DAgger stage's wall-clock per seed
    (median, min-max) and summed, and the total. Seeds without a record (trained before it existed) are counted."""
    from dobnet_trl.evaluation.plotting import LABELS

    rows, total, unrecorded = [], 0.0, 0
    for scenario in SCENARIOS:
        for method in METHODS:
            seeds = training.get(scenario, {}).get(method, [])
            times = sorted(float(r["dagger_seconds"]) for r in seeds if r.get("dagger_seconds"))
            unrecorded += len(seeds) - len(times)
            if times:
                total += sum(times)
                rows.append(f"| {scenario} | {LABELS.get(method, method)} | {len(times)} | "
                            f"{median_span(times, ',.0f')} | {sum(times) / 3600:.2f} |")
    if not rows:
        return ""
    return "\n".join([
        "### Compute", "",
        "Wall-clock of each seed's training as the run measured it (the DAgger stage; one process, one torch thread, "
        "on the 2-core machine with other jobs beside it, so the spread is mostly load; seeds cloned together in one "
        "process, train.learners=K, count 1/K of its wall-clock each)." +
        (f" {unrecorded} finished seed(s) carry no record." if unrecorded else ""), "",
        "| scenario | method | seeds | per seed [s], median [min-max] | sum [h] |", "|---|---|---|---|---|",
        *rows, f"| all | | {sum(int(r.split('|')[3]) for r in rows)} | | {total / 3600:.2f} |"])


def readme_table(view: dict, out_root: Path) -> str:
    """The README's results table: per method, the median [min-max] over seeds of the median distance over steps
    101-200 on each evaluation scenario, the converged radius and the ratio to the oracle on `large`, and the steady
    error under the constant push of the model trained on `large`. One row per method, the paper's order."""
    from dobnet_trl.evaluation.plotting import LABELS
    from dobnet_trl.evaluation.reproduction import d_late, episode_return, format_spread, oracle_percent, radius, spread

    def cell(scenario: str, method: str, get: Callable[[dict], float | None], digits: int) -> str:
        runs = view["metrics"].get(scenario, {}).get(method) or []
        return format_spread(spread(get(r) for r in runs), digits, len(runs))

    def push(method: str) -> str:
        errors = push_errors_cm(out_root, method, None if method in PUSH_CLASSICAL else "large", view["training"])
        return format_spread(spread(errors), 2, len(errors))

    rows = []
    for m in [m for m in LABELS if any(m in per for per in view["metrics"].values())]:
        seeds = max(len(per.get(m, [])) for per in view["metrics"].values())
        rows.append(" | ".join([f"| {LABELS[m]}", str(seeds), cell("small", m, d_late, 3),
                                cell("large", m, d_late, 3), cell("collected", m, d_late, 3),
                                cell("large", m, radius, 3), cell("large", m, episode_return, 1),
                                cell("large", m, oracle_percent, 0), push(m)]) + " |")
    return "\n".join([
        "| method | seeds | small: d 101-200 [m] | large: d 101-200 [m] | collected: d 101-200 [m] | large: converged R "
        "[m] | large: return | large: % of the oracle | push error [cm] |", "|---|---|---|---|---|---|---|---|---|",
        *rows])


def readme_markers(tag: str) -> tuple[str, str]:
    """The two lines around reproduction `tag`'s table in the README."""
    return README_BEGIN.format(tag=tag), README_END.format(tag=tag)


def update_readme(view: dict, out_root: Path, path: Path | None = None) -> bool:
    """Rewrite the README's table of this reproduction (between its tag's markers); False, and the README
    untouched, where the README has no markers for this tag."""
    from dobnet_trl import files

    path = path or README
    text = path.read_text()
    first, last = readme_markers(out_root.name)
    head, begin, rest = text.partition(first + "\n")
    _old, end, tail = rest.partition(last)
    if not begin or not end:
        print(f"[reproduce] {_rel(path)} has no results-table markers for {out_root.name}: no table rewritten")
        return False
    new = head + begin + readme_table(view, out_root) + "\n" + end + tail
    if new != text:
        files.write_atomic(path, files.text_writer(new))
        print(f"[reproduce] results table -> {_rel(path)}")
    return True


def figures(view: dict, out_root: Path) -> list[Path]:
    """Training curves (Fig. 3 layout: one panel per training scenario, seeds' band), box plots pooled over
    seeds, and the 3-D trajectories of the shipped seed (Fig. 6, 8): dobnet_trl.evaluation.plotting's own functions."""
    import numpy as np

    from dobnet_trl.evaluation import plotting
    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.runs import RunRecord

    def curves(folder: Path) -> list:
        records = []
        for csv in sorted(folder.glob("*.csv")):
            method, scenario, seed = re.fullmatch(r"(\w+)-(small|large)-s(\d+)", csv.stem).groups()
            data = np.loadtxt(csv, delimiter=",", ndmin=2) if csv.stat().st_size else np.zeros((0, 2))
            if data.size:
                records.append(RunRecord(path=csv, method=method, disturbance=scenario, seed=int(seed),
                                         kind="learned", num_envs=None, curve=(data[:, 0], data[:, 1]),
                                         curve_source="csv"))
        return records

    made = []
    if records := curves(out_root / "curves"):
        made.append(plotting.run_curves(records, out_root / "training_reward.png", "Training reward, median and "
                                        "min-max over seeds (Fig. 3: small, large)"))
    if records := curves(out_root / "clone_curves"):  # the clone recipe's learning curve (no RL episodes)
        made.append(plotting.run_curves(
            records, out_root / "dagger_student_distance.png", "DAgger: the student's median distance 101-200 "
            "per round, median and min-max over seeds", ylabel="student's distance 101-200 [m]",
            note="band: min-max over seeds; each round's student episodes sample the clone's exploration "
                 "noise (evaluate: its mean); the polish epochs after the last round are not shown", log_y=True))
    selection = json.loads((out_root / "training.json").read_text())
    episode = int(compose([], config_name="compare").example_episode)
    for ev in view["metrics"]:
        folder = out_root / "evals" / ev
        train_s = "large" if ev == "collected" else ev
        pooled, shipped = {}, {}
        for m in [m for m in plotting.LABELS if m in view["metrics"][ev]]:
            npzs = sorted(folder.glob(f"{m}-s*.npz")) or sorted((folder / "classical").glob(f"{m}.npz"))
            if not npzs:
                continue
            arrays = [dict(np.load(p)) for p in npzs]
            keys = [k for k in arrays[0] if arrays[0][k].ndim >= 1 and all(k in a for a in arrays)]
            pooled[m] = {k: np.concatenate([a[k] for a in arrays]) for k in keys}
            chosen = selection.get(train_s, {}).get(m, {}).get("chosen_seed")
            one = folder / f"{m}-s{chosen}.npz" if chosen is not None else npzs[0]
            shipped[m] = dict(np.load(one))
        if pooled:
            made.append(plotting.distance_boxplot(pooled, f"Distance to target, {ev}, learned methods pooled over "
                                                  "seeds", out_root / f"{ev}_distance_boxplot.png",
                                                  log_scale=ev != "large"))
            made.append(plotting.trajectories_3d(shipped, episode, f"Trajectories, {ev}, the shipped seed",
                                                 out_root / f"{ev}_trajectories_3d.png"))
    return made


def write_claims_doc(view: dict, command: str, path: Path = CLAIMS_DOC) -> None:
    from dobnet_trl import files
    from dobnet_trl.evaluation.reproduction import RULES, claims_markdown

    seed_note = ("**Single seed per method** (the shipped models): no seed spread, so a difference may be seed "
                 "noise." if view["single_seed"] else "Seeds: median over seeds, [min-max] in brackets.")
    text = "\n".join([
        "# The paper's claims, one by one", "",
        f"Generated by `{command}` from {view['source']}. {seed_note} The claims of sections V.B-V.D of the paper "
        "are paraphrased. Ratios to the oracle: the method's median distance over steps 101-200 over trajectory "
        "optimisation's, on the same 100 realisations (seed 1000).", "",
        RULES.replace("\n", " "), "",
        claims_markdown(view), "",
        "## The numbers behind them", "",
        tables_markdown(view),
    ])
    files.write_atomic(path, files.text_writer(text.rstrip() + "\n"))
    print(f"[reproduce] claims -> {_rel(path)}")


def report(args: argparse.Namespace, groups: list[Group]) -> None:
    from dobnet_trl import files

    out_root = results_dir(args, groups)
    if (out_root / "training.json").is_file():
        view = reproduction_view(out_root)
        files.write_atomic(out_root / "table.md", files.text_writer(
            f"# Reproduction: {out_root.name}\n\n" + tables_markdown(view, out_root) + "\n"))
        for f in figures(view, out_root):
            print(f"[reproduce] figure -> {_rel(f)}")
        # docs/reproduction.md speaks for the whole reproduction; a subset's claims stay beside its results, and
        # while the reproduction is partial (its training.json lacks a method or scenario) the page keeps judging
        # the shipped models
        covered = {(m, s) for s, per in view["training"].items() for m in per}
        full = (set(args.methods) == set(METHODS) and set(args.scenarios) == set(SCENARIOS)
                and {(m, s) for m in METHODS for s in SCENARIOS} <= covered)
        write_claims_doc(view, "python scripts/reproduce.py " + " ".join(sys.argv[1:]),
                         CLAIMS_DOC if full else out_root / "claims.md")
        update_readme(view, out_root)
        if not full:
            claims_from_shipped_models()
    else:
        print(f"[reproduce] no reproduction results in {_rel(out_root)} yet")
        claims_from_shipped_models()


def claims_from_shipped_models(path: Path | None = None) -> bool:
    """Judge the claims on the shipped models, unless the page already holds a full reproduction's verdicts
    (a partial or empty reproduction of another recipe must not replace them). True where it was written."""
    path = path or CLAIMS_DOC
    if path.is_file() and SHIPPED_CLAIMS_MARK not in path.read_text().split("\n\n", 2)[1]:
        print(f"[reproduce] {_rel(path)} keeps the full reproduction's verdicts it holds")
        return False
    write_claims_doc(shipped_view(), "python scripts/reproduce.py --report-only", path)
    return True


# ----------------------------------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=METHODS, metavar="M", help=f"default: {' '.join(METHODS)}")
    p.add_argument("--scenarios", nargs="+", default=SCENARIOS, metavar="S", help="training scenarios (small large)")
    p.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    p.add_argument("--frames", type=int, default=None,
                   help="RL frames per seed (default: the recipe's, RECIPE_FRAMES: 0 after the default recipe's "
                        "clone, the paper's 50 M for the RL recipes)")
    p.add_argument("--envs", type=int, default=None, help="env.num_envs per learner (default: the recipe's)")
    p.add_argument("--jobs", type=int, default=1, help="training processes at a time (one torch thread each)")
    p.add_argument("--recipe", default="default", help=f"one of {', '.join(RECIPES)} (RECIPES in this script)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and the estimate; write nothing")
    p.add_argument("--report-only", action="store_true", help="no training or evaluation: tables, figures, claims")
    p.add_argument("--no-train", action="store_true",
                   help="train nothing: evaluate, ship and report the seeds that are done (e.g. while the rest "
                        "trains elsewhere)")
    p.add_argument("--adopt", nargs="+", type=Path, default=[], metavar="CKPT",
                   help="take these finished checkpoints (trained elsewhere with exactly this recipe, e.g. "
                        "scripts/study.py's clones) as seeds instead of training them; refused with the reasons "
                        "where a checkpoint differs from the run the reproduction would train")
    p.add_argument("--replace-shipped", action="store_true",
                   help="replace pretrained/ files that differ from the reproduction's (default: keep them)")
    args = p.parse_args(argv)
    errors = []
    if args.recipe not in RECIPES:
        errors.append(f"--recipe {args.recipe!r}: not one of {', '.join(RECIPES)}")
    if bad := [m for m in args.methods if m not in METHODS]:
        errors.append(f"--methods {' '.join(bad)}: not a learned method ({', '.join(METHODS)})")
    if bad := [s for s in args.scenarios if s not in SCENARIOS]:
        errors.append(f"--scenarios {' '.join(bad)}: train on {' or '.join(SCENARIOS)} (collected is evaluation only)")
    if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
        errors.append(f"--seeds {args.seeds}: distinct non-negative integers")
    for name in ("jobs", "envs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            errors.append(f"--{name} {value}: must be at least 1")
    if args.frames is not None and args.frames < 0:
        errors.append(f"--frames {args.frames}: must be at least 0")
    if args.dry_run and args.report_only:
        errors.append("--dry-run and --report-only: choose one")
    if args.no_train and (args.dry_run or args.report_only):
        errors.append("--no-train evaluates and ships: not with --dry-run or --report-only")
    if args.adopt and (args.dry_run or args.report_only):
        errors.append("--adopt writes seed files: not with --dry-run or --report-only")
    if missing := [str(a) for a in args.adopt if not a.is_file()]:
        errors.append(f"--adopt {' '.join(missing)}: no such file")
    if errors:
        p.error("; ".join(errors))
    if args.frames is None and args.recipe in RECIPES:
        args.frames = RECIPE_FRAMES[args.recipe]
    args.methods = list(dict.fromkeys(args.methods))
    args.scenarios = list(dict.fromkeys(args.scenarios))
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.adopt:
        adopt(args.adopt, args)
    groups = plan(args)
    print_plan(groups, args)
    if args.dry_run:
        return 0
    failures = [] if args.report_only or args.no_train else run_tasks(groups, args)
    if not args.report_only:
        groups = plan(args)  # what the runs left: a failed task's seeds stay out of the tables
        finals = verify_finals(groups, args)
        out_root = results_dir(args, groups)
        evaluate_finals(finals, out_root)
        evaluate_pushes(finals, out_root)
        kept = ship(finals, args, out_root) if finals else []
        export_curves(finals, out_root)
        export_clone_curves(finals, out_root)
        if kept:
            print("[reproduce] kept (they differ; --replace-shipped replaces them): " + ", ".join(kept))
    report(args, groups)
    missing = [f"{g.method}-{g.scenario} s{st.seed}" for g in plan(args) for st in g.seeds if st.status != "done"]
    if failures or missing:
        print("[reproduce] not complete: " + "; ".join(failures + [f"{len(missing)} seed run(s) unfinished"]))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
