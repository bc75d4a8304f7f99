"""AUV translational dynamics: M qddot + Dl qdot + Dq |qdot| qdot + g = u + d(t).

Pure batched tensor functions shared by the environment, the classical controllers and the trajectory optimiser
(the oracle must integrate exactly what the environment integrates). The axes decouple (diagonal M, D; C = 0),
so every parameter is a per-axis vector and every operation is element-wise over [..., 3].
"""

from __future__ import annotations

import math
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
        check_vehicle_config(env_cfg)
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


# The integrator below is the hot path of the environment: at a few hundred vehicles every tensor operation costs
# about as much as its arithmetic, so it works on the per-unit-mass form
#     qddot = b - qdot * (Dl/M + Dq/M |qdot|),   b = (u + d - g) / M,
# which needs three fused operations per RK4 stage instead of nine. It is algebraically the same RK4 as
# `rk4_reference` (the straightforward form, kept for the tests); both are autograd-friendly (no in-place ops).


def _per_unit_mass(params: VehicleParams) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    inv_m = params.inertia.reciprocal()
    return inv_m, params.linear_drag * inv_m, params.quadratic_drag * inv_m, params.restoring * inv_m


def _accel_unit(velocity: torch.Tensor, b: torch.Tensor, dl: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
    return torch.addcmul(b, velocity, torch.addcmul(dl, dq, velocity.abs()), value=-1.0)


def _rk4_unit(position, velocity, b_start, b_mid, b_end, h: float, dl, dq):
    k1 = _accel_unit(velocity, b_start, dl, dq)
    k2 = _accel_unit(torch.add(velocity, k1, alpha=0.5 * h), b_mid, dl, dq)
    k3 = _accel_unit(torch.add(velocity, k2, alpha=0.5 * h), b_mid, dl, dq)
    k4 = _accel_unit(torch.add(velocity, k3, alpha=h), b_end, dl, dq)
    # x += h/6 (v1 + 2 v2 + 2 v3 + v4) with v2 = v + h/2 k1, v3 = v + h/2 k2, v4 = v + h k3
    k23 = k2 + k3
    new_position = torch.add(torch.add(position, velocity, alpha=h), k1 + k23, alpha=h * h / 6.0)
    new_velocity = torch.add(velocity, torch.add(k1 + k4, k23, alpha=2.0), alpha=h / 6.0)
    return new_position, new_velocity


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
    inv_m, dl, dq, g = _per_unit_mass(params)
    base = (force - params.restoring) * inv_m
    b = [torch.addcmul(base, d, inv_m) for d in (d_start, d_mid, d_end)]
    return _rk4_unit(position, velocity, b[0], b[1], b[2], h, dl, dq)


def rk4_reference(position, velocity, force, d_start, d_mid, d_end, h: float, params: VehicleParams):
    """Textbook RK4 on (q, qdot) with `acceleration` (slow; the tests check `rk4_step` against it)."""
    k1v = acceleration(velocity, force, d_start, params)
    v2 = velocity + 0.5 * h * k1v
    k2v = acceleration(v2, force, d_mid, params)
    v3 = velocity + 0.5 * h * k2v
    k3v = acceleration(v3, force, d_mid, params)
    v4 = velocity + h * k3v
    k4v = acceleration(v4, force, d_end, params)
    new_position = position + (h / 6.0) * (velocity + 2.0 * v2 + 2.0 * v3 + v4)
    new_velocity = velocity + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return new_position, new_velocity


class Integrator:
    """`integrate_period` with the per-unit-mass coefficients computed once (the environment's hot path)."""

    def __init__(self, params: VehicleParams, dt: float, substeps: int, skip_zero_restoring: bool = True):
        if dt <= 0 or int(substeps) < 1:
            raise ValueError(f"dt must be > 0 and substeps >= 1, got dt={dt}, substeps={substeps}")
        self.dt, self.substeps, self.h = float(dt), int(substeps), float(dt) / int(substeps)
        self.inv_m, self.dl, self.dq, g = _per_unit_mass(params)
        # g = 0 (neutral buoyancy) saves an op per step; the check reads the device once, at construction.
        self.restoring_unit = None if skip_zero_restoring and not bool((g != 0).any()) else g

    def _base(self, force: torch.Tensor) -> torch.Tensor:
        return force * self.inv_m if self.restoring_unit is None else torch.addcmul(-self.restoring_unit, force, self.inv_m)

    def __call__(self, position, velocity, force, disturbance_samples):
        """disturbance_samples [..., 2*substeps+1, 3] (the `integrate_period` layout)."""
        b = torch.addcmul(self._base(force).unsqueeze(-2), disturbance_samples, self.inv_m)  # every stage in one op
        for s in range(self.substeps):  # substeps is a small constant (1-2), not a loop over vehicles
            position, velocity = _rk4_unit(
                position, velocity, b[..., 2 * s, :], b[..., 2 * s + 1, :], b[..., 2 * s + 2, :], self.h, self.dl, self.dq
            )
        return position, velocity

    def stage_major(self, position, velocity, force, samples):
        """The same step with the samples stage-first, [2*substeps+1, ..., 3] (contiguous slices per stage)."""
        b = torch.addcmul(self._base(force), samples, self.inv_m)
        for s in range(self.substeps):
            position, velocity = _rk4_unit(position, velocity, b[2 * s], b[2 * s + 1], b[2 * s + 2], self.h, self.dl, self.dq)
        return position, velocity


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
    return Integrator(params, dt, substeps, skip_zero_restoring=False)(position, velocity, force, disturbance_samples)


def quadratic_cost(state: torch.Tensor, force: torch.Tensor | None, state_cost: torch.Tensor, action_cost: torch.Tensor) -> torch.Tensor:
    """x^T Q x (+ u^T R u) for diagonal Q, R; returns [..., 1]."""
    cost = (state.pow(2) * state_cost).sum(-1, keepdim=True)
    if force is not None:
        cost = cost + (force.pow(2) * action_cost).sum(-1, keepdim=True)
    return cost


# A thrust limit above this is not a thruster: at 1e30 N the float32 simulation overflows to NaN on the first step,
# which was then reported as the policy's fault ("action is NaN or infinite"). 1e6 N is ~10,000x the paper's 120 N.
U_MAX_LIMIT = 1.0e6


def check_vehicle_config(env_cfg: Mapping[str, Any]) -> None:
    """Refuse a vehicle that cannot be simulated, naming the key: non-finite or out-of-range numbers (mass <= 0,
    negative added mass, drag or area, u_max <= 0 or above U_MAX_LIMIT, dt <= 0, ...). Raises ValueError."""
    def numbers(key: str, size: int | None = 3) -> list[float]:
        raw = env_cfg.get(key)
        try:
            out = [float(v) for v in torch.as_tensor(
                list(raw) if not isinstance(raw, (str, int, float, torch.Tensor)) else raw, dtype=torch.float64
            ).reshape(-1)]
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"env.{key} must be numbers, got {raw!r}") from None
        if size is not None and len(out) not in (1, size):
            raise ValueError(f"env.{key} must be a number or a list of {size} numbers, got {raw!r}")
        if not all(math.isfinite(v) for v in out):
            raise ValueError(f"env.{key} must be finite, got {raw!r}")
        return out

    checks = {  # key: (size, lowest allowed, lowest inclusive, what it is)
        "mass": (None, 0.0, False, "the rigid-body mass [kg]"),
        "added_mass": (3, 0.0, True, "[kg]"),
        "u_max": (3, 0.0, False, "the thrust limit [N]"),
        "linear_drag": (3, 0.0, True, "[N s/m]"),
        "drag_coefficient": (3, 0.0, True, ""),
        "projected_area": (3, 0.0, True, "[m^2]"),
        "water_density": (None, 0.0, True, "[kg/m^3]"),
        "restoring_force": (3, -math.inf, True, "[N]"),
    }
    for key, (size, low, inclusive, what) in checks.items():
        if key not in env_cfg:
            continue
        values = numbers(key, size)
        if any(v < low or (v == low and not inclusive) for v in values):
            sign = ">=" if inclusive else ">"
            where = " on every axis" if size else ""
            raise ValueError(f"env.{key} must be {sign} {low:g}{where} ({what}), got {env_cfg.get(key)!r}"
                             .replace(" ()", ""))
    if "u_max" in env_cfg and max(numbers("u_max")) > U_MAX_LIMIT:
        raise ValueError(f"env.u_max must be at most {U_MAX_LIMIT:g} N per axis (a thrust limit; far larger values "
                         f"overflow the simulation), got {env_cfg.get('u_max')!r}")
    for key in ("dt",):
        if key in env_cfg and not numbers(key, None)[0] > 0:
            raise ValueError(f"env.{key} must be > 0 (the control period [s]), got {env_cfg.get(key)!r}")
    for key in ("substeps", "max_steps", "num_envs"):
        if key in env_cfg and env_cfg.get(key) is not None:
            value = numbers(key, None)[0]
            if value < 1 or value != int(value):
                raise ValueError(f"env.{key} must be an integer >= 1, got {env_cfg.get(key)!r}")
    for key in ("init_position_range", "init_velocity_range"):
        if key in env_cfg and numbers(key, None)[0] < 0:
            raise ValueError(f"env.{key} must be >= 0, got {env_cfg.get(key)!r}")
