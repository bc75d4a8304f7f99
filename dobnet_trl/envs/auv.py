"""Batched AUV station-keeping environment (TorchRL EnvBase), section III and V.A of the paper."""

from __future__ import annotations

from typing import Any, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from dobnet_trl.envs.disturbances import Disturbance, EpisodeGrid, make_disturbance
from dobnet_trl.envs.physics import VehicleParams, integrate_period, quadratic_cost

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


class AUVEnv(EnvBase):
    """num_envs vehicles holding position under excessive time-varying disturbances.

    State x = [q - q_target, qdot] (6). Action: thrust force [N] per axis, clipped by the environment to
    +-u_max (the applied force is written to "applied_action"). Each step writes the disturbance that acted
    during the step ("disturbance", N; the Simpson average of d over the control period, the force whose
    impulse the vehicle felt). Only the trajectory-optimisation oracle may read it, or the full episode table
    through `episode_realisation()`.
    """

    batch_locked = True

    def __init__(
        self,
        env_cfg: Mapping[str, Any],
        disturbance_cfg: Mapping[str, Any],
        num_envs: int | None = None,
        device: torch.device | str | None = None,
        seed: int | None = None,
        check_actions: bool = True,
    ):
        num_envs = int(env_cfg.get("num_envs", 1) if num_envs is None else num_envs)
        if num_envs < 1:
            raise ValueError(f"env.num_envs must be >= 1, got {num_envs}")
        device = torch.device(env_cfg.get("device", "cpu") if device is None else device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        sim_dtype = env_cfg.get("sim_dtype", "float32")
        if sim_dtype not in _DTYPES:
            raise ValueError(f"env.sim_dtype must be one of {list(_DTYPES)}, got {sim_dtype!r}")
        self.sim_dtype = _DTYPES[sim_dtype]
        self.num_envs = num_envs
        self.dt = float(env_cfg["dt"])
        self.substeps = int(env_cfg.get("substeps", 1))
        self.max_steps = int(env_cfg["max_steps"])
        if self.dt <= 0 or self.substeps < 1 or self.max_steps < 1:
            raise ValueError("env.dt must be > 0, env.substeps >= 1 and env.max_steps >= 1")
        self.params = VehicleParams.from_config(env_cfg, device=device, dtype=self.sim_dtype)
        self.grid = EpisodeGrid(self.dt, self.substeps, self.max_steps)
        self.disturbance: Disturbance = make_disturbance(disturbance_cfg, self.grid, self.params.u_max)
        self.init_position_range = float(env_cfg["init_position_range"])
        self.init_velocity_range = float(env_cfg["init_velocity_range"])
        terminate = env_cfg.get("terminate_distance")
        self.terminate_distance = None if terminate is None else float(terminate)
        self.state_cost = torch.as_tensor(env_cfg["state_cost"], dtype=self.sim_dtype, device=device)
        self.action_cost = torch.as_tensor(env_cfg["action_cost"], dtype=self.sim_dtype, device=device)
        if self.state_cost.shape != (6,) or self.action_cost.shape != (3,):
            raise ValueError("env.state_cost needs 6 numbers (diag Q) and env.action_cost 3 numbers (diag R)")
        self.check_actions = check_actions
        self._make_specs()
        # Internal state of every vehicle (sim_dtype); the tables hold one whole episode of d per env.
        shape3 = (num_envs, 3)
        self.position = torch.zeros(shape3, dtype=self.sim_dtype, device=device)
        self.velocity = torch.zeros(shape3, dtype=self.sim_dtype, device=device)
        self.init_position = torch.zeros_like(self.position)
        self.init_velocity = torch.zeros_like(self.velocity)
        self.step_count = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.disturbance_table = torch.zeros(num_envs, self.grid.num_points, 3, dtype=self.sim_dtype, device=device)
        self._stride = 2 * self.substeps
        self._window = torch.arange(self._stride + 1, device=device)
        self._simpson = self._simpson_weights()
        self.rng = torch.Generator(device=device)
        self._set_seed(0 if seed is None else seed)

    # ----------------------------------------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        n = self.num_envs
        u_max = self.params.u_max.to(torch.float32).expand(n, 3)
        self.action_spec = Bounded(low=-u_max, high=u_max, shape=(n, 3), dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded((n, 6), dtype=torch.float32, device=self.device),
            disturbance=Unbounded((n, 3), dtype=torch.float32, device=self.device),
            applied_action=Unbounded((n, 3), dtype=torch.float32, device=self.device),
            shape=(n,),
            device=self.device,
        )
        self.reward_spec = Unbounded((n, 1), dtype=torch.float32, device=self.device)
        flag = lambda: Categorical(2, (n, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=self.device)

    def _simpson_weights(self) -> torch.Tensor:
        # Average of d over one control period from its 2*substeps+1 stage samples (composite Simpson).
        w = torch.zeros(self._stride + 1, dtype=self.sim_dtype)
        for s in range(self.substeps):
            w[2 * s : 2 * s + 3] += torch.tensor([1.0, 4.0, 1.0], dtype=self.sim_dtype) / (6.0 * self.substeps)
        return w.to(self.device)

    # ----------------------------------------------------------------------------------------------- seeding
    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(int(seed) if seed is not None else int(torch.empty((), dtype=torch.int64).random_()))

    def get_rng_state(self) -> torch.Tensor:
        return self.rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self.rng.set_state(state)

    # ----------------------------------------------------------------------------------------------- reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset_mask = None if tensordict is None else tensordict.get("_reset", None)
        n, dev, dt = self.num_envs, self.device, self.sim_dtype
        # Draw for every env, keep the rows being reset: no host sync, same draws for a full or a masked reset.
        pos = (2 * torch.rand(n, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.init_position_range
        vel = (2 * torch.rand(n, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.init_velocity_range
        table = self.disturbance.sample(n, self.rng, dev, dt)
        if reset_mask is None:
            self.position, self.velocity, self.disturbance_table = pos, vel, table
            self.step_count = torch.zeros_like(self.step_count)
            self.init_position, self.init_velocity = pos.clone(), vel.clone()
        else:
            rows = reset_mask.reshape(n)
            r3 = rows.unsqueeze(-1)
            self.position = torch.where(r3, pos, self.position)
            self.velocity = torch.where(r3, vel, self.velocity)
            self.init_position = torch.where(r3, pos, self.init_position)
            self.init_velocity = torch.where(r3, vel, self.init_velocity)
            self.disturbance_table = torch.where(r3.unsqueeze(-1), table, self.disturbance_table)
            self.step_count = torch.where(rows, 0, self.step_count)
        false = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        return TensorDict(
            {
                "observation": self._observation(),
                "disturbance": self.disturbance_table[:, 0].to(torch.float32),
                "applied_action": torch.zeros(n, 3, dtype=torch.float32, device=dev),
                "done": false,
                "terminated": false.clone(),
                "truncated": false.clone(),
            },
            batch_size=self.batch_size,
            device=dev,
        )

    def _observation(self) -> torch.Tensor:
        return torch.cat([self.position, self.velocity], -1).to(torch.float32)

    # ----------------------------------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if self.check_actions and not bool(torch.isfinite(action).all()):
            bad = (~torch.isfinite(action)).any(-1).nonzero().flatten().tolist()
            raise ValueError(f"AUVEnv.step: the action of env(s) {bad[:10]} is NaN or infinite: {action[bad[:3]].tolist()}")
        force = torch.maximum(torch.minimum(action.to(self.sim_dtype), self.params.u_max), -self.params.u_max)
        state = torch.cat([self.position, self.velocity], -1)
        # The disturbance samples of this control period: table rows [k*stride, (k+1)*stride] per env.
        index = (self.step_count * self._stride).unsqueeze(-1) + self._window
        window = torch.take_along_dim(self.disturbance_table, index.unsqueeze(-1), dim=1)  # [N, stride+1, 3]
        self.position, self.velocity = integrate_period(
            self.position, self.velocity, force, window, self.dt, self.substeps, self.params
        )
        self.step_count = self.step_count + 1
        next_state = torch.cat([self.position, self.velocity], -1)
        truncated = (self.step_count >= self.max_steps).unsqueeze(-1)
        cost = quadratic_cost(state, force, self.state_cost, self.action_cost)
        cost = cost + truncated * quadratic_cost(next_state, None, self.state_cost, self.action_cost)
        if self.terminate_distance is not None:
            terminated = self.position.norm(dim=-1, keepdim=True) > self.terminate_distance
        else:
            terminated = torch.zeros_like(truncated)
        return TensorDict(
            {
                "observation": next_state.to(torch.float32),
                "disturbance": (window * self._simpson.unsqueeze(-1)).sum(1).to(torch.float32),
                "applied_action": force.to(torch.float32),
                "reward": (-cost).to(torch.float32),
                "done": truncated | terminated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ----------------------------------------------------------------------------------------------- oracle
    def episode_realisation(self) -> dict[str, torch.Tensor]:
        """The current episodes' initial states and full disturbance tables (oracle / plotting only)."""
        return {
            "init_position": self.init_position.clone(),
            "init_velocity": self.init_velocity.clone(),
            "disturbance_table": self.disturbance_table.clone(),
        }
