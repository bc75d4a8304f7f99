"""The policy of every non-learned method, built from its config: `make_controller(cfg, env)`.

- classical: RISE and DOBC (`dobnet_trl.control.classical`) and the causal predictive MPC
  (`dobnet_trl.control.predictive`);
- oracle: trajectory optimisation with the whole episode's disturbance (`dobnet_trl.control.trajopt`).

The controller classes themselves are imported from their modules (e.g. `from dobnet_trl.control.classical import
DOBCController`).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase

from dobnet_trl.config import method_kind
from dobnet_trl.control.classical import ClassicalController, classical_from_method_cfg
from dobnet_trl.control.predictive import predictive_from_method_cfg
from dobnet_trl.control.trajopt import make_oracle_policy
from dobnet_trl.envs.physics import VehicleParams

def params_and_dt(cfg: DictConfig, env: Any) -> tuple[VehicleParams, float, torch.device]:
    """Vehicle model and dt from the env the policy will act on (falls back to cfg.env)."""
    base = getattr(env, "base_env", env)
    if base is not None and hasattr(base, "params"):
        return base.params, float(base.dt), base.device
    return VehicleParams.from_config(cfg.env), float(cfg.env.dt), torch.device(cfg.env.get("device", "cpu"))


def controller_from_method_cfg(method: Mapping[str, Any], params: VehicleParams, dt: float,
                               env_cfg: Mapping[str, Any] | None = None) -> ClassicalController:
    """Build RISE, DOBC or the predictive MPC from a method config (conf/method/<name>.yaml); the predictive MPC
    also needs the env config (its cost Q, R and integrator sub-steps)."""
    name = method["name"]
    if name == "predictive_mpc":
        if env_cfg is None:
            raise ValueError("predictive_mpc needs the env config (state_cost, action_cost, substeps)")
        return predictive_from_method_cfg(method, params, dt, env_cfg)
    if name in ("rise", "dobc"):
        return classical_from_method_cfg(method, params, dt)
    raise ValueError(f"no classical controller named {name!r} (classical: rise, dobc, predictive_mpc; oracle: trajopt)")


def make_controller(cfg: DictConfig, env: Any) -> TensorDictModuleBase:
    """The policy of a classical (rise, dobc, predictive_mpc) or oracle (trajopt) method for `env`, from the full config.

    Append its primers to the env before rolling out:
        policy = make_controller(cfg, env); env.append_transform(get_primers_from_module(policy))
    (the oracle has no state and no primer).
    """
    method = cfg.method
    kind = method_kind(method.name)
    if kind == "oracle":
        return make_oracle_policy(cfg, env)
    if kind != "classical":
        raise ValueError(f"make_controller builds kind classical/oracle methods, got {method.get('name')!r} ({kind})")
    params, dt, device = params_and_dt(cfg, env)
    return controller_from_method_cfg(method, params, dt, cfg.env).to(device)
