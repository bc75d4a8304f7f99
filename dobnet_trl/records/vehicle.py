"""The vehicle and force model of the converters: Morison forces on the vehicle held at the target."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dobnet_trl.records.common import ConvertError, DEFAULT_ENV_CONFIG


@dataclass(frozen=True)
class Vehicle:
    """The vehicle numbers the Morison force needs, as float64 numpy vectors [3]."""

    inertia_coefficient: np.ndarray  # rho V + M_A [kg] (Froude-Krylov + added mass)
    linear_drag: np.ndarray  # Dl [N s/m]
    quadratic_drag: np.ndarray  # Dq [N s^2/m^2]
    u_max: np.ndarray  # thrust limit [N]
    inertia: np.ndarray  # M = m + M_A [kg] (for acceleration records)
    params: Any = field(repr=False)  # the torch VehicleParams (float64), for hydro_force

    @classmethod
    def from_config(cls, env_cfg: Mapping[str, Any]) -> "Vehicle":
        import torch

        from dobnet_trl.envs.physics import VehicleParams

        p = VehicleParams.from_config(env_cfg, dtype=torch.float64)
        return cls(
            inertia_coefficient=(p.displaced_mass + p.added_mass).numpy(),
            linear_drag=p.linear_drag.numpy(),
            quadratic_drag=p.quadratic_drag.numpy(),
            u_max=p.u_max.numpy(),
            inertia=p.inertia.numpy(),
            params=p,
        )


def load_vehicle(env_config: str | Path | None = None) -> Vehicle:
    """Vehicle numbers from an env yaml (default: the project's conf/env/auv.yaml)."""
    from omegaconf import OmegaConf

    path = Path(env_config) if env_config else DEFAULT_ENV_CONFIG
    if not path.is_file():
        raise ConvertError(f"env config {path}: file not found")
    return Vehicle.from_config(OmegaConf.to_container(OmegaConf.load(path), resolve=True))  # type: ignore[arg-type]


def morison_force(velocity: np.ndarray, acceleration: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """d = (rho V + M_A) du_w/dt + D(u_w) u_w per axis, [..., 3] -> [..., 3] in N.

    The drag is the environment's own hydro_force (same Dl, Dq), minus its restoring term: a water velocity
    exerts no buoyancy."""
    p = vehicle.params
    drag = hydro_force_np(velocity, p) - p.restoring.numpy()
    return vehicle.inertia_coefficient * acceleration + drag


def hydro_force_np(velocity: np.ndarray, params: Any) -> np.ndarray:
    import torch

    from dobnet_trl.envs.physics import hydro_force

    # a contiguous copy: torch refuses the negative strides filtfilt output can have
    return hydro_force(torch.as_tensor(np.ascontiguousarray(velocity, dtype=np.float64)), params).numpy()
