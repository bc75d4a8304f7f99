"""Load a method (a trained checkpoint, a shipped model or a classical controller) and run it in your own loop.

    from dobnet_trl.api import load_policy, Controller
    policy, env = load_policy("dobnet_n64", disturbance="large", num_envs=4, seed=0)   # TorchRL: td -> td
    controller = Controller("dobnet_n64")        # numpy: observation [6] -> thrust [3] N, e.g. in a gymnasium loop

Both are built by the same composition as evaluate (`dobnet_trl.control.policies.make_policy` on
`dobnet_trl.envs.make_env_from_config`), so they act exactly as the evaluated policies do. docs/guide/python-api.md
has the loops.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from dobnet_trl.config import METHODS, compose, group_choices, method_kind, unknown_method_message
from dobnet_trl.envs import make_env_from_config


def _config(method: str, disturbance: str, overrides: Iterable[str]):
    if method not in METHODS:
        raise ValueError(unknown_method_message(method))
    if disturbance not in group_choices("disturbance"):
        raise ValueError(f"unknown disturbance {disturbance!r}; valid choices: {', '.join(group_choices('disturbance'))}")
    return compose([f"+method={method}", f"disturbance={disturbance}", *overrides])


def load_policy(method: str, checkpoint: str | Path | None = None, disturbance: str = "large", num_envs: int = 1,
                seed: int = 0, overrides: Iterable[str] = ()) -> tuple[TensorDictModuleBase, TransformedEnv]:
    """`method` as a TorchRL policy and the composed environment it expects (`num_envs` vehicles, seeded).

    A learned method loads `checkpoint` (a .pt or a run folder), by default the shipped
    pretrained/{method}-{small|large}.pt; a classical one (rise, dobc, predictive_mpc) needs none. `overrides`:
    hydra overrides (e.g. "env.max_steps=50", "method.gains..."). Run it under
    `set_exploration_type(ExplorationType.DETERMINISTIC)` for the evaluated (mean) actions. The oracle (trajopt)
    plans each episode with its whole disturbance known: it is no step-by-step policy (dobnet_trl.control.trajopt)."""
    cfg = _config(method, disturbance, overrides)
    kind = method_kind(method)
    if kind == "oracle":
        raise ValueError("trajopt is the trajectory-optimisation oracle: it plans each episode with the whole "
                         "disturbance known, so it is no step-by-step policy; use dobnet_trl.control.trajopt.plan")
    if checkpoint is not None and kind != "learned":
        raise ValueError(f"method {method} is {kind}: it has no trained weights; remove checkpoint=")
    from dobnet_trl.control.policies import make_policy  # the one composition helper of this module

    env = make_env_from_config(cfg, num_envs=num_envs, seed=seed, history=True)
    policy = make_policy(cfg, env, checkpoint)  # appends the primers of its recurrent / controller state to env
    if hasattr(policy, "eval"):
        policy.eval()
    return policy, env


class Controller:
    """A method as a step-by-step controller on numpy arrays, for a loop of your own (the gymnasium id, your
    simulator, a vehicle): `reset()` at each episode start, then `act(observation)` once per control period
    (dt = 0.05 s) returns the thrust [3] in newtons.

    The observation is the gymnasium id's: [q - q_target (m), qdot (m/s)], float [6]. Whatever the method reads
    besides (its previous action, the 10-step history windows, a recurrent or observer state) the controller keeps
    itself, through the very transforms of the training environment; it takes the thrust applied in each period
    to be its own action clipped to +-u_max, which is what the environment applies."""

    def __init__(self, method: str, checkpoint: str | Path | None = None, disturbance: str = "large",
                 deterministic: bool = True, overrides: Iterable[str] = ()) -> None:
        self.policy, self.env = load_policy(method, checkpoint, disturbance, num_envs=1, seed=0, overrides=overrides)
        self.method = method
        self.u_max = self.env.base_env.params.u_max.to(torch.float32).numpy().copy()
        self._exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        self._given: torch.Tensor | None = None
        self._td: TensorDictBase | None = None
        self._feed_observations(self.env.base_env)

    def _feed_observations(self, base) -> None:
        """The env's own vehicle keeps running (its step count, its applied-action clipping), but every state the
        transforms and the policy see is the observation given to act()."""
        reset, step = base._reset, base._step

        def given_reset(tensordict=None, **kwargs):
            out = reset(tensordict, **kwargs)
            out.set("observation", self._given.clone())
            return out

        def given_step(tensordict):
            out = step(tensordict)
            out.set("observation", self._given.clone())
            return out

        base._reset, base._step = given_reset, given_step

    def reset(self) -> None:
        """Start a new episode: the next act() begins from zero previous action, fresh history and state."""
        self._td = None

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The thrust [3] (N, float32, within +-u_max for the learned methods) for this observation [6]."""
        obs = np.asarray(observation, dtype=np.float32).reshape(-1)
        if obs.shape != (6,) or not np.isfinite(obs).all():
            raise ValueError(f"Controller.act: observation must be 6 finite numbers [q - q_target, qdot], got "
                             f"{np.asarray(observation).tolist()}")
        self._given = torch.from_numpy(obs).reshape(1, 6)
        with torch.no_grad(), set_exploration_type(self._exploration):
            if self._td is None:
                td = self.env.reset()
            else:
                td = self.env.step_mdp(self.env.step(self._td))
            self._td = self.policy(td)
        return self._td["action"][0].numpy().copy()
