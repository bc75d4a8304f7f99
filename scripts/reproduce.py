"""The full reproduction (issue 16): every learned method x both training scenarios x 3 seeds with one recipe
(the default: the DAgger clone, no RL frames; the RL recipes at the paper's 50 M frames), evaluated on the
comparison's realisations, the seed chosen by training data shipped, tables, figures and the paper's claims one
by one.

    python scripts/reproduce.py --dry-run                 # the plan, what is done / missing, the estimated time
    python scripts/reproduce.py --jobs 2                  # train what is missing, evaluate, ship, report
    python scripts/reproduce.py --recipe warm_mpc --methods dobnet_n64 --seeds 0 1 --frames 5000000
    python scripts/reproduce.py --report-only             # tables, figures, docs/reproduction.md from what exists
    python scripts/reproduce.py --train-only --launcher submitit_slurm --hydra hydra.launcher.partition=cpu

Stages, each resumable: (1) train: a finished seed (final.pt with the frames asked for) is skipped, an interrupted one
resumed with train.resume, missing seeds of one method and scenario train as one population process
(train.learners=K, docs/guide/population.md) where the recipe allows it, else one process per seed; the training
processes run as hydra multiruns of dobnet_trl.train (dobnet_trl/reproduce/launch.py), `--jobs` at a time with the
joblib launcher, or on a cluster with `--launcher submitit_slurm` (docs/guide/reproducing.md); (2) evaluate every
final checkpoint (100 episodes, seed 1000, oracle ratio against results/<scenario>/trajopt.json; large-trained models
also on `collected`), reusing evaluations of the same checkpoint and realisations; (3) select per method and scenario
the seed with the best training return (a clone without RL frames: the lowest final cloning loss; never the
evaluation) and ship it to pretrained/{method}-{scenario}.pt, every final to pretrained/seeds/ (an existing different
file is kept unless --replace-shipped); (4) report: tables, figures and docs/reproduction.md.

Runs go to runs/reproduce/<tag>/ (not in git), results to results/reproduce/<tag>/; <tag> = recipe-frames-envs;
--output-root DIR puts runs/, results/, pretrained/ and docs/reproduction.md under DIR instead. The code:
dobnet_trl/reproduce/ (plan, estimate, launch, finals, evaluation, report).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout: this checkout's package

from dobnet_trl.reproduce import common  # noqa: E402
from dobnet_trl.reproduce.common import METHODS, RECIPE_FRAMES, RECIPES, SCENARIOS, SEEDS, results_dir  # noqa: E402
from dobnet_trl.reproduce.launch import LAUNCHERS  # noqa: E402
from dobnet_trl.reproduce.plan import common_overrides, launch_jobs, plan, print_plan  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=METHODS, metavar="M", help=f"default: {' '.join(METHODS)}")
    p.add_argument("--scenarios", nargs="+", default=SCENARIOS, metavar="S", help="training scenarios (small large)")
    p.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    p.add_argument("--frames", type=int, default=None,
                   help="RL frames per seed (default: the recipe's, RECIPE_FRAMES: 0 after the default recipe's "
                        "clone, the paper's 50 M for the RL recipes)")
    p.add_argument("--envs", type=int, default=None, help="env.num_envs per learner (default: the recipe's)")
    p.add_argument("--jobs", type=int, default=1, help="training processes at a time (one torch thread each): "
                   "the launcher's hydra.launcher.n_jobs (joblib) or array_parallelism (submitit)")
    p.add_argument("--launcher", default="joblib", choices=LAUNCHERS,
                   help="hydra's launcher of the training multiruns (default joblib: this machine; submitit_slurm: "
                        "a SLURM cluster, its options with --hydra)")
    p.add_argument("--hydra", nargs="+", default=[], metavar="KEY=VALUE",
                   help="more hydra.* overrides for the multiruns, e.g. hydra.launcher.partition=cpu "
                        "hydra.launcher.timeout_min=2880")
    p.add_argument("--one-process-per-seed", action="store_true",
                   help="train every missing seed in its own process (one job each, e.g. one SLURM job per seed) "
                        "instead of one population process per method and scenario")
    p.add_argument("--checkpoint-every", type=int, default=None, metavar="FRAMES",
                   help="train.checkpoint_every_frames of the runs (what an interruption loses; the config's default "
                        "otherwise; it changes nothing trained)")
    p.add_argument("--output-root", type=Path, default=None, metavar="DIR",
                   help="write runs/, results/, pretrained/ and docs/reproduction.md under DIR (default: this "
                        "checkout); the inputs (benches, the classical methods' evaluations) are the checkout's")
    p.add_argument("--recipe", default="default", help=f"one of {', '.join(RECIPES)} (RECIPES in "
                   "dobnet_trl/reproduce/common.py)")
    p.add_argument("--dry-run", action="store_true", help="print the plan, the estimate and the multirun commands; "
                   "write nothing")
    p.add_argument("--report-only", action="store_true", help="no training or evaluation: tables, figures, claims")
    p.add_argument("--no-train", action="store_true",
                   help="train nothing: evaluate, ship and report the seeds that are done (e.g. while the rest "
                        "trains elsewhere)")
    p.add_argument("--train-only", action="store_true",
                   help="train what is missing and stop (no evaluation, shipping or report: --no-train later)")
    p.add_argument("--adopt", nargs="+", type=Path, default=[], metavar="CKPT",
                   help="take these finished checkpoints (trained elsewhere with exactly this recipe, e.g. "
                        "scripts/study.py's clones) as seeds instead of training them; refused with the reasons "
                        "where a checkpoint differs from the run the reproduction would train")
    p.add_argument("--replace-shipped", action="store_true",
                   help="replace pretrained/ files that differ from the reproduction's (default: keep them)")
    args = p.parse_args(argv)
    errors = []
    if args.recipe not in RECIPES:
        errors.append(f"--recipe {args.recipe!r}: not one of {', '.join(RECIPES)}")
    if bad := [m for m in args.methods if m not in METHODS]:
        errors.append(f"--methods {' '.join(bad)}: not a learned method ({', '.join(METHODS)})")
    if bad := [s for s in args.scenarios if s not in SCENARIOS]:
        errors.append(f"--scenarios {' '.join(bad)}: train on {' or '.join(SCENARIOS)} (collected is evaluation only)")
    if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
        errors.append(f"--seeds {args.seeds}: distinct non-negative integers")
    for name in ("jobs", "envs", "checkpoint_every"):
        value = getattr(args, name)
        if value is not None and value < 1:
            errors.append(f"--{name.replace('_', '-')} {value}: must be at least 1")
    if args.frames is not None and args.frames < 0:
        errors.append(f"--frames {args.frames}: must be at least 0")
    if bad := [h for h in args.hydra if not h.lstrip("+~").startswith("hydra")]:
        errors.append(f"--hydra {' '.join(bad)}: hydra.* overrides only (a training key would change the recipe)")
    if args.dry_run and args.report_only:
        errors.append("--dry-run and --report-only: choose one")
    if args.no_train and (args.dry_run or args.report_only):
        errors.append("--no-train evaluates and ships: not with --dry-run or --report-only")
    if args.train_only and (args.dry_run or args.report_only or args.no_train):
        errors.append("--train-only trains: not with --dry-run, --report-only or --no-train")
    if args.adopt and (args.dry_run or args.report_only):
        errors.append("--adopt writes seed files: not with --dry-run or --report-only")
    if missing := [str(a) for a in args.adopt if not a.is_file()]:
        errors.append(f"--adopt {' '.join(missing)}: no such file")
    if errors:
        p.error("; ".join(errors))
    if args.frames is None and args.recipe in RECIPES:
        args.frames = RECIPE_FRAMES[args.recipe]
    args.methods = list(dict.fromkeys(args.methods))
    args.scenarios = list(dict.fromkeys(args.scenarios))
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.output_root is not None:
        common.PATHS.root = args.output_root.resolve()
    if args.adopt:
        from dobnet_trl.reproduce.finals import adopt

        adopt(args.adopt, args)
    groups = plan(args)
    print_plan(groups, args)
    from dobnet_trl.reproduce import launch

    jobs = launch_jobs(groups)
    if args.dry_run:
        print(f"[reproduce] launch: {len(jobs)} job(s) in hydra multiruns ({args.launcher}, {args.jobs} at a time):")
        for sweep in launch.sweeps(jobs):
            print("  " + launch.shown(launch.multirun_command(sweep, common_overrides(args), args.launcher,
                                                               args.jobs, args.hydra)))
        return 0
    failures = [] if args.report_only or args.no_train or not jobs else launch.run(
        jobs, common_overrides(args), args.launcher, args.jobs, args.hydra, tag="reproduce")
    if not (args.report_only or args.train_only):
        from dobnet_trl.reproduce.evaluation import evaluate_finals, evaluate_pushes
        from dobnet_trl.reproduce.finals import ship, verify_finals
        from dobnet_trl.reproduce.report import export_clone_curves, export_curves

        groups = plan(args)  # what the runs left: a failed task's seeds stay out of the tables
        finals = verify_finals(groups, args)
        out_root = results_dir(args, groups)
        evaluate_finals(finals, out_root)
        evaluate_pushes(finals, out_root)
        kept = ship(finals, args, out_root) if finals else []
        export_curves(finals, out_root)
        export_clone_curves(finals, out_root)
        if kept:
            print("[reproduce] kept (they differ; --replace-shipped replaces them): " + ", ".join(kept))
    if not args.train_only:
        from dobnet_trl.reproduce.report import report

        report(args, groups)
    ok = ("done", "final") if args.train_only else ("done",)  # trained only: a final.pt not verified yet counts
    missing = [f"{g.method}-{g.scenario} s{st.seed}" for g in plan(args) for st in g.seeds if st.status not in ok]
    if failures or missing:
        print("[reproduce] not complete: " + "; ".join(failures + [f"{len(missing)} seed run(s) unfinished"]))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
