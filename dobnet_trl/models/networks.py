"""Actor and critic networks of the seven learned methods (paper sections IV.C and V.A), as TensorDictModules.

Every piece reads and writes named tensordict keys, so a rollout shows what each network produced:

- ``a2c``: MLP on x_t ("observation").
- ``hwa2c_x`` / ``hwa2c_xu``: MLP on the last 10 states (and actions): "observation_history" /
  "prev_action_history" (CatFrames).
- ``ra2c_x`` / ``ra2c_xu``: a GRU (``torchrl.modules.GRUModule``) on x_t (and u_{t-1}) -> "rnn_features",
  hidden state "rnn_hidden".
- ``dobnet_n3`` / ``dobnet_n64``: observer GRU on [x_t, u_{t-1}] ("observer_features", hidden "observer_hidden")
  -> two fully connected layers -> "dhat_embedding" (size n) -> second GRU -> "disturbance_dynamics" h_t
  (hidden "dynamics_hidden"); controller network on [h_t, x_t] -> action distribution.

Actions: the networks work in thrust-limit units ([-1, 1] = +-u_max, per axis) and "force_loc"/"force_scale"
are in newtons. ``method.distribution: normal`` (default): a Gaussian with a tanh-bounded mean and a
state-independent std, sampled forces clipped by the environment (A2C's usual continuous-action policy).
``tanh_normal``: a TanhNormal between +-u_max (optionally with a bounded pre-tanh mean, ``loc_bound``); measured
here, its unbounded pre-tanh mean ran away (saturated, stuck policies) at 16 envs and at high learning rates.

Critic: V(x_t, u_{t-1}, h_{t-1}) as in Algorithm 1. It reads the recurrent state h_{t-1} that the actor's GRU
left in the tensordict (the GRU's input hidden key), so the critic itself is feed-forward: its gradient never
reaches the observer (Algorithm 1 updates theta only through the policy gradient and theta_v only through the
value loss), and GAE needs no recurrent pass over "next" (the TorchRL trap of torchrl-notes.md does not arise).

Inputs are scaled by fixed factors (config ``train.obs_scale``; forces by 1/u_max), never by learned statistics.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, GRUModule, IndependentNormal, ProbabilisticActor, TanhNormal

__all__ = ["ARCHS", "TDModule", "ScaledConcat", "ForceUnits", "CriticInput", "make_actor_critic", "method_inputs",
           "hidden_keys", "critic_hidden_keys", "needs_history"]

ARCHS = ("mlp", "recurrent", "dobnet")
OBS_SIZE = 6
ACT_SIZE = 3
# A floor on the policy's std (thrust-limit units): without it a TanhNormal's std can collapse (measured: entropy
# -51 and exploding gradients after 13 M frames).
MIN_SCALE = 1e-4


class TDModule(TensorDictModule):
    """A TensorDictModule that writes tensor outputs as they are.

    Why: tensordict 0.14's `_write_to_tensordict` passes every output through `TensorDict.from_any`, which for a
    plain tensor ends in `importlib.util.find_spec("pandas")` (a file-system scan of sys.path when pandas is
    absent): measured 47 us per output, 7 outputs per actor step, paid again in the loss and the advantages
    (docs/design/speed-notes.md, where every override of a private method is listed). Non-tensor outputs still go
    through from_any."""

    def _write_to_tensordict(self, tensordict, tensors, tensordict_out=None, out_keys=None):
        if out_keys is None:
            out_keys = self.out_keys_source
        if tensordict_out is None:
            if self.inplace is True:
                tensordict_out = tensordict
            elif self.inplace == "empty":
                tensordict_out = tensordict.empty()
            else:
                tensordict_out = TensorDict()
        if len(tensors) != len(out_keys):
            raise RuntimeError(f"{type(self.module).__name__} returned {len(tensors)} tensors for the out_keys "
                               f"{out_keys}")
        for key, value in zip(out_keys, tensors):
            if key != "_":
                tensordict_out.set(key, value if isinstance(value, torch.Tensor) else TensorDict.from_any(value))
        return tensordict_out


class ScaledConcat(nn.Module):
    """Concatenate input tensors along the last dim, each multiplied by a fixed per-feature scale."""

    def __init__(self, scales: Sequence[torch.Tensor]):
        super().__init__()
        for i, s in enumerate(scales):
            self.register_buffer(f"scale_{i}", torch.as_tensor(s, dtype=torch.float32), persistent=False)
        self.num_inputs = len(scales)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return torch.cat([x * getattr(self, f"scale_{i}") for i, x in enumerate(inputs)], -1)


class ForceUnits(nn.Module):
    """(loc, scale) in thrust-limit units -> newtons."""

    def __init__(self, u_max: torch.Tensor):
        super().__init__()
        self.register_buffer("u_max", torch.as_tensor(u_max, dtype=torch.float32), persistent=False)

    def forward(self, loc: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return loc * self.u_max, scale * self.u_max


class Scale(nn.Module):
    """Multiply by a fixed factor (the critic's output scale)."""

    def __init__(self, factor: float):
        super().__init__()
        self.factor = float(factor)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.factor if self.factor != 1.0 else x

    def extra_repr(self) -> str:
        return f"factor={self.factor}"


class CriticInput(nn.Module):
    """[scaled inputs..., h_{t-1}] for the critic; h_{t-1} is zeroed at episode starts ("is_init")."""

    def __init__(self, scales: Sequence[torch.Tensor], num_hidden: int):
        super().__init__()
        self.concat = ScaledConcat(scales)
        self.num_hidden = num_hidden

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        n = self.concat.num_inputs
        features = self.concat(*inputs[:n])
        if not self.num_hidden:
            return features
        hiddens, keep = inputs[n : n + self.num_hidden], (~inputs[-1]).to(features.dtype)
        # hidden: [..., num_layers, H] -> [..., num_layers * H], zero where a new episode starts
        return torch.cat([features, *[(h * keep.unsqueeze(-1)).flatten(-2) for h in hiddens]], -1)


def method_inputs(method_cfg: Mapping[str, Any]) -> list[str]:
    return list(method_cfg["inputs"])


def needs_history(method_cfg: Mapping[str, Any]) -> bool:
    """Whether the method reads CatFrames windows (the env then carries them)."""
    return any(str(k).endswith("_history") for k in method_inputs(method_cfg))


def hidden_keys(method_cfg: Mapping[str, Any]) -> list[str]:
    """The tensordict keys of the method's recurrent states (the GRUs' input hidden keys)."""
    arch = method_cfg["arch"]
    return {"mlp": [], "recurrent": ["rnn_hidden"], "dobnet": ["observer_hidden", "dynamics_hidden"]}[arch]


def critic_hidden_keys(method_cfg: Mapping[str, Any]) -> list[str]:
    """The recurrent state the critic reads: h_{t-1} of the GRU feeding the controller."""
    return hidden_keys(method_cfg)[-1:]


def _input_scales(keys: Sequence[str], obs_scale: torch.Tensor, u_max: torch.Tensor, history: int) -> list[torch.Tensor]:
    table = {
        "observation": 1.0 / obs_scale,
        "prev_action": 1.0 / u_max,
        "observation_history": (1.0 / obs_scale).repeat(history),
        "prev_action_history": (1.0 / u_max).repeat(history),
    }
    unknown = [k for k in keys if k not in table]
    if unknown:
        raise ValueError(f"unknown method input key(s) {unknown}; valid: {sorted(table)}")
    return [table[k] for k in keys]


def _mlp(in_features: int, out_features: int, hidden: int, depth: int) -> MLP:
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden] * depth, activation_class=nn.Tanh)


def make_actor_critic(
    method_cfg: Mapping[str, Any],
    env,
    obs_scale: Sequence[float] | None = None,
    value_scale: float = 1.0,
    critic_preview_steps: Sequence[int] = (),
) -> tuple[ProbabilisticActor, TensorDictSequential]:
    """(actor, critic) for a learned method. The actor writes "action" (force, N) and "action_log_prob" is not
    stored (A2C recomputes it); recurrent actors carry their hidden states in the tensordict (add
    ``get_primers_from_module(actor)`` to the env)."""
    arch = method_cfg["arch"]
    if arch not in ARCHS:
        raise ValueError(f"method.arch must be one of {ARCHS}, got {arch!r}")
    action_spec = env.action_spec
    u_max_dev = action_spec.space.high.reshape(-1, ACT_SIZE)[0].to(torch.float32)  # on the env's device
    u_max = u_max_dev.cpu()
    obs_scale_t = torch.as_tensor(list(obs_scale) if obs_scale is not None else [1.0] * OBS_SIZE, dtype=torch.float32)
    spec = env.observation_spec  # the CatFrames window the env carries (env.history_length), if any
    history_length = spec["observation_history"].shape[-1] // OBS_SIZE if "observation_history" in spec.keys() else 1
    hidden = int(method_cfg["hidden_size"])
    depth = int(method_cfg["mlp_depth"])
    in_keys = method_inputs(method_cfg)
    scales = _input_scales(in_keys, obs_scale_t, u_max, history_length)
    in_size = sum(int(s.numel()) for s in scales)

    modules: list[TensorDictModule] = [TDModule(ScaledConcat(scales), in_keys=in_keys, out_keys=["policy_input"])]
    if arch == "mlp":
        head_in_key, head_in_size = "policy_input", in_size
    elif arch == "recurrent":
        modules.append(_gru(in_size, hidden, "policy_input", "rnn_hidden", "rnn_features"))
        head_in_key, head_in_size = "rnn_features", hidden
    else:  # dobnet
        n = int(method_cfg["embedding_size"])
        modules += [
            _gru(in_size, hidden, "policy_input", "observer_hidden", "observer_features"),
            # Two fully connected layers: the embedding of the disturbance estimate d_hat (linear output).
            TDModule(_mlp(hidden, n, hidden, 1), in_keys=["observer_features"], out_keys=["dhat_embedding"]),
            _gru(n, hidden, "dhat_embedding", "dynamics_hidden", "disturbance_dynamics"),
            TDModule(
                ScaledConcat([torch.ones(hidden), 1.0 / obs_scale_t]),
                in_keys=["disturbance_dynamics", "observation"],
                out_keys=["controller_input"],
            ),
        ]
        head_in_key, head_in_size = "controller_input", hidden + OBS_SIZE
    distribution = method_cfg["distribution"]
    head = _mlp(head_in_size, ACT_SIZE, hidden, depth)
    modules += [
        # "loc", "scale": the Gaussian in thrust-limit units ([-1, 1] = +-u_max).
        TDModule(nn.Sequential(head, nn.Tanh()) if distribution == "normal" else head,
                 in_keys=[head_in_key], out_keys=["loc"]),
        TDModule(
            AddStateIndependentNormalScale(ACT_SIZE, init_value=float(method_cfg["init_log_std"]), scale_lb=MIN_SCALE),
            in_keys=["loc"],
            out_keys=["loc", "scale"],
        ),
    ]
    if distribution == "normal":
        # Gaussian with its mean bounded to +-u_max (tanh) and samples clipped by the env (the applied force is
        # "applied_action"). Unlike a TanhNormal, whose pre-tanh mean can run away once the actions saturate
        # (d log p / d loc does not vanish while the action no longer changes: measured, |loc| ~ 25 and a stuck
        # policy), a push on the bounded mean fades as it saturates and RMSprop can still pull it back.
        modules.append(TDModule(ForceUnits(u_max), in_keys=["loc", "scale"], out_keys=["force_loc", "force_scale"]))
        dist_keys = {"loc": "force_loc", "scale": "force_scale"}
        dist_class, dist_kwargs = IndependentNormal, {}
    elif distribution == "tanh_normal":
        # TanhNormal between +-u_max; loc_bound bounds its pre-tanh mean (loc_bound * tanh(loc / loc_bound)).
        dist_keys = ["loc", "scale"]
        dist_class, dist_kwargs = TanhNormal, {"low": -u_max_dev, "high": u_max_dev}
        if method_cfg.get("loc_bound") is not None:
            dist_kwargs.update(tanh_loc=True, upscale=float(method_cfg["loc_bound"]))
    else:
        raise ValueError(f"method.distribution must be normal or tanh_normal, got {distribution!r}")
    actor = ProbabilisticActor(
        TensorDictSequential(*modules),
        in_keys=dist_keys,
        out_keys=["action"],
        spec=action_spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=False,
    )

    # V(x_t, u_{t-1}, h_{t-1}): the method's inputs plus the last recurrent state the controller read.
    # critic_preview_steps (train.critic_preview_steps; asymmetric actor-critic): the critic also reads the true
    # disturbance now and k steps ahead ("disturbance_preview", written by the env only in training). The actor
    # stays causal; the critic only has to explain the return, and most of a return's spread between episodes is
    # the future push.
    h_keys = critic_hidden_keys(method_cfg)
    preview = list(critic_preview_steps)
    critic_keys, critic_scales, critic_in = list(in_keys), list(scales), in_size
    if preview:
        critic_keys.append("disturbance_preview")
        critic_scales.append(torch.ones(3 * len(preview)))
        critic_in += 3 * len(preview)
    critic = TensorDictSequential(
        TDModule(
            CriticInput(critic_scales, len(h_keys)),
            in_keys=critic_keys + h_keys + (["is_init"] if h_keys else []),
            out_keys=["critic_input"],
        ),
        TDModule(
            nn.Sequential(_mlp(critic_in + hidden * len(h_keys), 1, hidden, depth), Scale(value_scale)),
            in_keys=["critic_input"],
            out_keys=["state_value"],
        ),
    )
    return actor, critic


def _gru(in_size: int, hidden: int, in_key: str, hidden_key: str, out_key: str) -> GRUModule:
    # Each GRU its own hidden key; the output hidden key must be ("next", key) for make_tensordict_primer.
    return GRUModule(
        input_size=in_size,
        hidden_size=hidden,
        in_keys=[in_key, hidden_key, "is_init"],
        out_keys=[out_key, ("next", hidden_key)],
    )
