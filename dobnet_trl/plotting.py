"""The tables-and-curves command: `python -m dobnet_trl.plotting FOLDER` (a results folder's table) or
`python -m dobnet_trl.plotting --runs DIR [DIR ...] [--out curves.png]` (one's own training runs; the `dobnet-plot`
script). The figures themselves live in dobnet_trl.evaluation.plotting, the run folders' reading in
dobnet_trl.evaluation.runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from dobnet_trl import files
from dobnet_trl.evaluation.plotting import results_folder_table, run_curves
from dobnet_trl.evaluation.runs import read_runs, runs_table


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dobnet_trl.plotting",
        description="Tables and figures from folders, writing nothing unless asked.\n"
        "  FOLDER  prints the results table of a results folder written by `python -m dobnet_trl.compare`\n"
        "          (markdown, the README's format; compare draws the figures of section V, see its --help)\n"
        "  --runs  your own training runs: the aggregated table, and with --out their learning curves",
        epilog="examples:\n"
        "  python -m dobnet_trl.plotting results/large\n"
        "  python -m dobnet_trl.plotting --runs outputs/2026-12-15/10-00-00 --out curves.png\n"
        "  python -m dobnet_trl.plotting --runs multirun/learned_methods/2026-12-15_10-00-00 --out sweep.png "
        "--table-out sweep.md\n"
        "Curves come from the episode rewards that logger=csv (or logger=tensorboard) logs where a run has\n"
        "them, else from its checkpoints (one point per train.checkpoint_every_frames).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, nargs="?", help="a results folder, e.g. results/large")
    parser.add_argument("--runs", type=Path, nargs="+", metavar="DIR",
                        help="run folders or sweep folders (every run folder under them): prints the aggregated "
                        "table (one row per method and disturbance, median over seeds with min to max)")
    parser.add_argument("--out", type=Path, metavar="FILE.png", help="with --runs: draw the learning curves here")
    parser.add_argument("--table-out", type=Path, metavar="FILE.md", help="with --runs: also write the table here")
    parser.add_argument("--force", action="store_true", help="replace an existing --out / --table-out")
    args = parser.parse_args(argv)
    if (args.folder is None) == (args.runs is None):
        parser.error("give either a results FOLDER or --runs DIR [DIR ...]")
    if args.runs is None and (args.out or args.table_out):
        parser.error("--out and --table-out go with --runs")
    try:
        if args.runs is None:
            print(results_folder_table(args.folder))
            return 0
        return _runs_command(args)
    except (OSError, ValueError, KeyError) as err:
        print(f"dobnet_trl.plotting: error: {err}", file=sys.stderr)
        return 2


def _runs_command(args) -> int:
    outputs = [p for p in (args.out, args.table_out) if p is not None]
    if args.out is not None and args.out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"--out {args.out}: a .png, .pdf or .svg file")
    for p in outputs:  # before reading anything: a refusal after minutes of loading helps nobody
        if p.exists() and not args.force:
            raise FileExistsError(f"{p} exists: choose another name, or add --force to replace it")
        files.check_writable_folder(p.parent, str(p))
    runs = read_runs(list(args.runs))
    table = runs_table(runs)
    print(f"{len(runs)} run(s) under {', '.join(map(str, args.runs))}:\n{table}")
    if args.table_out is not None:
        files.write_atomic(args.table_out, files.text_writer(table + "\n"))
        print(f"table -> {args.table_out}")
    if args.out is not None:
        sources = sorted({r.curve_source for r in runs if r.kind == "learned"})
        fmt = args.out.suffix.lower().lstrip(".")  # the staging name NAME.tmpPID has no suffix to go by
        files.write_atomic(args.out, lambda tmp: run_curves(runs, tmp, fmt=fmt))
        print(f"curves ({', '.join(sources) or 'none'}) -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
