"""What a resume continues from: the checkpoint (or a population's K checkpoints) train.resume names, loaded and
checked, and the config the resumed run runs with (the checkpoint's, refusing conflicting overrides)."""

from __future__ import annotations

import copy
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from dobnet_trl.checkpoints import (CHECKPOINT_GLOB, LEARNER_DIR, WARM_START_PROGRESS, CheckpointError,
                                    TrainingError, latest_checkpoint, load_checkpoint, run_checkpoints)
from dobnet_trl.config import compose, flatten

# Keys a resumed run may change: they extend the run or change how it is logged, checkpointed or threaded, not
# what it computes. Any other key given on the command line with a value unlike the checkpoint's is refused.
RESUME_MAY_CHANGE = ("train.total_frames", "train.resume", "train.run_dir", "train.overwrite", "train.progress_bar",
                     "train.log_every_updates", "train.checkpoint_every_frames", "train.video", "logger", "threads")


def warm_start_continuation(cfg: DictConfig) -> DictConfig | None:
    """train.resume=DIR where DIR is a run stopped inside its DAgger warm start: no checkpoint yet, its saved
    DAgger state (WARM_START_PROGRESS) and its recorded config (DIR/.hydra/config.yaml). The run to continue is
    that config in DIR, with the keys a resume may change (conflicting overrides refused, as for a checkpoint);
    the warm start then goes on from its saved state. None for any other train.resume."""
    resume = cfg.train.get("resume")
    folder = Path(str(resume)) if resume else None
    if folder is None or not folder.is_dir() or not (folder / WARM_START_PROGRESS).is_file():
        return None
    learner_dirs = sorted(folder.glob(LEARNER_DIR.format("*")))
    if run_checkpoints(folder) or any(run_checkpoints(d) for d in learner_dirs):
        return None  # a checkpoint to resume from: the ordinary resume
    recorded = folder / ".hydra" / "config.yaml"  # the command line's record; the saved state holds it too
    if recorded.is_file():
        stored = OmegaConf.to_container(OmegaConf.load(recorded), resolve=True)
    else:
        recorded = folder / WARM_START_PROGRESS
        stored = load_checkpoint(recorded).get("cfg")
        if not isinstance(stored, dict):
            raise TrainingError(f"train.resume={folder}: its warm start's saved state records no config (an older "
                                f"file): continue it with its original command and hydra.run.dir={folder}")
    if stored.get("method", {}).get("name") != cfg.method.name:
        raise TrainingError(f"train.resume={folder} is a run of method {stored.get('method', {}).get('name')!r}, "
                            f"not {cfg.method.name!r}")
    resumed = resume_config(cfg, {"cfg": stored}, recorded)
    resumed.train.resume = None  # not a checkpoint: the warm start continues from its saved state, in its folder
    resumed.train.run_dir = str(folder)
    return resumed


def load_resume(cfg: DictConfig) -> tuple[dict | None, Path | None]:
    """The checkpoint train.resume names (a .pt, or a run folder: its final.pt, else its latest checkpoint)."""
    if not cfg.train.get("resume"):
        return None, None
    path = Path(cfg.train.resume)
    if not path.exists():
        raise TrainingError(f"train.resume={path}: no such file or folder (name a run folder or a checkpoint .pt)")
    if path.is_dir():
        try:
            path = latest_checkpoint(path)
        except FileNotFoundError:
            raise TrainingError(
                f"train.resume={path}: the folder holds no checkpoint (final.pt or {CHECKPOINT_GLOB}), so there is "
                "nothing to resume: a run stopped before its first checkpoint (train.checkpoint_every_frames) "
                f"starts again from frame 0 with the same command and hydra.run.dir={path}") from None
    state = load_checkpoint(path)
    if state.get("method") != cfg.method.name:
        raise TrainingError(f"train.resume checkpoint {path} is for method {state.get('method')!r}, "
                            f"not {cfg.method.name!r}")
    if not isinstance(state.get("cfg"), dict):
        raise CheckpointError(f"checkpoint {path} holds no training config: it cannot be resumed")
    return state, path


def under(key: str, prefixes) -> bool:
    """key is one of `prefixes` or below one of them (train.lr under train)."""
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def _given_keys(cfg: DictConfig) -> set[str]:
    """The keys this invocation sets: those named on a hydra command line (a group name stands for its whole
    section) plus those whose value differs from the defaults of the method (train(compose([...])) from Python,
    and presets, which set keys under other names)."""
    given: set[str] = set()
    try:
        from hydra.core.hydra_config import HydraConfig

        given.update(str(o).lstrip("+~").split("=", 1)[0] for o in HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        pass
    defaults = flatten(OmegaConf.to_container(compose([f"+method={cfg.method.name}"]), resolve=True))
    missing = object()
    given.update(k for k, v in flatten(OmegaConf.to_container(cfg, resolve=True)).items()
                 if defaults.get(k, missing) != v)
    return given


def _drop(tree: dict, dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    for part in parents:
        tree = tree.get(part)
        if not isinstance(tree, dict):
            return
    tree.pop(leaf, None)


def _overlay(base: dict, top: dict) -> dict:
    """top over base, recursively; a config-group section whose name differs is taken whole from top (another
    group option has other keys)."""
    out = dict(base)
    for key, value in top.items():
        below = base.get(key)
        if isinstance(value, dict) and isinstance(below, dict) and value.get("name") == below.get("name"):
            out[key] = _overlay(below, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resume_config(cfg: DictConfig, state: dict, path: Path | str = "the checkpoint") -> DictConfig:
    """The config a resumed run runs with: the checkpoint's, with the RESUME_MAY_CHANGE keys this invocation
    gives, and today's defaults for keys newer than the checkpoint. A key outside RESUME_MAY_CHANGE given with a
    value unlike the checkpoint's is refused (TrainingError listing them): silently keeping it would make the
    recorded config lie (an optimizer state restored with the old lr), and taking it would make a different run."""
    stored = state["cfg"]
    current = OmegaConf.to_container(cfg, resolve=True)
    given = _given_keys(cfg)
    old, new = flatten(stored), flatten(current)
    conflicts = [k for k in new if k in old and new[k] != old[k] and under(k, given)
                 and not under(k, RESUME_MAY_CHANGE)]
    if conflicts:
        # A changed group option (disturbance=small) differs in many keys: name the option, not each key.
        groups = {k[: -len(".name")] for k in conflicts if k.endswith(".name")}
        shown = [f"{k[: -len('.name')]}={new[k]} (checkpoint: {old[k]})" if k.endswith(".name") and k[:-5] in groups
                 else f"{k}={new[k]} (checkpoint: {old[k]})"
                 for k in conflicts if k.endswith(".name") or not under(k, groups)]
        raise TrainingError(
            f"train.resume={cfg.train.resume}: these overrides conflict with the config of {path}: "
            f"{', '.join(shown)}. A resumed run keeps its checkpoint's config: drop them (the run continues with "
            f"the checkpoint's values) or start a new run. Keys that may change on resume: "
            f"{', '.join(RESUME_MAY_CHANGE)}.")
    kept = copy.deepcopy(stored)
    for key in RESUME_MAY_CHANGE:
        if any(under(g, [key]) for g in given):
            _drop(kept, key)  # given now: this invocation's value
    resumed = OmegaConf.create(_overlay(current, kept))
    for key, meaning in ABSENT_MEANS.items():  # a key newer than the checkpoint: what its run did without it
        if key not in old and not under(key, given):
            OmegaConf.update(resumed, key, meaning, force_add=True)
    return resumed


# Training options newer than some checkpoints: a checkpoint without the key trained without the option, so its
# resume goes on without it (should a default ever switch one on, it would otherwise change the run silently).
ABSENT_MEANS = {"train.distance_reward": 0.0, "train.disturbance_bias": 0.0, "train.aux_disturbance_coeff": 0.0,
                "train.normalize_return": False, "train.desired_kl": None, "train.warm_start_critic": False,
                "train.anchor_coeff": 0.0, "train.anchor_teacher": None,
                "train.precision_reward": 0.0, "train.warm_start_from_log_std": None}


def population_resume_paths(resume) -> list[Path] | None:
    """The K learner checkpoints a train.resume names, when it names a population: a list of checkpoint files
    (learner k resumes from the k-th), or a population's run folder (learner_0/ ... learner_{K-1}/ inside it, no
    checkpoint of its own): each learner's checkpoint of the latest frame count that all learners reached
    (after a kill during the K writes, the folders' latest files can differ). None: an ordinary resume."""
    if not resume:
        return None
    if OmegaConf.is_list(resume) or isinstance(resume, (list, tuple)):
        return [Path(str(p)) for p in resume]
    folder = Path(str(resume))
    if not folder.is_dir() or run_checkpoints(folder) or not (folder / LEARNER_DIR.format(0)).is_dir():
        return None
    dirs = []
    while (folder / LEARNER_DIR.format(len(dirs))).is_dir():
        dirs.append(folder / LEARNER_DIR.format(len(dirs)))
    names = [{p.name for p in run_checkpoints(d)} for d in dirs]
    common = set.intersection(*names)
    if not common:
        raise TrainingError(f"train.resume={folder}: its learner folders hold no checkpoint of the same name "
                            f"({', '.join(f'{d.name}: {len(n)} checkpoints' for d, n in zip(dirs, names))}); "
                            "name the K checkpoints to resume as train.resume=[PATH_0,PATH_1,...]")
    latest = next(p.name for p in reversed(run_checkpoints(dirs[0])) if p.name in common)  # final.pt sorts last
    return [d / latest for d in dirs]


def load_population_resume(cfg) -> tuple[dict | None, list[Path]]:
    """The population train.resume names (population_resume_paths): its K checkpoints, loaded and checked to be
    one run's learners at one point, as {"cfg": the population's config, "frames", "learners": the states,
    "paths", "exact"}. They must hold cfg.method, equal frames and updates, and configs that differ in the seed
    and the learning rate only. "exact": they are one population's checkpoints in their order, with the shared
    env's RNG state, so the resumed run continues it (at an episode boundary: equal to an uninterrupted run)."""
    paths = population_resume_paths(cfg.train.get("resume"))
    if paths is None and cfg.train.get("resume"):
        # once ignored: a fresh population with the defaults started in a new folder, the resume silently dropped
        raise TrainingError(
            f"train.resume={cfg.train.resume} is a one-learner run (not a population's folder with learner_0/ ... "
            f"inside, nor a list of one checkpoint per learner), but train.learners={cfg.train.learners}: resume "
            "it without train.learners, or start K learners from its actor with "
            f"train.warm_start_from={cfg.train.resume} (a new run)")
    if paths is None:
        return None, []
    if len(paths) < 2:
        raise TrainingError(f"train.resume={[str(p) for p in paths]} names one checkpoint: resume a single run "
                            "with train.resume=PATH (a population needs one checkpoint per learner)")
    states = [load_checkpoint(p) for p in paths]
    for path, state in zip(paths, states):
        if state.get("method") != cfg.method.name:
            raise TrainingError(f"train.resume checkpoint {path} is for method {state.get('method')!r}, "
                                f"not {cfg.method.name!r}")
        if not isinstance(state.get("cfg"), dict):
            raise CheckpointError(f"checkpoint {path} holds no training config: it cannot be resumed")

    def behaviour(state: dict) -> dict:
        flat = flatten(state["cfg"])
        return {k: v for k, v in flat.items() if k not in ("seed", "train.lr", "train.learners_seeds")
                and not under(k, RESUME_MAY_CHANGE)}

    reference = behaviour(states[0])
    for path, state in zip(paths[1:], states[1:]):
        other = behaviour(state)
        differ = sorted(k for k in reference.keys() | other.keys() if reference.get(k) != other.get(k))
        if differ:
            shown = ", ".join(f"{k}: {other.get(k)!r} ({paths[0].name}: {reference.get(k)!r})" for k in differ[:8])
            raise TrainingError(f"train.resume: {path} is not a learner of the same run as {paths[0]}: its config "
                                f"differs in {shown}{' ...' if len(differ) > 8 else ''} (learners may differ in "
                                "their seed and learning rate only)")
    points = [(int(s["frames"]), int(s["updates"])) for s in states]
    if len(set(points)) != 1:
        shown = ", ".join(f"{p} ({f:,} frames, {u} updates)" for p, (f, u) in zip(paths, points))
        raise TrainingError(f"train.resume: the learners' checkpoints are at different points ({shown}); a "
                            "population resumes its learners from one point: pick checkpoints of equal frames")

    seeds = [int(s["cfg"]["seed"]) for s in states]
    if len(set(seeds)) != len(seeds):
        raise TrainingError(f"train.resume: the checkpoints' seeds repeat ({seeds}): the learners would be copies")
    lrs = [float(s["cfg"]["train"]["lr"]) for s in states]
    records = [s.get("population") or {} for s in states]
    exact = (all(r.get("learner") == k and r.get("seeds") == seeds and r.get("learners") == len(states)
                 for k, r in enumerate(records)) and records[0].get("env_rng") is not None)
    pop_cfg = copy.deepcopy(states[0]["cfg"])
    pop_cfg["seed"] = int(records[0].get("seed", seeds[0])) if exact else seeds[0]
    pop_cfg["train"].update(learners=len(states), learners_seeds=seeds, lr=lrs[0] if len(set(lrs)) == 1 else lrs)
    return ({"cfg": pop_cfg, "frames": points[0][0], "learners": states, "paths": paths, "exact": exact}, paths)
