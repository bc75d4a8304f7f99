"""The A2C / PPO update of K >= 1 learners on a collected batch (rl_update), and its pieces: advantages, reward
shaping, gradient clipping (one learner's, or each of K stacked learners' by its own norm), the KL-adaptive rate.

rl_update is the training loop's body for both kinds of learner object (training.learner.Learner, one ordinary
actor / critic; training.population.Population, K stacked ones): each supplies what differs between them (how its
loss terms are reduced and checked, how it clips and steps, how it draws PPO minibatches), so the sequence of
operations is this one function's.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.objectives import ClipPPOLoss

from dobnet_trl.checkpoints import TrainingError

# The terms a step minimises (the losses omit "loss_entropy" when entropy_coeff is 0, "loss_aux" without the
# disturbance read-out, "loss_anchor" without the imitation anchor); a critic-only step (after a warm start)
# minimises "loss_critic" alone.
LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy", "loss_aux", "loss_anchor")


class NonFiniteError(TrainingError):
    """A non-finite loss or gradient norm: rl_update stops before the optimizer step (the weights stay good)."""


class Learners(Protocol):
    """What rl_update needs of a learner object (K = `count` learners of `num_envs` envs each)."""

    count: int
    num_envs: int
    h_keys: list[str]
    actor: nn.Module
    critic: nn.Module
    loss: nn.Module
    optimizer: torch.optim.Optimizer
    return_normalizer: nn.Module | None

    def normalize_advantages(self, data: TensorDictBase) -> None: ...
    def minibatches(self, count: int) -> list[torch.Tensor]: ...
    def loss_of(self, loss_td: TensorDictBase, terms: Sequence[str]) -> tuple[torch.Tensor, object]: ...
    def check_finite(self, value: torch.Tensor, what: str) -> None: ...
    def clip_gradients(self) -> torch.Tensor: ...
    def step(self) -> None: ...


def compute_advantages(data: TensorDictBase, critic, gamma: float, lmbda: float) -> TensorDictBase:
    """GAE (lambda = 1: Algorithm 1's k-step returns) written to "advantage" and "value_target", which A2CLoss
    then uses as they are. Why not `loss.value_estimator`: TorchRL's GAE evaluates V(next) with
    is_init = next is_init OR is_init, which zeroes the h_t our feed-forward critic reads at the first step of
    every episode (a bias of the step-0 target, measured 2.1 against |V| ~ 5.7). Here V(next) sees the true
    ("next", ...) inputs; the critic masks h only at real episode starts."""
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    keys = critic.in_keys
    value = critic(data.select(*keys, strict=False))["state_value"]
    nxt = data["next"]
    next_value = critic(nxt.select(*keys, strict=False))["state_value"]
    advantage, target = generalized_advantage_estimate(
        gamma, lmbda, value, next_value, nxt["reward"], nxt["done"], nxt["terminated"], time_dim=data.ndim - 1)
    data.set("advantage", advantage)
    data.set("value_target", target)
    data.set("state_value", value)
    nxt.set("state_value", next_value)
    return data


def zero_hidden_at_episode_starts(data: TensorDictBase, keys: list[str]) -> TensorDictBase:
    """TorchRL's recurrent mode starts every trajectory window from the stored hidden input; make sure it is
    zero at episode starts (the primers already reset it; this keeps a stale state out of the loss pass)."""
    if keys:
        is_init = data["is_init"]
        for key in keys:
            h = data[key]
            data.set(key, torch.where(is_init.reshape(*is_init.shape[:-1], 1, 1), 0.0, h))
    return data


def shape_rewards(cfg: DictConfig, data: TensorDictBase, normalizer: torch.nn.Module | None = None
                  ) -> TensorDictBase:
    """The rewards the critic's targets use: train.distance_reward adds -c |q_{t+1} - q_target| (m, the
    observation's first three entries), train.precision_reward -c (1 - exp(-|q_{t+1} - q_target| / s)) with s =
    train.precision_scale, train.normalize_return divides by the running std of the discounted
    return (`normalizer`, updated with this batch first), then train.reward_scale scales. Training only: the
    env's reward, the logged episode returns and every evaluation stay the paper's. data: [envs, time]."""
    t = cfg.train
    reward = data["next", "reward"]
    distance_weight = float(t.get("distance_reward", 0.0) or 0.0)
    precision_weight = float(t.get("precision_reward", 0.0) or 0.0)
    if distance_weight or precision_weight:
        distance = data["next", "observation"][..., :3].norm(dim=-1, keepdim=True)
        if distance_weight:
            reward = reward - distance_weight * distance
        if precision_weight:
            scale = float(t.get("precision_scale", 0.1))
            reward = reward - precision_weight * (1.0 - torch.exp(-distance / scale))
    if normalizer is not None:
        reward = normalizer(reward, data["next", "done"])
    reward_scale = float(t.reward_scale)
    if reward_scale != 1.0:
        reward = reward * reward_scale
    if reward is not data["next", "reward"]:
        data.set(("next", "reward"), reward)
    return data


def clip_gradients(cfg: DictConfig, actor, critic, loss_module) -> torch.Tensor:
    """Clip to train.max_grad_norm, jointly (the paper / A2C's global norm) or per network ("separate": the
    critic's large value-error gradients then do not shrink the policy gradient). Returns the total norm."""
    max_norm = float(cfg.train.max_grad_norm)
    if cfg.train.clip_grad == "joint":
        return torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_norm)
    if cfg.train.clip_grad == "separate":
        a = torch.nn.utils.clip_grad_norm_(actor.parameters(), max_norm)
        c = torch.nn.utils.clip_grad_norm_(critic.parameters(), max_norm)
        return torch.linalg.vector_norm(torch.stack([a, c]))
    raise ValueError(f"train.clip_grad must be joint or separate, got {cfg.train.clip_grad!r}")


def adapt_learning_rate(cfg: DictConfig, optimizer: torch.optim.Optimizer, kl: float) -> None:
    """train.desired_kl (rsl_rl's adaptive schedule): divide every group's rate by 1.5 when the minibatch's
    approximate KL (ClipPPOLoss's "kl_approx", measured before its step) exceeds 2 x desired_kl, multiply it by
    1.5 below desired_kl / 2, the base rate kept within [1e-5, 1e-2]. The rates live in the optimizer's state,
    so checkpoints and resumes carry them."""
    desired = float(cfg.train.desired_kl)
    factor = 1 / 1.5 if kl > 2.0 * desired else 1.5 if kl < 0.5 * desired else 1.0
    if factor == 1.0:
        return
    for group in optimizer.param_groups:
        scale = group.get("lr_scale", 1.0)
        group["lr"] = min(max(group["lr"] / scale * factor, 1e-5), 1e-2) * scale


def learner_means(loss_td: TensorDictBase, num_learners: int, terms: Sequence[str]) -> dict[str, torch.Tensor]:
    """{term: [K]} each learner's mean of the unreduced loss terms (rows [K * n, ...], learner-major)."""
    return {key: loss_td[key].reshape(num_learners, -1).mean(1) for key in terms if key in loss_td.keys()}


def learner_grad_norms(params: Sequence[nn.Parameter], num_learners: int) -> torch.Tensor:
    """[K] the gradient norm of each learner over stacked `params` (their slices k): the norm of the per-tensor
    norms, as clip_grad_norm_ computes it."""
    norms = [torch.linalg.vector_norm(p.grad.reshape(num_learners, -1), dim=1) for p in params if p.grad is not None]
    if not norms:  # a network outside this step's loss (critic-only updates): norm 0, as clip_grad_norm_ says
        return torch.zeros(num_learners)
    return torch.linalg.vector_norm(torch.stack(norms, 1), dim=1)


def clip_per_learner(params: Sequence[nn.Parameter], num_learners: int, max_norm: float) -> torch.Tensor:
    """clip_grad_norm_(learner k's slices of `params`, max_norm) for every k at once; the [K] norms before it."""
    norm = learner_grad_norms(params, num_learners)
    coef = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    for p in params:
        if p.grad is not None:
            p.grad.mul_(coef.view(-1, *[1] * (p.grad.ndim - 1)))
    return norm


def clip_learner_gradients(cfg, actor, critic, num_learners: int) -> torch.Tensor:
    """train.clip_gradients per learner: each learner's slices are clipped by its own norm (joint: over actor
    and critic; separate: each network on its own), with clip_grad_norm_'s arithmetic. Returns the [K] total
    norms (for separate, the norm of the two networks' norms, as the single-learner function)."""
    max_norm = float(cfg.train.max_grad_norm)

    def clip(params: list[nn.Parameter]) -> torch.Tensor:
        return clip_per_learner(params, num_learners, max_norm)

    actor_params, critic_params = list(actor.parameters()), list(critic.parameters())
    if cfg.train.clip_grad == "joint":
        return clip(actor_params + critic_params)
    if cfg.train.clip_grad == "separate":
        return torch.stack([clip(actor_params), clip(critic_params)]).norm(dim=0)
    raise ValueError(f"train.clip_grad must be joint or separate, got {cfg.train.clip_grad!r}")


@torch.no_grad()
def scaled_step(optimizer: torch.optim.Optimizer, lr_factors: torch.Tensor | None) -> None:
    """optimizer.step() with learner k's step of every stacked parameter scaled by lr_factors[k] (None: all 1):
    per-learner learning rates over one optimizer. Adam's and RMSprop's steps are linear in the rate and their state
    (the gradients' moments) does not depend on it, so the scaled step is exactly the step of an optimizer at rate
    lr_factors[k] x the group's, float rounding aside (learner k with factor 1 is left bit for bit as stepped)."""
    if lr_factors is None:
        optimizer.step()
        return
    params = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
    before = [p.clone() for p in params]
    optimizer.step()
    extra = lr_factors - 1.0
    for p, b in zip(params, before):
        p.addcmul_(p - b, extra.view(-1, *[1] * (p.ndim - 1)))  # p + (factor - 1) x the step just taken


def with_aux(loss_module, loss_td: TensorDictBase, batch: TensorDictBase, anchor=None) -> TensorDictBase:
    """loss_td plus "loss_aux" (train.aux_disturbance_coeff) when the loss carries a disturbance read-out, and
    "loss_anchor" (train.anchor_coeff: training.anchor.ImitationAnchor) when the learner has an anchor."""
    readout = getattr(loss_module, "disturbance_readout", None)
    if readout is not None:
        loss_td.set("loss_aux", readout(batch))
    if anchor is not None:
        loss_td.set("loss_anchor", anchor.loss(batch))
    return loss_td


def gradient_step(loss_td: TensorDictBase, learners: Learners, critic_only: bool = False
                  ) -> tuple[object, torch.Tensor]:
    """One optimizer step on the loss terms; returns (the step's losses as the learners report them, the gradient
    norm(s)). Raises NonFiniteError before the step on a non-finite loss or gradient norm (the weights, and the
    checkpoints, stay good)."""
    loss, losses = learners.loss_of(loss_td, ("loss_critic",) if critic_only else LOSS_TERMS)
    learners.check_finite(loss, "loss")
    learners.optimizer.zero_grad(set_to_none=True)
    loss.sum().backward()  # K learners: learner k's parameters see only their own loss
    grad_norm = learners.clip_gradients()
    learners.check_finite(grad_norm, "gradient norm")
    learners.step()
    return losses, grad_norm


def rl_update(cfg: DictConfig, data: TensorDictBase, learners: Learners, critic_only: bool = False
              ) -> tuple[TensorDictBase, object, torch.Tensor]:
    """One A2C (train.algorithm=a2c) or PPO update of every learner on a collected batch (the training loop's body;
    bench.ProjectA2C times this very function): [K * envs, time] reshape, zeroed hidden inputs at episode starts,
    reward shaping, advantages (no grad), then one gradient step (A2C) or train.ppo_epochs passes of
    train.ppo_minibatches minibatches of whole environments (PPO: each keeps its 20-step sequences and their stored
    initial recurrent states, the usual recurrent-PPO choice; the behaviour log-probabilities computed once, before
    the first step). Returns (data, the last step's losses, the gradient norm(s): for PPO their mean over the steps).
    critic_only: step the critic's loss alone (after a warm start, so that the cloned actor waits for a critic
    fitted to it)."""
    t = cfg.train
    data = data.reshape(learners.count * learners.num_envs, -1)  # [envs, time]: recurrent losses need sequences
    zero_hidden_at_episode_starts(data, learners.h_keys)
    anchor = getattr(learners, "anchor", None)
    if anchor is not None:  # every batch, critic-only ones too: the frozen reference's recurrent state follows them
        anchor.label(data)
    # the critic fits shaped / normalised / scaled returns; logged episode rewards stay the env's
    shape_rewards(cfg, data, learners.return_normalizer)
    with torch.no_grad():
        compute_advantages(data, learners.critic, float(t.gamma), float(t.gae_lambda))
        if bool(t.normalize_advantage):  # per learner: each run standardises its own batch
            learners.normalize_advantages(data)
    loss_module = learners.loss
    if not isinstance(loss_module, ClipPPOLoss):
        losses, grad_norm = gradient_step(with_aux(loss_module, loss_module(data), data, anchor), learners,
                                          critic_only)
        return data, losses, grad_norm
    actor = learners.actor
    with torch.no_grad(), set_recurrent_mode(True):
        dist = actor.get_dist(data.select(*actor.in_keys, strict=False).copy())
        data.set("action_log_prob", dist.log_prob(data["action"]))
    # near-equal minibatches of whole environments (fewer when there are fewer environments than minibatches)
    minibatches = max(1, min(int(t.ppo_minibatches), learners.num_envs))
    norms = []
    adaptive = t.get("desired_kl") is not None and not critic_only
    for _ in range(int(t.ppo_epochs)):
        for idx in learners.minibatches(minibatches):
            batch = data[idx]
            loss_td = with_aux(loss_module, loss_module(batch), batch, anchor)
            if adaptive:
                adapt_learning_rate(cfg, learners.optimizer, float(loss_td["kl_approx"]))
            losses, grad_norm = gradient_step(loss_td, learners, critic_only)
            norms.append(grad_norm)
    return data, losses, torch.stack(norms).mean(0)
