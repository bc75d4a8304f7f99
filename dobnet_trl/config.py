"""Config loading shared by the Python API and the command lines: one hydra tree (`conf/`), one builder path."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

from omegaconf import DictConfig, OmegaConf

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
METHODS = ("rise", "dobc", "a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64", "trajopt",
           "predictive_mpc")


def group_choices(group: str) -> list[str]:
    """The option names of a config group (the yaml files under conf/<group>/)."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def compose(overrides: Iterable[str] = (), config_name: str = "config") -> DictConfig:
    """Compose the hydra config from Python, as the CLI would with the same overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        # Inside a running hydra app (or a previous compose): reuse it only if it points at our tree.
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return hydra_compose(config_name=config_name, overrides=list(overrides))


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


def to_container(cfg: DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
