"""Batched AUV station-keeping environment (TorchRL EnvBase), section III and V.A of the paper."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from dobnet_trl.envs.disturbances import Disturbance, EpisodeGrid, make_disturbance
from dobnet_trl.envs.physics import Integrator, VehicleParams

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


class AUVEnv(EnvBase):
    """num_envs vehicles holding position under excessive time-varying disturbances.

    State x = [q - q_target, qdot] (6). Action: thrust force [N] per axis, clipped by the environment to
    +-u_max (the applied force is written to "applied_action"); a NaN or infinite action raises ValueError.
    Each step writes the disturbance that acted during the step ("disturbance", N; the Simpson average of d over
    the control period, the force whose impulse the vehicle felt). Only the trajectory-optimisation oracle may
    read it, or the full episode table through `episode_realisation()`.

    Reward r_t = -(x_t^T Q x_t + u_t^T R u_t), and at the last step (step_count reaches max_steps) also
    -x_T^T Q x_T of the final state. Episodes truncate at max_steps; with env.terminate_distance set, an env
    terminates when |q - q_target| exceeds it.

    Partial resets ("_reset" mask) redraw the start state and the disturbance episode of the masked rows only and
    leave every other row untouched. Partial steps ("_step" mask, `rollout(break_when_all_done=True)`) advance the
    masked rows only. All randomness comes from `self.rng` (a torch.Generator on the env device), seeded by
    `set_seed`: the same seed and actions give identical rollouts.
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
        preview_steps: Sequence[int] = (),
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
        if self.terminate_distance is not None and self.terminate_distance <= 0:
            raise ValueError(f"env.terminate_distance must be null or > 0, got {terminate}")
        self.state_cost = torch.as_tensor(env_cfg["state_cost"], dtype=self.sim_dtype, device=device)
        self.action_cost = torch.as_tensor(env_cfg["action_cost"], dtype=self.sim_dtype, device=device)
        if self.state_cost.shape != (6,) or self.action_cost.shape != (3,):
            raise ValueError("env.state_cost needs 6 numbers (diag Q) and env.action_cost 3 numbers (diag R)")
        self.check_actions = check_actions
        # Training-time privileged input (asymmetric critic, models/networks.py): d(t + k dt) for k in preview_steps, in
        # u_max units, written as "disturbance_preview" [N, 3 * len(preview_steps)]. No controller reads it.
        self.preview_steps = [int(k) for k in preview_steps]
        if any(k < 0 for k in self.preview_steps):
            raise ValueError(f"preview_steps must be >= 0, got {self.preview_steps}")
        self._make_specs()
        # Hot-path constants, built once.
        self._integrate = Integrator(self.params, self.dt, self.substeps)
        self._u_max = self.params.u_max
        self._u_min = -self.params.u_max
        self._q_col = self.state_cost.unsqueeze(-1)  # [6, 1]: x^T Q x = (x * x) @ Q for diagonal Q
        self._r_col = self.action_cost.unsqueeze(-1)  # [3, 1]
        self._stride = 2 * self.substeps
        self._simpson = self._simpson_weights()
        self._cast = self.sim_dtype != torch.float32
        # The disturbance tables are stored time-major, [S, N, 3] (S = grid.num_points): one control period's
        # samples of all envs are then contiguous when the envs are in step (the usual case), which makes the
        # per-step lookup several times faster than from [N, S, 3] at thousands of envs. `_cursor` [2*substeps+1, N]
        # holds each env's flat row indices into the [S * N, 3] view for the current period.
        env_index = torch.arange(num_envs, device=device)
        window = torch.arange(self._stride + 1, device=device).unsqueeze(-1)
        self._first_cursor = window * num_envs + env_index  # [stride+1, N]
        self._last_cursor = self._first_cursor + (self.grid.num_points - 1 - self._stride) * num_envs
        self._cursor_step = self._stride * num_envs
        # Internal state of every vehicle (sim_dtype).
        shape3 = (num_envs, 3)
        self.position = torch.zeros(shape3, dtype=self.sim_dtype, device=device)
        self.velocity = torch.zeros(shape3, dtype=self.sim_dtype, device=device)
        self.init_position = torch.zeros_like(self.position)
        self.init_velocity = torch.zeros_like(self.velocity)
        self.step_count = torch.zeros(num_envs, dtype=torch.long, device=device)
        self._table = torch.zeros(self.grid.num_points, num_envs, 3, dtype=self.sim_dtype, device=device)
        self._state = torch.zeros(num_envs, 6, dtype=self.sim_dtype, device=device)  # cat(position, velocity)
        self._state_cost = torch.zeros(num_envs, 1, dtype=self.sim_dtype, device=device)  # x^T Q x of _state
        self._cursor = self._first_cursor.clone()
        # Preview rows: k control periods ahead of a cursor, held at the episode's last sample past its end.
        self._preview_offsets = (torch.as_tensor(self.preview_steps, dtype=torch.long, device=device)
                                 * self._cursor_step).unsqueeze(-1)  # [K, 1]
        self._last_row = (self.grid.num_points - 1) * num_envs + env_index  # [N]
        self._preview_inv_u_max = (1.0 / self.params.u_max).to(torch.float32).repeat(len(self.preview_steps))
        self.rng = torch.Generator(device=device)
        self._set_seed(0 if seed is None else seed)
        self.disturbance_scale = 1.0
        self.simulated_params = self.params  # the vehicle integrated; set_simulated_vehicle makes it differ
        # Training-time domain randomisation (set_vehicle_randomization): per-vehicle factor ranges [3, 2] on the
        # mass, the drag and the thrust limit, redrawn for every vehicle that starts an episode
        self._vehicle_ranges: torch.Tensor | None = None
        self.vehicle_factors: torch.Tensor | None = None  # [N, 3]: this episode's (mass, drag, thrust) factors

    def set_simulated_vehicle(self, params: VehicleParams) -> None:
        """Integrate (and clip the thrust to) `params` from now on, while `self.params` (what the controllers
        built from this env read as their model, and the disturbance's u_max units) stays the nominal vehicle:
        the evaluation-time model mismatch of `perturb.*` (dobnet_trl/envs/perturb.py)."""
        self.simulated_params = params.to(device=self.device, dtype=self.sim_dtype)
        self._integrate = Integrator(self.simulated_params, self.dt, self.substeps)
        self._u_max = self.simulated_params.u_max
        self._u_min = -self.simulated_params.u_max

    def set_vehicle_randomization(self, mass_scale: Sequence[float], drag_scale: Sequence[float],
                                  thrust_scale: Sequence[float], seed: int, nominal_fraction: float = 0.0) -> None:
        """Domain randomisation (training only, `train.domain_randomization`): every episode each vehicle draws
        its own factors U(lo, hi) on the mass (and added mass), the drag (linear and quadratic) and the thrust
        limit it clips at, from a generator of its own (the initial states and disturbances stay the draws of an
        env without it); with probability nominal_fraction a draw is the nominal vehicle (all factors 1).
        `self.params`, the model the controllers read, stays nominal. Takes effect at the next reset."""
        if not 0.0 <= float(nominal_fraction) <= 1.0:
            raise ValueError(f"nominal_fraction must be in [0, 1], got {nominal_fraction!r}")
        ranges = torch.tensor([list(mass_scale), list(drag_scale), list(thrust_scale)], dtype=self.sim_dtype,
                              device=self.device)
        if ranges.shape != (3, 2) or not bool((ranges > 0).all()) or not bool((ranges[:, 0] <= ranges[:, 1]).all()):
            raise ValueError(f"vehicle randomisation ranges must be [lo, hi] with 0 < lo <= hi, got {ranges.tolist()}")
        self._vehicle_ranges = ranges
        self._vehicle_rng = torch.Generator(device=self.device).manual_seed(int(seed))
        self._vehicle_nominal_fraction = float(nominal_fraction)
        self.vehicle_factors = torch.ones(self.num_envs, 3, dtype=self.sim_dtype, device=self.device)

    def _redraw_vehicles(self, rows: torch.Tensor | None) -> None:
        """New factors for the vehicles starting an episode (rows; None: all), then the batch's per-vehicle
        parameters [N, 3] (physics is element-wise, so they broadcast like the [3] nominal ones)."""
        k = self.num_envs if rows is None else rows.numel()
        lo, hi = self._vehicle_ranges[:, 0], self._vehicle_ranges[:, 1]
        drawn = lo + (hi - lo) * torch.rand(k, 3, generator=self._vehicle_rng, device=self.device, dtype=self.sim_dtype)
        if self._vehicle_nominal_fraction > 0:  # drawn after the factors: with p = 0 the stream is unchanged
            nominal = torch.rand(k, generator=self._vehicle_rng, device=self.device) < self._vehicle_nominal_fraction
            drawn = drawn.masked_fill(nominal[:, None], 1.0)
        self.vehicle_factors = drawn if rows is None else self.vehicle_factors.index_copy(0, rows, drawn)
        mass, drag, thrust = self.vehicle_factors.unbind(-1)
        p, n = self.params, self.num_envs
        params = VehicleParams(inertia=p.inertia * mass[:, None], linear_drag=p.linear_drag * drag[:, None],
                               quadratic_drag=p.quadratic_drag * drag[:, None], restoring=p.restoring.expand(n, 3),
                               u_max=p.u_max * thrust[:, None], displaced_mass=p.displaced_mass,
                               added_mass=p.added_mass * mass[:, None])
        self.simulated_params = params
        self._integrate = Integrator(params, self.dt, self.substeps)
        self._u_max, self._u_min = params.u_max, -params.u_max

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
        if self.preview_steps:
            self.observation_spec["disturbance_preview"] = Unbounded(
                (n, 3 * len(self.preview_steps)), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((n, 1), dtype=torch.float32, device=self.device)
        flag = lambda: Categorical(2, (n, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=self.device)

    def _simpson_weights(self) -> torch.Tensor:
        # Average of d over one control period from its 2*substeps+1 stage samples (composite Simpson).
        w = torch.zeros(self._stride + 1, dtype=self.sim_dtype)
        for s in range(self.substeps):
            w[2 * s : 2 * s + 3] += torch.tensor([1.0, 4.0, 1.0], dtype=self.sim_dtype) / (6.0 * self.substeps)
        return w.to(self.device)

    @property
    def disturbance_table(self) -> torch.Tensor:
        """The current episodes' d(t) tables [N, S, 3] at the stage times i * h / 2 (a live view of the internal
        time-major storage; `episode_realisation()` gives a copy). Assigning a [N, S, 3] tensor replaces them."""
        return self._table.transpose(0, 1)

    @disturbance_table.setter
    def disturbance_table(self, value: torch.Tensor) -> None:
        expected = (self.num_envs, self.grid.num_points, 3)
        if tuple(value.shape) != expected:
            raise ValueError(f"disturbance_table must have shape {expected}, got {tuple(value.shape)}")
        self._table = value.to(device=self.device, dtype=self.sim_dtype).transpose(0, 1).contiguous()

    def _new_td(self, source: dict) -> TensorDictBase:
        # Every entry is built here with the right batch shape and device: skip TensorDict's per-key validation.
        return TensorDict._new_unsafe(source, batch_size=self.batch_size, device=self.device)

    def to(self, device) -> "AUVEnv":
        """Same device: a no-op. The vehicles' state, tables and generator live on the device the env was built
        on, so moving a built env is refused: build it there (`make_env(device=...)`, `env.device=...`)."""
        target = torch.device(device)
        same = target.type == self.device.type and (target.index is None or target.index == (self.device.index or 0))
        if not same:
            raise NotImplementedError(
                f"AUVEnv lives on {self.device}; build a new one on {target} (make_env(device=...) or env.device=...)"
            )
        return self

    # ----------------------------------------------------------------------------------------------- seeding
    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(int(seed) if seed is not None else int(torch.empty((), dtype=torch.int64).random_()))

    def get_rng_state(self) -> torch.Tensor:
        return self.rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self.rng.set_state(state)

    # ----------------------------------------------------------------------------------------------- reset
    def _draw_episodes(self, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        dev, dt = self.device, self.sim_dtype
        pos = (2 * torch.rand(k, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.init_position_range
        vel = (2 * torch.rand(k, 3, generator=self.rng, device=dev, dtype=dt) - 1) * self.init_velocity_range
        table = self.disturbance.sample(k, self.rng, dev, dt)
        if self.disturbance_scale != 1.0:  # perturb.amplitude_scale (evaluation only): the same draws, scaled
            table = table * self.disturbance_scale
        return pos, vel, table

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset_mask = None if tensordict is None else tensordict.get("_reset", None)
        n, dev = self.num_envs, self.device
        rows = None
        if reset_mask is not None:
            # Draw only for the rows being reset (the disturbance tables are the costly part). Resets are rare
            # (once per episode), so the host read of the row count here costs nothing on the step path.
            rows = reset_mask.reshape(n).nonzero().squeeze(-1)
            if rows.numel() == n:
                rows = None
        if rows is None:
            pos, vel, table = self._draw_episodes(n)
            self.position, self.velocity = pos, vel
            self._table = table.transpose(0, 1).contiguous()
            self.init_position, self.init_velocity = pos.clone(), vel.clone()
            self.step_count = torch.zeros_like(self.step_count)
            self._cursor = self._first_cursor.clone()
        elif rows.numel() > 0:
            pos, vel, table = self._draw_episodes(rows.numel())
            # The small state tensors are replaced out of place; the large table is updated in place (it is only
            # ever handed out as a view documented as live, or copied by episode_realisation).
            self.position = self.position.index_copy(0, rows, pos)
            self.velocity = self.velocity.index_copy(0, rows, vel)
            self.init_position = self.init_position.index_copy(0, rows, pos)
            self.init_velocity = self.init_velocity.index_copy(0, rows, vel)
            self._table.index_copy_(1, rows, table.transpose(0, 1))
            self.step_count = self.step_count.index_fill(0, rows, 0)
            self._cursor = self._cursor.index_copy(1, rows, self._first_cursor.index_select(1, rows))
        if self._vehicle_ranges is not None and (rows is None or rows.numel() > 0):
            self._redraw_vehicles(rows)
        self._state = torch.cat([self.position, self.velocity], -1)
        self._state_cost = (self._state * self._state) @ self._q_col
        false = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        out = {
            "observation": self._observation(),
            "disturbance": self._table[0].to(torch.float32),
            "applied_action": torch.zeros(n, 3, dtype=torch.float32, device=dev),
            "done": false,
            "terminated": false.clone(),
            "truncated": false.clone(),
        }
        if self.preview_steps:
            out["disturbance_preview"] = self._preview(self.step_count)
        return self._new_td(out)

    def _preview(self, step_count: torch.Tensor) -> torch.Tensor:
        """d(t + k dt) for k in preview_steps (u_max units), [N, 3K]: the first sample of each period ahead."""
        now = step_count * self._cursor_step + self._first_cursor[0]  # [N] flat row of d(t)
        rows = torch.minimum(now.unsqueeze(0) + self._preview_offsets, self._last_row)  # [K, N]
        d = self._table.view(-1, 3).index_select(0, rows.view(-1)).view(len(self.preview_steps), self.num_envs, 3)
        return d.transpose(0, 1).reshape(self.num_envs, -1).to(torch.float32) * self._preview_inv_u_max

    def _observation(self) -> torch.Tensor:
        return self._state.to(torch.float32)

    # ----------------------------------------------------------------------------------------------- step
    def _check_action(self, action: torch.Tensor) -> None:
        if action.shape != (self.num_envs, 3):
            raise ValueError(f"AUVEnv.step: action must have shape {(self.num_envs, 3)}, got {tuple(action.shape)}")
        # max |a| is NaN or inf iff some entry is (one reduction and one host read, no overflow for finite a)
        if not math.isfinite(action.abs().amax()):
            bad = (~torch.isfinite(action)).any(-1).nonzero().flatten().tolist()
            raise ValueError(
                f"AUVEnv.step: the action of env(s) {bad[:10]}{' ...' if len(bad) > 10 else ''} is NaN or infinite: "
                f"{action[bad[:3]].tolist()}"
            )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if self.check_actions:
            self._check_action(action)
        force = torch.clamp(action.to(self.sim_dtype), self._u_min, self._u_max)
        # This control period's samples, stage-major [2*substeps+1, N, 3]: table rows k*stride .. (k+1)*stride.
        window = self._table.view(-1, 3).index_select(0, self._cursor.view(-1)).view(self._stride + 1, self.num_envs, 3)
        position, velocity = self._integrate.stage_major(self.position, self.velocity, force, window)
        step_count = self.step_count + 1
        # Past max_steps without a reset the last period's samples are reused (never an out-of-range read).
        cursor = torch.minimum(self._cursor + self._cursor_step, self._last_cursor)
        next_state = torch.cat([position, velocity], -1)
        next_state_cost = (next_state * next_state) @ self._q_col
        truncated = (step_count >= self.max_steps).unsqueeze(-1)
        cost = self._state_cost + (force * force) @ self._r_col
        cost = torch.where(truncated, cost + next_state_cost, cost)  # final-state term at the last step
        if self.terminate_distance is not None:
            terminated = (position * position).sum(-1, keepdim=True) > self.terminate_distance**2
            done = truncated | terminated
        else:
            terminated = torch.zeros_like(truncated)
            done = truncated.clone()
        reward = -cost
        disturbance = (self._simpson @ window.view(self._stride + 1, -1)).view(self.num_envs, 3)  # Simpson average
        applied = force
        if self._cast:  # float64 simulation: the outputs stay float32
            reward, disturbance, applied = reward.float(), disturbance.float(), applied.float()
        partial = tensordict.get("_step", None)
        if partial is not None:  # advance only the masked rows; the others keep their state and report no reward
            hold = ~partial.reshape(self.num_envs, 1)
            position = torch.where(hold, self.position, position)
            velocity = torch.where(hold, self.velocity, velocity)
            next_state = torch.where(hold, self._state, next_state)
            next_state_cost = torch.where(hold, self._state_cost, next_state_cost)
            step_count = torch.where(hold.squeeze(-1), self.step_count, step_count)
            cursor = torch.where(hold.view(1, -1), self._cursor, cursor)
            reward = torch.where(hold, 0.0, reward)
            flags = []
            for key, flag in (("done", done), ("terminated", terminated), ("truncated", truncated)):
                previous = tensordict.get(key, None)
                flags.append(torch.where(hold, previous if previous is not None else False, flag))
            done, terminated, truncated = flags
        # Plain attributes written straight into __dict__: nn.Module.__setattr__ costs more than the arithmetic here.
        self.__dict__.update(
            position=position, velocity=velocity, step_count=step_count, _cursor=cursor,
            _state=next_state, _state_cost=next_state_cost,
        )
        out = {
            "observation": next_state.float() if self._cast else next_state,
            "disturbance": disturbance,
            "applied_action": applied,
            "reward": reward,
            "done": done,
            "terminated": terminated,
            "truncated": truncated,
        }
        if self.preview_steps:
            out["disturbance_preview"] = self._preview(step_count)
        return self._new_td(out)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # `_step` returns every reward and done entry with its final shape and dtype: skip EnvBase's generic
        # completion pass unless type checks were asked for.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    # ----------------------------------------------------------------------------------------------- oracle
    def episode_realisation(self) -> dict[str, torch.Tensor]:
        """The current episodes' initial states and full disturbance tables (oracle / plotting only)."""
        return {
            "init_position": self.init_position.clone(),
            "init_velocity": self.init_velocity.clone(),
            "disturbance_table": self.disturbance_table.clone(memory_format=torch.contiguous_format),
        }
