"""The training-only modules beside the networks: train.normalize_return's running return statistics and
train.aux_disturbance_coeff's disturbance read-out, and their states in checkpoints."""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode

from dobnet_trl.checkpoints import TrainingError


class ReturnNormalizer(torch.nn.Module):
    """train.normalize_return (Stable-Baselines3's VecNormalize reward normalisation, the "what matters in
    on-policy RL" study's return scaling): each environment keeps its discounted return R <- gamma R + r (0 after
    an episode's end); the rewards are divided by the running std of every R seen. The critic then fits values of
    order 1 whatever the return scale (hundreds at first, tens once the vehicle holds its target), instead of a
    fixed train.value_scale. Its state (buffers) goes into the checkpoints, so a resume continues it exactly."""

    def __init__(self, num_envs: int, gamma: float):
        super().__init__()
        self.gamma = float(gamma)
        self.register_buffer("running_return", torch.zeros(num_envs, 1, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("var", torch.ones((), dtype=torch.float64))

    def forward(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """reward, done: [envs, time, 1]. Updates the statistics with the batch, then returns reward / std."""
        returns = []
        running = self.running_return
        for step in range(reward.shape[1]):  # a 20-200-step recursion over time, batched over the envs
            running = running * self.gamma + reward[:, step].to(torch.float64)
            returns.append(running)
            running = torch.where(done[:, step], 0.0, running)
        self.running_return.copy_(running)
        batch = torch.stack(returns, 1).flatten()
        # parallel (Chan et al.) merge of the batch's mean and variance into the running ones
        n, batch_mean, batch_var = batch.numel(), batch.mean(), batch.var(unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta * delta * self.count * n / total
        self.mean.copy_(self.mean + delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        return (reward / torch.sqrt(self.var + 1e-8)).to(reward.dtype)


class DisturbanceReadout(torch.nn.Module):
    """train.aux_disturbance_coeff: a linear read-out of DOB-Net's embedding ("dhat_embedding") fitted, with the
    observer, to the true disturbance d_t / u_max of each step (MSE). It makes the embedding the disturbance
    estimate the paper says it is, with a supervised signal the simulator has for free; the read-out is a
    training-only module (the deployed actor neither has it nor reads any privileged input)."""

    def __init__(self, actor, embedding_size: int, u_max, coeff: float):
        super().__init__()
        from tensordict.nn import TensorDictSequential

        self.head = torch.nn.Linear(embedding_size, 3)
        sequence = actor.module[0]  # ProbabilisticActor(TensorDictSequential(inputs, observer GRU, embedding, ...))
        keys = [m.out_keys for m in sequence.module]
        last = next(i for i, k in enumerate(keys) if "dhat_embedding" in k)
        # the same modules (shared parameters), stopped at the embedding; kept out of this module's parameters
        self.__dict__["observer"] = TensorDictSequential(*sequence.module[: last + 1])
        self.register_buffer("inv_u_max", 1.0 / torch.as_tensor(list(u_max), dtype=torch.float32))
        self.coeff = float(coeff)

    def forward(self, batch: TensorDictBase) -> torch.Tensor:
        with set_recurrent_mode(True):  # [envs, time] sequences from their stored hidden states
            embedding = self.observer(batch.select(*self.observer.in_keys, strict=False).copy())["dhat_embedding"]
        target = batch["next", "disturbance"] * self.inv_u_max.to(embedding.device)
        return self.coeff * torch.nn.functional.mse_loss(self.head(embedding), target)


def make_disturbance_readout(cfg: DictConfig, actor) -> DisturbanceReadout | None:
    """The read-out of train.aux_disturbance_coeff, for the methods with a disturbance embedding (DOB-Net; for the
    others validate_config refuses the option)."""
    coeff = float(cfg.train.get("aux_disturbance_coeff", 0.0) or 0.0)
    if coeff <= 0 or cfg.method.get("arch") != "dobnet":
        return None
    return DisturbanceReadout(actor, int(cfg.method.embedding_size), cfg.env.u_max, coeff)


def restore_aid(resume: dict, module: torch.nn.Module | None, key: str, option: str, off: str) -> None:
    """Load a training-only module's state (aid_states) from the checkpoint being resumed; `option` is the config
    key that switches the module on, `off` its value that switches it off."""
    if module is None:
        return
    if key not in resume:
        raise TrainingError(f"{option} is on, but the checkpoint to resume was trained without it (no {key} state "
                            f"to continue): resume it with {option}={off}, or start a new run")
    module.load_state_dict(resume[key])


def aid_states(readout: "DisturbanceReadout | None", normalizer: "ReturnNormalizer | None") -> dict:
    """The training-only modules a resume needs besides the networks: train.aux_disturbance_coeff's read-out and
    train.normalize_return's running statistics (absent when off)."""
    states = {}
    if readout is not None:
        states["disturbance_readout"] = readout.state_dict()
    if normalizer is not None:
        states["return_normalizer"] = normalizer.state_dict()
    return states

