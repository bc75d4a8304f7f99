"""The stacked networks of a population (issue 15): K independent learners of one method evaluated in one call.

A population is built from K ordinary (actor, critic) pairs of `dobnet_trl.models.networks.make_actor_critic` by
stacking each parameter into a [K, ...] tensor. Every network block is replaced by its stacked twin (a Linear by batched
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

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type
from torch import nn
from torchrl.modules import GRUModule, IndependentNormal, ProbabilisticActor
from torchrl.modules.tensordict_module.rnn import recurrent_mode

from dobnet_trl.models.plain_actor import PlainActor, flat_key, split_actor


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
    dobnet_trl.models.plain_actor.GRUStep). Parameters keep nn.GRU's names (`weight_hh_l0` [K, 3H, H], ...), except the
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

