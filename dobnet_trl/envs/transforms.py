"""TorchRL transforms specific to this project, and the lean TransformedEnv the builder returns.

TorchRL 0.14.1 ships no previous-action transform (`LastAction` landed upstream after the release), so
`PreviousAction` is written here; everything else (CatFrames, InitTracker, StepCounter, RewardSum) is TorchRL's.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import CatFrames, Compose, InitTracker, RewardSum, StepCounter, TensorDictPrimer, TransformedEnv
from torchrl.envs.transforms import Transform

from dobnet_trl.envs.auv import AUVEnv


class PreviousAction(Transform):
    """Writes u_{t-1} as an observation ("prev_action"): the applied (clipped) force of the last step, zero
    after a reset (only for the rows being reset on a partial reset). The applied force is what a DOB uses and
    what the vehicle actually felt."""

    def __init__(self, action_key: str = "applied_action", out_key: str = "prev_action", size: int = 3):
        super().__init__(in_keys=[action_key], out_keys=[out_key])
        self.action_key = action_key
        self.out_key = out_key
        self.size = size

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        value = next_tensordict.get(self.action_key).clone()
        if isinstance(next_tensordict, TensorDict):  # the env built this entry: skip re-validating it
            next_tensordict._set_str(self.out_key, value, validated=True, inplace=False)
        else:
            next_tensordict.set(self.out_key, value)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        reset_mask = tensordict.get("_reset", None) if tensordict is not None else None
        zeros = torch.zeros(*tensordict_reset.batch_size, self.size, device=tensordict_reset.device)
        keep = None if tensordict is None or reset_mask is None else tensordict.get(self.out_key, None)
        if keep is None:
            tensordict_reset.set(self.out_key, zeros)
        else:
            tensordict_reset.set(self.out_key, torch.where(reset_mask.reshape(*keep.shape[:-1], 1), zeros, keep))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec[self.out_key] = Unbounded(
            (*batch, self.size), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec


# Transforms whose step only reads the input tensordict and writes the "next" one, with no inverse (action-side)
# part and no post-step-mdp hook: for chains made only of these, TransformedEnv's defensive work is not needed.
# A project transform of the same kind says so with a class attribute `lean_safe = True` (checkpoints.ResetRNGRecorder).
_LEAN_TYPES = (InitTracker, StepCounter, RewardSum, CatFrames, TensorDictPrimer, PreviousAction)


def _lean_safe(transform: Transform) -> bool:
    kind = type(transform)
    return (kind in _LEAN_TYPES or kind.__dict__.get("lean_safe", False)) and not getattr(transform, "as_inverse",
                                                                                          False)


class LeanTransformedEnv(TransformedEnv):
    """A TransformedEnv that skips TorchRL's generic per-step protections when they cannot matter.

    TorchRL's `TransformedEnv._step` shallow-clones the input and runs every transform's inverse pass (to shield
    the caller's tensordict from action transforms), re-completes the base env's done entries, and `EnvBase.step`
    then re-checks the reward shape and completes the done entries again; `step_and_maybe_reset` calls every
    transform's post-step-mdp hook. When the base env is an `AUVEnv` (complete, correctly shaped outputs) and every
    transform is one of `_LEAN_TYPES` (exact types: InitTracker, StepCounter, RewardSum, CatFrames without
    as_inverse, TensorDictPrimer, PreviousAction), none of that changes anything, and this class skips it. Any
    other chain (e.g. after `append_transform(SomeActionTransform())`), a partial "_step" mask, or
    `run_type_checks=True`, takes TorchRL's own path unchanged. A "next" preset (a recurrent policy's
    ("next", hidden) outputs) is merged as TorchRL merges it: before the transforms, the env's entries first.

    It overrides private TransformedEnv / EnvBase methods of torchrl 0.14.1: docs/design/speed-notes.md lists every such
    override with its reason, its test and its upstream status (check there before upgrading torchrl).
    """

    def _lean(self) -> bool:
        # Read the two sub-modules straight from nn.Module's registry: `self.transform` / `self.base_env` go through
        # two __getattr__ fallbacks each, and this runs several times per step.
        modules = self.__dict__.get("_modules")
        if modules is None:  # during nn.Module construction
            return False
        transform, base = modules.get("_transform"), modules.get("base_env")
        key = (id(transform), len(transform) if isinstance(transform, Compose) else -1, id(base))
        cached = self.__dict__.get("_lean_cache")
        if cached is not None and cached[0] == key:
            return cached[1]
        chain = list(transform.transforms) if isinstance(transform, Compose) else [transform]
        lean = isinstance(base, AUVEnv) and transform is not None and all(_lean_safe(t) for t in chain)
        # None of the lean transforms changes the batch size or the device: the base env's hold.
        self.__dict__["_lean_cache"] = (key, lean, base.batch_size if lean else None, base.device if lean else None)
        return lean

    @property
    def batch_size(self) -> torch.Size:
        if self._lean():
            return self.__dict__["_lean_cache"][2]
        return TransformedEnv.batch_size.fget(self)

    @batch_size.setter
    def batch_size(self, value: torch.Size) -> None:
        TransformedEnv.batch_size.fset(self, value)

    @property
    def device(self) -> torch.device:
        if self._lean():
            return self.__dict__["_lean_cache"][3]
        return TransformedEnv.device.fget(self)

    @device.setter
    def device(self, value) -> None:
        TransformedEnv.device.fset(self, value)

    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase.step around _step: a batch-size assertion, the "_step" mask, _step_proc_data and a second merge
        # of the "next" preset. On the lean path _step already merged the preset and the outputs need no
        # completion, so only the batch-size check is kept (measured ~300 us -> ~100 us per step of wrapper).
        if "_step" in tensordict.keys() or self.run_type_checks or not self._lean():
            return super().step(tensordict)
        if tensordict.batch_size != self.__dict__["_lean_cache"][2]:
            self._assert_tensordict_shape(tensordict)  # TorchRL's own error message
        tensordict.set("next", self._step(tensordict))
        return tensordict

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        lean = "_step" not in tensordict.keys() and self._lean()
        self.__dict__["_lean_step"] = lean  # read by the two hooks below, which run within this same step
        if not lean:
            return super()._step(tensordict)
        modules = self._modules
        next_tensordict = modules["base_env"]._step(tensordict)
        preset = tensordict.get("next", None)  # e.g. a recurrent policy's ("next", hidden) outputs
        if preset is not None:
            # Merged before the transforms, as TorchRL's own _step does (a TensorDictPrimer would otherwise copy
            # the old hidden state over the policy's new one); the env's own outputs win.
            present = next_tensordict.keys(True, True)
            for key in preset.keys(True, True):
                if key not in present:
                    next_tensordict.set(key, preset.get(key))
        return modules["_transform"]._step(tensordict, next_tensordict)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        if self.run_type_checks or not self.__dict__.get("_lean_step", False):
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _post_step_mdp_hooks(self, tensordict: TensorDictBase, tensordict_: TensorDictBase):
        if self.__dict__.get("_lean_step", False):
            return tensordict, tensordict_
        return super()._post_step_mdp_hooks(tensordict, tensordict_)
