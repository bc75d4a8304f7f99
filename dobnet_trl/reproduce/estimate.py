"""The time a plan takes: the training processes from the measured benches (frames/s per method and environment
count; a PPO recipe calibrated on the PPO study; the DAgger stage from the clone bench, calibrated on the recipe's
finished clones), scheduled `--jobs` at a time, and the evaluations. Reads files only, no torch."""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

from dobnet_trl.reproduce.common import (ALSO_EVALUATED_ON, BENCH, CLONE_BENCH, CONTROL_COST, STUDY_DEFAULT_ARM,
                                         STUDY_TABLE, Group, Task, rel, results_dir)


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
            return factors, (f"{rel(STUDY_TABLE)}: arm {STUDY_DEFAULT_ARM} (= preset=ppo), "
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
    """One DAgger warm start (dobnet_trl/warm_start.py): every round one rollout of all environments (scaled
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
    lines = [f"source: {rel(BENCH)} (training frames/s per method and environment count, one torch "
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
            f"{sum(dagger_seconds(g, t) for g, t in warm_tasks):,.0f} s of process time from {rel(CLONE_BENCH)} "
            "(one round's rollout and one cloning step per method; rounds x rollout + cloning steps x step; K "
            f"clones in one process {POPULATION_CLONE_COST_PER_EXTRA_LEARNER:g} more per extra learner, measured)"
            if clones else f"not estimated: {rel(CLONE_BENCH)} is missing (python -m benchmarks.bench clone "
            f"--json {rel(CLONE_BENCH)})"))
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
                 f"(from {rel(CONTROL_COST)} and a measured {EVALUATION_OVERHEAD_S:g} s per evaluation process)")
    return lines
