"""Domain randomisation, measured: DOB-Net n=64 fine-tuned with and without train.domain_randomization (the
pure-RL study's arms `ftc_push_dr` and `ftc_push_nodr`, i.e. `ftc_push` at the same budget: scripts/rl_study.py),
each run's checkpoint chosen on the held-out episodes (seed 2000) at or below a common frame budget, then evaluated
on the comparison's episodes (seed 1000, 100 episodes) nominal and under the robustness test points, one
perturbation at a time (perturb.*). RISE and DOBC come from the robustness sweep (results/robustness/metrics.json,
the same episodes).

    python scripts/rl_study.py run --arms ftc_push_dr ftc_push_nodr --seeds 0 1 --frames 4000000
    python scripts/rl_study.py evaluate --arms ftc_push_dr ftc_push_nodr  # the held-out curve of each checkpoint
    python scripts/dr_compare.py --frames 4000000                        # results/robustness/domain_randomization.*

Existing outputs are refused unless --force; with --force, a model measured there before (the same checkpoint
file, by its SHA-256, the same episodes and seed) keeps its rows instead of being measured again.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

RUNS = REPO / "runs" / "rl-study"
EVALS = REPO / "results" / "study" / "rl" / "evals"
ROBUSTNESS = REPO / "results" / "robustness" / "metrics.json"
ARMS = {"ftc_push_nodr": "without", "ftc_push_dr": "with domain randomisation"}
# the test points: each alone (docs/guide/robustness.md)
TEST_POINTS = [("nominal", None), ("mass_scale", 1.3), ("drag_scale", 0.7), ("thrust_scale", 0.6),
               ("position_noise", 0.05), ("delay_steps", 2)]


def earlier_rows(previous: dict, name: str, seed: int, sha: str, episodes: int, eval_seed: int) -> dict | None:
    """The rows an earlier run of this script measured for the same checkpoint file on the same episodes."""
    if previous.get("episodes") != episodes or previous.get("seed") != eval_seed:
        return None
    entry = previous.get("arms", {}).get(name, {}).get(str(seed))
    return entry["rows"] if entry and entry.get("sha256") == sha else None


def point_name(key: str, value: float | None) -> str:
    return key if value is None else f"{key}={value:g}"


def chosen_checkpoint(arm: str, seed: int, frames: int) -> tuple[Path, int]:
    """The run's checkpoint with the best held-out distance among those at or below `frames`."""
    record_path = EVALS / f"{arm}-s{seed}.json"
    if not record_path.is_file():
        sys.exit(f"no held-out evaluation {record_path}: run `python scripts/rl_study.py evaluate --arms {arm}`")
    held = json.loads(record_path.read_text()).get("held_out", {})
    eligible = {name: row for name, row in held.items() if row["frames"] <= frames}
    if not eligible:
        sys.exit(f"{arm} s{seed}: no checkpoint at or below {frames:,} frames in {record_path}")
    name = min(eligible, key=lambda n: eligible[n]["d_101_200"])
    return RUNS / arm / f"s{seed}" / name, int(eligible[name]["frames"])


def distilled_checkpoint(name: str, seed: int) -> Path:
    """scripts/study.py's clone_checkpoint on `large` (its run of NAME, else the shipped seed of a clone recipe),
    which must exist."""
    sys.path.insert(0, str(REPO / "scripts"))
    from study import clone_checkpoint

    ckpt = clone_checkpoint(name, seed, "large")
    if not ckpt.is_file():
        sys.exit(f"no checkpoint for {name} s{seed}: no {ckpt} nor a shipped seed (train it with scripts/study.py)")
    return ckpt


def measure(ckpt: Path, episodes: int, seed: int) -> dict:
    import torch

    from dobnet_trl.evaluation.evaluate import constant_push_error, headline_metrics

    torch.set_num_threads(1)
    rows = {point_name(key, value): headline_metrics("dobnet_n64", "large", episodes, seed, ckpt,
                                                     [] if value is None else [f"perturb.{key}={value}"])
            for key, value in TEST_POINTS}
    rows["nominal"]["push_error_m"] = constant_push_error("dobnet_n64", ckpt)
    return rows


def table(results: dict) -> str:
    base = json.loads(ROBUSTNESS.read_text())["rows"] if ROBUSTNESS.is_file() else {}
    points = [point_name(k, v) for k, v in TEST_POINTS]
    sweep_name = {"nominal": "nominal"}
    if results.get("distilled"):
        lines = [f"# Domain randomisation on the distilled DOB-Net n=64 (`large`, {results['episodes']} episodes, "
                 f"seed {results['seed']})", "",
                 "Median distance over steps 101-200 [m]; median (min to max) over seeds; each run's final "
                 "checkpoint. Rows: the DAgger clone (`r60p30`, preset=distill) and its RL stages by "
                 "`python scripts/study.py finetune` (names as in results/study/table.md: `_tanchorL` the "
                 "predictive MPC's labels as imitation anchor with lambda L; a suffix names the --extra keys, "
                 "docs/guide/robustness.md). Written by `python scripts/dr_compare.py --distilled NAME ...`.", ""]
        labels, frames_column = {name: name for name in results["arms"]}, "RL frames"
    else:
        labels, frames_column = None, "chosen at"
        lines = [f"# Domain randomisation: DOB-Net n=64 with and without it (`large`, {results['episodes']} episodes, "
                 f"seed {results['seed']})", "",
                 "Median distance over steps 101-200 [m]; learned rows: median (min to max) over seeds. Each run's "
                 f"checkpoint is chosen on held-out episodes (seed 2000) among those at or below {results['frames']:,} "
                 "frames. Both arms fine-tune the shipped pure-RL seeds (`pretrained/rl/dobnet_n64-large-s{seed}.pt`, "
                 "50 M frames) with the same keys (`ftc_push_nodr` = `ftc_push`: scripts/rl_study.py ARMS); "
                 "`ftc_push_dr` adds "
                 "train.domain_randomization: mass x U(0.7, 1.4), drag x U(0.6, 1.4), thrust limit x U(0.5, 1.0), "
                 "position noise std U(0, 0.07) m, velocity noise std U(0, 0.05) m/s, delay 0-3 steps, per vehicle "
                 "and episode. Written by `python scripts/dr_compare.py`.", ""]
    lines += [f"| controller | seeds | {frames_column} | " + " | ".join(points) + " | push error [cm] |",
              "|---|---|---|" + "---|" * len(points) + "---|"]
    for row in ("rise", "dobc"):
        if row in base:
            cells = [f"{base[row][sweep_name.get(p, p)]['d_101_200']:.3f}" for p in points]
            lines.append(f"| {row.upper()} | - | - | " + " | ".join(cells) + " | - |")
    for arm, label in (labels or ARMS).items():
        runs = results["arms"].get(arm)
        if not runs:
            continue
        cells = []
        for p in points:
            values = [r["rows"][p]["d_101_200"] for r in runs.values()]
            cells.append(f"{statistics.median(values):.3f} ({min(values):.3f} to {max(values):.3f})")
        push = [100 * r["rows"]["nominal"]["push_error_m"] for r in runs.values()]
        # a clone's checkpoint records the one critic-only update it was saved after: no RL to speak of
        frames = ", ".join("-" if labels and r["frames"] < 100_000 else f"{r['frames'] / 1e6:.3g} M" for r in runs.values())
        name = f"DOB-Net n=64, `{arm}`" if labels else f"DOB-Net n=64, {label} (`{arm}`)"
        lines.append(f"| {name} | {','.join(runs)} | {frames} | " + " | ".join(cells)
                     + f" | {statistics.median(push):.2f} ({min(push):.2f} to {max(push):.2f}) |")
    lines += ["", f"Wall-clock of the evaluations: {results['wall_s']:.0f} s (one core, beside trainings).", ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python scripts/dr_compare.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4_000_000, help="the common budget: checkpoints at or below")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "robustness")
    parser.add_argument("--force", action="store_true", help="replace existing outputs")
    parser.add_argument("--distilled", nargs="+", default=None, metavar="NAME",
                        help="measure these clones / study.py finetune runs instead (domain_randomization_distilled.*)")
    args = parser.parse_args()
    stem = "domain_randomization_distilled" if args.distilled else "domain_randomization"
    json_out, md_out = args.out / f"{stem}.json", args.out / f"{stem}.md"
    if not args.force and (json_out.exists() or md_out.exists()):
        sys.exit(f"{json_out} or {md_out} exists: pass --force to replace them")
    start = time.perf_counter()
    previous = json.loads(json_out.read_text()) if json_out.is_file() else {}
    results: dict = {"frames": args.frames, "episodes": args.episodes, "seed": args.seed, "arms": {}}
    if args.distilled:
        results["distilled"] = True
        runs = [(name, seed, distilled_checkpoint(name, seed)) for name in args.distilled for seed in args.seeds]
    else:  # the RL arms: each seed's checkpoint chosen on held-out episodes within the budget
        runs = [(arm, seed, chosen_checkpoint(arm, seed, args.frames)[0]) for arm in ARMS for seed in args.seeds]
    import hashlib
    import io

    import torch

    for name, seed, ckpt in runs:
        data = ckpt.read_bytes()  # read once: its hash and its frames
        sha = hashlib.sha256(data).hexdigest()
        frames = int(torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)["frames"])
        rows = earlier_rows(previous, name, seed, sha, args.episodes, args.seed)
        print(f"[dr] {name} s{seed}: {ckpt} ({frames:,} frames){' (measured before: its rows kept)' if rows else ''}",
              flush=True)
        shown = str(ckpt.relative_to(REPO)) if ckpt.is_relative_to(REPO) else str(ckpt)
        results["arms"].setdefault(name, {})[str(seed)] = {
            "checkpoint": shown, "frames": frames, "sha256": sha,
            "rows": rows or measure(ckpt, args.episodes, args.seed)}
    results["wall_s"] = time.perf_counter() - start
    from dobnet_trl import files

    args.out.mkdir(parents=True, exist_ok=True)
    files.write_atomic(json_out, files.json_writer(results))
    files.write_atomic(md_out, files.text_writer(table(results)))
    print(md_out.read_text())


if __name__ == "__main__":
    main()
