"""Quality against frames for the environment-count runs (docs/guide/performance.md, *Environment count*): the median distance over
steps 101-200 on `large` (100 episodes, seed 1000) of each run's checkpoints, evaluated by
scripts/eval_checkpoints.sh into results/envcount/<run>/. Prints a markdown table; the nearest checkpoint within
1.1 M frames of each row is used.

    python scripts/envcount_table.py > results/envcount/table.md
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import torch

RUNS = {  # column -> (results folder, run folder holding the checkpoints)
    "16 envs, default (value_scale 10)": ("n16-8M", "runs/envcount/n16-8M"),
    "16 envs, preset=paper (value_scale 100)": ("n16-paper-50M", "runs/envcount/n16-paper-50M"),
    "256 envs, default": ("n256-50M", "runs/envcount/n256-50M-default"),
    "1024 envs, default": ("n1024-50M", "runs/budget/n1024-50M-auto"),
    "1024 envs, train.lr=2.1e-3": ("n1024-50M-lr3x", "runs/budget/n1024-50M-lr3x"),
}
ROWS_M = [2, 4, 6, 8, 10, 12, 14, 16, 20, 24, 30, 36, 40, 44, 50]


def frames_of(result: Path, run_dir: Path) -> int:
    match = re.search(r"checkpoint_0*(\d+)", result.name)
    if match:
        return int(match.group(1))
    return int(torch.load(run_dir / "final.pt", map_location="cpu", weights_only=True)["frames"])


def main(root: str = ".") -> None:
    base = Path(root)
    columns = {}
    for name, (folder, run) in RUNS.items():
        points = {}
        for path in sorted((base / "results/envcount" / folder).glob("*.json")):
            metrics = json.loads(path.read_text())
            points[frames_of(path, base / run)] = metrics["distance"]["steps_101_200"]["median"]
        columns[name] = points
    print("median distance over steps 101-200 [m] on `large` (100 episodes, seed 1000), by training frames\n")
    print("| frames | " + " | ".join(RUNS) + " |")
    print("|---" * (len(RUNS) + 1) + "|")
    for rows_m in ROWS_M:
        target = rows_m * 1e6
        cells = []
        for points in columns.values():
            near = min(points, key=lambda f: abs(f - target)) if points else None
            cells.append(f"{points[near]:.3f}" if near is not None and abs(near - target) <= 1.1e6 else "")
        print(f"| {rows_m} M | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:])
