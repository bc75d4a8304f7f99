"""train.anchor_coeff: an imitation anchor during RL (Kickstarting, Schmitt et al. 2018; DAPG, Rajeswaran et al.
2018): the A2C / PPO loss plus lambda x the squared error, in thrust-limit units, between the actor's deterministic
action and a reference action on the RL batch's own states. RL after a clone does what its reward pays for and
erodes what it barely pays for (the steady precision, the constant push); the anchor keeps the clone's behaviour
where the reward does not argue against it, and lambda decays to a floor so RL can still move away from it.

The reference (train.anchor_teacher):
- null: a frozen copy of the actor as RL starts (the clone of a DAgger warm start or of train.warm_start_from):
  cheap, no model. Its labels are computed after each collection on the batch's [envs, time] sequences, the copy's
  own recurrent state carried from one batch to the next (the student's stored states are not the copy's).
- a classical teacher (predictive_mpc, rise, dobc: dobnet_trl/training/warm_start.TEACHERS): it labels every visited state
  during collection, as DAgger does, while the student's action is the one applied (DAgger's TeacherMix with
  no teacher rows). It needs the
  vehicle's model: a model-based option, like the DAgger warm start.
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.training.warm_start import TeacherMix, cloning_errors, make_teacher, teacher_reads_true_state

LABEL_KEY = "teacher_action"  # the reference action of every step (newtons), as in DAgger's batches


def anchor_coefficient(cfg: DictConfig, frames: int) -> float:
    """lambda at `frames` RL frames: train.anchor_coeff decayed linearly to train.anchor_floor over
    train.anchor_decay_frames (0: no decay), then the floor."""
    t = cfg.train
    start, floor = float(t.get("anchor_coeff", 0.0) or 0.0), float(t.get("anchor_floor", 0.0) or 0.0)
    decay = int(t.get("anchor_decay_frames", 0) or 0)
    if decay <= 0:
        return start
    return floor + (start - floor) * max(0.0, 1.0 - frames / decay)


class ImitationAnchor:
    """The anchor term of one learner. Not an nn.Module on purpose: the frozen reference's parameters must stay
    out of the loss's parameters (and so out of the optimizer); its state goes into checkpoints via `state`."""

    def __init__(self, cfg: DictConfig, actor, u_max: torch.Tensor, h_keys: Sequence[str]):
        self.cfg, self.actor = cfg, actor
        self.u_max = torch.as_tensor(u_max, dtype=torch.float32).reshape(3)
        self.h_keys = list(h_keys)
        self.teacher = cfg.train.get("anchor_teacher")  # None: the frozen copy below labels the batches
        self.reference = None
        self.carry: dict[str, torch.Tensor] = {}
        self.coeff = anchor_coefficient(cfg, 0)

    # ------------------------------------------------------------------------------------------ reference
    def freeze_reference(self) -> None:
        """The frozen copy of the actor as it is now (RL starts; a resume then loads the saved reference into it)."""
        if self.teacher is not None:
            return
        reference = copy.deepcopy(self.actor)
        for p in reference.parameters():
            p.requires_grad_(False)
        self.reference, self.carry = reference, {}

    def state(self) -> dict:
        """What a checkpoint stores to continue the anchor: the frozen reference's weights (none for a teacher)."""
        return {} if self.reference is None else {"anchor_reference": self.reference.state_dict()}

    def set_frames(self, frames: int) -> None:
        self.coeff = anchor_coefficient(self.cfg, frames)

    # ------------------------------------------------------------------------------------------ labels
    @torch.no_grad()
    def label(self, data: TensorDictBase) -> None:
        """Write the frozen reference's deterministic action of every step of `data` ([envs, time], collected in
        order) as LABEL_KEY. The reference's recurrent state at the batch's first step is the one it ended the
        previous batch with (zero where an episode starts); later steps restart from zero only at episode starts,
        as the recurrent mode splits the sequences there."""
        if self.reference is None:
            if LABEL_KEY not in data.keys():
                raise KeyError(f"train.anchor_teacher={self.teacher}: the collected batch has no {LABEL_KEY!r}")
            return
        ref = self.reference
        td = data.select(*ref.in_keys, strict=False).copy()
        if self.h_keys:
            first_is_init = data["is_init"][:, 0]  # [envs, 1]
            for key in self.h_keys:
                h = torch.zeros_like(td[key])
                carried = self.carry.get(key)
                if carried is not None:
                    mask = first_is_init.reshape(-1, *([1] * (carried.ndim - 1)))
                    h[:, 0] = torch.where(mask, 0.0, carried)
                td.set(key, h)
        with set_recurrent_mode(True):
            dist = ref.get_dist(td)
        data.set(LABEL_KEY, dist.deterministic_sample)
        for key in self.h_keys:
            self.carry[key] = td["next", key][:, -1].clone()

    def loss(self, batch: TensorDictBase) -> torch.Tensor:
        """lambda x the mean squared error (thrust-limit units) of the actor's deterministic action to LABEL_KEY."""
        return self.coeff * cloning_errors(self.actor, batch, self.u_max.to(batch.device)).mean()


def make_anchor(cfg: DictConfig, actor, env, h_keys: Sequence[str]) -> ImitationAnchor | None:
    """The anchor of train.anchor_coeff > 0 (None when off)."""
    if float(cfg.train.get("anchor_coeff", 0.0) or 0.0) <= 0:
        return None
    u_max = env.action_spec.space.high.reshape(-1, 3)[0].to(torch.float32)
    return ImitationAnchor(cfg, actor, u_max, h_keys)


def anchored_policy(cfg: DictConfig, policy: TensorDictModuleBase, env) -> TensorDictModuleBase:
    """The collection policy: `policy`, or with train.anchor_teacher (and anchor_coeff > 0) DAgger's TeacherMix of
    it and the teacher with no teacher rows: the student acts everywhere (its action applied, its random draws
    unchanged) and the teacher's action of the same state is written as LABEL_KEY. The teacher's state primers
    (its observer and MPC state) are appended to `env` here; its state follows the applied action through
    "prev_action", as in DAgger."""
    teacher_name = cfg.train.get("anchor_teacher")
    if teacher_name is None or float(cfg.train.get("anchor_coeff", 0.0) or 0.0) <= 0:
        return policy
    teacher = make_teacher(str(teacher_name), cfg, env)
    primers = get_primers_from_module(teacher)
    if primers is not None:
        env.append_transform(primers)
    mix = TeacherMix(policy, teacher, teacher_reads_true_state(cfg, env))
    mix.teacher_rows = torch.zeros(env.batch_size[0], dtype=torch.bool)
    return mix
