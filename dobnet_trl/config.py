"""Config loading shared by the Python API and the command lines: one hydra tree (`conf/`), one builder path."""

from __future__ import annotations

import difflib
import functools
from pathlib import Path
from typing import Any, Iterable

from omegaconf import DictConfig, OmegaConf

from dobnet_trl import schema

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
schema.register()  # the typed sections the yaml files name in their defaults lists (dobnet_trl/schema.py)

# ------------------------------------------------------------------------------------------------- method registry
# Every method is a file conf/method/<name>.yaml whose `kind` says what it is: learned (trained by dobnet_trl.train,
# loaded from a checkpoint), classical (a controller built from its gains) or oracle (plans with the whole episode's
# disturbance). The registry below reads them; nothing else lists the methods or decides their kind.
METHOD_KINDS = ("learned", "classical", "oracle")
# Only the order in which messages, help and tables list the methods (the paper's); a method file not named here
# is listed after these, alphabetically.
_DISPLAY_ORDER = ("rise", "dobc", "a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64",
                  "trajopt", "predictive_mpc")


@functools.lru_cache(maxsize=1)
def method_registry() -> dict[str, str]:
    """name -> kind of every conf/method/<name>.yaml, in display order. A file whose `name` is not its file name or
    whose `kind` is not one of METHOD_KINDS is an error here, before any command uses it."""
    kinds: dict[str, str] = {}
    for path in sorted((CONF_DIR / "method").glob("*.yaml")):
        cfg = OmegaConf.load(path)
        if cfg.get("name") != path.stem:
            raise ValueError(f"{path}: name must be {path.stem!r} (the file name), got {cfg.get('name')!r}")
        if cfg.get("kind") not in METHOD_KINDS:
            raise ValueError(f"{path}: kind must be one of {', '.join(METHOD_KINDS)}, got {cfg.get('kind')!r}")
        kinds[path.stem] = str(cfg.kind)
    rank = {name: i for i, name in enumerate(_DISPLAY_ORDER)}
    return dict(sorted(kinds.items(), key=lambda item: (rank.get(item[0], len(rank)), item[0])))


METHODS = tuple(method_registry())


def unknown_method_message(name: Any) -> str:
    """'unknown method NAME (did you mean ...?); valid choices: ...' (every command's wording)."""
    hint = difflib.get_close_matches(str(name), METHODS, n=1)
    return (f"unknown method {name!r}{f' (did you mean {hint[0]!r}?)' if hint else ''}; "
            f"valid choices: {', '.join(METHODS)}")


def method_kind(name: str) -> str:
    """The kind of method `name` (learned, classical or oracle); ValueError listing the methods if unknown."""
    kind = method_registry().get(str(name))
    if kind is None:
        raise ValueError(unknown_method_message(name))
    return kind


def methods_of_kind(kind: str) -> tuple[str, ...]:
    """The methods of one kind, in display order."""
    if kind not in METHOD_KINDS:
        raise ValueError(f"kind must be one of {', '.join(METHOD_KINDS)}, got {kind!r}")
    return tuple(name for name, k in method_registry().items() if k == kind)


def method_config(name: str) -> DictConfig:
    """conf/method/<name>.yaml as it ships (no hydra composition)."""
    method_kind(name)  # an unknown name fails with the list of methods
    return OmegaConf.load(CONF_DIR / "method" / f"{name}.yaml")


# ------------------------------------------------------------------------------------------------- composing


def group_choices(group: str) -> list[str]:
    """The option names of a config group (the yaml files under conf/<group>/)."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def compose(overrides: Iterable[str] = (), config_name: str = "config") -> DictConfig:
    """Compose the hydra config from Python, as the CLI would with the same overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from hydra.errors import ConfigCompositionException

    if GlobalHydra.instance().is_initialized():
        # Inside a running hydra app (or a previous compose): reuse it only if it points at our tree.
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        try:
            return hydra_compose(config_name=config_name, overrides=list(overrides))
        except ConfigCompositionException as err:  # hydra's message, reworded: one line, the key, what it takes
            raise ConfigCompositionException(composition_error_message(err)) from err


def composition_error_message(err: BaseException) -> str:
    """One line for hydra's refusal of a composed config (a ConfigCompositionException; the schema's or struct
    mode's error is its cause), naming the key and what it accepts:
      unknown config key 'train.lrr' (did you mean 'train.lr'?); valid keys of train: total_frames, ...
      train.total_frames must be an integer, got 'abc'
    Anything else: hydra's message on one line."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

    cause = err.__cause__ if err.__cause__ is not None else err
    full_key = str(getattr(cause, "full_key", "") or "")
    if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and full_key:
        parent_key, _, leaf = full_key.rpartition(".")
        parent = getattr(cause, "parent_node", None)
        valid = [str(k) for k in parent.keys() if k != "hydra"] if isinstance(parent, DictConfig) else []
        hint = difflib.get_close_matches(leaf, valid, n=1)
        did_you_mean = f" (did you mean {'.'.join(filter(None, [parent_key, hint[0]]))!r}?)" if hint else ""
        where = f" of {parent_key}" if parent_key else ""
        return (f"unknown config key {full_key!r}{did_you_mean}; valid keys{where}: {', '.join(valid)} "
                "(prefix with + to add a new key)")
    if isinstance(cause, ValidationError) and full_key:
        return schema.type_error_message(cause)
    return " ".join(str(err).split())


def check_composes(overrides: Iterable[str], config_name: str = "config") -> DictConfig:
    """Compose `overrides` as the command line will (a sweep's first value of each swept key; hydra.* left to
    hydra) and check the schema's choices: ValueError with one line naming the key and what it accepts. Returns
    the composed config."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import ConfigCompositionException

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception:
        return None  # hydra reports syntax errors itself
    lines = []
    for ov in parsed:
        if ov.key_or_group.startswith("hydra") or not ov.input_line:
            continue
        if ov.is_sweep_override():
            try:
                first = next(iter(ov.sweep_string_iterator()))
            except Exception:  # interval(...) and the like: the sweeper's, not a value
                continue
            prefix = "~" if ov.is_delete() else "++" if ov.is_force_add() else "+" if ov.is_add() else ""
            lines.append(f"{prefix}{ov.key_or_group}{'@' + ov.package if ov.package else ''}={first}")
        else:
            lines.append(ov.input_line)
    try:
        cfg = compose(lines, config_name=config_name)
    except ConfigCompositionException as err:
        raise ValueError(str(err)) from None
    schema.check_schema_choices(cfg)
    return cfg


def population_unsupported(cfg: DictConfig) -> list[str]:
    """The options of `cfg` that `train.learners` > 1 refuses (dobnet_trl/training/population.py), by name. Here, free of
    torch, so that a planner (scripts/reproduce.py) can tell before it starts whether K seeds fit one process."""
    unsupported = {
        "collector=multi": cfg.collector.name != "single",
        "method.distribution=tanh_normal": cfg.method.get("distribution", "normal") != "normal",
        # the options below are the one learner's only (training.learner: its aids, its critic warm start)
        "train.aux_disturbance_coeff > 0": (float(cfg.train.get("aux_disturbance_coeff", 0.0) or 0.0) > 0
                                            and cfg.method.get("arch") == "dobnet"),
        "train.anchor_coeff > 0": float(cfg.train.get("anchor_coeff", 0.0) or 0.0) > 0,
        "train.desired_kl": cfg.train.get("desired_kl") is not None,
        "train.normalize_return=true": bool(cfg.train.get("normalize_return", False)),
        "train.warm_start_critic=true": bool(cfg.train.get("warm_start_critic", False)),
    }
    return [name for name, value in unsupported.items() if value]


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """A nested config dict as {"a.b.c": leaf}; an empty dict stays a leaf."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def kwargs_to_overrides(cfg_groups: dict[str, list[str]], **kwargs: Any) -> list[str]:
    """Map make_env-style keyword arguments onto hydra overrides: group names select a group option,
    seed is top level, anything else is looked up in env.* then disturbance.*."""
    overrides: list[str] = []
    base = compose()
    for key, value in kwargs.items():
        if value is None:
            continue
        if key in cfg_groups:
            choices = cfg_groups[key]
            if value not in choices:
                raise ValueError(f"unknown {key} {value!r}; valid choices: {', '.join(choices)}")
            overrides.append(f"{key}={value}")
        elif key == "seed":
            overrides.append(f"seed={int(value)}")
        elif key in base.env:
            overrides.append(f"env.{key}={_literal(value)}")
        elif key.startswith("disturbance_"):
            overrides.append(f"++disturbance.{key[len('disturbance_'):]}={_literal(value)}")
        else:
            raise TypeError(
                f"make_env got an unknown keyword {key!r}; valid: disturbance, seed, "
                f"disturbance_<field>, or an env field: {', '.join(base.env.keys())}"
            )
    return overrides


def _literal(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_literal(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value.replace("_", "").replace(".", "").replace(":", "").replace("/", "").replace("-", "").isalnum() else repr(value)
    return str(value)


# Below this many vehicles per process one torch thread is fastest; from here on the GEMMs are large enough for more.
AUTO_THREADS_MIN_ENVS = 256


def resolve_threads(cfg: DictConfig) -> int:
    """torch intra-op threads for `threads` in the config: an int >= 1, or "auto": 1 below 256 environments
    (measured on 2 cores, dobnet_n64 at 16 envs: 2 threads gain nothing), else every core this process may use
    (measured on an idle machine: 2 threads 1.3-1.5x faster at 256 envs, 1.6x at 1024; but 4x slower when another
    process keeps one core busy, which is why the default is 1)."""
    import os

    value = cfg.get("threads", 1)
    if value == "auto":
        num_envs = int(OmegaConf.select(cfg, "env.num_envs", default=1))
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return 1 if num_envs < AUTO_THREADS_MIN_ENVS else max(1, cores)
    try:
        threads = int(value)
    except (TypeError, ValueError):
        threads = 0
    if threads < 1 or str(value).strip() != str(threads):
        raise ValueError(f"threads must be an integer >= 1 or auto, got {value!r}")
    return threads

