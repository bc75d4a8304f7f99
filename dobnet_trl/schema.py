"""Typed schemas of the config (hydra structured configs): the `train` and `env` sections of conf/config.yaml and the
top-level keys of conf/evaluate.yaml (with its `perturb` section, also compare's and replay's).

The yaml files stay the place to read the defaults and their comments; these dataclasses are their schema: the yaml's
defaults list names the schema first (`- train_schema@train`, ...), so hydra composes the yaml's values onto it and
refuses, at composition and naming the key, a key the schema lacks (`train.lrr=1`: "Key 'lrr' not in
'TrainConfig'") or a value of the wrong type (`train.total_frames=abc`). The defaults here equal the yaml's
(tests/test_schema.py checks it).

What OmegaConf 2.3 cannot express is declared here and checked right after composition (check_schema_choices, called
by training.checks.validate_config and the evaluate/compare/replay commands):
- choices: `choice("a2c", "ppo")` (a str field with its allowed values; typing.Literal is not supported by
  OmegaConf, and an Enum field would put Enum members into every config, checkpoint and log: torch.load's
  weights_only refuses them, and str(member) is not the value);
- a field that is a number or a list: `Any` (OmegaConf 2.3 has no Union of a number and a list): train.lr (one rate,
  or one per learner), train.resume (a path, or one checkpoint per learner), the env's per-axis vectors (a number
  broadcasts to every axis: env.linear_drag=0), threads (an integer or auto). Their hand checks stay where they were
  (training.checks, envs.physics.check_vehicle_config, config.resolve_threads).

The registration (register) runs at import of dobnet_trl.config, which every command and compose() import.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, List, Optional

from omegaconf import MISSING, DictConfig


def choice(default: Any, *others: Any) -> Any:
    """A field whose value must be one of (default, *others): the dataclass field, its choices in the metadata."""
    return field(default=default, metadata={"choices": (default, *others)})


def vector(*values: float) -> Any:
    """A per-axis vector field (typed Any: a number broadcasts to every axis)."""
    return field(default_factory=lambda: list(values))


# ------------------------------------------------------------------------------------------------- env
@dataclass
class EnvConfig:
    """conf/env/auv.yaml (the simulated vehicle; ranges: envs.physics.check_vehicle_config)."""
    num_envs: int = 64
    device: str = "cpu"
    dt: float = 0.05
    substeps: int = 1
    max_steps: int = 200
    sim_dtype: str = choice("float32", "float64")
    u_max: Any = vector(120.0, 120.0, 120.0)
    mass: float = 60.0
    added_mass: Any = vector(30.0, 30.0, 80.0)
    linear_drag: Any = vector(15.0, 15.0, 40.0)
    water_density: float = 1025.0
    drag_coefficient: Any = vector(1.0, 1.0, 1.2)
    projected_area: Any = vector(0.2, 0.2, 0.64)
    restoring_force: Any = vector(0.0, 0.0, 0.0)
    init_position_range: float = 1.0
    init_velocity_range: float = 0.5
    terminate_distance: Optional[float] = None
    state_cost: Any = vector(1.0, 1.0, 1.0, 0.1, 0.1, 0.1)
    action_cost: Any = vector(1.0e-7, 1.0e-7, 1.0e-7)
    history_length: int = 10


# ------------------------------------------------------------------------------------------------- train
@dataclass
class DomainRandomizationConfig:
    """train.domain_randomization (ranges: envs.perturb.check_randomization)."""
    mass_scale: List[float] = field(default_factory=lambda: [1.0, 1.0])
    drag_scale: List[float] = field(default_factory=lambda: [1.0, 1.0])
    thrust_scale: List[float] = field(default_factory=lambda: [1.0, 1.0])
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    delay_steps: int = 0
    nominal_fraction: float = 0.0


@dataclass
class TrainConfig:
    """conf/config.yaml's train section (ranges and cross-key rules: training.checks.validate_config)."""
    total_frames: int = 50_000_000
    frames_per_env: int = 20
    gamma: float = 0.99
    gae_lambda: float = 1.0
    lr: Any = 7.0e-4  # a number, or one rate per learner (train.learners=K): training.checks.learner_learning_rates
    lr_schedule: str = choice("linear", "constant")
    optimizer: str = choice("rmsprop", "adam")
    rmsprop_alpha: float = 0.99
    rmsprop_eps: float = 1.0e-5
    max_grad_norm: float = 0.5
    clip_grad: str = choice("separate", "joint")
    value_scale: float = 100.0
    reward_scale: float = 1.0
    normalize_return: bool = False
    normalize_advantage: bool = True
    entropy_coeff: float = 0.01
    critic_coeff: float = 0.5
    loss_critic_type: str = choice("l2", "l1", "smooth_l1")
    samples_mc_entropy: int = 1
    obs_scale: List[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    critic_preview_steps: List[int] = field(default_factory=lambda: [0, 5, 10, 20, 40])
    algorithm: str = choice("a2c", "ppo")
    ppo_epochs: int = 4
    ppo_minibatches: int = 4
    ppo_clip: float = 0.2
    desired_kl: Optional[float] = None
    distance_reward: float = 0.0
    precision_reward: float = 0.0
    precision_scale: float = 0.1
    disturbance_bias: float = 0.0
    domain_randomization: DomainRandomizationConfig = field(default_factory=DomainRandomizationConfig)
    aux_disturbance_coeff: float = 0.0
    anchor_coeff: float = 0.0
    anchor_floor: float = 0.0
    anchor_decay_frames: int = 0
    anchor_teacher: Optional[str] = choice(None, "predictive_mpc", "dobc", "rise")  # training.warm_start.TEACHERS
    teacher_true_state: bool = True
    warm_start: Optional[str] = choice(None, "predictive_mpc", "dobc", "rise")  # training.warm_start.TEACHERS
    warm_start_rounds: int = 60
    warm_start_epochs: int = 2
    warm_start_minibatch_envs: int = 16
    warm_start_polish_epochs: int = 30
    warm_start_lr: float = 1.0e-3
    warm_start_max_grad_norm: float = 5.0
    warm_start_teacher_fraction: float = 1.0
    warm_start_teacher_fraction_decay: float = 0.5
    warm_start_log_std: float = -2.0
    warm_start_critic_updates: int = 200
    warm_start_from: Optional[str] = None
    warm_start_from_log_std: Optional[float] = None
    warm_start_critic: bool = False
    actor_lr_scale: float = 0.05
    checkpoint_every_frames: Optional[int] = 2_000_000
    learners: int = 1
    learners_seeds: Optional[List[int]] = None
    resume: Any = None  # a checkpoint or run folder, or a list of one checkpoint per learner
    run_dir: Optional[str] = None
    overwrite: bool = False
    progress_bar: bool = True
    video: bool = False
    log_every_updates: int = 50


# ------------------------------------------------------------------------------------------------- evaluate
@dataclass
class PerturbConfig:
    """perturb.* of evaluate, compare and replay (ranges: envs.perturb.check_perturbation)."""
    mass_scale: float = 1.0
    drag_scale: float = 1.0
    thrust_scale: float = 1.0
    amplitude_scale: float = 1.0
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    delay_steps: int = 0


@dataclass
class EvaluateConfig:
    """conf/evaluate.yaml's top level. env: EnvConfig; disturbance and method (+method=) are the groups' own."""
    env: EnvConfig = field(default_factory=EnvConfig)
    disturbance: Any = MISSING
    method: Any = MISSING  # +method=NAME; missing: evaluate says which to choose
    threads: Any = 1  # an integer >= 1 or auto: config.resolve_threads
    checkpoint: Optional[str] = None
    episodes: int = 100
    seed: int = 1000
    out: Optional[str] = None
    overwrite: bool = False
    oracle: Optional[str] = None
    save_arrays: bool = True
    perturb: PerturbConfig = field(default_factory=PerturbConfig)


# The config names the yaml files' defaults lists use, and the sections they type (a section, not a config group:
# a group option would be listed by --help).
SCHEMAS = {"env_schema": EnvConfig, "train_schema": TrainConfig, "perturb_schema": PerturbConfig,
           "evaluate_schema": EvaluateConfig}
# section of a composed config -> its schema, for check_schema_choices
SECTIONS = {"env": EnvConfig, "train": TrainConfig, "perturb": PerturbConfig}


def register() -> None:
    """Store the schemas in hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        store.store(name=name, node=node)


def choices_of(schema: type) -> dict[str, tuple]:
    """field -> its allowed values, of a schema's choice() fields."""
    return {f.name: f.metadata["choices"] for f in dataclasses.fields(schema) if "choices" in f.metadata}


def check_schema_choices(cfg: DictConfig) -> None:
    """The choice() fields of every typed section present in `cfg` (train, train.domain_randomization has none, env,
    perturb): ValueError naming the key and its allowed values in one line."""
    for section, schema in SECTIONS.items():
        node = cfg.get(section) if isinstance(cfg, DictConfig) else None
        if not isinstance(node, DictConfig):
            continue
        for key, allowed in choices_of(schema).items():
            if key in node and node[key] not in allowed:
                raise ValueError(f"{section}.{key} must be {choices_text(allowed)}; got {node[key]!r}")


def choices_text(allowed: tuple) -> str:
    """'one of a2c, ppo' or, with None among them, 'null or one of predictive_mpc, dobc, rise'."""
    named = ", ".join(str(a) for a in allowed if a is not None)
    return f"null or one of {named}" if None in allowed else f"one of {named}"


def check_types(cfg: DictConfig) -> None:
    """The typed sections of a config that did not come from composing the yaml files (OmegaConf.create, a
    resumed run's recorded config): each key the schema knows must have its type (ValueError naming the key).
    Keys the schema lacks are left alone: a checkpoint's config may carry a key today's config dropped."""
    from omegaconf import OmegaConf
    from omegaconf.errors import ValidationError

    for section, schema in SECTIONS.items():
        node = cfg.get(section) if isinstance(cfg, DictConfig) else None
        if not isinstance(node, DictConfig) or OmegaConf.get_type(node) is schema:
            continue  # absent, or composed onto its schema already
        names = {f.name for f in dataclasses.fields(schema)}
        known = {k: v for k, v in OmegaConf.to_container(node, resolve=True).items() if k in names}
        try:
            OmegaConf.merge(OmegaConf.structured(schema), known)
        except ValidationError as err:
            raise ValueError(type_error_message(err, prefix=f"{section}.")) from None


_TYPE_WORDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def expected_type(schema: type, key: str) -> str | None:
    """'an integer', 'a number or null', 'a list of integers', ... for a schema field (None: not a field)."""
    import typing

    hint = typing.get_type_hints(schema).get(str(key))
    if hint is None or hint is Any:
        return None
    optional = False
    if typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional, hint = len(args) < len(typing.get_args(hint)), args[0]
    if hint in _TYPE_WORDS:
        word = _TYPE_WORDS[hint]
    elif typing.get_origin(hint) in (list, List):
        (item,) = typing.get_args(hint) or (Any,)
        word = "a list" + (f" of {_TYPE_WORDS[item].split(' ', 1)[1]}s" if item in (int, float) else "")
    elif dataclasses.is_dataclass(hint):
        word = f"a section with keys {', '.join(f.name for f in dataclasses.fields(hint))}"
    else:
        return None
    return word + (" or null" if optional else "")


def type_error_message(err: Exception, prefix: str = "") -> str:
    """One line for an OmegaConf ValidationError: 'train.total_frames must be an integer, got 'abc''."""
    full_key = prefix + str(getattr(err, "full_key", "") or "")
    object_type = getattr(err, "object_type", None)
    key = getattr(err, "key", None)
    word = expected_type(object_type, key) if dataclasses.is_dataclass(object_type) else None
    if word is not None:
        value = getattr(err, "value", None)
        hint = ""
        # 5e6 reads as a float: name the integer to write (not for typos such as 1e30)
        if word == "an integer" and isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
            hint = f" (write it without an exponent: {int(value)} or {int(value):_})"
        return f"{full_key} must be {word}, got {value!r}{hint}"
    return f"{full_key}: {str(getattr(err, 'msg', err)).splitlines()[0]}"
