"""Converters: measured ocean records -> the plain force CSV `time_s,fx_N,fy_N,fz_N` the environment replays.

    python -m dobnet_trl.convert waves      --in SPEC.txt [SPEC.txt ...] --out waves.csv
    python -m dobnet_trl.convert turbulence --in ADV.csv --out turbulence.csv
    python -m dobnet_trl.convert record     --in MINE.csv --time-col t --fx-col Fx ... --out mine.csv
    python -m dobnet_trl.convert stats      FILE.csv [FILE.csv ...]

The force model (physics-reference.md section 6) is the fixed-body Morison form with the vehicle held at the
target: d = (rho V I + M_A) du_w/dt + D(u_w) u_w, with u_w the water velocity at the vehicle and the vehicle
numbers from conf/env/auv.yaml (VehicleParams: rho V = m for a neutrally buoyant vehicle, M_A = added mass).
This is offline preprocessing: numpy/scipy, clarity over speed. This module is the command line; the converters
live in `dobnet_trl.records` (one module per input kind) and are re-exported here, so
`from dobnet_trl.convert import read_ndbc_spectra` keeps working.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from dobnet_trl import files
# The converters, re-exported (this module held them all before dobnet_trl.records).  noqa: F401 (re-exports)
from dobnet_trl.records.common import (ConvertError, DEFAULT_ENV_CONFIG, GAP_INTERVALS, GRAVITY,
                                       MAX_RESAMPLED_SAMPLES, OUTPUT_COLUMNS, warn, WINDOW_STEPS)
from dobnet_trl.records.vehicle import hydro_force_np, load_vehicle, morison_force, Vehicle
from dobnet_trl.records.wave_theory import (band_edges, depth_transfer, group_velocity, random_components,
                                            solve_dispersion, wave_kinematics, WaveComponents)
from dobnet_trl.records.ndbc import (convert_waves, crossfade_weights, gaussian_force_estimate, hour_seed,
                                     make_sea_state, MISSING_VALUE, read_ndbc_spectra, SeaState, single_state_force,
                                     site_spectrum, SpectrumHour, waves_record)
from dobnet_trl.records.csv_input import check_time, read_columns, uniform_resample
from dobnet_trl.records.turbulence import convert_turbulence, turbulence_force
from dobnet_trl.records.user_record import convert_record
from dobnet_trl.records.output import (check_output, peak_summary, quantiles, record_stats, run_stats,
                                       summed_window_stats, window_peaks, write_force_csv, write_output)


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH, got {text!r}") from None
    if not 0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"need 0 < LOW <= HIGH, got {text!r}")
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m dobnet_trl.convert",
        description="Turn measured ocean records into the force CSV (time_s,fx_N,fy_N,fz_N) that "
        "disturbance=recorded / wave_spectrum / turbulence / collected replay. Every subcommand has --help.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{waves,turbulence,record,stats}")

    def common(p: argparse.ArgumentParser, out: bool = True) -> None:
        p.add_argument("--env-config", default=None, help=f"vehicle yaml (default {DEFAULT_ENV_CONFIG})")
        if out:
            p.add_argument("--out", required=True, help="output CSV path")
            p.add_argument("--force", action="store_true", help="overwrite an existing output (--out, --report)")
            p.add_argument("--scale", type=float, default=1.0, help="multiply the output force (default 1: physical)")
        else:
            p.add_argument("--force", action="store_true", help="overwrite an existing --report")
        p.add_argument("--report", default=None,
                       help="also write the statistics report as JSON to this path (not --out, not an input)")

    w = sub.add_parser("waves", help="NDBC spectral wave density -> irregular-wave Morison force",
                       description="Random-phase irregular waves from NDBC spectra (both the '#YY ... mm' and the "
                       "older 2-digit-year layout; 999 rows dropped), Airy kinematics at depth z in water depth h, "
                       "Morison force on the vehicle held at the target. Hours are selected whose realisation has a "
                       "median 10-s window peak (max over axes of |d_i|/u_max_i) inside --target; each gets "
                       "--segment seconds, crossfaded into the next.")
    w.add_argument("--in", dest="inputs", nargs="+", required=True, help="NDBC spectral density file(s)")
    w.add_argument("--depth", type=float, default=8.0, help="water depth h at the site [m] (default 8)")
    w.add_argument("--z", type=float, default=-1.5, help="vehicle depth, z = 0 at the still water level [m] (default -1.5)")
    w.add_argument("--buoy-depth", type=float, default=None,
                   help="shoal the buoy spectrum from this depth to --depth (K_s^2 = cg_buoy/cg_site); default: none")
    w.add_argument("--breaking-ratio", type=float, default=0.55, help="skip hours with Hs > ratio * depth (default 0.55)")
    w.add_argument("--target", type=_pair, default=(1.0, 1.5),
                   help="accepted median window peak / u_max, LOW,HIGH (default 1.0,1.5)")
    w.add_argument("--hours", type=int, default=24, help="number of sea states to concatenate (default 24)")
    w.add_argument("--segment", type=float, default=100.0, help="seconds per sea state in the output (default 100)")
    w.add_argument("--eval-duration", type=float, default=300.0,
                   help="length of the realisation each candidate hour is judged on [s] (default 300)")
    w.add_argument("--fade", type=float, default=10.0, help="crossfade length at each join [s] (default 10)")
    w.add_argument("--sub-per-band", type=int, default=8, help="components per spectral band (default 8)")
    w.add_argument("--direction", type=float, default=None,
                   help="mean propagation direction vs the vehicle x axis [deg]; default: random per hour (seeded)")
    w.add_argument("--spread", type=float, default=20.0,
                   help="directional spread: std of each component's direction about the mean [deg] (default 20; 0 = long-crested)")
    w.add_argument("--max-candidates", type=int, default=400, help="hours evaluated at most (default 400)")
    w.add_argument("--dt", type=float, default=0.05, help="output sample interval [s] (default 0.05)")
    w.add_argument("--seed", type=int, default=0, help="seed of the hour choice, phases and directions (default 0)")
    common(w)

    t = sub.add_parser("turbulence", help="ADV velocity CSV -> turbulent-flow Morison force",
                       description="Measured water velocity (e.g. the 32-Hz ADV record) -> zero-phase Butterworth "
                       "low pass (body-scale averaging), Savitzky-Golay derivative after filtering, Morison force "
                       "on the vehicle held at the target, mean removed (default: the mean force of the full flow), "
                       "resampled to --dt. The velocity axes are taken as the vehicle axes.")
    t.add_argument("--in", dest="input", required=True, help="velocity CSV with a header row")
    t.add_argument("--time-col", default="time_s", help="time column (default time_s)")
    t.add_argument("--vel-cols", nargs=3, default=["u_mps", "v_mps", "w_mps"], metavar=("X", "Y", "Z"),
                   help="velocity columns in m/s along the vehicle x, y, z (default u_mps v_mps w_mps)")
    t.add_argument("--time-scale", type=float, default=1.0, help="multiply time by this to get seconds (default 1)")
    t.add_argument("--delimiter", default=",", help="field delimiter, or 'whitespace' (default ',')")
    t.add_argument("--cutoff", type=float, default=1.0, help="low-pass cut-off [Hz] (default 1.0)")
    t.add_argument("--order", type=int, default=4, help="Butterworth order (run forward-backward; default 4)")
    t.add_argument("--savgol-window", type=float, default=0.5, help="Savitzky-Golay window [s] (default 0.5)")
    t.add_argument("--savgol-order", type=int, default=3, help="Savitzky-Golay polynomial order (default 3)")
    mean = t.add_mutually_exclusive_group()
    mean.add_argument("--remove-mean", choices=("force", "velocity"), default="force",
                      help="'force' (default): force on the full flow minus its mean; 'velocity': mean flow removed first")
    mean.add_argument("--keep-mean", action="store_true", help="keep the mean-current drag (a harder scenario)")
    t.add_argument("--trim", type=float, default=2.0, help="seconds cut at each end (filter edge transients; default 2)")
    t.add_argument("--dt", type=float, default=0.05, help="output sample interval [s] (default 0.05)")
    common(t)

    r = sub.add_parser("record", help="your own force/acceleration record -> the plain force CSV",
                       description="Pick the time and force (or acceleration) columns of a delimited text file and "
                       "write time_s,fx_N,fy_N,fz_N for disturbance=recorded disturbance.path=OUT.csv. An omitted "
                       "axis is written as zeros. Errors name the file and the row.")
    r.add_argument("--in", dest="input", required=True, help="input file with a header row")
    r.add_argument("--time-col", required=True, help="time column")
    r.add_argument("--fx-col", default=None, help="x column (force in N, or acceleration in m/s^2)")
    r.add_argument("--fy-col", default=None, help="y column")
    r.add_argument("--fz-col", default=None, help="z column")
    r.add_argument("--quantity", choices=("force", "acceleration"), default="force",
                   help="'acceleration': multiply by the vehicle inertia M = m + added mass per axis (gravity removed first)")
    r.add_argument("--time-scale", type=float, default=1.0, help="multiply time by this to get seconds (e.g. 0.001 for ms)")
    r.add_argument("--delimiter", default=",", help="field delimiter, or 'whitespace' (default ',')")
    r.add_argument("--remove-mean", action="store_true", help="subtract the mean of each axis")
    r.add_argument("--dt", type=float, default=None, help="resample to this interval [s] (default: keep the samples)")
    r.add_argument("--precision", type=int, default=4, help="decimals of the force columns (default 4)")
    common(r)

    s = sub.add_parser("stats", help="10-s window peak / rms statistics of force CSVs (and of their random-offset sum)",
                       description="Per file: duration, rms, and the distribution over non-overlapping 10-s windows "
                       "of the peak max_i |d_i| / u_max_i. With several files: also the same for their sum with "
                       "independent random offsets (as disturbance=collected draws it).")
    s.add_argument("files", nargs="+", help="force CSVs (builtin:NAME for the shipped ones)")
    s.add_argument("--windows", type=int, default=5000, help="Monte-Carlo windows for the sum (default 5000)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--dt", type=float, default=0.05, help="grid the statistics use [s] (default 0.05)")
    common(s, out=False)
    return parser


COMMANDS = {"waves": convert_waves, "turbulence": convert_turbulence, "record": convert_record, "stats": run_stats}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    torch.set_num_threads(1)  # a small offline job: do not compete for the shared cores
    try:
        if args.report:
            check_report(args)  # before the conversion: a refused report must not cost the run
        report = COMMANDS[args.command](args)
        text = json.dumps(report, indent=2)
        if args.report:
            write_output(Path(args.report), files.text_writer(text + "\n"))
    except ConvertError as exc:
        print(f"dobnet-convert {args.command}: error: {exc}", file=sys.stderr)
        return 2
    print(text)
    return 0


def check_report(args: argparse.Namespace) -> None:
    """--report must not be the CSV --out writes, nor an input, nor an existing file without --force."""
    report = Path(args.report).resolve()
    inputs = [args.input] if getattr(args, "input", None) else list(getattr(args, "inputs", None) or [])
    inputs += [f for f in getattr(args, "files", None) or [] if not str(f).startswith("builtin:")]
    if getattr(args, "out", None) and Path(args.out).resolve() == report:
        raise ConvertError(f"--report {args.report} is the --out file: give the report its own name (e.g. .json)")
    if any(Path(f).resolve() == report for f in inputs):
        raise ConvertError(f"--report {args.report} is an input file: give the report its own name")
    check_output(args.report, args.force)


if __name__ == "__main__":
    sys.exit(main())
