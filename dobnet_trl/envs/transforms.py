"""TorchRL transforms specific to this project.

TorchRL 0.14.1 ships no previous-action transform (`LastAction` landed upstream after the release), so
`PreviousAction` is written here; everything else (CatFrames, InitTracker, StepCounter, RewardSum) is TorchRL's.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform


class PreviousAction(Transform):
    """Writes u_{t-1} as an observation ("prev_action"): the applied (clipped) force of the last step, zero
    after a reset. The applied force is what a DOB uses and what the vehicle actually felt."""

    def __init__(self, action_key: str = "applied_action", out_key: str = "prev_action", size: int = 3):
        super().__init__(in_keys=[action_key], out_keys=[out_key])
        self.action_key = action_key
        self.out_key = out_key
        self.size = size

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_key, next_tensordict.get(self.action_key).clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        reset_mask = tensordict.get("_reset", None) if tensordict is not None else None
        zeros = torch.zeros(*tensordict_reset.batch_size, self.size, device=tensordict_reset.device)
        if reset_mask is None or tensordict is None or self.out_key not in tensordict.keys():
            tensordict_reset.set(self.out_key, zeros)
        else:
            keep = tensordict.get(self.out_key)
            tensordict_reset.set(self.out_key, torch.where(reset_mask.reshape(*keep.shape[:-1], 1), zeros, keep))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec[self.out_key] = Unbounded(
            (*batch, self.size), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec
