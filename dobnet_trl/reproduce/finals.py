"""The finished seeds: verified (frames, training record, the marker a dry run reads), adopted from elsewhere
(a checkpoint that is exactly the run the reproduction would train), and shipped (the chosen seed to
pretrained/{method}-{scenario}.pt, every final to pretrained/seeds/, the record to training.json)."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from dobnet_trl.reproduce.common import (MARKER, PATHS, RECIPES, TRAIN_BASE, Group, group_dir, rel, results_dir,
                                         seed_file)
from dobnet_trl.reproduce.plan import locate


def verify_finals(groups: list[Group], args: argparse.Namespace) -> dict[tuple[str, str], dict[int, dict]]:
    """Each seed's final checkpoint with its training record (frames, reward, recipe), markers written; a
    final.pt short of the frames asked for is left out (resumed next time)."""
    from dobnet_trl import files
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.evaluation.reproduction import recipe_signature, training_distance

    finals: dict[tuple[str, str], dict[int, dict]] = {}
    adopted = read_adopted(results_dir(args, groups))
    for g in groups:
        gdir = group_dir(args, g.method, g.scenario, g.num_envs)
        for seed in args.seeds:
            st = locate(gdir, seed, args.frames)
            if st.final is None or not st.final.is_file():
                continue
            state = load_checkpoint(st.final)
            frames = int(state["frames"])
            if frames < args.frames:
                continue
            reward = state.get("reward_mean")
            history = (state.get("warm_start") or {}).get("history") or [{}]
            seconds = (state.get("warm_start") or {}).get("seconds")
            learners = int((state.get("warm_start") or {}).get("learners", 1))
            record = {"seed": seed, "frames": frames, "reward": None if reward is None else float(reward),
                      "clone_loss": history[-1].get("loss"),
                      "training_distance": training_distance(state.get("warm_start")),
                      # the DAgger stage's wall-clock as the run measured it: what calibrates the estimate; K
                      # clones in one process share its wall-clock, 1/K each (so the compute table's sum holds)
                      "dagger_seconds": None if seconds is None else round(float(seconds) / learners, 1),
                      "dagger_learners": learners,
                      "recipe": recipe_signature(state["cfg"], frames, state.get("warm_start")),
                      "checkpoint": str(st.final)}
            if rel(st.final) in adopted:
                record["adopted_from"] = adopted[rel(st.final)]["from"]
            if st.checkpoint is None and not (st.folder / MARKER).is_file():
                files.write_atomic(st.folder / MARKER, files.json_writer({"frames": frames, "reward": record["reward"]}))
            finals.setdefault((g.method, g.scenario), {})[seed] = record
    return finals


ADOPTED = "adopted.json"  # results/reproduce/<tag>/: committed seed file -> where it was adopted from
# Config keys that change nothing a checkpoint holds (display, logging, run-folder bookkeeping): adoption ignores them
NON_BEHAVIOURAL = {"logger", "threads", "train.progress_bar", "train.log_every_updates", "train.run_dir",
                   "train.resume", "train.overwrite", "train.checkpoint_every_frames"}


def read_adopted(out_root: Path) -> dict[str, dict]:
    path = out_root / ADOPTED
    return json.loads(path.read_text()) if path.is_file() else {}


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}
    return {prefix[:-1]: tree}


def adoption_mismatches(state: dict, expected: dict, frames: int) -> list[str]:
    """Why a checkpoint is not the final of the run this reproduction would train (empty: it is).

    Every config key must equal the reproduction's (resolved), except the ones that change nothing trained
    (NON_BEHAVIOURAL) and train.total_frames: for the clone recipe (0 RL frames) the checkpoint may have run up to
    train.warm_start_critic_updates critic-only updates after the clone (the study's clones ran one), which leave the
    actor, i.e. the policy that is evaluated and shipped, the clone's; an RL recipe's checkpoint must hold exactly
    `frames` frames."""
    from dobnet_trl.training.resume import ABSENT_MEANS  # a key newer than the checkpoint: what its run did without it

    got, want = {**ABSENT_MEANS, **_flat(state["cfg"])}, _flat(expected)
    skip = NON_BEHAVIOURAL | {"train.total_frames"}
    reasons = [f"{k}: {got.get(k, '<absent>')!r} (reproduction: {want.get(k, '<absent>')!r})"
               for k in sorted(set(got) | set(want)) if k not in skip and k.split(".")[0] not in ("hydra",)
               and not any(k.startswith(n + ".") for n in NON_BEHAVIOURAL) and got.get(k) != want.get(k)]
    held = int(state["frames"])
    if frames == 0:
        t = expected["train"]
        critic_only = int(t["warm_start_critic_updates"]) * int(expected["env"]["num_envs"]) * int(t["frames_per_env"])
        if not t.get("warm_start"):
            reasons.append("the recipe has no warm start: only a clone (0 RL frames) can be adopted this way")
        elif held > critic_only:
            reasons.append(f"{held:,} RL frames after the clone: more than the {critic_only:,} of the critic-only "
                           "updates, so the actor is no longer the clone's")
    elif held != frames:
        reasons.append(f"{held:,} frames (reproduction: {frames:,})")
    return reasons


def adopt(paths: list[Path], args: argparse.Namespace) -> None:
    """Take finished checkpoints trained elsewhere (e.g. scripts/study.py's clones) as this reproduction's seeds:
    each must be exactly the run the reproduction would train (adoption_mismatches); it is copied to its committed
    seed file (pretrained/seeds/, as ship names it) and recorded in results/reproduce/<tag>/adopted.json. Refused
    with the reasons otherwise; an existing different seed file is never replaced."""
    from omegaconf import OmegaConf

    from dobnet_trl import files
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.config import compose

    recipe = RECIPES[args.recipe]
    errors, todo = [], []
    for path in paths:
        state = load_checkpoint(path)
        cfg = state["cfg"]
        method, scenario, seed = cfg["method"]["name"], cfg["disturbance"]["name"], int(cfg["seed"])
        where = f"--adopt {path} ({method}-{scenario} s{seed})"
        if method not in args.methods or scenario not in args.scenarios or seed not in args.seeds:
            errors.append(f"{where}: not among this invocation's --methods / --scenarios / --seeds")
            continue
        expected = OmegaConf.to_container(compose(
            [f"+method={method}", f"disturbance={scenario}", *recipe, *TRAIN_BASE,
             *([f"env.num_envs={args.envs}"] if args.envs else []), f"train.total_frames={args.frames}",
             f"seed={seed}"]), resolve=True)
        if reasons := adoption_mismatches(state, expected, args.frames):
            errors.append(f"{where}: not the reproduction's run: " + "; ".join(reasons))
            continue
        group = group_dir(args, method, scenario, int(expected["env"]["num_envs"]))
        dst = seed_file(group, seed)
        if dst.is_file() and dst.read_bytes() != Path(path).read_bytes():
            errors.append(f"{where}: {rel(dst)} exists and differs (delete it first to adopt)")
            continue
        todo.append((Path(path), dst, group, int(state["frames"])))
    if errors:
        raise SystemExit("reproduce.py: nothing adopted:\n  " + "\n  ".join(errors))
    for src, dst, group, frames in todo:
        out_root = PATHS.results / group.parent.name
        record = read_adopted(out_root)
        record[rel(dst)] = {"from": rel(src), "frames": frames}
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.is_file():
            files.write_atomic(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))
        out_root.mkdir(parents=True, exist_ok=True)
        files.write_atomic(out_root / ADOPTED, files.json_writer(record))
        print(f"[reproduce] adopted {rel(src)} -> {rel(dst)}", flush=True)


def ship(finals: dict[tuple[str, str], dict[int, dict]], args: argparse.Namespace, out_root: Path) -> list[str]:
    """pretrained/{method}-{scenario}.pt: the seed with the best training return (a clone without RL: the lowest
    final cloning loss); pretrained/seeds/: every final.
    Returns the shipped files left alone because they differ (without --replace-shipped)."""
    from dobnet_trl import files
    from dobnet_trl.evaluation.reproduction import select_seed

    kept = []
    # training.json keeps the groups this invocation did not see (`--methods a2c` must not drop hwa2c_x's record)
    selection = json.loads((out_root / "training.json").read_text()) if (out_root / "training.json").is_file() else {}
    recipe_tag = out_root.name
    for (method, scenario), found in sorted(finals.items()):
        # seeds recorded earlier and not seen now (`--seeds 0`) stay in, while their committed file exists
        earlier = selection.get(scenario, {}).get(method, {}).get("seeds", [])
        seeds = {int(r["seed"]): {**r, "checkpoint": str(PATHS.root / r["checkpoint"])} for r in earlier
                 if int(r["seed"]) not in found and (PATHS.root / r["checkpoint"]).is_file()}
        seeds = dict(sorted({**seeds, **found}.items()))
        chosen, by = select_seed(seeds)
        committed = {s: seed_file(PATHS.runs / recipe_tag / f"{method}-{scenario}", s) for s in seeds}
        # the record names the committed seed file (what a clone of the repository can load), not the run folder
        selection.setdefault(scenario, {})[method] = {
            "chosen_seed": chosen, "by": by,
            "seeds": [{**r, "checkpoint": rel(committed[s])} for s, r in seeds.items()]}
        copies = [(Path(seeds[chosen]["checkpoint"]), PATHS.pretrained / f"{method}-{scenario}.pt")]
        copies += [(Path(r["checkpoint"]), committed[s]) for s, r in seeds.items()]
        for src, dst in copies:
            if dst.is_file() and dst.read_bytes() == src.read_bytes():
                continue
            if dst.is_file() and not args.replace_shipped:
                kept.append(rel(dst))
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            files.write_atomic(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))
            print(f"[reproduce] shipped {rel(src)} -> {rel(dst)}")
    out_root.mkdir(parents=True, exist_ok=True)
    files.write_atomic(out_root / "training.json", files.json_writer(selection))
    return kept
