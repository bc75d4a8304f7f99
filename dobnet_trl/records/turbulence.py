"""Turbulence: ADV water-velocity records -> force records (`convert turbulence`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from dobnet_trl.records.common import ConvertError, GAP_INTERVALS, warn
from dobnet_trl.records.csv_input import check_time, read_columns, uniform_resample
from dobnet_trl.records.output import check_output, record_stats, write_force_csv
from dobnet_trl.records.vehicle import Vehicle, load_vehicle, morison_force


def turbulence_force(
    time: np.ndarray,
    velocity: np.ndarray,
    vehicle: Vehicle,
    cutoff_hz: float = 1.0,
    order: int = 4,
    sg_window_s: float = 0.5,
    sg_order: int = 3,
    mean: str = "force",
    trim_s: float = 2.0,
    dt_out: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """ADV velocity [T, 3] -> force on the 20-Hz grid.

    1. resample to the median sample interval if the stamps are not uniform (filtfilt needs a uniform grid);
    2. zero-phase Butterworth low pass (body-scale averaging: eddies much smaller than the 0.8 m body exert
       no net force), designed at `order`, run forward-backward;
    3. Savitzky-Golay derivative of the filtered velocity (no noise amplification above the cut-off);
    4. Morison force on the filtered velocity, mean handling:
       'force'    -> force on the full flow, then its mean subtracted (the fluctuating load a vehicle holding
                     station in this current feels; the steady drag of the mean current is removed),
       'velocity' -> mean velocity removed before the force (eddies without the carrying current),
       'keep'     -> nothing removed (the mean current drag stays: a harder scenario);
    5. trim the filter's edge transients, resample to dt_out, time from 0."""
    from scipy import signal

    steps = np.diff(time)
    dt_in = float(np.median(steps))
    gaps = np.flatnonzero(steps > GAP_INTERVALS * dt_in)
    if gaps.size:
        j = int(gaps[np.argmax(steps[gaps])])
        warn(f"the velocity record has {gaps.size} time gap(s) longer than {GAP_INTERVALS:g} sample intervals "
             f"({GAP_INTERVALS * dt_in:.4g} s); the longest, {steps[j]:.6g} s from time {time[j]:.6g} s, and the "
             "others are bridged by linear interpolation (a straight line is not turbulence: cut the record there)")
    if np.max(np.abs(steps - dt_in)) > 1e-3 * dt_in:
        time, velocity = uniform_resample(time, velocity, dt_in)
    fs = 1.0 / dt_in
    if not 0 < cutoff_hz < 0.5 * fs:
        raise ConvertError(f"--cutoff {cutoff_hz} Hz must lie in (0, {0.5 * fs:.3f}) Hz (Nyquist of the input)")
    sos = signal.butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    window = max(sg_order + 2, int(round(sg_window_s * fs)) | 1)  # odd, longer than the polynomial order
    # scipy's forward-backward filter pads 3 x (2 sections + 1 - trailing zeros) samples at each end
    padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    needed = max(padlen + 1, window)
    if len(time) < needed:
        raise ConvertError(
            f"the velocity record has {len(time)} samples; the order-{order} low pass run forward-backward needs "
            f"more than {padlen} and the {sg_window_s:g}-s Savitzky-Golay window {window}: give at least {needed} "
            "samples (a longer record)")
    filtered = signal.sosfiltfilt(sos, velocity, axis=0)
    accel = signal.savgol_filter(filtered, window, sg_order, deriv=1, delta=dt_in, axis=0)
    mean_velocity = filtered.mean(axis=0)
    if mean == "velocity":
        force = morison_force(filtered - mean_velocity, accel, vehicle)
    else:
        force = morison_force(filtered, accel, vehicle)
    mean_force = force.mean(axis=0)
    if mean == "force":
        force = force - mean_force
    elif mean not in ("velocity", "keep"):
        raise ConvertError(f"unknown mean handling {mean!r}; use force, velocity or keep")
    keep = (time >= time[0] + trim_s) & (time <= time[-1] - trim_s)
    if keep.sum() < 2:
        raise ConvertError(f"the record is shorter than twice --trim ({trim_s} s)")
    t_out, f_out = uniform_resample(time[keep], force[keep], dt_out)
    info = {
        "input_rate_hz": round(fs, 4),
        "mean_velocity_mps": [round(float(v), 4) for v in mean_velocity],
        "mean_force_full_flow_N": [round(float(v), 2) for v in mean_force],
        "filtered_velocity_std_mps": [round(float(v), 4) for v in filtered.std(axis=0)],
        "savgol_window_samples": window,
        "time_gaps_bridged": int(gaps.size),
    }
    return t_out - t_out[0], f_out, info


def convert_turbulence(args: argparse.Namespace) -> dict[str, Any]:
    vehicle = load_vehicle(args.env_config)
    check_output(args.out, args.force)
    cols = [args.time_col, *args.vel_cols]
    data = read_columns(args.input, cols, args.delimiter, what="velocity record")
    time = data[args.time_col] * args.time_scale
    check_time(args.input, time, data["_line"], what="velocity record")
    velocity = np.stack([data[c] for c in args.vel_cols], axis=1)
    mean = "keep" if args.keep_mean else args.remove_mean
    t, force, info = turbulence_force(
        time, velocity, vehicle, args.cutoff, args.order, args.savgol_window, args.savgol_order, mean, args.trim, args.dt
    )
    force = force * args.scale
    write_force_csv(args.out, t, force, args.force)
    return {"kind": "turbulence", "input": Path(args.input).name, "mean_handling": mean, **info,
            "stats": record_stats(t, force, vehicle.u_max)}
