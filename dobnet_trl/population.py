"""Many learners in one process (issue 15): K independent learners of one method evaluated in one call.

A population is built from K ordinary (actor, critic) pairs of `dobnet_trl.models.make_actor_critic` by stacking
each parameter into a [K, ...] tensor. Every network block is replaced by its stacked twin (a Linear by batched
matmuls, torch.baddbmm; a GRU written out with batched matmuls; parameter-free blocks such as ScaledConcat, Tanh,
ForceUnits and CriticInput are shared as they are), so one call evaluates all K parameter sets. Why not
`torch.func.functional_call` + `vmap` over the K modules: in torch 2.13 vmap has no batching rule for
`aten::gru.input` (it raises), and a Python loop over K nn.GRUs is what we want to avoid (measured on one core,
K=8 x 16 envs, one step: K nn.GRU calls 1.06 ms, one stacked baddbmm GRU 0.23 ms).

Layout: the env batch is [K * N] (learner k owns rows k*N .. (k+1)*N - 1) and the modules view it as [K, N]; a
training batch is [K * N, T] (time last, as TorchRL's recurrent mode wants) viewed as [K, N, T]. The actor is a
ProbabilisticActor over one PopulationNet, so TorchRL's ClipPPOLoss / A2CLoss run on it unchanged; in recurrent
mode (the losses) the net runs whole sequences with TorchRL's semantics (the stored hidden state is read at t = 0
and at every "is_init" step), outside it (collection) one step per element with the hidden zeroed at "is_init".

`unstack` writes learner k's slice back into an ordinary actor / critic (per-learner checkpoints that
`python -m dobnet_trl.evaluate checkpoint=...` loads like any other).
"""

from __future__ import annotations

import copy
import math
import signal
import sys
import time
from pathlib import Path
from typing import Sequence

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type
from torch import nn
from torchrl.modules import GRUModule, IndependentNormal, ProbabilisticActor
from torchrl.modules.tensordict_module.rnn import recurrent_mode, set_recurrent_mode

from dobnet_trl.config import population_unsupported
from dobnet_trl.plain_actor import PlainActor, flat_key, split_actor
# Every helper of the ordinary training loop this module reuses, in one place (train.py is being split up: when a
# helper moves, only this import changes).
from dobnet_trl.train import (FINAL_NAME, RESUME_MAY_CHANGE, WARM_START_PROGRESS, CheckpointError, CheckpointWriteError,
                              NonFiniteError, checkpoint_write_failed,
                              ResetRNGRecorder, TrainingError, TrainingInterrupted, _checkpoints, _finish_wandb, _flatten, _say,
                              _StopOnSignal, _under, checkpoint_interval, compute_advantages, learner_learning_rates,
                              learning_rate, load_checkpoint, make_env, make_logger, make_loss, make_models,
                              make_optimizer, save_checkpoint, shape_rewards, start_run, warm_start_interrupted,
                              zero_hidden_at_episode_starts)
from dobnet_trl.warm_start import WarmStartResult, cloning_errors, dagger, warm_record, warm_start_source

__all__ = ["StackedLinear", "StackedGRU", "StackedNormalScale", "PopulationNet", "PopulationPolicy", "Population",
           "make_population", "population_net", "unstack", "parameter_pairs", "make_population_loss",
           "population_update", "clip_learner_gradients", "clip_per_learner", "population_cloning_step",
           "learner_means", "learner_rows", "train_population", "learner_seeds", "learner_config", "scaled_step"]


def learner_rows(k: int, num_envs: int) -> slice:
    """The rows of learner k in the population's [K * num_envs] env batch."""
    return slice(k * num_envs, (k + 1) * num_envs)


# ---------------------------------------------------------------------------------------------------- blocks
class StackedLinear(nn.Module):
    """K nn.Linear maps in one call: x [K, M, in] -> [K, M, out]. Parameters `bias` [K, out] (the single
    Linear's name with a leading learner dim) and `weight_t` [K, in, out], the single `weight`s transposed:
    a batched matmul with a transposed view was 10-20 % slower, forward and backward (measured at K = 16)."""

    TRANSPOSED = {"weight_t": "weight"}  # stacked name -> the single module's name (slice k transposed)

    def __init__(self, linears: Sequence[nn.Linear]):
        super().__init__()
        if any(lin.bias is None for lin in linears):
            raise NotImplementedError("StackedLinear: Linear layers with biases only")
        self.weight_t = nn.Parameter(torch.stack([lin.weight.detach().t() for lin in linears]).contiguous())
        self.bias = nn.Parameter(torch.stack([lin.bias.detach() for lin in linears]).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight_t)


class StackedGRU(nn.Module):
    """K single-layer nn.GRUs written out with batched matmuls (PyTorch's gate order r, z, n; see
    dobnet_trl.export.GRUStep). Parameters keep nn.GRU's names (`weight_hh_l0` [K, 3H, H], ...), except the
    input weights, stored transposed as `weight_ih_t` [K, in, 3H] (see StackedLinear)."""

    TRANSPOSED = {"weight_ih_t": "weight_ih_l0"}

    def __init__(self, grus: Sequence[nn.GRU]):
        super().__init__()
        g = grus[0]
        if g.num_layers != 1 or g.bidirectional or not g.bias or not g.batch_first:
            raise NotImplementedError("StackedGRU: single-layer, unidirectional, batch-first GRUs with biases only")
        self.hidden_size = g.hidden_size
        self.weight_ih_t = nn.Parameter(torch.stack([m.weight_ih_l0.detach().t() for m in grus]).contiguous())
        for name in ("weight_hh_l0", "bias_ih_l0", "bias_hh_l0"):
            setattr(self, name, nn.Parameter(torch.stack([getattr(m, name).detach() for m in grus]).clone()))

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """W_i x + b_i for x [K, M, in] (all time steps of a sequence in one matmul)."""
        return torch.baddbmm(self.bias_ih_l0.unsqueeze(1), x, self.weight_ih_t)

    def cell(self, gi: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """h' from the input gates gi [K, M, 3H] and h [K, M, H]."""
        gh = torch.baddbmm(self.bias_hh_l0.unsqueeze(1), h, self.weight_hh_l0.transpose(1, 2))
        i_r, i_z, i_n = gi.chunk(3, -1)
        h_r, h_z, h_n = gh.chunk(3, -1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return n + z * (h - n)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """One step: x [K, M, in], h [K, M, H] -> h' [K, M, H]."""
        return self.cell(self.input_gates(x), h)

    def sequence(self, x: torch.Tensor, stored: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        """[K, B, T] pass as TorchRL's recurrent mode: x [K, B, T, in]; stored [K, B, T, H] the hidden inputs as
        collected (read at t = 0 and where `starts` [K, B, T] is set); returns the outputs [K, B, T, H]."""
        k, b, t_len, _ = x.shape
        # time-major inside ([K, T, B, ...]): each step's gates and gradients are one contiguous block per learner,
        # and only x and y (9 and 64 wide) change layout, not the 3H-wide gates and their gradients
        gi = self.input_gates(x.transpose(1, 2).reshape(k, t_len * b, -1)).view(k, t_len, b, -1)
        resets = starts.any(1).any(0).tolist()  # the steps where some episode starts (the rest skip the where)
        y = _GRURecurrence.apply(gi, stored.detach().transpose(1, 2), starts.transpose(1, 2), resets,
                                 self.weight_hh_l0, self.bias_hh_l0)
        return y.transpose(1, 2)


class _GRURecurrence(torch.autograd.Function):
    """The recurrent part of a stacked GRU over T steps, with its backward (BPTT) written out.

    Why: through autograd each step is ~12 small nodes, and at K = 8 learners x 4 envs per minibatch the
    update was bound by their overhead (and by the zero-filled gradients of T slices of the input gates); here
    the backward is a few elementwise ops written in place and one batched matmul per step, and the weight
    gradient one matmul over all steps. Time-major: gi [K, T, B, 3H] = W_i x + b_i (autograd differentiates
    it), stored [K, T, B, H] (data: the hidden restarts from it where `starts` [K, T, B]), w_hh [K, 3H, H],
    b_hh [K, 3H]; returns y [K, T, B, H]."""

    @staticmethod
    def forward(ctx, gi, stored, starts, resets, w_hh, b_hh):
        hs = gi.shape[-1] // 3
        # contiguous once per sequence: bmm with a transposed view was 2x slower at a few rows per learner
        w_t, bias = w_hh.transpose(1, 2).contiguous(), b_hh.unsqueeze(1)
        h = stored[:, 0]
        h_in, rzs, ns, h_ns, ys = [], [], [], [], []
        for t, g in enumerate(gi.unbind(1)):
            if t and resets[t]:
                h = torch.where(starts[:, t, :, None], stored[:, t], h)
            gh = torch.baddbmm(bias, h, w_t)
            h_n = gh[..., 2 * hs :]
            rz = torch.add(g[..., : 2 * hs], gh[..., : 2 * hs]).sigmoid_()
            n = torch.addcmul(g[..., 2 * hs :], rz[..., :hs], h_n).tanh_()
            h_in.append(h)
            h = torch.lerp(n, h, rz[..., hs:])  # (1 - z) n + z h
            rzs.append(rz), ns.append(n), h_ns.append(h_n), ys.append(h)
        ctx.save_for_backward(starts, w_hh, *(torch.stack(v, 1) for v in (h_in, rzs, ns, h_ns)))
        ctx.resets = resets
        return torch.stack(ys, 1)

    @staticmethod
    def backward(ctx, dy):
        starts, w_hh, h_in, rz, n, h_n = ctx.saved_tensors
        k, t_len, b, hs = h_in.shape
        # everything that does not depend on the incoming gradient, for all steps at once
        r, z = rz[..., :hs], rz[..., hs:].contiguous()
        a_n = (1 - z) * (1 - n * n)  # d h' / d a_n through h' = n + z (h - n), n = tanh(a_n)
        c_r = h_n * r * (1 - r)  # d a_n / d a_r (per unit of d a_n), a_r the pre-sigmoid r
        c_z = (h_in - n) * z * (1 - z)  # d h' / d a_z
        d_an = dy.new_empty(k, t_len, b, hs)
        d_gh = dy.new_empty(k, t_len, b, 3 * hs)  # d(W_h h + b_h); its r, z parts equal d(W_i x + b_i)'s
        dh = dy.new_zeros(k, b, hs)
        for t in reversed(range(t_len)):
            dh = dh + dy[:, t]
            g, d_an_t = d_gh[:, t], d_an[:, t]
            torch.mul(dh, a_n[:, t], out=d_an_t)
            torch.mul(d_an_t, c_r[:, t], out=g[..., :hs])
            torch.mul(dh, c_z[:, t], out=g[..., hs : 2 * hs])
            torch.mul(d_an_t, r[:, t], out=g[..., 2 * hs :])
            dh = torch.baddbmm(dh * z[:, t], g, w_hh)
            if t and ctx.resets[t]:  # a restart: the step read the stored hidden, not the carried one
                dh = torch.where(starts[:, t, :, None], 0.0, dh)
        d_gi = torch.cat([d_gh[..., : 2 * hs], d_an], -1)
        flat = d_gh.view(k, t_len * b, 3 * hs)
        d_w = torch.bmm(flat.transpose(1, 2), h_in.view(k, t_len * b, hs))
        return d_gi, None, None, None, d_w, flat.sum(1)


class StackedNormalScale(nn.Module):
    """K AddStateIndependentNormalScale heads: (loc [K, M, A]) -> (loc, scale) with each learner's own std."""

    def __init__(self, heads: Sequence[AddStateIndependentNormalScale]):
        super().__init__()
        h = heads[0]
        if any((m.scale_mapping, m.scale_lb) != (h.scale_mapping, h.scale_lb) for m in heads):
            raise ValueError("StackedNormalScale: the learners' scale mappings differ")
        self.scale_mapping, self.scale_lb = h.scale_mapping, h.scale_lb
        self.state_independent_scale = nn.Parameter(
            torch.stack([m.state_independent_scale.detach() for m in heads]).clone())

    def forward(self, loc: torch.Tensor, *others: torch.Tensor) -> tuple[torch.Tensor, ...]:
        from tensordict.nn.utils import mappings

        scale = self.state_independent_scale.unsqueeze(1).expand_as(loc)
        return (loc, mappings(self.scale_mapping)(scale).clamp_min(self.scale_lb), *others)


def _same_buffers(modules: Sequence[nn.Module]) -> bool:
    first = dict(modules[0].named_buffers())
    return all(set(dict(m.named_buffers())) == set(first)
               and all(torch.equal(b, first[n]) for n, b in m.named_buffers()) for m in modules[1:])


def stack_module(modules: Sequence[nn.Module]) -> nn.Module:
    """The stacked twin of K structurally equal modules (inputs [K, M, ...]). Parameter-free modules (their
    buffers equal) are shared as they are: they act on the last dim and broadcast over [K, M]."""
    first = modules[0]
    if any(type(m) is not type(first) for m in modules):
        raise ValueError(f"stack_module: modules of different types {[type(m).__name__ for m in modules]}")
    if not any(True for _ in first.parameters()):
        if not _same_buffers(modules):
            raise ValueError(f"stack_module: the learners' {type(first).__name__} buffers differ (input scales?)")
        return first
    if isinstance(first, nn.Linear):
        return StackedLinear(modules)
    if isinstance(first, AddStateIndependentNormalScale):
        return StackedNormalScale(modules)
    if isinstance(first, nn.Sequential):  # torchrl's MLP too (its forward is nn.Sequential's for one input)
        if any(len(m) != len(first) for m in modules):
            raise ValueError("stack_module: Sequential modules of different lengths")
        return nn.Sequential(*[stack_module([m[i] for m in modules]) for i in range(len(first))])
    raise NotImplementedError(f"stack_module: no stacked version of {type(first).__name__}")


# ---------------------------------------------------------------------------------------------------- network
class PopulationNet(TensorDictModuleBase):
    """A chain of stacked blocks over named tensordict keys, for K learners at once.

    `kinds[i]` is "gru" (a StackedGRU reading (value key, hidden key) and writing its output key, plus
    ("next", hidden key) in step mode) or "fn" (a stacked module: out_keys = block(*in_keys)). Writes `write`
    (the keys the loss and the training loop read, not every intermediate) and, in step mode, the next hidden
    states; in recurrent mode (the losses) no next hidden state, which nothing downstream reads."""

    def __init__(self, num_learners: int, blocks: Sequence[nn.Module], kinds: Sequence[str],
                 block_in: Sequence[Sequence[str]], block_out: Sequence[Sequence[str]], write: Sequence[str],
                 hidden_keys: Sequence[str] = ()):
        super().__init__()
        self.num_learners = int(num_learners)
        self.blocks = nn.ModuleList(blocks)
        self.kinds = list(kinds)
        self.block_in = [list(k) for k in block_in]
        self.block_out = [list(k) for k in block_out]
        self.hidden_keys = list(hidden_keys)
        self.write = list(write)
        inputs: list[str] = []
        produced: set[str] = set()
        for kind, ins, outs in zip(self.kinds, self.block_in, self.block_out):
            inputs += [k for k in ins if k not in produced and k not in inputs]
            produced.update(outs)
        if self.hidden_keys and "is_init" not in inputs:
            inputs.append("is_init")
        self.in_keys = inputs
        self.out_keys = self.write + [("next", k) for k in self.hidden_keys]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        nb, k = len(batch), self.num_learners
        if nb == 0 or batch[0] % k:
            raise ValueError(f"PopulationNet: the batch {tuple(batch)} must lead with K x envs (K = {k})")
        sequence = bool(self.hidden_keys) and bool(recurrent_mode()) and nb >= 2
        if sequence and nb != 2:
            raise ValueError(f"PopulationNet: recurrent mode needs a [K * envs, time] batch, got {tuple(batch)}")

        def view(x: torch.Tensor) -> torch.Tensor:  # [*batch, ...] -> [K, M, ...]
            return x.reshape(k, -1, *x.shape[nb:])

        env = {key: view(tensordict.get(key)) for key in self.in_keys}
        is_init = env.get("is_init")
        next_hiddens = []
        for kind, block, ins, outs in zip(self.kinds, self.blocks, self.block_in, self.block_out):
            if kind == "gru":
                x, stored = env[ins[0]], env[ins[1]].squeeze(-2)  # hidden: [K, M, 1, H] (TorchRL's layout)
                if sequence:
                    b, t_len = batch[0] // k, batch[1]
                    y = block.sequence(x.view(k, b, t_len, -1), stored.view(k, b, t_len, -1),
                                       is_init.view(k, b, t_len)).reshape(k, b * t_len, -1)
                else:
                    y = block(x, torch.where(is_init, 0.0, stored))
                    next_hiddens.append(y.unsqueeze(-2))
                env[outs[0]] = y
            else:
                out = block(*[env[key] for key in ins])
                if len(outs) == 1:
                    env[outs[0]] = out
                else:
                    env.update(zip(outs, out))
        for key in self.write:
            value = env[key]
            tensordict.set(key, value.reshape(*batch, *value.shape[2:]))
        for key, h in zip(self.hidden_keys, next_hiddens):
            tensordict.set(("next", key), h.reshape(*batch, *h.shape[2:]))
        return tensordict


def _actor_net(actors: Sequence) -> tuple[PopulationNet, PlainActor]:
    plains = [PlainActor(a) for a in actors]
    p = plains[0]
    if p.dist != "normal" or p.tanh_loc:
        # Only the Gaussian head (the default distribution) is stacked: the TanhNormal's bounds would need the
        # population's action spec threaded through.
        raise NotImplementedError("population: method.distribution=normal only")
    blocks = [StackedGRU([q.blocks[i] for q in plains]) if kind == "gru"
              else stack_module([q.blocks[i] for q in plains]) for i, kind in enumerate(p.kinds)]
    write = list(dict.fromkeys(["loc", "scale", p.loc_key, p.scale_key]))
    net = PopulationNet(len(actors), blocks, p.kinds, p.block_in, p.block_out, write, p.hidden_keys)
    return net, p


def _critic_net(critics: Sequence) -> PopulationNet:
    first = list(critics[0].module)
    blocks, ins, outs = [], [], []
    for i, m in enumerate(first):
        blocks.append(stack_module([list(c.module)[i].module for c in critics]))
        ins.append([flat_key(key) for key in m.in_keys])
        outs.append([flat_key(key) for key in m.out_keys])
    return PopulationNet(len(critics), blocks, ["fn"] * len(blocks), ins, outs, [outs[-1][0]])


class PopulationPolicy(TensorDictModuleBase):
    """The population actor's step for collection: the net, then a Gaussian draw (RANDOM exploration; the mean
    otherwise), the same arithmetic as the single-learner FastPolicy without building a distribution object."""

    def __init__(self, actor: ProbabilisticActor):
        super().__init__()
        _, head = split_actor(actor)
        self.net = population_net(actor)
        self.default_interaction_type = head.default_interaction_type
        keys = dict(zip(head.dist_keys, head.in_keys))
        self.loc_key, self.scale_key = keys["loc"], keys["scale"]
        self.in_keys = list(self.net.in_keys)
        self.out_keys = list(self.net.out_keys) + ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.net(tensordict)
        loc = tensordict.get(self.loc_key)
        mode = interaction_type() or self.default_interaction_type
        if mode is InteractionType.RANDOM:
            loc = loc + torch.randn_like(loc) * tensordict.get(self.scale_key)  # Normal.rsample
        tensordict.set("action", loc)
        return tensordict


def make_population(actors: Sequence, critics: Sequence, action_spec=None) -> tuple[ProbabilisticActor,
                                                                                      PopulationNet]:
    """(population actor, population critic) from K ordinary (actor, critic) pairs of make_actor_critic: the
    actor a ProbabilisticActor over one PopulationNet (IndependentNormal over the per-vehicle "force_loc" /
    "force_scale"), the critic a PopulationNet writing "state_value". The weights are copies: train the
    population, then `unstack` into ordinary modules. `action_spec`: the population env's (K * N vehicles)."""
    if len(actors) != len(critics) or not actors:
        raise ValueError("make_population: as many critics as actors, at least one")
    net, plain = _actor_net(actors)
    actor = ProbabilisticActor(
        net,
        in_keys={"loc": plain.loc_key, "scale": plain.scale_key},
        out_keys=["action"],
        spec=action_spec,
        distribution_class=IndependentNormal,
        return_log_prob=False,
    )
    return actor, _critic_net(critics)


def population_net(actor: ProbabilisticActor) -> PopulationNet:
    """The PopulationNet inside a population actor."""
    body, _ = split_actor(actor)
    return body if isinstance(body, PopulationNet) else list(body.module)[0]


def _actor_blocks(actor) -> nn.ModuleList:
    body, _ = split_actor(actor)
    return nn.ModuleList([m.gru if isinstance(m, GRUModule) else m.module for m in body.module])


def parameter_pairs(pop_actor: ProbabilisticActor, pop_critic: PopulationNet, actor, critic
                    ) -> list[tuple[nn.Parameter, nn.Parameter, bool]]:
    """(stacked parameter [K, ...], the ordinary actor's / critic's parameter it stacks, whether slice k is that
    parameter transposed) for every parameter. The stacked blocks keep the single modules' parameter names except
    those in their TRANSPOSED maps."""
    triples = []
    for stacked, single in ((population_net(pop_actor).blocks, _actor_blocks(actor)),
                            (pop_critic.blocks, nn.ModuleList([m.module for m in critic.module]))):
        for name, p in stacked.named_parameters():
            prefix, _, leaf = name.rpartition(".")
            renamed = getattr(stacked.get_submodule(prefix) if prefix else stacked, "TRANSPOSED", {}).get(leaf)
            single_name = f"{prefix}.{renamed}" if renamed and prefix else renamed or name
            triples.append((p, single.get_parameter(single_name), renamed is not None))
    return triples


def learner_slice(stacked: torch.Tensor, k: int, transposed: bool) -> torch.Tensor:
    """Learner k's tensor of a stacked parameter (or of its optimizer state) in the single module's layout."""
    return stacked[k].t() if transposed else stacked[k]


@torch.no_grad()
def unstack(pop_actor: ProbabilisticActor, pop_critic: PopulationNet, k: int, actor, critic) -> tuple:
    """Copy learner k's weights from the population into the ordinary `actor` and `critic` (made by
    make_actor_critic with the same method config); returns them."""
    for stacked, single, transposed in parameter_pairs(pop_actor, pop_critic, actor, critic):
        single.copy_(learner_slice(stacked, k, transposed))
    return actor, critic


# ---------------------------------------------------------------------------------------------------- update
def make_population_loss(cfg, actor: ProbabilisticActor, critic: PopulationNet):
    """train.make_loss over the population networks (ClipPPOLoss or A2CLoss as configured), unreduced: the
    update averages each learner's own terms (`learner_means`), so that the summed loss's gradient for learner
    k is exactly its ordinary run's (one mean over all K learners would be the same only up to a factor K, and
    not at all with unequal minibatches)."""
    loss = make_loss(cfg, actor, critic, training_aids=False)
    loss.reduction = "none"
    return loss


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


def population_cloning_step(actor: ProbabilisticActor, optimizer: torch.optim.Optimizer, batch: TensorDictBase,
                            u_max: torch.Tensor, max_grad_norm: float, num_learners: int,
                            stage: str = "step") -> list[float]:
    """warm_start.cloning_step for K learners: `batch` is [K * minibatch, T], learner k's episodes in block k.
    Each learner's loss is the mean over its own block and the update sums them, so learner k's gradient is the
    one cloning_step computes on its block; each is clipped by its own norm. Returns the K losses."""
    errors = cloning_errors(actor, batch, u_max)
    losses = errors.reshape(num_learners, -1).mean(1)
    if not bool(torch.isfinite(losses).all()):
        bad = [k for k, v in enumerate(losses.tolist()) if not math.isfinite(v)]
        raise FloatingPointError(f"non-finite behaviour-cloning loss in warm-start {stage} (learners {bad})")
    optimizer.zero_grad(set_to_none=True)
    losses.sum().backward()
    clip_per_learner(list(actor.parameters()), num_learners, max_grad_norm)
    optimizer.step()
    return losses.tolist()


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


def _gradient_step(cfg, loss_td: TensorDictBase, optimizer: torch.optim.Optimizer, actor, critic, num_learners: int,
                   critic_only: bool, lr_factors: torch.Tensor | None = None
                   ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    terms = ("loss_critic",) if critic_only else ("loss_objective", "loss_critic", "loss_entropy")
    means = learner_means(loss_td, num_learners, terms)
    per_learner = torch.stack(list(means.values())).sum(0)
    if not torch.isfinite(per_learner).all():
        bad = torch.nonzero(~torch.isfinite(per_learner)).flatten().tolist()
        raise NonFiniteError(f"non-finite loss of learner(s) {bad}")
    optimizer.zero_grad(set_to_none=True)
    per_learner.sum().backward()  # learner k's parameters see only their own mean loss
    norms = clip_learner_gradients(cfg, actor, critic, num_learners)
    if not torch.isfinite(norms).all():
        bad = torch.nonzero(~torch.isfinite(norms)).flatten().tolist()
        raise NonFiniteError(f"non-finite gradient norm of learner(s) {bad}")
    # Adam / RMSprop are elementwise: one over stacked parameters is K independent ones
    scaled_step(optimizer, lr_factors)
    return means, norms


def population_update(cfg, data: TensorDictBase, loss_module, optimizer: torch.optim.Optimizer,
                      actor: ProbabilisticActor, critic: PopulationNet, h_keys: list[str], num_learners: int,
                      num_envs: int, generators: Sequence[torch.Generator], critic_only: bool = False,
                      lr_factors: torch.Tensor | None = None
                      ) -> tuple[TensorDictBase, dict[str, torch.Tensor], torch.Tensor]:
    """train.a2c_update for K learners at once, each as its own ordinary run: data [K * num_envs, T]; the
    advantages normalised per learner; PPO minibatches drawn per learner from its own `generators[k]` (the same
    permutations as an ordinary run whose global RNG has that state), num_envs / M of each learner's envs per
    minibatch; per-learner losses and gradient clipping; learner k's steps at lr_factors[k] x the optimizer's
    rate (scaled_step). Returns (data, {term: [K] loss of the last step},
    [K] gradient norm, the mean over the steps)."""
    t = cfg.train
    k_count = num_learners
    data = data.reshape(k_count * num_envs, -1)
    zero_hidden_at_episode_starts(data, h_keys)
    shape_rewards(cfg, data)
    with torch.no_grad():
        compute_advantages(data, critic, float(t.gamma), float(t.gae_lambda))
        if bool(t.normalize_advantage):  # per learner: each run standardises its own batch
            adv = data["advantage"]
            flat = adv.reshape(k_count, -1)
            mean, std = flat.mean(1), flat.std(1).clamp_min(1e-8)
            shape = (k_count, -1) + (1,) * (adv.ndim - 1)
            data.set("advantage", ((adv.reshape(k_count, num_envs, *adv.shape[1:]) - mean.view(shape))
                                   / std.view(shape)).reshape(adv.shape))
    from torchrl.objectives import ClipPPOLoss

    if not isinstance(loss_module, ClipPPOLoss):
        means, norms = _gradient_step(cfg, loss_module(data), optimizer, actor, critic, k_count, critic_only,
                                      lr_factors)
        return data, means, norms
    with torch.no_grad(), set_recurrent_mode(True):
        dist = actor.get_dist(data.select(*actor.in_keys, strict=False).copy())
        data.set("action_log_prob", dist.log_prob(data["action"]))
    minibatches = max(1, min(int(t.ppo_minibatches), num_envs))
    offsets = (torch.arange(k_count) * num_envs).unsqueeze(1)
    norms = []
    for _ in range(int(t.ppo_epochs)):
        # K small randperms (one per learner's generator): index bookkeeping, not network work
        perms = torch.stack([torch.randperm(num_envs, generator=g) for g in generators]) + offsets
        for idx in perms.tensor_split(minibatches, dim=1):
            means, step_norms = _gradient_step(cfg, loss_module(data[idx.reshape(-1)]), optimizer, actor, critic,
                                               k_count, critic_only, lr_factors)
            norms.append(step_norms)
    return data, means, torch.stack(norms).mean(0)


# ---------------------------------------------------------------------------------------------------- builder
def _fast_optimizer(optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
    """The same optimizer, parameter groups and hyperparameters with the multi-tensor kernels: fused Adam
    (measured 3.7x faster than the per-tensor loop over K = 16 stacked DOB-Nets), foreach otherwise. Same
    arithmetic, float rounding aside (tests/test_population.py compares it with the ordinary optimizer)."""
    defaults = dict(optimizer.defaults)
    if isinstance(optimizer, torch.optim.Adam):
        defaults.update(fused=True, foreach=None)
    elif "foreach" in defaults:
        defaults["foreach"] = True
    groups = [{key: value for key, value in group.items() if key not in ("fused", "foreach")}
              for group in optimizer.param_groups]
    return type(optimizer)(groups, **defaults)


class Population:
    """K learners of cfg.method in one process: one env of K x num_envs vehicles, the K ordinary (actor, critic)
    pairs they started from (kept as templates for `unstack` into per-learner checkpoints), the population
    networks, loss, optimizer and per-learner minibatch generators.

    Learner k's initial weights are those of an ordinary run with `seed=seeds[k]`: the same torch.manual_seed
    and the same construction order as train._train (make_env builds one actor for its primers, then
    make_models). Its learning rate is `lrs[k]` (default: train.lr, a number or a list of K rates or of one):
    `self.cfg` is cfg with train.lr = lrs[0], the optimizer's rate, and the others scale its steps."""

    def __init__(self, cfg, num_learners: int, seeds: Sequence[int], num_envs: int | None = None,
                 env_seed: int | None = None, lrs: Sequence[float] | None = None):
        from dobnet_trl.models import hidden_keys, make_actor_critic

        if len(seeds) != num_learners:
            raise ValueError(f"{num_learners} learners need {num_learners} seeds, got {list(seeds)}")
        if lrs is None:
            lrs = list(cfg.train.lr) if OmegaConf.is_list(cfg.train.lr) else [cfg.train.lr]
        lrs = [float(r) for r in lrs] * (num_learners if len(lrs) == 1 else 1)
        if len(lrs) != num_learners:
            raise ValueError(f"{num_learners} learners need {num_learners} learning rates (or one), got {lrs}")
        self.lrs = lrs
        # relative to learner 0's rate (a factor of exactly 1 for learners at that rate); None: all at one rate
        self.lr_factors = None if len(set(lrs)) == 1 else torch.tensor([r / lrs[0] for r in lrs])
        cfg = copy.deepcopy(cfg)
        cfg.train.lr = lrs[0]
        self.cfg = cfg
        self.num_learners = int(num_learners)
        self.num_envs = int(num_envs if num_envs is not None else cfg.env.num_envs)
        self.seeds = [int(s) for s in seeds]
        self.env = make_env(cfg, num_envs=self.num_learners * self.num_envs,
                            seed=int(cfg.seed) if env_seed is None else int(env_seed))
        self.singles = []
        for s in self.seeds:
            torch.manual_seed(s)
            make_actor_critic(cfg.method, self.env, obs_scale=cfg.train.obs_scale)  # make_env's primer actor
            self.singles.append(make_models(cfg, self.env))
        self.actor, self.critic = make_population([a for a, _ in self.singles], [c for _, c in self.singles],
                                                  self.env.action_spec)
        self.loss = make_population_loss(cfg, self.actor, self.critic)
        self.optimizer = _fast_optimizer(make_optimizer(cfg, self.loss))
        self.h_keys = hidden_keys(cfg.method)
        self.generators = [torch.Generator().manual_seed(s) for s in self.seeds]

    @property
    def frames_per_batch(self) -> int:
        return self.num_learners * self.num_envs * int(self.cfg.train.frames_per_env)

    def collector(self, total_frames: int):
        """One TorchRL Collector over the whole population env (K x num_envs vehicles)."""
        from torchrl.collectors import Collector

        return Collector(self.env, PopulationPolicy(self.actor), frames_per_batch=self.frames_per_batch,
                         total_frames=total_frames, device=self.env.device, track_traj_ids=False)

    def update(self, data: TensorDictBase, critic_only: bool = False):
        return population_update(self.cfg, data, self.loss, self.optimizer, self.actor, self.critic, self.h_keys,
                                 self.num_learners, self.num_envs, self.generators, critic_only=critic_only,
                                 lr_factors=self.lr_factors)

    def warm_start(self, stop=lambda: False, say=print, progress: Path | None = None) -> list[WarmStartResult]:
        """The DAgger warm start (train.warm_start) of all K learners at once (warm_start.dagger): one env of K x
        num_envs vehicles and one teacher for them all, each learner taught on its own rows with its own teacher
        rows, minibatches and clipping. Adam over the stacked actor equals K Adams (elementwise), as in RL."""
        t = self.cfg.train
        optimizer = _fast_optimizer(torch.optim.Adam(self.actor.parameters(), lr=float(t.warm_start_lr)))
        max_norm = float(t.warm_start_max_grad_norm)

        def step(batch: TensorDictBase, u_max: torch.Tensor, stage: str) -> list[float]:
            return population_cloning_step(self.actor, optimizer, batch, u_max, max_norm, self.num_learners, stage)

        cfg = copy.deepcopy(self.cfg)
        cfg.env.num_envs = self.num_envs
        return dagger(cfg, self.actor, PopulationPolicy(self.actor), optimizer, step, self.seeds,
                      lambda **kw: make_env(cfg, **kw), stop, say, progress)

    def learner(self, k: int) -> tuple:
        """Learner k as an ordinary (actor, critic) pair (its template modules, overwritten with its weights)."""
        return unstack(self.actor, self.critic, k, *self.singles[k])

    @torch.no_grad()
    def load_learner(self, k: int, actor_state: dict | None = None, critic_state: dict | None = None) -> None:
        """Overwrite learner k's actor and/or critic weights with ordinary state dicts (the rest stays)."""
        actor, critic = self.learner(k)  # the templates first take the learner's current weights
        if actor_state is not None:
            actor.load_state_dict(actor_state)
        if critic_state is not None:
            critic.load_state_dict(critic_state)
        for stacked, single, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            stacked[k].copy_(single.t() if transposed else single)

    def learner_optimizer_state(self, k: int) -> dict:
        """Learner k's slice of the optimizer state as the state_dict of train.make_optimizer over its ordinary
        loss (the layout an ordinary checkpoint stores; Adam / RMSprop state is elementwise, so the slice is
        exactly that learner's state)."""
        actor, critic = self.singles[k]
        single = make_optimizer(self.cfg, make_loss(self.cfg, actor, critic))
        index = {id(p): i for i, p in enumerate(p for g in single.param_groups for p in g["params"])}
        state = {}
        for stacked, param, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            entry = self.optimizer.state.get(stacked)
            if entry:
                state[index[id(param)]] = {
                    key: (learner_slice(v, k, transposed).clone() if torch.is_tensor(v) and v.shape == stacked.shape
                          else v.clone() if torch.is_tensor(v) else v)
                    for key, v in entry.items()}
        out = single.state_dict()
        out["state"] = state
        factor = 1.0 if self.lr_factors is None else float(self.lr_factors[k])
        for group, pop_group in zip(out["param_groups"], self.optimizer.param_groups):
            group["lr"] = pop_group["lr"] * factor  # the schedule's current rate, the learner's own
        return out

    @torch.no_grad()
    def load_learner_optimizer_state(self, k: int, state_dict: dict) -> None:
        """The inverse of learner_optimizer_state: write an ordinary optimizer state_dict (learner k's) into the
        population optimizer's slices of learner k. Per-parameter tensors go to the learner's slice; the rest (the
        step count) is one value for the whole optimizer, equal for learners resumed at the same update."""
        actor, critic = self.singles[k]
        single = make_optimizer(self.cfg, make_loss(self.cfg, actor, critic))
        index = {id(p): i for i, p in enumerate(p for g in single.param_groups for p in g["params"])}
        saved = {int(i): entry for i, entry in state_dict["state"].items()}
        for stacked, param, transposed in parameter_pairs(self.actor, self.critic, actor, critic):
            entry = saved.get(index[id(param)])
            if not entry:
                continue
            target = self.optimizer.state[stacked]
            for key, value in entry.items():
                if torch.is_tensor(value) and value.shape == param.shape:
                    if key not in target:
                        target[key] = torch.zeros_like(stacked)
                    learner_slice(target[key], k, transposed).copy_(value)
                else:
                    target[key] = value.clone() if torch.is_tensor(value) else value
        if k == 0:  # the optimizer runs at learner 0's rate (the others scale its steps): take its current rate
            for pop_group, group in zip(self.optimizer.param_groups, state_dict["param_groups"]):
                pop_group["lr"] = float(group["lr"])


# ---------------------------------------------------------------------------------------------------- training
LEARNER_DIR = "learner_{}"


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


def learner_config(cfg, seed: int, lr: float) -> dict:
    """The config of the ordinary run a learner is the equal of (what its checkpoints store): its seed and rate."""
    out = OmegaConf.to_container(cfg, resolve=True)
    out["seed"] = int(seed)
    out["train"].update(learners=1, learners_seeds=None, lr=float(lr))
    return out


def population_resume_paths(resume) -> list[Path] | None:
    """The K learner checkpoints a train.resume names, when it names a population: a list of checkpoint files
    (learner k resumes from the k-th), or a population's run folder (learner_0/ ... learner_{K-1}/ inside it, no
    checkpoint of its own): each learner's checkpoint of the latest frame count that all learners reached
    (after a kill during the K writes, the folders' latest files can differ). None: an ordinary resume."""
    if not resume:
        return None
    if OmegaConf.is_list(resume) or isinstance(resume, (list, tuple)):
        return [Path(str(p)) for p in resume]
    folder = Path(str(resume))
    if not folder.is_dir() or _checkpoints(folder) or not (folder / LEARNER_DIR.format(0)).is_dir():
        return None
    dirs = []
    while (folder / LEARNER_DIR.format(len(dirs))).is_dir():
        dirs.append(folder / LEARNER_DIR.format(len(dirs)))
    names = [{p.name for p in _checkpoints(d)} for d in dirs]
    common = set.intersection(*names)
    if not common:
        raise TrainingError(f"train.resume={folder}: its learner folders hold no checkpoint of the same name "
                            f"({', '.join(f'{d.name}: {len(n)} checkpoints' for d, n in zip(dirs, names))}); "
                            "name the K checkpoints to resume as train.resume=[PATH_0,PATH_1,...]")
    latest = next(p.name for p in reversed(_checkpoints(dirs[0])) if p.name in common)  # final.pt sorts last
    return [d / latest for d in dirs]


def load_population_resume(cfg) -> tuple[dict | None, list[Path]]:
    """The population train.resume names (population_resume_paths): its K checkpoints, loaded and checked to be
    one run's learners at one point, as {"cfg": the population's config, "frames", "learners": the states,
    "paths", "exact"}. They must hold cfg.method, equal frames and updates, and configs that differ in the seed
    and the learning rate only. "exact": they are one population's checkpoints in their order, with the shared
    env's RNG state, so the resumed run continues it (at an episode boundary: equal to an uninterrupted run)."""
    paths = population_resume_paths(cfg.train.get("resume"))
    if paths is None and cfg.train.get("resume"):
        # once ignored: a fresh population with the defaults started in a new folder, the resume silently dropped
        raise TrainingError(
            f"train.resume={cfg.train.resume} is a one-learner run (not a population's folder with learner_0/ ... "
            f"inside, nor a list of one checkpoint per learner), but train.learners={cfg.train.learners}: resume "
            "it without train.learners, or start K learners from its actor with "
            f"train.warm_start_from={cfg.train.resume} (a new run)")
    if paths is None:
        return None, []
    if len(paths) < 2:
        raise TrainingError(f"train.resume={[str(p) for p in paths]} names one checkpoint: resume a single run "
                            "with train.resume=PATH (a population needs one checkpoint per learner)")
    states = [load_checkpoint(p) for p in paths]
    for path, state in zip(paths, states):
        if state.get("method") != cfg.method.name:
            raise TrainingError(f"train.resume checkpoint {path} is for method {state.get('method')!r}, "
                                f"not {cfg.method.name!r}")
        if not isinstance(state.get("cfg"), dict):
            raise CheckpointError(f"checkpoint {path} holds no training config: it cannot be resumed")

    def behaviour(state: dict) -> dict:
        flat = _flatten(state["cfg"])
        return {k: v for k, v in flat.items() if k not in ("seed", "train.lr", "train.learners_seeds")
                and not _under(k, RESUME_MAY_CHANGE)}

    reference = behaviour(states[0])
    for path, state in zip(paths[1:], states[1:]):
        other = behaviour(state)
        differ = sorted(k for k in reference.keys() | other.keys() if reference.get(k) != other.get(k))
        if differ:
            shown = ", ".join(f"{k}: {other.get(k)!r} ({paths[0].name}: {reference.get(k)!r})" for k in differ[:8])
            raise TrainingError(f"train.resume: {path} is not a learner of the same run as {paths[0]}: its config "
                                f"differs in {shown}{' ...' if len(differ) > 8 else ''} (learners may differ in "
                                "their seed and learning rate only)")
    points = [(int(s["frames"]), int(s["updates"])) for s in states]
    if len(set(points)) != 1:
        shown = ", ".join(f"{p} ({f:,} frames, {u} updates)" for p, (f, u) in zip(paths, points))
        raise TrainingError(f"train.resume: the learners' checkpoints are at different points ({shown}); a "
                            "population resumes its learners from one point: pick checkpoints of equal frames")

    seeds = [int(s["cfg"]["seed"]) for s in states]
    if len(set(seeds)) != len(seeds):
        raise TrainingError(f"train.resume: the checkpoints' seeds repeat ({seeds}): the learners would be copies")
    lrs = [float(s["cfg"]["train"]["lr"]) for s in states]
    records = [s.get("population") or {} for s in states]
    exact = (all(r.get("learner") == k and r.get("seeds") == seeds and r.get("learners") == len(states)
                 for k, r in enumerate(records)) and records[0].get("env_rng") is not None)
    pop_cfg = copy.deepcopy(states[0]["cfg"])
    pop_cfg["seed"] = int(records[0].get("seed", seeds[0])) if exact else seeds[0]
    pop_cfg["train"].update(learners=len(states), learners_seeds=seeds, lr=lrs[0] if len(set(lrs)) == 1 else lrs)
    return ({"cfg": pop_cfg, "frames": points[0][0], "learners": states, "paths": paths, "exact": exact}, paths)


def _check_population_config(cfg, options: bool = True) -> None:
    """train.learners >= 1 and, with `options`, none of the options a population refuses (before a resume, the
    config is today's defaults plus the command line: train_population checks the resumed config after)."""
    t = cfg.train
    if int(t.learners) < 1:
        raise TrainingError(f"train.learners must be >= 1, got {t.learners}")
    given = population_unsupported(cfg) if options else []
    if given:
        raise TrainingError(f"train.learners={t.learners} does not support {', '.join(given)} yet; train the "
                            "learners as separate runs (train.learners=1)")


def train_population(cfg) -> float:
    """`python -m dobnet_trl.train +method=NAME train.learners=K`: K learners of cfg.method in one process
    (train.train dispatches here). Returns the learners' mean of their recent mean episode rewards."""
    _check_population_config(cfg, options=not cfg.train.get("resume"))
    if not cfg.train.get("resume"):  # checked before any folder (a resume takes them from its checkpoints)
        learner_seeds(cfg)
        learner_learning_rates(cfg.train)
    run = start_run(cfg, population=True)
    try:
        _check_population_config(run.cfg)
        seeds = learner_seeds(run.cfg)
        lrs = [float(r) for r in learner_learning_rates(run.cfg.train)]
        with _StopOnSignal() as stop:
            return _train_population(run.cfg, run.run_dir, seeds, lrs, stop, run.resume, run.start_note)
    finally:
        run.close()


def _train_population(cfg, run_dir: Path, seeds: list[int], lrs: list[float], stop, resume: dict | None = None,
                      start_note: str = "") -> float:
    t = cfg.train
    k_count, num_envs = len(seeds), int(cfg.env.num_envs)
    dirs = [Path(run_dir) / LEARNER_DIR.format(k) for k in range(k_count)]  # start_run refused taken ones
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    frames, updates = 0, 0
    env_seed = int(cfg.seed)
    if resume is not None:
        frames, updates = int(resume["frames"]), int(resume["learners"][0]["updates"])
        if not resume["exact"]:
            # no shared env state to continue: seed it anew, but not with the seed whose episodes it began with
            env_seed += updates
            _say("note: these checkpoints hold no shared env state to continue (they are not one population's "
                 "learners in order, or were written before populations recorded it): the resumed run draws other "
                 "episodes than an uninterrupted one would, from the same distribution")
        elif not resume["learners"][0].get("at_episode_boundary", False):
            _say(f"note: resuming from checkpoints taken mid-episode ({frames:,} frames): the episodes in flight "
                 "restart, so the run will not match an uninterrupted one exactly.")
    rates = f"train.lr {lrs[0]:g}" if len(set(lrs)) == 1 else f"train.lr {', '.join(f'{r:g}' for r in lrs)}"
    _say(f"{cfg.method.name} on disturbance={cfg.disturbance.name}: {k_count} learners (seeds {seeds}; {rates}) x "
         f"{num_envs} envs x {t.frames_per_env} steps per update, {int(t.total_frames):,} frames each, run dir "
         f"{run_dir}{start_note}")
    pop = Population(cfg, k_count, seeds, num_envs=num_envs, env_seed=env_seed, lrs=lrs)
    recorder = next(tr for tr in pop.env.transform if isinstance(tr, ResetRNGRecorder))
    warm, cloned = None, False  # cloned: this process ran the DAgger warm start
    warms: list[dict | None] = [None] * k_count  # each learner's warm-start record
    recent: list[list[float]] = [[] for _ in range(k_count)]
    if resume is not None:
        for k, state in enumerate(resume["learners"]):
            pop.load_learner(k, actor_state=state["actor"], critic_state=state["critic"])
            pop.load_learner_optimizer_state(k, state["optimizer"])
            generator = (state.get("population") or {}).get("generator")
            if resume["exact"] and generator is not None:
                pop.generators[k].set_state(generator)
            recent[k] = list(state.get("recent_rewards", []))
        # each learner keeps its own warm-start record (K clones of K seeds each have their own DAgger history)
        warms = [state.get("warm_start") for state in resume["learners"]]
        warm = warms[0]
        record = resume["learners"][0].get("population") or {}
        if resume["exact"]:
            pop.env.base_env.set_rng_state(record["env_rng"])
    elif t.get("warm_start_from"):
        # RL from an earlier run's actor, as train._train does, for every learner: the seeds then differ in the
        # critics, the minibatches and the episodes only (a fine-tuning recipe over seeds from one clone)
        actor_state, warm = warm_start_source(t.warm_start_from, cfg.method.name)
        for k in range(k_count):
            pop.load_learner(k, actor_state=actor_state)
        warms = [warm] * k_count  # the one actor every learner started from
        _say(f"warm start of all {k_count} learners from {t.warm_start_from} ({warm['from_frames']:,} RL frames)")
    elif t.get("warm_start"):
        # DAgger from a classical teacher for all K learners in one process (Population.warm_start): one env and
        # one teacher for them all, each learner fitted to its own episodes. As in an ordinary run, a stop during
        # it writes no checkpoint, and its frames are reported, not counted in train.total_frames.
        _say(f"warm start: DAgger from {t.warm_start} for {k_count} learners ({t.warm_start_rounds} rounds of "
             f"{num_envs} episodes each)")
        progress = Path(run_dir) / WARM_START_PROGRESS
        results = pop.warm_start(stop=lambda: stop.signum is not None, say=_say, progress=progress)
        warms = [warm_record(cfg, r, learners=k_count) for r in results]  # each learner its own record
        warm, cloned = warms[0], True
        if stop.signum is not None:
            message = warm_start_interrupted(stop.signum, results[0].rounds, int(t.warm_start_rounds), progress)
            _say(message)
            raise TrainingInterrupted(message, exit_code=128 + int(stop.signum), checkpoint=None)
    critic_only_updates = int(t.warm_start_critic_updates) if warm is not None else 0
    total = int(t.total_frames)  # per learner, as in an ordinary run
    per_batch = num_envs * int(t.frames_per_env)
    batches = -(-max(0, total - frames) // per_batch)
    torch.manual_seed(int(cfg.seed))  # the collection's draws (one global RNG for the whole population env)
    collector = pop.collector(total_frames=batches * pop.frames_per_batch) if batches else None
    if resume is not None:
        torch.set_rng_state(resume["learners"][0]["torch_rng"])  # after the collector's construction, as at first
    logger = make_logger(cfg, run_dir)
    configs = [learner_config(cfg, s, lr) for s, lr in zip(seeds, lrs)]
    every = checkpoint_interval(cfg, num_envs)
    log_every = max(1, int(t.log_every_updates))
    schedule_lr = str(t.get("lr_schedule", "constant")) != "constant"

    def checkpoint(name: str, at_boundary: bool) -> list[Path]:
        paths = []
        # before the first reset (a clone's checkpoint at 0 frames) the env's state is the one that reset draws from
        env_rng = (recorder.state_before_reset if at_boundary and recorder.state_before_reset is not None
                   else pop.env.base_env.get_rng_state())
        for k in range(k_count):
            actor, critic = pop.learner(k)
            rewards = recent[k]
            state = {
                "cfg": configs[k], "method": cfg.method.name, "frames": frames, "updates": updates,
                "actor": actor.state_dict(), "critic": critic.state_dict(),
                "optimizer": pop.learner_optimizer_state(k),
                # the population's env and RNG are shared: no state that would replay this learner's episodes
                "env_rng": None, "torch_rng": torch.get_rng_state(), "at_episode_boundary": at_boundary,
                "reward_mean": sum(rewards) / len(rewards) if rewards else float("nan"),
                "recent_rewards": list(rewards), "warm_start": warms[k],
                # what a population resume restores (load_population_resume): the shared env's RNG state (at an
                # episode boundary the one before the collector's reset, which redraws the next episodes), the
                # population's seed and this learner's minibatch generator
                "population": {"learners": k_count, "learner": k, "seeds": seeds, "lrs": lrs, "seed": int(cfg.seed),
                               "env_rng": env_rng, "generator": pop.generators[k].get_state()},
            }
            try:
                save_checkpoint(dirs[k] / name, state)
            except CheckpointWriteError as err:
                raise TrainingError(checkpoint_write_failed(err, cfg, dirs[k], frames, resume_dir=Path(run_dir))
                                    ) from None
            paths.append(dirs[k] / name)
        return paths

    if cloned:  # the clones before any RL (frames 0), as an ordinary run writes: evaluable, and resumable for RL
        checkpoint(f"checkpoint_{0:012d}.pt", at_boundary=True)
        progress.unlink(missing_ok=True)  # its DAgger state is not needed any more
    start, frames_start = time.perf_counter(), frames  # the speed counts this process's frames (not a resume's)
    try:
        for data in (collector if collector is not None else ()):
            if schedule_lr:
                for group in pop.optimizer.param_groups:  # lr_scale: train.actor_lr_scale's actor group
                    group["lr"] = learning_rate(pop.cfg, frames) * group.get("lr_scale", 1.0)
            frames += per_batch
            updates += 1
            try:
                data, means, norms = pop.update(data, critic_only=updates <= critic_only_updates)
            except NonFiniteError as err:
                raise TrainingError(f"{err} at {frames:,} frames per learner (update {updates}); stopping. "
                                    "Try a lower train.lr.") from None
            done = data["next", "done"].reshape(k_count, -1)
            if done.any():
                # each learner's mean return and final distance over the episodes that ended in this batch
                ended = done.sum(1)
                returns = (data["next", "episode_reward"].reshape(k_count, -1) * done).sum(1) / ended.clamp_min(1)
                distance = data["next", "observation"][..., :3].norm(dim=-1).reshape(k_count, -1)
                distance = (distance * done).sum(1) / ended.clamp_min(1)
                for k, (n, r, d) in enumerate(zip(ended.tolist(), returns.tolist(), distance.tolist())):
                    if n:
                        recent[k] = (recent[k] + [r])[-20:]
                        if logger is not None:
                            logger.log_scalar(f"{LEARNER_DIR.format(k)}/train/episode_reward", r, step=frames)
                            logger.log_scalar(f"{LEARNER_DIR.format(k)}/train/final_distance", d, step=frames)
            if logger is not None and updates % log_every == 0:
                values = {key: v.tolist() for key, v in means.items()}
                values["grad_norm"] = norms.tolist()
                for k in range(k_count):
                    for key, v in values.items():
                        logger.log_scalar(f"{LEARNER_DIR.format(k)}/train/{key}", v[k], step=frames)
                logger.log_scalar("train/frames_per_s",
                                  k_count * (frames - frames_start) / max(time.perf_counter() - start, 1e-9),
                                  step=frames)
            if frames % every == 0 and frames < total:
                checkpoint(f"checkpoint_{frames:012d}.pt", at_boundary=True)
            if stop.signum is not None and frames < total:
                break
        at_boundary = (frames // num_envs) % int(cfg.env.max_steps) == 0
        if stop.signum is not None and frames < total:
            paths = checkpoint(f"checkpoint_{frames:012d}.pt", at_boundary=at_boundary)
            message = (f"interrupted by {signal.Signals(stop.signum).name} at {frames:,} frames per learner; "
                       f"checkpoints {paths[0].parent.parent}/learner_*/{paths[0].name}. Resume with: python -m "
                       f"dobnet_trl.train +method={cfg.method.name} train.resume={paths[0].parent.parent}")
            _say(message)
            raise TrainingInterrupted(message, exit_code=128 + int(stop.signum), checkpoint=paths[0])
        paths = checkpoint(FINAL_NAME, at_boundary=at_boundary)
    finally:
        if collector is not None:
            collector.shutdown()
        if logger is not None and cfg.logger.backend == "wandb":
            _finish_wandb(logger, sys.exc_info()[1])
    means = [sum(r) / len(r) for r in recent if r]
    fps = k_count * (frames - frames_start) / max(time.perf_counter() - start, 1e-9)
    result = sum(means) / len(means) if means else float("nan")
    _say(f"done: {k_count} learners x {frames:,} frames ({fps:,.0f} frames/s in all), mean episode reward "
         f"{result:.2f}; checkpoints {paths[0].parent.parent}/learner_*/{FINAL_NAME}")
    return result
