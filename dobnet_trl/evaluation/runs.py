"""What training run folders record, read back for plots and tables of one's own runs.

A run folder (`python -m dobnet_trl.train`, or one job of a sweep) holds its checkpoints (`checkpoint_<frames>.pt`,
`final.pt`: each stores the config that ran, the frames so far and the mean of the last 20 training episode
rewards), `.hydra/config.yaml` (the same config, from the command line), `train.log` (its `[train]` lines,
timestamped) and, with `logger=csv`, `<name>/scalars/train/episode_reward.csv` (one row per batch with finished
episodes; `logger=tensorboard`: `<name>/events.out.tfevents.*`). A classical method's job holds `evaluation.json` instead of checkpoints. A sweep folder holds many run
folders (any depth).

The learning curve of a run is its logger's episode-reward series where one was written (csv; tensorboard, when
that package is installed), else the checkpoints' (frames, mean reward) points, which are sparse (one per `train.checkpoint_every_frames`).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

CONFIG = Path(".hydra") / "config.yaml"
_CKPT = re.compile(r"checkpoint_(\d{12})\.pt")
_LOG_TIME = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),\d+\]")


@dataclass
class RunRecord:
    """One run folder, read."""

    path: Path
    method: str
    disturbance: str
    seed: int
    kind: str
    num_envs: int | None
    frames: int | None = None               # frames of the latest checkpoint
    final_reward: float | None = None       # its mean of the last training episode rewards
    curve: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros(0), np.zeros(0)))
    curve_source: str = "none"               # "csv", "tensorboard", "checkpoints" or "none"
    wall_s: float | None = None             # first to last train.log line
    evaluation: dict[str, Any] | None = None  # evaluation.json (classical / oracle jobs)
    recipe: str | None = None               # how it learned ("PPO", "A2C", "DAgger + PPO"): the method is the network

    @property
    def group(self) -> tuple[str, str]:
        return self.method, self.disturbance


def _load_checkpoint(path: Path) -> dict:
    from dobnet_trl.checkpoints import load_checkpoint  # the one checkpoint helper this module uses

    return load_checkpoint(path)


def _is_run(folder: Path) -> bool:
    return ((folder / "final.pt").is_file() or any(folder.glob("checkpoint_*.pt"))
            or ((folder / CONFIG).is_file() and (folder / "evaluation.json").is_file()))


def find_runs(folder: Path) -> list[Path]:
    """Run folders at or under `folder`: those with a checkpoint (final.pt, checkpoint_*.pt), or with
    .hydra/config.yaml and evaluation.json (a classical method's job). Folders set aside by train.overwrite
    (`replaced-*`) and logger output are skipped."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    candidates = [folder] + sorted(p for p in folder.rglob("*") if p.is_dir())
    skip = ("replaced-", "wandb", ".hydra")
    return [p for p in candidates
            if not any(part.startswith(skip) for part in p.relative_to(folder).parts) and _is_run(p)]


def _csv_curve(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    files = sorted(run.glob("*/scalars/train/episode_reward.csv"))
    if not files:
        return None
    rows = []
    with files[0].open(newline="") as handle:
        for row in csv.reader(handle):
            try:
                rows.append((float(row[0]), float(row[1])))
            except (IndexError, ValueError):  # a half-written last line of a killed run
                continue
    if not rows:
        return None
    data = np.array(sorted(rows))
    return data[:, 0], data[:, 1]


def _tensorboard_curve(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """logger=tensorboard's episode rewards, where the tensorboard package (an optional extra) is installed."""
    events = sorted(run.glob("*/events.out.tfevents.*"))
    if not events:
        return None
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:
        return None
    rows: list[tuple[float, float]] = []
    for path in events:  # a resumed run appends a new event file
        acc = EventAccumulator(str(path), size_guidance={"scalars": 0})  # 0: keep every point
        acc.Reload()
        if "train/episode_reward" in acc.Tags().get("scalars", []):
            rows += [(float(e.step), float(e.value)) for e in acc.Scalars("train/episode_reward")]
    if not rows:
        return None
    data = np.array(sorted(rows))
    return data[:, 0], data[:, 1]


def _wall_seconds(run: Path) -> float | None:
    log = run / "train.log"
    if not log.is_file():
        return None
    stamps = [datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S")
              for m in map(_LOG_TIME.match, log.read_text(errors="replace").splitlines()) if m]
    return (stamps[-1] - stamps[0]).total_seconds() if len(stamps) >= 2 else None


def recipe_name(cfg) -> str | None:
    """The algorithm a run's config trains with, a DAgger warm start named first; None for a classical method."""
    from omegaconf import OmegaConf

    if str(OmegaConf.select(cfg, "method.kind", default="learned")) != "learned":
        return None
    rl = str(OmegaConf.select(cfg, "train.algorithm", default="a2c") or "a2c").upper()
    teacher = OmegaConf.select(cfg, "train.warm_start", default=None)
    return f"DAgger + {rl}" if teacher and not OmegaConf.select(cfg, "train.warm_start_from", default=None) else rl


def read_run(run: Path) -> RunRecord:
    """Config (the latest checkpoint's, else .hydra/config.yaml), checkpoints, curve, wall time and evaluation of
    one run folder."""
    from omegaconf import OmegaConf

    run = Path(run)
    checkpoints = sorted((int(m.group(1)), p) for p in run.glob("checkpoint_*.pt") if (m := _CKPT.fullmatch(p.name)))
    paths = [p for _, p in checkpoints] + ([run / "final.pt"] if (run / "final.pt").is_file() else [])
    states = [_load_checkpoint(p) for p in paths]
    if states:
        cfg = OmegaConf.create(states[-1]["cfg"])
    elif (run / CONFIG).is_file():
        cfg = OmegaConf.load(run / CONFIG)
    else:
        raise FileNotFoundError(f"{run}: not a run folder (no checkpoint, no {CONFIG})")
    method = OmegaConf.select(cfg, "method.name")
    if method is None:
        raise ValueError(f"{run}: its config has no method.name (not written by dobnet_trl.train)")
    rec = RunRecord(path=run, method=str(method), disturbance=str(OmegaConf.select(cfg, "disturbance.name")),
                    seed=int(OmegaConf.select(cfg, "seed", default=0)),
                    kind=str(OmegaConf.select(cfg, "method.kind", default="learned")),
                    num_envs=OmegaConf.select(cfg, "env.num_envs"), wall_s=_wall_seconds(run),
                    recipe=recipe_name(cfg))
    points = []
    for state in states:
        reward = state.get("reward_mean")
        if reward is not None and math.isfinite(float(reward)):
            points.append((int(state["frames"]), float(reward)))
    if states:
        last = states[-1].get("reward_mean")
        rec.frames, rec.final_reward = int(states[-1]["frames"]), (float(last) if last is not None else None)
    dense, source = _csv_curve(run), "csv"
    if dense is None:
        dense, source = _tensorboard_curve(run), "tensorboard"
    if dense is not None:
        rec.curve, rec.curve_source = dense, source
    elif points:
        data = np.array(sorted(set(points)))
        rec.curve, rec.curve_source = (data[:, 0], data[:, 1]), "checkpoints"
    if (run / "evaluation.json").is_file():
        rec.evaluation = json.loads((run / "evaluation.json").read_text())
    return rec


def read_runs(folders: list[Path]) -> list[RunRecord]:
    """Every run folder at or under each of `folders` (a run, a sweep, a folder of sweeps)."""
    runs: list[RunRecord] = []
    for folder in folders:
        found = find_runs(folder)
        if not found:
            raise FileNotFoundError(f"{folder}: no run folder (final.pt or checkpoint_*.pt, or .hydra/config.yaml "
                                    "with evaluation.json) at or under it")
        runs += [read_run(p) for p in found]
    return runs


def group_runs(runs: list[RunRecord]) -> dict[tuple[str, str], list[RunRecord]]:
    """Runs by (method, disturbance), seeds in order."""
    groups: dict[tuple[str, str], list[RunRecord]] = {}
    for r in sorted(runs, key=lambda r: (r.disturbance, r.method, r.seed, str(r.path))):
        groups.setdefault(r.group, []).append(r)
    return groups


def smooth(values: np.ndarray, points: int = 50) -> np.ndarray:
    """Moving average over ~len/points samples ("valid": the first k-1 samples are dropped)."""
    k = max(1, len(values) // points)
    return np.convolve(values, np.ones(k) / k, mode="valid") if k > 1 else np.asarray(values, dtype=float)


def seed_band(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 200
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Median and min-max over seeds of smoothed curves, on a common frame grid spanning the frames every seed
    reached (interpolated): (frames, median, low, high)."""
    smoothed = []
    for frames, values in curves:
        if len(frames) == 0:
            continue
        v = smooth(values)
        smoothed.append((np.asarray(frames, dtype=float)[len(frames) - len(v):], v))
    if not smoothed:
        return (np.zeros(0),) * 4
    start = max(f[0] for f, _ in smoothed)
    stop = min(f[-1] for f, _ in smoothed)
    grid = np.linspace(start, stop, points) if stop > start else np.array([stop])
    stack = np.stack([np.interp(grid, f, v) for f, v in smoothed])
    return grid, np.median(stack, 0), stack.min(0), stack.max(0)


def _fmt_spread(values: list[float], digits: int) -> str:
    if not values:
        return "-"
    med = float(np.median(values))
    if len(values) == 1:
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(values):.{digits}f} to {max(values):.{digits}f})"


def runs_table(runs: list[RunRecord]) -> str:
    """Markdown table, one row per (method, disturbance): seeds, frames, final training reward and (for jobs
    that ran an evaluation) the evaluated median distance over steps 101-200 and return, median over seeds with
    the seeds' min to max."""
    head = ("| method | disturbance | seeds | envs | frames | final training reward | eval. median d 101-200 [m] | "
            "eval. return | wall [min] | curves from |")
    lines = [head, "|" + "---|" * 10]
    for (method, disturbance), rs in group_runs(runs).items():
        frames = sorted({r.frames for r in rs if r.frames is not None})
        evals = [r.evaluation for r in rs if r.evaluation]
        dist = [e["distance"]["steps_101_200"]["median"] for e in evals if "steps_101_200" in e.get("distance", {})]
        walls = [r.wall_s / 60 for r in rs if r.wall_s is not None]
        envs = sorted({int(r.num_envs) for r in rs if r.num_envs is not None})
        lines.append("| " + " | ".join([
            method, disturbance, ",".join(str(r.seed) for r in rs), ",".join(map(str, envs)) or "-",
            ",".join(f"{f:,}" for f in frames) or "-",
            _fmt_spread([r.final_reward for r in rs if r.final_reward is not None], 1),
            _fmt_spread(dist, 3), _fmt_spread([e["return_mean"] for e in evals if "return_mean" in e], 1),
            _fmt_spread(walls, 1), ",".join(sorted({r.curve_source for r in rs})),
        ]) + " |")
    return "\n".join(lines)
