"""One entry point that turns any of the eleven methods into a TorchRL policy on a composed environment."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.checkpoints import actor_from_checkpoint, latest_checkpoint, load_checkpoint
from dobnet_trl.config import METHODS
from dobnet_trl.config import method_kind as _kind_of
from dobnet_trl.control.controllers import make_controller

PRETRAINED_DIR = Path(__file__).resolve().parents[2] / "pretrained"
# Models trained on the simulated scenarios; the measured ("collected") and recorded disturbances are test-only,
# as in the paper, so they are faced by the models trained on the large sinusoids.
TRAINING_SCENARIO = {"small": "small", "large": "large"}


def method_kind(cfg: DictConfig) -> str:
    """The kind of cfg's method, from the method registry (dobnet_trl.config.method_kind)."""
    if "method" not in cfg or cfg.method is None:
        raise ValueError(f"no method selected: add +method=NAME with NAME one of {', '.join(METHODS)}")
    return _kind_of(str(cfg.method.name))


def default_checkpoint(method: str, scenario: str) -> Path:
    return PRETRAINED_DIR / f"{method}-{TRAINING_SCENARIO.get(scenario, 'large')}.pt"


def make_policy(cfg: DictConfig, env: TransformedEnv, checkpoint: str | Path | None = None) -> TensorDictModuleBase:
    """The method of cfg.method as a policy on env, whatever its kind: a learned actor loads its weights from
    `checkpoint` (or the shipped pretrained model); classical controllers and the oracle are built from their
    config (dobnet_trl.control.controllers; the oracle plans each episode when it starts, from the env's realisation,
    and keeps its solver reports in `policy.results`). Appends the primers its recurrent/controller state needs to
    env: reset the env after this call."""
    if method_kind(cfg) == "learned":
        policy = load_learned_actor(cfg, env, checkpoint)
    else:
        policy = make_controller(cfg, env)
    primers = get_primers_from_module(policy, warn=False)  # None for stateless policies
    if primers is not None:
        env.append_transform(primers)
    return policy


def resolve_checkpoint(cfg: DictConfig, checkpoint: str | Path | None) -> Path:
    """The .pt file a learned method loads: checkpoint= as given, a run folder's final.pt (else its latest
    checkpoint_*.pt, as train.resume= reads it), or the shipped pretrained model."""
    name = str(cfg.method.name)
    path = Path(checkpoint) if checkpoint else default_checkpoint(name, str(cfg.disturbance.name))
    if path.is_dir():
        try:
            return latest_checkpoint(path)
        except FileNotFoundError as err:
            raise FileNotFoundError(f"checkpoint={path}: {err}") from None
    if not path.is_file():
        raise FileNotFoundError(
            f"no checkpoint for learned method {name!r}: {path} does not exist. Pass checkpoint=PATH (a .pt written "
            f"by `python -m dobnet_trl.train +method={name}`, or its run folder) or train one."
        )
    return path


def load_learned_actor(cfg: DictConfig, env: TransformedEnv, checkpoint: str | Path | None) -> TensorDictModuleBase:
    """The trained actor of a checkpoint, built with the training config it stores (input scales, architecture),
    merged over today's defaults so that a checkpoint from before a new config key still loads."""
    name = str(cfg.method.name)
    path = resolve_checkpoint(cfg, checkpoint)
    state: dict[str, Any] = load_checkpoint(path)
    trained_method = state["cfg"]["method"]["name"]
    if trained_method != name:
        raise ValueError(f"checkpoint {path} holds method {trained_method!r}, not {name!r}")
    actor, _ = actor_from_checkpoint(state, env)
    actor.eval()
    return actor
