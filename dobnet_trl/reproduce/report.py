"""The report: the tables (seeds, push, compute), the figures, the README's results block and the claims page
(docs/reproduction.md for a full reproduction, else beside its results while the page judges the shipped
models); and the curves exported to results/ so that the figures rebuild from them alone."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Callable

from dobnet_trl.reproduce.common import (CLASSICAL, METHODS, PATHS, README_BEGIN, README_END, REPO, SCENARIOS,
                                         SHIPPED_CLAIMS_MARK, Group, rel, results_dir)
from dobnet_trl.reproduce.evaluation import PUSH, PUSH_CLASSICAL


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
        f"{PUSH['episodes']} episodes, seed {PUSH['seed']}; `dobnet_trl.evaluate.constant_push_error`): the median "
        "over episodes of the mean distance over the last 50 of 200 steps. A controller with integral action or a "
        "disturbance estimate holds it near 0; a memoryless one keeps an offset.", "",
        "| trained on | method | seeds | steady error [cm], median [min-max] |", "|---|---|---|---|", *rows])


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
    from dobnet_trl.evaluation.reproduction import (CLASSICAL as CLASSICAL_ROWS, LEARNED, recipe_signature, training_distance,
                                         view_from_folders)

    training: dict[str, dict[str, list[dict]]] = {}
    for scenario in SCENARIOS:
        for m in LEARNED:
            path = REPO / "pretrained" / f"{m}-{scenario}.pt"  # the checkout's, whatever the output root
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
    view = view_from_folders(dirs, training, LEARNED, f"this reproduction ({rel(out_root)})")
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

    path = path or PATHS.readme
    if not path.is_file():  # an output root outside the checkout has no README
        print(f"[reproduce] no {rel(path)}: no table rewritten")
        return False
    text = path.read_text()
    first, last = readme_markers(out_root.name)
    head, begin, rest = text.partition(first + "\n")
    _old, end, tail = rest.partition(last)
    if not begin or not end:
        print(f"[reproduce] {rel(path)} has no results-table markers for {out_root.name}: no table rewritten")
        return False
    new = head + begin + readme_table(view, out_root) + "\n" + end + tail
    if new != text:
        files.write_atomic(path, files.text_writer(new))
        print(f"[reproduce] results table -> {rel(path)}")
    return True


def figures(view: dict, out_root: Path) -> list[Path]:
    """Training curves (Fig. 3 layout: one panel per training scenario, seeds' band), box plots pooled over
    seeds, and the 3-D trajectories of the shipped seed (Fig. 6, 8): plotting.py's own functions."""
    import numpy as np

    from dobnet_trl.evaluation import plotting  # the figures (dobnet_trl.plotting is the command line)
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


def write_claims_doc(view: dict, command: str, path: Path | None = None) -> None:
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
    path = path or PATHS.claims_doc
    path.parent.mkdir(parents=True, exist_ok=True)
    files.write_atomic(path, files.text_writer(text.rstrip() + "\n"))
    print(f"[reproduce] claims -> {rel(path)}")


def report(args: argparse.Namespace, groups: list[Group]) -> None:
    from dobnet_trl import files

    out_root = results_dir(args, groups)
    if (out_root / "training.json").is_file():
        view = reproduction_view(out_root)
        files.write_atomic(out_root / "table.md", files.text_writer(
            f"# Reproduction: {out_root.name}\n\n" + tables_markdown(view, out_root) + "\n"))
        for f in figures(view, out_root):
            print(f"[reproduce] figure -> {rel(f)}")
        # docs/reproduction.md speaks for the whole reproduction; a subset's claims stay beside its results, and
        # while the reproduction is partial (its training.json lacks a method or scenario) the page keeps judging
        # the shipped models
        covered = {(m, s) for s, per in view["training"].items() for m in per}
        full = (set(args.methods) == set(METHODS) and set(args.scenarios) == set(SCENARIOS)
                and {(m, s) for m in METHODS for s in SCENARIOS} <= covered)
        write_claims_doc(view, "python scripts/reproduce.py " + " ".join(sys.argv[1:]),
                         PATHS.claims_doc if full else out_root / "claims.md")
        update_readme(view, out_root)
        if not full:
            claims_from_shipped_models()
    else:
        print(f"[reproduce] no reproduction results in {rel(out_root)} yet")
        claims_from_shipped_models()


def claims_from_shipped_models(path: Path | None = None) -> bool:
    """Judge the claims on the shipped models, unless the page already holds a full reproduction's verdicts
    (a partial or empty reproduction of another recipe must not replace them). True where it was written."""
    path = path or PATHS.claims_doc
    if path.is_file() and SHIPPED_CLAIMS_MARK not in path.read_text().split("\n\n", 2)[1]:
        print(f"[reproduce] {rel(path)} keeps the full reproduction's verdicts it holds")
        return False
    write_claims_doc(shipped_view(), "python scripts/reproduce.py --report-only", path)
    return True
