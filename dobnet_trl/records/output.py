"""Output of the converters: the force CSV, and the statistics of force records (`convert stats`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dobnet_trl import files
from dobnet_trl.records.common import ConvertError, OUTPUT_COLUMNS, WINDOW_STEPS
from dobnet_trl.records.csv_input import uniform_resample
from dobnet_trl.records.vehicle import load_vehicle

STATS_DT = 0.05  # s: the grid of the window statistics (the episodes' step, env.dt)


def window_peaks(force: np.ndarray, u_max: np.ndarray, steps: int = WINDOW_STEPS) -> np.ndarray:
    """Peak |d_i| / u_max_i per axis over consecutive non-overlapping windows of `steps` periods ([W, 3]).

    A window holds steps + 1 samples (both ends, as an episode's table does)."""
    n = (len(force) - 1) // steps
    if n < 1:
        return np.zeros((0, 3))
    idx = np.arange(n)[:, None] * steps + np.arange(steps + 1)[None, :]
    return np.abs(force[idx]).max(axis=1) / u_max


def check_output(path: str | Path, overwrite: bool) -> None:
    """Before any work: the output may be replaced only with --force, and its folder must exist and be writable."""
    path = Path(path)
    if path.is_dir():
        raise ConvertError(f"output {path} is a folder; name a file")
    if path.exists() and not overwrite:
        raise ConvertError(f"output {path} already exists; pass --force to overwrite it")
    if not path.parent.exists():
        raise ConvertError(f"output {path}: folder {path.parent} does not exist")
    try:
        files.check_writable_folder(path.parent, f"output {path}")
    except PermissionError as err:
        raise ConvertError(str(err)) from None


def write_output(path: Path, write: Any) -> None:
    """Staged write; a failure (read-only folder, disk full) is a ConvertError and leaves no temporary file."""
    try:
        files.write_atomic(path, write)
    except OSError as err:
        raise ConvertError(f"output {path}: cannot write it: {err.strerror or err}") from None


def write_force_csv(path: str | Path, time: np.ndarray, force: np.ndarray, overwrite: bool = False,
                    precision: int = 3, time_precision: int = 4) -> None:
    """Write time_s,fx_N,fy_N,fz_N (atomic: a temporary file renamed into place, so a failure leaves no
    half-written record)."""
    path = Path(path)
    check_output(path, overwrite)
    if not np.all(np.isfinite(force)) or not np.all(np.diff(time) > 0):
        raise ConvertError(f"output {path}: refusing to write a non-finite or non-monotonic record")
    data = np.column_stack([time, force])
    write_output(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(OUTPUT_COLUMNS), comments="",
                                              fmt=[f"%.{time_precision}f"] + [f"%.{precision}f"] * 3))


def quantiles(x: np.ndarray, qs: Sequence[float] = (0.05, 0.25, 0.5, 0.75, 0.95)) -> dict[str, float]:
    out = {f"q{int(round(q * 100)):02d}": round(float(np.quantile(x, q)), 3) for q in qs}
    out["min"], out["max"] = round(float(x.min()), 3), round(float(x.max()), 3)
    return out


def peak_summary(peaks: np.ndarray) -> dict[str, Any]:
    """peaks [W, 3] per-axis window peak / u_max -> distribution of the max over axes, and per axis. A record shorter
    than one window has no window statistics (None), said in "note"."""
    if len(peaks) == 0:
        return {"windows": 0, "peak_over_umax": None, "fraction_in_1.0_1.5": None, "fraction_above_1.0": None,
                "per_axis_median_peak_over_umax": None,
                "note": f"shorter than one {WINDOW_STEPS * STATS_DT:g}-s window: no window-peak statistics"}
    overall = peaks.max(axis=1)
    return {
        "windows": int(len(peaks)),
        "peak_over_umax": quantiles(overall),
        "fraction_in_1.0_1.5": round(float(np.mean((overall >= 1.0) & (overall <= 1.5))), 3),
        "fraction_above_1.0": round(float(np.mean(overall > 1.0)), 3),
        "per_axis_median_peak_over_umax": [round(float(v), 3) for v in np.median(peaks, axis=0)],
    }


def record_stats(time: np.ndarray, force: np.ndarray, u_max: np.ndarray, grid_dt: float = STATS_DT) -> dict[str, Any]:
    """Duration, per-axis rms/mean and the distribution of the 10-s window peak (non-overlapping windows, on the
    0.05-s grid the episodes replay: a record sampled otherwise is interpolated onto it for the peaks)."""
    steps = np.diff(time)
    if len(time) > 1 and not np.allclose(steps, grid_dt, rtol=1e-6, atol=1e-9):
        _, gridded = uniform_resample(time, force, grid_dt)
    else:
        gridded = force
    peaks = window_peaks(gridded, u_max)
    return {
        "duration_s": round(float(time[-1] - time[0]), 2),
        "samples": int(len(time)),
        "rms_N": [round(float(v), 2) for v in np.sqrt(np.mean(force**2, axis=0))],
        "mean_N": [round(float(v), 2) for v in force.mean(axis=0)],
        "abs_max_N": [round(float(v), 1) for v in np.abs(force).max(axis=0)],
        **peak_summary(peaks),
    }


def summed_window_stats(records: Sequence[np.ndarray], u_max: np.ndarray, windows: int, seed: int,
                        steps: int = WINDOW_STEPS) -> dict[str, Any]:
    """Monte-Carlo distribution of the window peak of a sum of records, each from its own uniform random offset
    (what disturbance=collected does per episode)."""
    rng = np.random.default_rng(seed)
    total = np.zeros((windows, steps + 1, 3))
    for rec in records:
        if len(rec) < steps + 1:
            raise ConvertError("a record is shorter than one window")
        offsets = rng.integers(0, len(rec) - steps, size=windows)
        total += rec[offsets[:, None] + np.arange(steps + 1)[None, :]]
    peaks = np.abs(total).max(axis=1) / u_max
    return {**peak_summary(peaks), "rms_N": [round(float(v), 2) for v in np.sqrt(np.mean(total**2, axis=(0, 1)))]}


def run_stats(args: argparse.Namespace) -> dict[str, Any]:
    from dobnet_trl.envs.disturbances import DisturbanceDataError, read_force_csv

    vehicle = load_vehicle(args.env_config)
    records, report = [], {"kind": "stats", "files": {}}
    for name in args.files:
        try:
            t, f = read_force_csv(name)
        except DisturbanceDataError as exc:
            raise ConvertError(str(exc)) from None
        t, f = t.numpy(), f.numpy()
        if np.max(np.abs(np.diff(t) - args.dt)) > 1e-6:
            t, f = uniform_resample(t, f, args.dt)
        records.append(f)
        report["files"][str(name)] = record_stats(t, f, vehicle.u_max, grid_dt=args.dt)
    if len(records) > 1:
        report["sum_random_offsets"] = summed_window_stats(records, vehicle.u_max, args.windows, args.seed)
    return report
