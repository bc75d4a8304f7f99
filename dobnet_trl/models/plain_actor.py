"""The learned actor as plain PyTorch over the TorchRL actor's own sub-modules (shared weights, no copy).

- `PlainActor`: the actor's parameter network evaluated on named tensors, with its action distribution's
  arithmetic (deterministic action, sample, log-probability, entropy) written out as TorchRL computes it.
- `GRUStep`: one step of a single-layer `nn.GRU`, written out (exportable and compilable).
- `FastPolicy`: the actor's step as one TensorDictModule, what the training collector runs (the same samples as
  the ProbabilisticActor, without the per-module tensordict traffic).

`dobnet_trl.models.export` builds the exported controller on PlainActor; the training collector
(`dobnet_trl.training.builders.make_collector`) runs FastPolicy.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import torch
from tensordict.nn import (InteractionType, ProbabilisticTensorDictModule, TensorDictModule, TensorDictModuleBase,
                           TensorDictSequential)
from tensordict.nn.probabilistic import interaction_type
from torch import nn
from torchrl.modules import GRUModule, IndependentNormal, TanhNormal

__all__ = ["PlainActor", "GRUStep", "FastPolicy", "split_actor"]


def flat_key(key) -> str:
    if isinstance(key, tuple):
        return "/".join(key)
    return str(key)


def split_actor(actor) -> tuple[Any, Any]:
    """(TensorDictSequential of parameter modules, probabilistic head) of a ProbabilisticActor."""
    modules = list(actor.module)
    if len(modules) != 2 or not isinstance(modules[1], ProbabilisticTensorDictModule):
        raise NotImplementedError(f"expected ProbabilisticActor(TensorDictSequential, head), got {type(actor).__name__}"
                                  f" with modules {[type(m).__name__ for m in modules]}")
    body = modules[0]
    if not isinstance(body, TensorDictSequential):
        body = TensorDictSequential(body)
    return body, modules[1]


def _tanh_log_abs_det(z: torch.Tensor) -> torch.Tensor:
    # torch.distributions.TanhTransform.log_abs_det_jacobian, written out
    return 2.0 * (math.log(2.0) - z - nn.functional.softplus(-2.0 * z))



def _store(values: dict, keys, out) -> None:
    """Write a block's output(s) under its out keys (one tensor or a tuple of them)."""
    if len(keys) == 1:
        values[keys[0]] = out
    else:
        for k, v in zip(keys, out):
            values[k] = v

class GRUStep(nn.Module):
    """One step of a single-layer nn.GRU written out, holding the GRU's own Parameters (shared, not copied).
    PyTorch's gate order r, z, n: r = s(W_ir x + b_ir + W_hr h + b_hr), z = s(W_iz x + b_iz + W_hz h + b_hz),
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn)), h' = (1 - z) * n + z * h."""

    def __init__(self, gru: nn.GRU):
        super().__init__()
        if gru.num_layers != 1 or gru.bidirectional or not gru.bias:
            raise NotImplementedError("GRUStep: single-layer, unidirectional GRUs with biases only")
        self.weight_ih, self.weight_hh = gru.weight_ih_l0, gru.weight_hh_l0
        self.bias_ih, self.bias_hh = gru.bias_ih_l0, gru.bias_hh_l0

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        gi = nn.functional.linear(x, self.weight_ih, self.bias_ih)
        gh = nn.functional.linear(h, self.weight_hh, self.bias_hh)
        i_r, i_z, i_n = gi.chunk(3, -1)
        h_r, h_z, h_n = gh.chunk(3, -1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return (1 - z) * n + z * h


class PlainActor(nn.Module):
    """The actor's parameter network as plain PyTorch, no tensordict: the same sub-modules (shared weights),
    evaluated in the same order on named tensors.

    Blocks: a TensorDictModule becomes `out_keys = module(*in_keys)`; a GRUModule becomes one step (or, in
    `sequence`, a whole [B, T] pass) of its `nn.GRU`, reading its input hidden key and writing
    `("next", hidden_key)`, with TorchRL's semantics (hidden zeroed where "is_init" on a single step; restarted from
    the stored hidden at every "is_init" in a sequence, as recurrent mode does).

    `input_keys`: the tensors the actor reads besides its hidden states and "is_init"; `hidden_keys`: the GRUs'
    hidden keys in order; `hidden_shapes`: (num_layers, H) each. The action head's distribution (TanhNormal with
    bounds low/high, optionally tanh_loc/upscale; or IndependentNormal) is evaluated by `deterministic`, `sample`,
    `log_prob` and `entropy`, with TorchRL's arithmetic.
    """

    def __init__(self, actor):
        super().__init__()
        body, head = split_actor(actor)
        self.blocks = nn.ModuleList()
        self.kinds: list[str] = []
        self.block_in: list[list[str]] = []
        self.block_out: list[list[str]] = []
        self.hidden_keys: list[str] = []
        self.hidden_shapes: list[tuple[int, int]] = []
        written: set[str] = set()
        inputs: list[str] = []
        for m in body.module:
            if isinstance(m, GRUModule):
                gru = m.gru
                if not isinstance(gru, nn.GRU) or gru.bidirectional or not gru.batch_first:
                    raise NotImplementedError("only unidirectional batch-first nn.GRU GRUModules are supported")
                value_key, hidden_key = flat_key(m.in_keys[0]), flat_key(m.in_keys[1])
                out_key = flat_key(m.out_keys[0])
                if m.out_keys[1] != ("next", hidden_key) and flat_key(m.out_keys[1]) != f"next/{hidden_key}":
                    raise NotImplementedError(f"GRUModule must write ('next', {hidden_key!r}), got {m.out_keys[1]}")
                self.kinds.append("gru")
                self.block_in.append([value_key, hidden_key])
                self.block_out.append([out_key])
                self.blocks.append(gru)
                self.hidden_keys.append(hidden_key)
                self.hidden_shapes.append((gru.num_layers, gru.hidden_size))
                used = [value_key]
                produced = [out_key]
            elif isinstance(m, TensorDictModule):
                in_keys = [flat_key(k) for k in m.in_keys]
                out_keys = [flat_key(k) for k in m.out_keys]
                self.kinds.append("fn")
                self.block_in.append(in_keys)
                self.block_out.append(out_keys)
                self.blocks.append(m.module)
                used, produced = in_keys, out_keys
            else:
                raise NotImplementedError(f"cannot convert actor block {type(m).__name__}")
            for key in used:
                if key not in written and key not in inputs and key != "is_init":
                    inputs.append(key)
            written.update(produced)
        self.input_keys = [k for k in inputs if k not in self.hidden_keys]
        # The same blocks with each single-layer GRU as its written-out step (shared Parameters), for cell=True.
        self.cell_blocks = nn.ModuleList(
            [GRUStep(b) if kind == "gru" and b.num_layers == 1 and b.bias else b
             for kind, b in zip(self.kinds, self.blocks)])
        self._init_head(head, written)

    def _init_head(self, head, written: set[str]) -> None:
        """The distribution: TanhNormal(low, high[, tanh_loc, upscale]) or IndependentNormal, read from the
        ProbabilisticTensorDictModule's dist_keys -> tensordict keys."""
        keys = dict(zip(head.dist_keys, [flat_key(k) for k in head.in_keys]))
        if set(keys) != {"loc", "scale"} or not set(keys.values()) <= written:
            raise NotImplementedError(f"the action head must read loc and scale written by the network, got {keys}")
        self.loc_key, self.scale_key = keys["loc"], keys["scale"]
        kwargs = dict(head.distribution_kwargs or {})
        cls = head.distribution_class
        self.tanh_loc = bool(kwargs.pop("tanh_loc", False))
        self.upscale = float(kwargs.pop("upscale", 5.0))
        if cls is TanhNormal:
            self.dist = "tanh_normal"
            low = torch.as_tensor(kwargs.pop("low", -1.0), dtype=torch.float32)
            high = torch.as_tensor(kwargs.pop("high", 1.0), dtype=torch.float32)
            if kwargs.pop("safe_tanh", True) is not True or kwargs.pop("event_dims", None) not in (None, 1):
                raise NotImplementedError("TanhNormal: only the default safe_tanh / event_dims are supported")
        elif cls is IndependentNormal:
            self.dist = "normal"
            if self.tanh_loc:  # IndependentNormal ignores tanh_loc at construction (only update() applies it)
                raise NotImplementedError("IndependentNormal with tanh_loc is not supported")
            low, high = torch.tensor(-1.0), torch.tensor(1.0)
            kwargs.pop("event_dim", None)
        else:
            raise NotImplementedError(f"only TanhNormal and IndependentNormal heads are supported, got {cls}")
        if kwargs:
            raise NotImplementedError(f"{cls.__name__} options {sorted(kwargs)} are not supported")
        # TanhNormal's affine part: loc = (high + low) / 2, scale = (high - low) / 2, exactly as it builds them.
        self.register_buffer("low", low.clone(), persistent=False)
        self.register_buffer("high", high.clone(), persistent=False)
        self.register_buffer("center", ((high + low) / 2).clone(), persistent=False)
        self.register_buffer("half_range", ((high - low) / 2).clone(), persistent=False)
        spec = getattr(head, "spec", None)
        try:
            space = spec["action"].space if spec is not None and "action" in spec.keys() else None
        except Exception:  # a spec without a box space
            space = None
        if space is not None:  # the actuator limits (the env clips to them)
            self.action_bounds = (space.low.reshape(-1, space.low.shape[-1])[0].tolist(),
                                  space.high.reshape(-1, space.high.shape[-1])[0].tolist())
        elif self.dist == "tanh_normal":
            self.action_bounds = (low.reshape(-1).tolist(), high.reshape(-1).tolist())
        else:
            self.action_bounds = None
        self.action_size = len(self.action_bounds[0]) if self.action_bounds else None

    # ------------------------------------------------------------------------------------------------ distribution
    def _params(self, env: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = env[self.loc_key], env[self.scale_key]
        if self.tanh_loc:  # TanhNormal.update: upscale * tanh(loc / upscale), shifted onto [low, high]'s centre
            loc = (loc / self.upscale).tanh() * self.upscale
            loc = loc + (self.high - self.low) / 2 + self.low
        return loc, scale

    def _squash(self, z: torch.Tensor) -> torch.Tensor:
        lim = 1.0 - torch.finfo(z.dtype).resolution
        return self.center + self.half_range * torch.tanh(z).clamp(-lim, lim)

    def deterministic(self, loc: torch.Tensor) -> torch.Tensor:
        """What ExplorationType.DETERMINISTIC gives (`deterministic_sample`). TanhNormal: the Normal's mean through
        SafeTanh (clamped to +-(1 - resolution)) and the affine map onto [low, high]; IndependentNormal: its mean.
        `loc` is the distribution's location (the first output of forward / sequence)."""
        return self._squash(loc) if self.dist == "tanh_normal" else loc

    def sample(self, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """One draw, as the ProbabilisticActor under RANDOM exploration (rsample): the same random numbers."""
        z = loc + torch.randn_like(loc) * scale  # torch.distributions.Normal.rsample
        return self._squash(z) if self.dist == "tanh_normal" else z

    def log_prob(self, loc: torch.Tensor, scale: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log p(action), summed over the action dim. TanhNormal: at the pre-image
        atanh(clamp((a - center) / half_range, +-(1 - resolution))) with the tanh and affine Jacobians."""
        normal = torch.distributions.Normal(loc, scale)
        if self.dist == "normal":
            return normal.log_prob(action).sum(-1)
        lim = 1.0 - torch.finfo(action.dtype).resolution
        z = torch.atanh(((action - self.center) / self.half_range).clamp(-lim, lim))
        return (normal.log_prob(z) - _tanh_log_abs_det(z) - self.half_range.abs().log()).sum(-1)

    def entropy(self, loc: torch.Tensor, scale: torch.Tensor, samples: int = 1) -> torch.Tensor:
        """A2CLoss's entropy: analytic for the Normal; for the TanhNormal (no closed form) minus the mean
        log-probability of `samples` reparameterised draws scored at their own pre-image (rsample_and_log_prob:
        the same random numbers as TorchRL's)."""
        normal = torch.distributions.Normal(loc, scale)
        if self.dist == "normal":
            return normal.entropy().sum(-1)
        z = normal.rsample((samples,))
        log_prob = (normal.log_prob(z) - _tanh_log_abs_det(z) - self.half_range.abs().log()).sum(-1)
        return -log_prob.mean(0)

    # ------------------------------------------------------------------------------------------------ one step
    def forward(self, values: dict[str, torch.Tensor], hiddens: Sequence[torch.Tensor],
                is_init: torch.Tensor | None = None, cell: bool = False, record: dict | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """One step. values: the input keys, [B, ...]; hiddens: [B, num_layers, H] each (TorchRL's layout);
        is_init [B, 1] or None (None: no reset; zero the hiddens yourself). Returns (loc, scale, next hiddens
        [B, num_layers, H]). cell=False runs each nn.GRU as TorchRL's GRUModule does (bit-identical results);
        cell=True writes the single-layer GRU step out (two linear maps and the gates: the same function to float
        rounding, several times faster at batch 1, and traceable by torch.compile, torch.export and ONNX).
        `record`: a dict that receives every named intermediate (the tensordict keys the TorchRL actor writes)."""
        env = dict(values)
        new_hiddens = []
        h_iter = iter(hiddens)
        blocks = self.cell_blocks if cell else self.blocks
        for kind, block, in_keys, out_keys in zip(self.kinds, blocks, self.block_in, self.block_out):
            if kind == "gru" and cell:
                h = next(h_iter)
                if is_init is not None:
                    h = torch.where(is_init.unsqueeze(-1), 0.0, h)
                h_next = block(env[in_keys[0]], h.squeeze(-2))
                env[out_keys[0]] = h_next
                new_hiddens.append(h_next.unsqueeze(-2))
            elif kind == "gru":
                h = next(h_iter)
                if is_init is not None:
                    h = torch.where(is_init.unsqueeze(-1), 0.0, h)
                y, h_next = block(env[in_keys[0]].unsqueeze(-2), h.transpose(-3, -2).contiguous())
                env[out_keys[0]] = y.squeeze(-2)
                new_hiddens.append(h_next.transpose(0, 1))
            else:
                _store(env, out_keys, block(*[env[k] for k in in_keys]))
        if record is not None:
            record.update(env)
        loc, scale = self._params(env)
        return loc, scale, new_hiddens

    # ------------------------------------------------------------------------------------------------ sequence
    def sequence(self, values: dict[str, torch.Tensor], hiddens: Sequence[torch.Tensor], is_init: torch.Tensor,
                 aligned: bool | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A [B, T] pass (what TorchRL's recurrent mode computes in the loss). values [B, T, ...]; hiddens: the
        stored hidden inputs [B, T, num_layers, H] (only t = 0 and the "is_init" steps are read); is_init
        [B, T, 1]. `aligned=True` promises no "is_init" after t = 0 (one nn.GRU call per GRU; None: checked)."""
        if aligned is None:
            aligned = not bool(is_init[:, 1:].any()) if is_init.shape[1] > 1 else True
        env = dict(values)
        h_iter = iter(hiddens)
        starts = is_init.squeeze(-1)
        for kind, block, in_keys, out_keys in zip(self.kinds, self.blocks, self.block_in, self.block_out):
            if kind == "gru":
                stored = next(h_iter)  # [B, T, L, H]
                x = env[in_keys[0]]
                if aligned:
                    y, _ = block(x, stored[:, 0].transpose(0, 1).contiguous())
                else:
                    h = stored[:, 0].transpose(0, 1)
                    ys = []
                    for t in range(x.shape[1]):
                        if t:
                            h = torch.where(starts[:, t].view(1, -1, 1), stored[:, t].transpose(0, 1), h)
                        y_t, h = block(x[:, t : t + 1], h.contiguous())
                        ys.append(y_t)
                    y = torch.cat(ys, 1)
                env[out_keys[0]] = y
            else:
                _store(env, out_keys, block(*[env[k] for k in in_keys]))
        return self._params(env)


class FastPolicy(TensorDictModuleBase):
    """The actor's step as one TensorDictModule for collection: the same sub-modules (shared weights), the same
    arithmetic and random numbers as the ProbabilisticActor (RANDOM exploration: rsample; DETERMINISTIC, MODE,
    MEAN: deterministic_sample; no exploration context: the actor's default), without the per-module
    tensordict traffic. Writes "action", the distribution's parameters, the next hidden states and the keys in
    `keep` (default: "loc" and "scale", which the training loop logs); it reads the actor's in_keys.

    A collector built on it gives batches equal to the TorchRL actor's on the keys it writes
    (tests/test_export.py); the loss keeps using the TorchRL actor (recurrent mode) on them."""

    def __init__(self, actor, keep: Sequence[str] = ("loc", "scale")):
        super().__init__()
        self.plain = PlainActor(actor)
        _, head = split_actor(actor)
        self.default_interaction_type = head.default_interaction_type
        self.in_keys = list(actor.in_keys)
        p = self.plain
        extra = [k for k in keep if k not in (p.loc_key, p.scale_key)]
        self._keep = [p.loc_key, p.scale_key] + extra
        self.out_keys = self._keep + ["action"] + [("next", k) for k in p.hidden_keys]
        self._needs_is_init = "is_init" in self.in_keys and bool(p.hidden_keys)

    def forward(self, tensordict):
        p = self.plain
        values = {k: tensordict.get(k) for k in p.input_keys}
        hiddens = [tensordict.get(k) for k in p.hidden_keys]
        is_init = tensordict.get("is_init") if self._needs_is_init else None
        env: dict = {}
        loc, scale, next_hiddens = p(values, hiddens, is_init, record=env)  # loc, scale: the distribution's
        mode = interaction_type() or self.default_interaction_type
        action = p.sample(loc, scale) if mode is InteractionType.RANDOM else p.deterministic(loc)
        for k in self._keep:
            tensordict.set(k, env[k])
        tensordict.set("action", action)
        for k, h in zip(p.hidden_keys, next_hiddens):
            tensordict.set(("next", k), h)
        return tensordict
