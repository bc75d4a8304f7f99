"""AUV translational dynamics: M qddot + Dl qdot + Dq |qdot| qdot + g = u + d(t).

Pure batched tensor functions shared by the environment, the classical controllers and the trajectory optimiser
(the oracle must integrate exactly what the environment integrates). The axes decouple (diagonal M, D; C = 0),
so every parameter is a per-axis vector and every operation is element-wise over [..., 3].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import torch


@dataclass(frozen=True)
class VehicleParams:
    """Per-axis vehicle parameters as tensors of shape [3]."""

    inertia: torch.Tensor  # M = m + added mass [kg]
    linear_drag: torch.Tensor  # Dl [N s/m]
    quadratic_drag: torch.Tensor  # Dq = 0.5 rho Cd A [N s^2/m^2]
    restoring: torch.Tensor  # g [N]
    u_max: torch.Tensor  # thrust limit [N]
    displaced_mass: float  # rho V [kg] (Morison Froude-Krylov term)
    added_mass: torch.Tensor  # [kg]

    @classmethod
    def from_config(
        cls, env_cfg: Mapping[str, Any], device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
    ) -> "VehicleParams":
        def vec(key: str) -> torch.Tensor:
            value = torch.as_tensor(env_cfg[key], dtype=dtype, device=device)
            if value.numel() == 1:
                value = value.expand(3).clone()
            if value.shape != (3,):
                raise ValueError(f"env.{key} must be a number or a list of 3 numbers, got {env_cfg[key]!r}")
            return value

        added = vec("added_mass")
        mass = float(env_cfg["mass"])
        rho = float(env_cfg["water_density"])
        quadratic = 0.5 * rho * vec("drag_coefficient") * vec("projected_area")
        params = cls(
            inertia=mass + added,
            linear_drag=vec("linear_drag"),
            quadratic_drag=quadratic,
            restoring=vec("restoring_force"),
            u_max=vec("u_max"),
            displaced_mass=mass,  # neutrally buoyant: rho V = m
            added_mass=added,
        )
        if (params.inertia <= 0).any() or (params.u_max <= 0).any():
            raise ValueError("env.mass + env.added_mass and env.u_max must be positive on every axis")
        if (params.linear_drag < 0).any() or (quadratic < 0).any():
            raise ValueError("drag coefficients must be non-negative")
        return params

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "VehicleParams":
        move = lambda t: t.to(device=device, dtype=dtype)  # noqa: E731
        return VehicleParams(
            move(self.inertia),
            move(self.linear_drag),
            move(self.quadratic_drag),
            move(self.restoring),
            move(self.u_max),
            self.displaced_mass,
            move(self.added_mass),
        )


def hydro_force(velocity: torch.Tensor, params: VehicleParams) -> torch.Tensor:
    """G(x) = Dl qdot + Dq |qdot| qdot + g: the model's drag and restoring force [N]."""
    return params.linear_drag * velocity + params.quadratic_drag * velocity.abs() * velocity + params.restoring


def acceleration(
    velocity: torch.Tensor, force: torch.Tensor, disturbance: torch.Tensor, params: VehicleParams
) -> torch.Tensor:
    """qddot = (u + d - G(qdot)) / M."""
    return (force + disturbance - hydro_force(velocity, params)) / params.inertia


def rk4_step(
    position: torch.Tensor,
    velocity: torch.Tensor,
    force: torch.Tensor,
    d_start: torch.Tensor,
    d_mid: torch.Tensor,
    d_end: torch.Tensor,
    h: float,
    params: VehicleParams,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One classical RK4 step of length h with the force held (zero-order hold) and d at the stage times."""
    k1v = acceleration(velocity, force, d_start, params)
    k1p = velocity
    v2 = velocity + 0.5 * h * k1v
    k2v = acceleration(v2, force, d_mid, params)
    v3 = velocity + 0.5 * h * k2v
    k3v = acceleration(v3, force, d_mid, params)
    v4 = velocity + h * k3v
    k4v = acceleration(v4, force, d_end, params)
    new_position = position + (h / 6.0) * (k1p + 2.0 * v2 + 2.0 * v3 + v4)
    new_velocity = velocity + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return new_position, new_velocity


def integrate_period(
    position: torch.Tensor,
    velocity: torch.Tensor,
    force: torch.Tensor,
    disturbance_samples: torch.Tensor,
    dt: float,
    substeps: int,
    params: VehicleParams,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advance one control period dt with `substeps` RK4 steps.

    disturbance_samples: [..., 2 * substeps + 1, 3], d at t, t + h/2, t + h, ..., t + dt (h = dt / substeps).
    """
    h = dt / substeps
    for s in range(substeps):  # substeps is a small constant (1-2), not a loop over vehicles
        position, velocity = rk4_step(
            position,
            velocity,
            force,
            disturbance_samples[..., 2 * s, :],
            disturbance_samples[..., 2 * s + 1, :],
            disturbance_samples[..., 2 * s + 2, :],
            h,
            params,
        )
    return position, velocity


def quadratic_cost(state: torch.Tensor, force: torch.Tensor | None, state_cost: torch.Tensor, action_cost: torch.Tensor) -> torch.Tensor:
    """x^T Q x (+ u^T R u) for diagonal Q, R; returns [..., 1]."""
    cost = (state.pow(2) * state_cost).sum(-1, keepdim=True)
    if force is not None:
        cost = cost + (force.pow(2) * action_cost).sum(-1, keepdim=True)
    return cost
