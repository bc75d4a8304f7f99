"""The config checks that refuse a run before any folder or file exists (validate_config, check_overrides: with the
valid choices and a did-you-mean), and the population's (learner seeds, rates and options).

Types, unknown keys and the choices of the train and env sections are the schema's (dobnet_trl/schema.py: hydra
refuses them at composition, check_overrides words its refusal as one line); what is here is what a schema cannot
say: ranges with their reason, rules across keys, files that must exist, and train.lr (a number or a list)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from dobnet_trl import files, schema
from dobnet_trl.checkpoints import TrainingError
from dobnet_trl.config import (METHODS, check_composes, group_choices, method_kind, population_unsupported,
                               resolve_threads, unknown_method_message)
from dobnet_trl.envs.perturb import check_randomization
from dobnet_trl.envs.physics import check_vehicle_config

MAX_FRAMES = 1e13  # frames budgets above this are typos (1e30 once overflowed deep in the collector)


def validate_config(cfg: DictConfig) -> None:
    if "method" not in cfg or cfg.method is None:
        raise TrainingError(f"no method selected: pass +method=NAME with NAME one of: {', '.join(METHODS)}")
    if cfg.method.get("name") not in METHODS:
        raise TrainingError(unknown_method_message(cfg.method.get("name")))
    try:  # before any folder or file: a vehicle that cannot be simulated, or a bad randomisation, named by its key
        schema.check_types(cfg)  # a config not composed onto the schema (OmegaConf.create, a resumed run's record)
        schema.check_schema_choices(cfg)  # train.algorithm, train.warm_start, env.sim_dtype, ...
        check_vehicle_config(cfg.env)
        check_randomization(cfg.train.get("domain_randomization"))
    except ValueError as err:
        raise TrainingError(str(err)) from None
    for key in ("total_frames", "frames_per_env", "checkpoint_every_frames"):  # integers (the schema's)
        value = cfg.train.get(key)
        if value is not None and int(value) > MAX_FRAMES:
            raise TrainingError(f"train.{key} must be a whole number of frames up to {MAX_FRAMES:.0e} (about 50 "
                                f"years at 6,000 frames/s), got {value!r}")
    source = cfg.train.get("warm_start_from")
    if source and not Path(str(source)).exists():
        raise TrainingError(f"train.warm_start_from={source}: no such file or folder (name a checkpoint .pt or a "
                            "run folder)")
    start_std = cfg.train.get("warm_start_from_log_std")
    if start_std is not None:
        if not source and not cfg.train.get("resume"):
            raise TrainingError(f"train.warm_start_from_log_std={start_std}: sets the log std of the actor that "
                                "train.warm_start_from loads, and none is named (a fresh actor: method.init_log_std)")
        if not math.isfinite(float(start_std)):
            raise TrainingError(f"train.warm_start_from_log_std must be a finite log std, got {start_std}")
    if int(cfg.train.frames_per_env) < 1:
        raise TrainingError(f"train.frames_per_env must be >= 1, got {cfg.train.frames_per_env}")
    # 0 RL frames is a run of the warm start alone: its clone is the final.pt (resume it with more frames for RL)
    if int(cfg.train.total_frames) < (0 if cfg.train.get("warm_start") else 1):
        raise TrainingError(f"train.total_frames must be >= 1 without a warm start (0 RL frames is the default "
                            f"recipe's DAgger clone alone), got {cfg.train.total_frames}: pass train.total_frames=N "
                            "or a preset that trains from scratch (preset=ppo, a2c or paper)")
    if method_kind(cfg.method.name) == "learned":  # the others run an evaluation and log nothing
        check_logger(cfg)
    try:
        resolve_threads(cfg)
    except ValueError as err:
        raise TrainingError(str(err)) from None
    _check_rates(cfg.train)
    if float(cfg.train.get("disturbance_bias", 0.0) or 0.0) and float(cfg.disturbance.get("bias", 0.0) or 0.0):
        raise TrainingError(f"train.disturbance_bias ({cfg.train.disturbance_bias}) and disturbance.bias "
                            f"({cfg.disturbance.bias}) both set the training push: pass one of them")
    if float(cfg.train.get("aux_disturbance_coeff", 0.0) or 0.0) > 0 and cfg.method.get("arch") != "dobnet":
        raise TrainingError(f"train.aux_disturbance_coeff fits DOB-Net's disturbance embedding; {cfg.method.name} "
                            "has none (dobnet_n3, dobnet_n64 have): pass train.aux_disturbance_coeff=0")
    _check_anchor(cfg)


def _check_anchor(cfg: DictConfig) -> None:
    """train.anchor_*: lambda >= floor >= 0 and something to anchor to."""
    t = cfg.train
    # their types and anchor_teacher's choices: the schema's (dobnet_trl/schema.py)
    coeff, floor = float(t.get("anchor_coeff", 0.0) or 0.0), float(t.get("anchor_floor", 0.0) or 0.0)
    decay = float(t.get("anchor_decay_frames", 0) or 0)
    if not (math.isfinite(coeff) and math.isfinite(floor) and math.isfinite(decay)) or min(coeff, floor, decay) < 0:
        raise TrainingError(f"train.anchor_coeff, anchor_floor and anchor_decay_frames must be finite and >= 0, got "
                            f"{coeff}, {floor}, {decay}")
    if coeff == 0:
        return
    if floor > coeff:
        raise TrainingError(f"train.anchor_floor ({floor}) must not exceed train.anchor_coeff ({coeff}): lambda "
                            "decays from anchor_coeff down to anchor_floor")
    starts_from_a_clone = t.get("warm_start") or t.get("warm_start_from") or t.get("resume")
    if t.get("anchor_teacher") is None and not starts_from_a_clone:
        raise TrainingError("train.anchor_coeff > 0 with train.anchor_teacher=null anchors the actor to itself as "
                            "RL starts, which from scratch is a random network: give train.warm_start or "
                            "train.warm_start_from (the clone to keep), or train.anchor_teacher=predictive_mpc")
    if cfg.collector.name != "single":
        raise TrainingError("train.anchor_coeff > 0 needs collector=single (its labels follow one collector's "
                            f"batches in order), got collector={cfg.collector.name}")


# The paper's learning rate is 7e-4; RMSprop and Adam move every weight by about lr per update whatever the
# gradient's size, so lr >= 1 moves each weight by more than its whole initial scale at every step (train.lr=1e8
# took the weights to 1e9): an error. Up to 1 a rate is only unusual: a warning outside [1e-6, 1e-2], where a run
# either learns nothing in its budget (1e-6 x ~10 k updates) or is 14x the paper's rate (a shipped model used 2.1e-3).
LR_ERROR_ABOVE = 1.0
LR_WARN_RANGE = (1e-6, 1e-2)


def learner_learning_rates(t: DictConfig) -> list:
    """train.lr as one value per learner (train.learners=K, issue 15): a number is every learner's rate; a list
    spreads sweep arms over the learners of one process (train.lr=[7e-4,2.1e-3]) and has K rates, or one for all.
    The values are returned unchecked (_check_rates checks each)."""
    lr, k = t.get("lr"), int(t.get("learners", 1))
    if not OmegaConf.is_list(lr):
        return [lr] * k
    rates = list(lr)
    if len(rates) == 1:
        return rates * k
    if k == 1:
        raise TrainingError(f"train.lr={rates} lists one rate per learner, but train.learners=1: give one number, "
                            f"train.learners={len(rates)} (one process), or a hydra sweep "
                            f"(-m train.lr={','.join(str(r) for r in rates)})")
    if len(rates) != k:
        raise TrainingError(f"train.lr has {len(rates)} rates for train.learners={k}: give {k} rates (one per "
                            "learner) or one")
    return rates


def _check_rates(t: DictConfig) -> None:
    """train.gamma in (0, 1] (a discount), train.gae_lambda in [0, 1], train.lr > 0 and at most LR_ERROR_ABOVE
    (each learner's rate, for a list: learner_learning_rates)."""
    def number(key: str, raw=None) -> float:
        raw = t.get(key) if raw is None else raw
        try:  # the schema types every key here as a float but train.lr: a number or a list (schema.TrainConfig.lr)
            value = float(raw)
        except (TypeError, ValueError):
            raise TrainingError(f"train.{key} must be a number, got {raw!r}") from None
        if not math.isfinite(value):
            raise TrainingError(f"train.{key} must be finite, got {value}")
        return value

    gamma, lmbda = number("gamma"), number("gae_lambda")
    if not 0 < gamma <= 1:
        raise TrainingError(f"train.gamma must be in (0, 1] (a discount factor; the paper: 0.99), got {gamma}")
    if not 0 <= lmbda <= 1:
        raise TrainingError(f"train.gae_lambda must be in [0, 1] (1: the paper's k-step returns), got {lmbda}")
    for lr in dict.fromkeys(number("lr", raw) for raw in learner_learning_rates(t)):
        _check_lr(lr)
    for key in ("distance_reward", "precision_reward", "aux_disturbance_coeff", "disturbance_bias"):
        if number(key, t.get(key, 0.0) or 0.0) < 0:
            raise TrainingError(f"train.{key} must be >= 0 (0: off), got {t.get(key)}")
    if not number("precision_scale", t.get("precision_scale", 0.1)) > 0:
        raise TrainingError(f"train.precision_scale must be > 0 (m: the precision term's width), got "
                            f"{t.get('precision_scale')}")
    if not number("disturbance_bias", t.get("disturbance_bias", 0.0) or 0.0) <= 1:
        raise TrainingError(f"train.disturbance_bias must be in [0, 1] (a fraction of u_max), got {t.disturbance_bias}")
    if t.get("desired_kl") is not None:
        if not number("desired_kl") > 0:
            raise TrainingError(f"train.desired_kl must be null (off) or > 0 (e.g. 0.01), got {t.desired_kl}")
        if str(t.algorithm) != "ppo":
            raise TrainingError("train.desired_kl adapts the rate between PPO minibatches: it needs "
                                f"train.algorithm=ppo, got {t.algorithm!r}")
        if str(t.get("lr_schedule", "constant")) != "constant":
            raise TrainingError("train.desired_kl replaces the learning-rate schedule: pass "
                                f"train.lr_schedule=constant (got {t.lr_schedule!r})")


def _check_lr(lr: float) -> None:
    if lr <= 0:
        raise TrainingError(f"train.lr must be > 0 (the paper: 7e-4), got {lr}")
    if lr > LR_ERROR_ABOVE:
        raise TrainingError(f"train.lr={lr:g} is above {LR_ERROR_ABOVE:g}: RMSprop/Adam move every weight by about lr "
                            "per update, so the weights blow up (the paper: 7e-4)")
    if not LR_WARN_RANGE[0] <= lr <= LR_WARN_RANGE[1]:
        warnings.warn(f"train.lr={lr:g} is outside [{LR_WARN_RANGE[0]:g}, {LR_WARN_RANGE[1]:g}] (the paper: 7e-4): "
                      f"{'expect no learning within the budget' if lr < LR_WARN_RANGE[0] else 'expect instability'}",
                      stacklevel=4)  # the caller of validate_config


def check_overrides(overrides: list[str], config_name: str = "config") -> None:
    """Fail early, with the valid choices, on an unknown method or group option (hydra would print a traceback),
    then compose the config as the command line will: an unknown key, a value of the wrong type (the schema's,
    dobnet_trl/schema.py) or an invalid choice is one line naming the key and what it accepts."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception:
        return  # hydra reports syntax errors itself
    # The method and group choices first (composing with an unknown one would fail with hydra's wording)
    for ov in parsed:
        key = ov.key_or_group
        if key in ("hydra.run.dir", "hydra.sweep.dir") and not ov.is_sweep_override():
            folder = Path(str(ov.value()))
            blocker = files.file_in_the_way(folder)
            if blocker is not None:  # hydra would fail creating it, with a traceback (FileExistsError)
                raise TrainingError(f"{key}={folder}: {blocker} is a file, not a folder; choose another {key}")
            continue
        if key.startswith("hydra") or ov.package:
            continue
        if key == "method":
            values = [str(v) for v in _override_values(ov)]
            bad = [v for v in values if v not in METHODS]
            if bad:
                raise TrainingError(unknown_method_message(bad[0]))
            continue
        if key in ("env", "disturbance", "collector", "logger", "preset"):
            choices = group_choices(key)
            bad = [str(v) for v in _override_values(ov) if str(v) not in choices]
            if bad:
                raise TrainingError(f"unknown {key} {bad[0]!r}; valid choices: {', '.join(choices)}")
    try:
        check_composes(overrides, config_name)
    except ValueError as err:
        raise TrainingError(str(err)) from None


def _override_values(ov) -> list:
    if ov.is_sweep_override():
        try:
            return list(ov.sweep_string_iterator())
        except Exception:
            return []
    value = ov.value()
    return value if isinstance(value, list) else [value]


LOGGER_BACKENDS = ("wandb", "csv", "tensorboard", "none")


def check_logger(cfg: DictConfig) -> None:
    """Before the run folder exists: a known backend, and its package installed (tensorboard is an extra)."""
    backend = OmegaConf.select(cfg, "logger.backend")
    if backend not in LOGGER_BACKENDS:
        raise TrainingError(f"logger.backend must be one of {', '.join(LOGGER_BACKENDS)}; got {backend!r}")
    if backend == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise TrainingError('logger=tensorboard needs the tensorboard package: pip install -e ".[tensorboard]" '
                                "(or logger=csv / logger=wandb)")



def learner_seeds(cfg) -> list[int]:
    """train.learners_seeds, or seed, seed + 1, ... (K = train.learners)."""
    k = int(cfg.train.get("learners", 1))
    seeds = cfg.train.get("learners_seeds")
    seeds = [int(cfg.seed) + i for i in range(k)] if seeds is None else [int(s) for s in seeds]
    if len(seeds) != k:
        raise TrainingError(f"train.learners_seeds has {len(seeds)} seeds for train.learners={k}")
    if len(set(seeds)) != k:
        raise TrainingError(f"train.learners_seeds must be distinct (the learners would be copies): {seeds}")
    return seeds



def check_population_config(cfg, options: bool = True) -> None:
    """train.learners >= 1 and, with `options`, none of the options a population refuses (before a resume, the
    config is today's defaults plus the command line: train_population checks the resumed config after)."""
    t = cfg.train
    if int(t.learners) < 1:
        raise TrainingError(f"train.learners must be >= 1, got {t.learners}")
    given = population_unsupported(cfg) if options else []
    if given:
        raise TrainingError(f"train.learners={t.learners} does not support {', '.join(given)} yet; train the "
                            "learners as separate runs (train.learners=1)")

