"""Frames/s of K learners in one process (dobnet_trl/training/population.py) against one ordinary learner, side by side in
one run (issue 15's targets): collection + update per batch, the default recipe (conf/config.yaml train:, PPO).

    python -m benchmarks.population                # from the repository root. dobnet_n64: 1 x 16 vs K x 16
                                                   # (K = 1, 4, 8, 16) and 1 x 256; then 1 x 1024 vs 4 x 256
    python -m benchmarks.population --ks 4 8 --large none --seconds 6

Each group's variants run interleaved rounds of whole updates (`benchmarks.learners.ProjectA2C` for the ordinary
learner: the training loop's own builders and `training.update.rl_update`; `training.population.Population` for K
learners), the
best round per variant counts; frames/s counts all K learners' frames. The clock is this process's CPU time by default (on
shared cores, the time other processes hold the core does not count; --clock wall for elapsed time). On a shared
machine only the ratios within one run mean anything: run the whole comparison in one go, one torch thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

from benchmarks.learners import PopulationBench, ProjectA2C
from benchmarks.timing import CLOCKS, interleaved_rounds


def run_group(cfg_for, variants: list[tuple[str, int, int]], seconds: float, repeats: int, warmup: int,
              clock=time.process_time, log=print) -> list[dict]:
    """variants: (name, K, envs per learner), K = 0 for the ordinary learner. Returns one row per variant."""
    built = {}
    for name, k, n in variants:
        cfg = cfg_for(n)
        built[name] = (ProjectA2C(cfg, n, seed=0) if k == 0 else PopulationBench(cfg, k, n), max(k, 1) * n
                       * int(cfg.train.frames_per_env))
    best, per_round = interleaved_rounds({name: v for name, (v, _) in built.items()}, seconds, repeats, warmup, clock)
    rows = []
    for name, k, n in variants:
        v, frames = built[name]
        v.close()
        rows.append({"variant": name, "learners": max(k, 1), "envs_per_learner": n, "ordinary": k == 0,
                     "frames_per_s": frames / best[name], "seconds_per_update": best[name],
                     "updates_per_round": per_round[name]})
    base = rows[0]["frames_per_s"]
    for row in rows:
        row["vs_first"] = row["frames_per_s"] / base
        log(f"| {row['variant']} | {row['learners'] * row['envs_per_learner']} | {row['frames_per_s'] / 1e3:,.2f} k "
            f"| {row['vs_first']:.2f}x | {row['seconds_per_update'] * 1e3:,.0f} ms x {row['updates_per_round']} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="dobnet_n64")
    parser.add_argument("--envs", type=int, default=16, help="envs per learner of the small-batch group")
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 4, 8, 16], help="population sizes")
    parser.add_argument("--large", default="4x256", help="KxN against one K*N learner, or none")
    parser.add_argument("--no-reference", dest="reference", action="store_false",
                        help="leave out the ordinary learner with max(ks) x envs vehicles")
    parser.add_argument("--seconds", type=float, default=8.0, help="timed seconds per variant (all rounds)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="process",
                        help="process: this process's CPU time (default; the other runs on shared cores do not count), "
                             "wall: elapsed time")
    parser.add_argument("--json", default=None, help="also write the rows here")
    parser.add_argument("overrides", nargs="*", help="config overrides (key=value)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    from dobnet_trl.config import compose

    def cfg_for(n: int):
        return compose([f"+method={args.method}", f"env.num_envs={n}", "logger=none", *args.overrides])

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {args.method}, {' '.join(args.overrides) or 'default recipe'}; {args.clock} clock, torch threads 1; "
          f"load average {load:.2f} on {os.cpu_count()} cores at the start")
    print("| variant | vehicles | frames/s | vs first row | update x per round |")
    print("|---|---|---|---|---|")
    small = [(f"1 learner x {args.envs} (ordinary)", 0, args.envs)]
    small += [(f"{k} learner{'s' if k > 1 else ''} x {args.envs}", k, args.envs) for k in args.ks]
    if args.reference and max(args.ks) > 1:
        # the arithmetic's own scaling: one ordinary learner with as many vehicles as the largest population
        vehicles = max(args.ks) * args.envs
        small.append((f"1 learner x {vehicles} (ordinary, reference)", 0, vehicles))
    rows = run_group(cfg_for, small, args.seconds, args.repeats, args.warmup, CLOCKS[args.clock])
    if args.large != "none":
        k, n = (int(x) for x in args.large.split("x"))
        rows += run_group(cfg_for, [(f"1 learner x {k * n} (ordinary)", 0, k * n), (f"{k} learners x {n}", k, n)],
                          args.seconds, args.repeats, args.warmup, CLOCKS[args.clock])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# load average {load:.2f} at the end")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
