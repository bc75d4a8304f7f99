"""A user's own force record -> the environment's force CSV (`convert record`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dobnet_trl.records.common import ConvertError, WINDOW_STEPS
from dobnet_trl.records.csv_input import check_time, read_columns, uniform_resample
from dobnet_trl.records.output import check_output, record_stats, write_force_csv
from dobnet_trl.records.vehicle import load_vehicle


def convert_record(args: argparse.Namespace) -> dict[str, Any]:
    check_output(args.out, args.force)
    axis_cols = [args.fx_col, args.fy_col, args.fz_col]
    if all(c is None for c in axis_cols):
        raise ConvertError("give at least one of --fx-col, --fy-col, --fz-col")
    wanted = [args.time_col] + [c for c in axis_cols if c is not None]
    data = read_columns(args.input, wanted, args.delimiter)
    time = data[args.time_col] * args.time_scale
    check_time(args.input, time, data["_line"])
    values = np.stack([data[c] if c is not None else np.zeros_like(time) for c in axis_cols], axis=1)
    vehicle = load_vehicle(args.env_config)
    if args.quantity == "acceleration":
        # d = M a for a vehicle whose own motion is the response to d alone (the paper's unactuated-IMU
        # method without the drag term); gravity must already be removed (or use --remove-mean).
        values = values * vehicle.inertia
    if args.remove_mean:
        values = values - values.mean(axis=0)
    values = values * args.scale
    if args.dt is not None:
        time, values = uniform_resample(time, values, args.dt)
    time = time - time[0]
    stats = record_stats(time, values, vehicle.u_max)  # before the write: a failure here leaves no output behind
    write_force_csv(args.out, time, values, args.force, precision=args.precision, time_precision=6)
    if time[-1] < WINDOW_STEPS * 0.05:
        print(f"warning: {args.out} lasts {time[-1]:.2f} s, shorter than one 10-s episode", file=sys.stderr)
    return {"kind": "record", "input": Path(args.input).name, "quantity": args.quantity, "stats": stats}
