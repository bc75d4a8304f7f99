"""The model-zoo table (docs/guide/model-zoo.md): every shipped checkpoint under pretrained/, described from the config
stored in it, with its evaluated score where a results JSON belongs to it and the command that trains it today.

    python scripts/model_zoo.py                         # print the page
    python scripts/model_zoo.py --out docs/guide/model-zoo.md --force   # regenerate it
    python scripts/model_zoo.py --check docs/guide/model-zoo.md          # exit 1 if the page is stale

The command is derived, not recorded: the stored config is compared with today's defaults for the method, with
and without each preset, and the closest base plus the keys that differ make the command. Which results JSON
scores a checkpoint, in this order: one whose `checkpoint_sha256` is the file's; for pretrained/{method}-{scenario}.pt
a results/<scenario>/{method}.json (and results/collected/ for the large models) that records no checkpoint,
which compare wrote from that default path; for pretrained/seeds/ the study's evaluation of the same seed, arm and
frames (results/study/evals/); for pretrained/budget-8M/, results/large-8M/ (compare with that checkpoint_dir).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import re
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
PAGE = Path("docs") / "guide" / "model-zoo.md"  # where the page lives: its links to repository files climb out of it
TO_REPO = "../" * (len(PAGE.parts) - 1)

# Keys that say where and how a run was watched, not what it trained.
NOT_TRAINING = ("train.resume", "train.run_dir", "train.overwrite", "train.progress_bar", "train.log_every_updates",
                "train.checkpoint_every_frames", "logger", "threads")
PRESETS = (None, "distill", "ppo", "a2c", "paper", "warm_mpc")
STUDY_ARM = "ppo_privileged_stable"  # the study's arm of preset=ppo, the default recipe before the warm start
# pretrained/seeds/{method}-{scenario}-s{seed}-{tag}.pt: the study arm a tag names (no tag: STUDY_ARM)
TAG_ARMS = {"warm_mpc": "warm_mpc_finetune"}
_NAME = re.compile(r"(?P<method>[a-z0-9_]+)-(?P<scenario>small|large)(?:-s(?P<seed>\d+))?(?:-(?P<tag>\w+))?\.pt")


def _flatten(tree: dict) -> dict[str, Any]:
    """Dotted keys -> values, as the resume check compares configs (one flattening for both)."""
    from dobnet_trl.config import flatten as flatten_config

    return flatten_config(tree)


def _literal(value: Any) -> str:
    """A value as a hydra override writes it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_literal(v) for v in value) + "]"
    return str(value)


def _training(key: str) -> bool:
    return not any(key == k or key.startswith(k + ".") for k in NOT_TRAINING)


@functools.lru_cache(maxsize=None)
def _base(method: str, scenario: str, preset: str | None) -> dict[str, Any]:
    from omegaconf import OmegaConf

    from dobnet_trl.config import compose

    cfg = compose([f"+method={method}", f"disturbance={scenario}"] + ([f"preset={preset}"] if preset else []))
    return {k: v for k, v in _flatten(OmegaConf.to_container(cfg, resolve=True)).items() if _training(k)}


def as_one_run(stored: dict, warm_start: dict | None) -> dict:
    """A run fine-tuned from a clone (train.warm_start_from) as the one run that makes the clone and fine-tunes it:
    the clone's teacher, rounds and polish epochs (its warm-start record) instead of the local path. The other warm-start keys
    are the stored ones (the clone's run had the same values: tests/test_warm_start.py ties the arms to them)."""
    train = stored.get("train", {})
    if not train.get("warm_start_from") or not warm_start or "teacher" not in warm_start:
        return stored
    train = {**train, "warm_start_from": None, "warm_start": warm_start["teacher"],
             "warm_start_rounds": int(warm_start["rounds"])}
    if "polish_epochs" in warm_start:  # recorded since the polish exists (before it: none, as the key's 0)
        train["warm_start_polish_epochs"] = int(warm_start["polish_epochs"])
    return {**stored, "train": train}


def derive_command(stored: dict) -> tuple[str, str | None, list[str]]:
    """(command, preset, keys the checkpoint predates): the closest of today's bases plus the differing keys."""
    from dobnet_trl.training.resume import ABSENT_MEANS

    method, scenario = stored["method"]["name"], stored["disturbance"]["name"]
    flat = {k: v for k, v in _flatten(stored).items() if _training(k)}
    # an option newer than the checkpoint whose default is on: the run trained without it (training.resume.resume_config)
    flat.update({k: v for k, v in ABSENT_MEANS.items() if k not in flat})
    best = None
    for preset in PRESETS:
        base = _base(method, scenario, preset)
        diff = {k: v for k, v in flat.items() if k in base and base[k] != v and k != "seed"}
        if best is None or len(diff) < len(best[1]):
            # a key the checkpoint predates whose value today is null is an option left off: not worth a note
            best = (preset, diff, sorted(k for k in base if k not in flat and base[k] is not None), base)
    preset, diff, predates, base = best
    parts = [f"+method={method}", f"disturbance={scenario}"] + ([f"preset={preset}"] if preset else [])
    parts += [f"{k}={_literal(v)}" for k, v in sorted(diff.items())] + [f"seed={stored.get('seed', 0)}"]
    return "python -m dobnet_trl.train " + " ".join(parts), preset, predates


def _load_results(results: Path) -> dict[Path, dict]:
    found = {}
    for path in sorted(results.rglob("*.json")):
        try:
            content = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(content, dict):
            found[path] = content
    return found


def _score(content: dict) -> float | None:
    try:
        return float(content["distance"]["steps_101_200"]["median"])
    except (KeyError, TypeError, ValueError):
        return None


def scores(ckpt: Path, state: dict, sha: str, results: dict[Path, dict], root: Path) -> list[tuple[str, float, str, str]]:
    """(scenario, median distance 101-200, results file, how it was matched) for this checkpoint."""
    rel = ckpt.relative_to(root / "pretrained")
    method = state["cfg"]["method"]["name"]
    out = []
    for path, content in results.items():
        if content.get("checkpoint_sha256") == sha and _score(content) is not None:
            out.append((content.get("disturbance", "?"), _score(content), path, "sha256"))
    if out:
        return [(s, v, str(p.relative_to(root)), how) for s, v, p, how in out]
    match = _NAME.fullmatch(rel.name)
    if match and len(rel.parts) == 1:  # pretrained/{method}-{scenario}.pt: compare's default checkpoint
        scenario = match["scenario"]
        for folder in [scenario] + (["collected"] if scenario == "large" else []):
            path = root / "results" / folder / f"{method}.json"
            content = results.get(path)
            if content and content.get("method") == method and "checkpoint" not in content and _score(content):
                out.append((folder, _score(content), path, "default path"))
    elif match and rel.parts[0] == "seeds" and match["seed"] is not None:
        arm = TAG_ARMS.get(match["tag"], STUDY_ARM)
        for path in sorted((root / "results" / "study" / "evals").glob(f"{match['scenario']}-*/{arm}-s{match['seed']}.json")):
            final = results.get(path, {}).get("final.pt", {})
            if final.get("frames") == state["frames"] and "median_distance_101_200" in final:
                out.append((match["scenario"], float(final["median_distance_101_200"]), path,
                            "study: same seed and frames; median of per-episode medians"))
    elif match and rel.parts[0] == "budget-8M":
        path = root / "results" / "large-8M" / f"{method}.json"
        content = results.get(path)
        if content and content.get("method") == method and "checkpoint" not in content and _score(content):
            out.append(("large", _score(content), path, "budget-8M -> results/large-8M"))
    return [(s, v, str(p.relative_to(root)), how) for s, v, p, how in out]


def recipe_label(cfg: dict, state: dict) -> str:
    """How a checkpoint learned, in words (the method is the network; this is the recipe)."""
    algorithm = cfg["train"].get("algorithm")
    rl = "A2C*" if algorithm is None else algorithm.upper()  # None: trained before PPO existed, A2C only
    teacher = cfg["train"].get("warm_start")
    if state.get("warm_start") or teacher:
        clone = f"DAgger from {teacher}" if teacher else "DAgger"
        return f"{clone}, no RL" if int(state["frames"]) == 0 else f"{clone} + {rl}"
    if cfg["train"].get("warm_start_from"):
        return f"{rl} fine-tuned"
    return rl


def build(root: Path = REPO) -> str:
    from dobnet_trl.checkpoints import load_checkpoint  # the one checkpoint helper this script uses

    results = _load_results(root / "results")
    rows = []
    for ckpt in sorted((root / "pretrained").rglob("*.pt")):
        state = load_checkpoint(ckpt)
        cfg = state["cfg"]
        sha = hashlib.sha256(ckpt.read_bytes()).hexdigest()
        command, _, _ = derive_command(as_one_run(cfg, state.get("warm_start")))
        recipe = recipe_label(cfg, state)
        trained_on = cfg["disturbance"]["name"]
        found = sorted(scores(ckpt, state, sha, results, root), key=lambda f: (f[0] != trained_on, f[2]))
        score = "; ".join(f"{s} {v:.3f} m ([{p}]({TO_REPO}{p}), {how})" for s, v, p, how in found) or "-"
        rows.append("| " + " | ".join([
            f"`{ckpt.relative_to(root).as_posix()}`", cfg["method"]["name"], cfg["disturbance"]["name"],
            f"{int(state['frames']):,}", str(cfg["env"]["num_envs"]), str(cfg.get("seed", 0)), recipe, score,
            f"`{command}`"]) + " |")
    head = [
        "# Model zoo",
        "",
        "Every checkpoint shipped in `pretrained/`, generated by `python scripts/model_zoo.py --out "
        "docs/guide/model-zoo.md --force` from the config each checkpoint stores (do not edit by hand; "
        "`tests/test_model_zoo.py` fails when this page is stale).",
        "",
        "- **score**: the median distance to the target over steps 101-200 (100 episodes, `seed=1000`, "
        "deterministic policy), from the results file named; how the file was matched to the checkpoint: `sha256` "
        "(the JSON records this file's hash), `default path` (compare's default checkpoint for that results "
        "folder; the JSON predates hash recording), `study` (`scripts/study.py`'s evaluation of this seed on the same "
        "episodes; its statistic is the median over episodes of each episode's median, close to the pooled one), "
        "`budget-8M -> results/large-8M` (the README's pairing). `-`: no shipped results file can be tied to this "
        "file (`python -m dobnet_trl.evaluate +method=M checkpoint=FILE episodes=100 seed=1000 out=x.json` "
        "scores it; the README quotes its own runs for some).",
        "- **command**: today's `train` command that reproduces the stored config: the closest base (defaults, "
        "or a preset) plus the keys that differ. Keys introduced after a checkpoint was trained take the base's "
        "value, so retraining gives a close, not an identical, model. A model fine-tuned from a clone "
        "(`train.warm_start_from`) shows the one run that makes the clone and fine-tunes it (`preset=warm_mpc`; "
        "it was trained in two stages by `scripts/study.py`, see [warm-start.md](warm-start.md)); its frames are "
        "the RL frames, after the warm start's 384 k.",
        "- **method** is the network (`+method=`); **recipe** is how it learned: `DAgger, no RL` (a clone of the "
        "teacher named, no RL frames: the frames column is 0), `DAgger + PPO` (RL after the clone), `A2C` / `PPO` "
        "(RL from scratch, model-free), `... fine-tuned` (RL from another checkpoint, `train.warm_start_from`); "
        "`A2C*`: trained before `train.algorithm` existed (A2C was the only algorithm).",
        "- Watch one: `python -m dobnet_trl.replay +method=M checkpoint=FILE disturbance=S out=x.gif`; load one in "
        "Python: [python-api.md](python-api.md).",
        "",
        "| checkpoint | method | scenario | frames | envs | seed | recipe | score: median d 101-200 | command |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    # No list of the keys checkpoints predate: every new config key would change this page (it is in the
    # derive_command result for a script that wants it).
    return "\n".join(head + rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/model_zoo.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="write the page here (e.g. docs/guide/model-zoo.md)")
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    parser.add_argument("--check", type=Path, metavar="PAGE", help="exit 1 if PAGE differs from what would be written")
    args = parser.parse_args(argv)
    text = build()
    if args.check is not None:
        if not args.check.is_file() or args.check.read_text() != text:
            print(f"{args.check} is stale: python scripts/model_zoo.py --out {args.check} --force", file=sys.stderr)
            return 1
        print(f"{args.check} is up to date")
        return 0
    if args.out is None:
        print(text, end="")
        return 0
    if args.out.exists() and not args.force:
        print(f"{args.out} exists: add --force to replace it", file=sys.stderr)
        return 2
    from dobnet_trl import files

    files.write_atomic(args.out, files.text_writer(text))
    print(f"model zoo -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
