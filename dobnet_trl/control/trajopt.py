"""Trajectory-optimisation oracle (full knowledge of d(t)) and receding-horizon MPC with perfect preview.

Problem (physics-reference.md section 5), per episode, exactly the environment's cost and integrator:
    min_u  sum_{t<T} x_t^T Q x_t + u_t^T R u_t + x_T^T Q x_T,   x_{t+1} = integrate_period(x_t, u_t, d),  |u| <= u_max
in float64. M, D diagonal and C = 0: the three axes decouple, so a batch of N episodes is 3N independent
2-state / 1-input problems ("blocks"), each solved with its own step sizes, regularisation and acceptance.

Solvers (`solver=`):
- "ilqr" (default): batched box-constrained iLQR (Gauss-Newton DDP; Tassa, Mansard & Todorov 2014 with the
  box-QP solved in closed form because each block has one input). The linearisation is the exact forward-mode
  derivative (torch.func.jvp) of `integrate_period`; every candidate is costed with the exact nonlinear rollout;
  a block accepts a step only if its cost decreases, so every block's cost (and the episode cost) is monotone
  non-increasing over iterations. Measured here: tens of iterations and a few seconds per 100 episodes.
- "lbfgsb": scipy L-BFGS-B on the flattened batch (block separable, so one call solves all), value and gradient
  from torch autograd through the rollout. A well-kept solver used to cross-check (and optionally polish,
  `polish_iter`) the iLQR optimum; slower because its single line search and memory couple all the blocks.
Optimality is reported as the projected-gradient norm ||P(w - grad_w J) - w|| in scaled controls w = u/u_max
(zero at a KKT point), and, for iLQR, the Gauss-Newton model's predicted remaining decrease (cost units).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch.func import jvp

from dobnet_trl.config import method_config
from dobnet_trl.control.classical import classical_from_method_cfg
from dobnet_trl.envs.physics import VehicleParams, integrate_period

__all__ = [
    "Problem", "TrajOptResult", "make_problem", "rollout_cost", "cost_and_gradient", "simulate_policy",
    "solve_trajopt", "solve_mpc", "plan", "OpenLoopPolicy", "OraclePolicy", "make_oracle_policy",
]

SOLVERS = ("ilqr", "lbfgsb")
WARM_STARTS = ("dobc", "rise", "zero", "best")


# ------------------------------------------------------------------------------------------------ problem
@dataclass
class Problem:
    """A batch of optimal-control problems on the environment's dynamics (all tensors float64)."""

    position: torch.Tensor  # [B, 3] initial q - q_target
    velocity: torch.Tensor  # [B, 3]
    windows: torch.Tensor  # [B, T, 2*substeps+1, 3] d at the RK4 stage times of each control period
    params: VehicleParams
    dt: float
    substeps: int
    state_cost: torch.Tensor  # [6] diag Q
    action_cost: torch.Tensor  # [3] diag R
    terminal_cost: torch.Tensor  # [6] diag Q_f

    @property
    def horizon(self) -> int:
        return self.windows.shape[1]

    @property
    def batch(self) -> int:
        return self.windows.shape[0]

    def step(self, p: torch.Tensor, v: torch.Tensor, u: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        return integrate_period(p, v, u, self.windows[:, t], self.dt, self.substeps, self.params)

    def with_start(self, position: torch.Tensor, velocity: torch.Tensor, windows: torch.Tensor) -> "Problem":
        return Problem(position, velocity, windows, self.params, self.dt, self.substeps, self.state_cost,
                       self.action_cost, self.terminal_cost)


def _env_value(env_cfg: Mapping[str, Any], key: str, default: Any = None) -> Any:
    value = env_cfg.get(key, default) if hasattr(env_cfg, "get") else env_cfg[key]
    return OmegaConf.to_object(value) if isinstance(value, DictConfig) else value


def make_problem(realisation: Mapping[str, torch.Tensor], env_cfg: Mapping[str, Any], terminal_weight: float = 1.0,
                 device: torch.device | str | None = None) -> Problem:
    """The optimisation problem of the episodes in `realisation` (AUVEnv.episode_realisation())."""
    dtype = torch.float64
    table = realisation["disturbance_table"]
    device = table.device if device is None else torch.device(device)
    table = table.to(device=device, dtype=dtype)
    dt, substeps, max_steps = float(env_cfg["dt"]), int(_env_value(env_cfg, "substeps", 1)), int(env_cfg["max_steps"])
    stride = 2 * substeps
    if table.shape[1] != stride * max_steps + 1:
        raise ValueError(f"disturbance table has {table.shape[1]} samples, env config implies {stride * max_steps + 1}")
    steps = torch.arange(max_steps, device=device)
    index = (steps * stride).unsqueeze(-1) + torch.arange(stride + 1, device=device)  # [T, stride+1]
    windows = table[:, index]  # [B, T, stride+1, 3]
    q = torch.as_tensor(_env_value(env_cfg, "state_cost"), dtype=dtype, device=device)
    r = torch.as_tensor(_env_value(env_cfg, "action_cost"), dtype=dtype, device=device)
    return Problem(
        position=realisation["init_position"].to(device=device, dtype=dtype),
        velocity=realisation["init_velocity"].to(device=device, dtype=dtype),
        windows=windows,
        params=VehicleParams.from_config(env_cfg, device=device, dtype=dtype),
        dt=dt,
        substeps=substeps,
        state_cost=q,
        action_cost=r,
        terminal_cost=q * float(terminal_weight),
    )


# ------------------------------------------------------------------------------------------------ rollouts
def rollout_cost(problem: Problem, controls: torch.Tensor, return_states: bool = False):
    """Open-loop rollout of controls [..., B, T, 3] (leading dims broadcast, e.g. several candidates).

    Returns the cost per block [..., B, 3] (sum over axes = the episode cost = -return), and optionally the
    positions and velocities [..., B, T+1, 3]."""
    qp, qv, r = problem.state_cost[:3], problem.state_cost[3:], problem.action_cost
    p = problem.position.expand(*controls.shape[:-2], 3)
    v = problem.velocity.expand_as(p)
    cost = torch.zeros_like(p)
    ps, vs = [p], [v]
    for t in range(problem.horizon):  # time recursion; everything else is batched
        u = controls[..., t, :]
        cost = cost + qp * p * p + qv * v * v + r * u * u
        p, v = problem.step(p, v, u, t)
        if return_states:
            ps.append(p)
            vs.append(v)
    cost = cost + problem.terminal_cost[:3] * p * p + problem.terminal_cost[3:] * v * v
    if return_states:
        return cost, torch.stack(ps, -2), torch.stack(vs, -2)
    return cost


def cost_and_gradient(problem: Problem, controls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Block costs [B, 3] and dJ/du [B, T, 3] by reverse-mode autograd through the exact rollout."""
    with torch.enable_grad():
        u = controls.detach().clone().requires_grad_(True)
        cost = rollout_cost(problem, u)
        (grad,) = torch.autograd.grad(cost.sum(), u)
    return cost.detach(), grad


def projected_gradient(controls: torch.Tensor, grad: torch.Tensor, u_max: torch.Tensor) -> torch.Tensor:
    """P(w - grad_w) - w in scaled controls w = u / u_max in [-1, 1] (zero exactly at a KKT point)."""
    w = controls / u_max
    return (w - grad * u_max).clamp(-1.0, 1.0) - w


def simulate_policy(policy: TensorDictModuleBase, problem: Problem) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-loop run of a classical controller on the problem's realisations, as the env would run it
    (float32 observations and prev_action, state via the ("next", key) convention), integrated in float64.
    Returns controls [B, T, 3] (float64 holding the float32 actions) and block costs [B, 3]."""
    b = problem.batch
    p, v = problem.position, problem.velocity
    device = p.device
    td = TensorDict({"observation": torch.cat([p, v], -1).float(), "prev_action": torch.zeros(b, 3, device=device),
                     "is_init": torch.ones(b, 1, dtype=torch.bool, device=device)}, batch_size=[b], device=device)
    controls = []
    for t in range(problem.horizon):
        td = policy(td)
        u = td.get("action").double()
        controls.append(u)
        p, v = problem.step(p, v, u, t)
        nxt = TensorDict({"observation": torch.cat([p, v], -1).float(), "prev_action": u.float(),
                          "is_init": torch.zeros(b, 1, dtype=torch.bool, device=device)}, batch_size=[b], device=device)
        for key in getattr(policy, "state_keys", []):
            nxt.set(key, td.get(("next", key)))
        td = nxt
    controls = torch.stack(controls, 1)
    return controls, rollout_cost(problem, controls)


# ------------------------------------------------------------------------------------------------ iLQR
def _jacobians(problem: Problem, ps: torch.Tensor, vs: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
    """Exact one-step Jacobians of integrate_period along a trajectory, all time steps in one batched call.

    Each step's map depends only on (x_t, u_t, d window t), so the T steps are evaluated side by side; forward-
    mode AD with the three unit tangents (dp, dv, du) stacked on a leading dim gives every block's 2x3
    Jacobian at once (the dynamics are element-wise over blocks). Returns [T, 2 (p', v'), 3 (p, v, u), B, 3]."""
    p = ps[:, :-1].transpose(0, 1)  # [T, B, 3]
    v = vs[:, :-1].transpose(0, 1)
    u = controls.transpose(0, 1)
    windows = problem.windows.transpose(0, 1)  # [T, B, stride+1, 3]
    eye = torch.eye(3, dtype=p.dtype, device=p.device).reshape(3, 3, 1, 1, 1)
    stack3 = lambda x: x.expand(3, *x.shape).contiguous()  # noqa: E731

    def step(a, b_, c):
        return integrate_period(a, b_, c, windows, problem.dt, problem.substeps, problem.params)

    with warnings.catch_warnings():  # torch's first jvp call loads jit decompositions (a DeprecationWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        _, (dp, dv) = jvp(step, (stack3(p), stack3(v), stack3(u)),
                          tuple(eye[:, i].expand(3, *p.shape).contiguous() for i in range(3)))
    return torch.stack([dp, dv], 0).permute(2, 0, 1, 3, 4)  # [2, 3, T, B, 3] -> [T, 2, 3, B, 3]


def _backward_pass(problem: Problem, ps, vs, controls, jac, mu):
    """Riccati recursion of the GN model with box-clamped feedforward (scalar input per block).

    Returns feedforward k, feedback gains (Kp, Kv) [B, T, 3] and the model's decrease terms dV1, dV2 [B, 3]
    (the full step's predicted change is dV1 + dV2)."""
    qp, qv, r = problem.state_cost[:3], problem.state_cost[3:], problem.action_cost
    u_max = problem.params.u_max
    pT, vT = ps[:, -1], vs[:, -1]
    vp, vv = 2 * problem.terminal_cost[:3] * pT, 2 * problem.terminal_cost[3:] * vT
    vpp = (2 * problem.terminal_cost[:3]).expand_as(pT)
    vpv = torch.zeros_like(pT)
    vvv = (2 * problem.terminal_cost[3:]).expand_as(pT)
    T = problem.horizon
    ks, kps, kvs = [None] * T, [None] * T, [None] * T
    dv1 = torch.zeros_like(pT)
    dv2 = torch.zeros_like(pT)
    for t in range(T - 1, -1, -1):
        a_pp, a_pv, b_p = jac[t, 0, 0], jac[t, 0, 1], jac[t, 0, 2]
        a_vp, a_vv, b_v = jac[t, 1, 0], jac[t, 1, 1], jac[t, 1, 2]
        p, v, u = ps[:, t], vs[:, t], controls[:, t]
        q_p = 2 * qp * p + a_pp * vp + a_vp * vv
        q_v = 2 * qv * v + a_pv * vp + a_vv * vv
        q_u = 2 * r * u + b_p * vp + b_v * vv
        w11, w12 = vpp * a_pp + vpv * a_vp, vpp * a_pv + vpv * a_vv
        w21, w22 = vpv * a_pp + vvv * a_vp, vpv * a_pv + vvv * a_vv
        q_pp = 2 * qp + a_pp * w11 + a_vp * w21
        q_pv = a_pp * w12 + a_vp * w22
        q_vv = 2 * qv + a_pv * w12 + a_vv * w22
        z1, z2 = vpp * b_p + vpv * b_v, vpv * b_p + vvv * b_v
        q_uu = 2 * r + b_p * z1 + b_v * z2
        q_up, q_uv = z1 * a_pp + z2 * a_vp, z1 * a_pv + z2 * a_vv
        q_uu_reg = q_uu + mu
        k = -q_u / q_uu_reg
        target = u + k
        clamped = (target > u_max) | (target < -u_max)
        k = target.clamp(-u_max, u_max) - u  # scalar box-QP: clamp the Newton step
        k_p = torch.where(clamped, 0.0, -q_up / q_uu_reg)  # no feedback on a clamped input
        k_v = torch.where(clamped, 0.0, -q_uv / q_uu_reg)
        vp = q_p + k_p * q_uu * k + k_p * q_u + q_up * k
        vv = q_v + k_v * q_uu * k + k_v * q_u + q_uv * k
        vpp = q_pp + k_p * q_uu * k_p + 2 * k_p * q_up
        vpv = q_pv + k_p * q_uu * k_v + k_p * q_uv + q_up * k_v
        vvv = q_vv + k_v * q_uu * k_v + 2 * k_v * q_uv
        dv1 = dv1 + k * q_u
        dv2 = dv2 + 0.5 * k * q_uu * k
        ks[t], kps[t], kvs[t] = k, k_p, k_v
    return torch.stack(ks, 1), torch.stack(kps, 1), torch.stack(kvs, 1), dv1, dv2


def _line_search(problem: Problem, ps, vs, controls, k, k_p, k_v, alphas: torch.Tensor):
    """Closed-loop forward passes u = clip(u_bar + a k + K (x - x_bar)) for every step size at once."""
    u_max = problem.params.u_max
    qp, qv, r = problem.state_cost[:3], problem.state_cost[3:], problem.action_cost
    a = alphas.reshape(-1, 1, 1)
    p = problem.position.expand(alphas.numel(), *problem.position.shape)
    v = problem.velocity.expand_as(p)
    cost = torch.zeros_like(p)
    new_u, new_p, new_v = [], [p], [v]
    for t in range(problem.horizon):
        u = controls[:, t] + a * k[:, t] + k_p[:, t] * (p - ps[:, t]) + k_v[:, t] * (v - vs[:, t])
        u = torch.maximum(torch.minimum(u, u_max), -u_max)
        new_u.append(u)
        cost = cost + qp * p * p + qv * v * v + r * u * u
        p, v = problem.step(p, v, u, t)
        new_p.append(p)
        new_v.append(v)
    cost = cost + problem.terminal_cost[:3] * p * p + problem.terminal_cost[3:] * v * v
    # [A, B, T, 3] controls, [A, B, T+1, 3] states, [A, B, 3] block costs
    return torch.stack(new_u, 2), torch.stack(new_p, 2), torch.stack(new_v, 2), cost


@dataclass
class _IlqrOutput:
    controls: torch.Tensor
    block_cost: torch.Tensor
    history: list[torch.Tensor]
    iterations: int
    predicted_decrease: torch.Tensor  # [B, 3] GN-model decrease still available at the returned controls


def ilqr(problem: Problem, controls: torch.Tensor, max_iter: int, ftol: float = 1e-12,
          alphas: Sequence[float] = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01), mu_init: float = 1e-7,
          mu_max: float = 1e3, callback: Callable[[int, torch.Tensor], None] | None = None) -> _IlqrOutput:
    """Batched box-constrained iLQR; every block keeps its own regularisation and accepts only decreases."""
    u_max = problem.params.u_max
    controls = torch.maximum(torch.minimum(controls, u_max), -u_max).clone()
    alphas_t = torch.as_tensor(alphas, dtype=controls.dtype, device=controls.device)
    cost, ps, vs = rollout_cost(problem, controls, return_states=True)
    history = [cost.clone()]
    mu = torch.zeros_like(cost)  # per-block Levenberg-Marquardt regularisation added to Q_uu [N^-2]
    done = torch.zeros_like(cost, dtype=torch.bool)
    b = problem.batch
    it = 0
    for it in range(1, max_iter + 1):
        jac = _jacobians(problem, ps, vs, controls)
        k, k_p, k_v, _, _ = _backward_pass(problem, ps, vs, controls, jac, mu)
        cand_u, cand_p, cand_v, cand_cost = _line_search(problem, ps, vs, controls, k, k_p, k_v, alphas_t)
        best_cost, best = cand_cost.min(0)  # [B, 3]: the best step size per block
        improved = best_cost < cost
        rel = (cost - best_cost) / cost.clamp_min(1e-300)
        index = best.reshape(1, b, 1, 3)
        take = lambda x: torch.gather(x, 0, index.expand(1, b, x.shape[2], 3))[0]  # noqa: E731
        keep = improved.unsqueeze(1)
        controls = torch.where(keep, take(cand_u), controls)
        ps = torch.where(keep, take(cand_p), ps)
        vs = torch.where(keep, take(cand_v), vs)
        cost = torch.where(improved, best_cost, cost)
        # Success relaxes the regularisation, failure raises it; a block is done when its steps stop paying.
        mu = torch.where(improved, mu * 0.1, torch.where(mu > 0, mu * 10.0, torch.full_like(mu, mu_init)))
        mu = torch.where(mu < mu_init * 1e-3, torch.zeros_like(mu), mu)
        done = (improved & (rel < ftol)) | (~improved & (mu > mu_max)) | (done & ~improved)
        history.append(cost.clone())
        if callback is not None:
            callback(it, cost)
        if bool(done.all()):
            break
    # Decrease the unregularised GN model still predicts from the returned point, -(dV1 + dV2) >= 0.
    jac = _jacobians(problem, ps, vs, controls)
    _, _, _, d1, d2 = _backward_pass(problem, ps, vs, controls, jac, torch.zeros_like(mu))
    return _IlqrOutput(controls, cost, history, it, -(d1 + d2))


# ------------------------------------------------------------------------------------------------ L-BFGS-B
def _lbfgsb(problem: Problem, controls: torch.Tensor, max_iter: int, ftol: float = 1e-15, gtol: float = 1e-12,
            maxcor: int = 30):
    """scipy L-BFGS-B on the flattened batch of scaled controls w = u / u_max in [-1, 1]."""
    from scipy.optimize import minimize

    u_max = problem.params.u_max
    shape = controls.shape
    cache: dict[str, Any] = {}

    def fun(w_flat: np.ndarray):
        w = torch.from_numpy(w_flat).to(controls.device).reshape(shape)
        cost, grad = cost_and_gradient(problem, w * u_max)
        cache["x"], cache["cost"] = w_flat.copy(), cost
        return float(cost.sum()), (grad * u_max).reshape(-1).cpu().numpy()

    history = [rollout_cost(problem, controls)]

    def callback(intermediate_result):
        x = intermediate_result.x
        if "x" in cache and np.array_equal(cache["x"], x):
            history.append(cache["cost"].clone())
        else:
            history.append(rollout_cost(problem, torch.from_numpy(x).to(controls.device).reshape(shape) * u_max))

    w0 = (controls / u_max).clamp(-1, 1).reshape(-1).cpu().numpy()
    res = minimize(fun, w0, jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * w0.size, callback=callback,
                   options={"maxiter": max_iter, "maxcor": maxcor, "ftol": ftol, "gtol": gtol, "maxfun": 10 * max_iter})
    u = torch.from_numpy(res.x).to(controls.device).reshape(shape) * u_max
    return u, rollout_cost(problem, u), history, int(res.nit), str(res.message)


# ------------------------------------------------------------------------------------------------ results
@dataclass
class TrajOptResult:
    """Solution of a batch of episodes. Costs are episode costs (-return, undiscounted, float64)."""

    controls: torch.Tensor  # [N, T, 3] float64 (float32-representable when round_controls)
    cost: torch.Tensor  # [N]
    axis_cost: torch.Tensor  # [N, 3]
    init_cost: torch.Tensor  # [N] cost of the warm start
    projected_gradient_inf: torch.Tensor  # [N] max |P(w - g_w) - w|
    projected_gradient_2: torch.Tensor  # [N] ||P(w - g_w) - w||_2
    predicted_decrease: torch.Tensor | None  # [N] GN model's remaining decrease (ilqr), cost units
    history: torch.Tensor  # [iterations + 1, N] episode cost after each solver iteration
    iterations: int
    solve_time: float  # s, whole batch, including the warm start
    solver: str
    positions: torch.Tensor  # [N, T+1, 3]
    velocities: torch.Tensor  # [N, T+1, 3]
    info: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        return {
            "episodes": int(self.cost.numel()),
            "cost_median": float(self.cost.median()),
            "cost_mean": float(self.cost.mean()),
            "init_cost_mean": float(self.init_cost.mean()),
            "pg_inf_max": float(self.projected_gradient_inf.max()),
            "pg_inf_median": float(self.projected_gradient_inf.median()),
            "pg_inf_unrounded_max": float(self.info["pg_inf_unrounded"].max())
            if "pg_inf_unrounded" in self.info else float("nan"),
            "predicted_decrease_max": float(self.predicted_decrease.max())
            if self.predicted_decrease is not None else float("nan"),
            "iterations": self.iterations,
            "solve_time_s": self.solve_time,
        }


def warm_start_controls(problem: Problem, warm_start: str = "dobc",
                        method_cfgs: Mapping[str, Mapping[str, Any]] | None = None) -> torch.Tensor:
    """Initial controls [B, T, 3]: the closed-loop control sequence of DOBC or RISE on the same realisations,
    zeros, or ("best") per block the cheapest of the three (valid because the axes decouple)."""
    if warm_start not in WARM_STARTS:
        raise ValueError(f"trajopt warm_start must be one of {WARM_STARTS}, got {warm_start!r}")
    zeros = torch.zeros(problem.batch, problem.horizon, 3, dtype=torch.float64, device=problem.position.device)
    if warm_start == "zero":
        return zeros
    names = ["dobc", "rise"] if warm_start == "best" else [warm_start]
    params32 = problem.params.to(dtype=torch.float32)
    candidates, costs = [zeros], [rollout_cost(problem, zeros)]
    for name in names:
        cfg = (method_cfgs or {}).get(name) or method_config(name)
        policy = classical_from_method_cfg(cfg, params32, problem.dt).to(problem.position.device)
        u, c = simulate_policy(policy, problem)
        candidates.append(u)
        costs.append(c)
    if warm_start != "best":
        return candidates[1]
    best = torch.stack(costs, 0).argmin(0)  # [B, 3]
    stacked = torch.stack(candidates, 0)  # [C, B, T, 3]
    index = best.reshape(1, problem.batch, 1, 3).expand(1, problem.batch, problem.horizon, 3)
    return torch.gather(stacked, 0, index)[0]


def _finish(problem: Problem, controls: torch.Tensor, init_cost: torch.Tensor, history: list[torch.Tensor],
            iterations: int, t0: float, solver: str, round_controls: bool,
            predicted: torch.Tensor | None, info: dict[str, Any]) -> TrajOptResult:
    if round_controls:
        # The env's action is float32: solve in float64, hand back controls it can represent exactly, so that
        # replaying them (sim_dtype float64) reproduces this trajectory bit for bit. The rounding (~1e-5 N)
        # raises the projected gradient from ~1e-8 to ~1e-6 and the cost by ~1e-14: keep the solver's own.
        _, grad = cost_and_gradient(problem, controls)
        info["pg_inf_unrounded"] = projected_gradient(controls, grad, problem.params.u_max).abs().flatten(1).amax(1)
        controls = controls.float().double()
    block_cost, grad = cost_and_gradient(problem, controls)
    _, ps, vs = rollout_cost(problem, controls, return_states=True)
    pg = projected_gradient(controls, grad, problem.params.u_max)
    return TrajOptResult(
        controls=controls,
        cost=block_cost.sum(-1),
        axis_cost=block_cost,
        init_cost=init_cost,
        projected_gradient_inf=pg.abs().flatten(1).amax(1),
        projected_gradient_2=pg.flatten(1).norm(dim=1),
        predicted_decrease=None if predicted is None else predicted.sum(-1),
        history=torch.stack([h.sum(-1) for h in history], 0),
        iterations=iterations,
        solve_time=time.perf_counter() - t0,
        solver=solver,
        positions=ps,
        velocities=vs,
        info=info,
    )


def solve_trajopt(realisation: Mapping[str, torch.Tensor], env_cfg: Mapping[str, Any], *,
                  init_controls: torch.Tensor | None = None, warm_start: str = "dobc", solver: str = "ilqr",
                  max_iter: int = 200, ftol: float = 1e-12, polish_iter: int = 0, round_controls: bool = True,
                  device: torch.device | str | None = None,
                  method_cfgs: Mapping[str, Mapping[str, Any]] | None = None) -> TrajOptResult:
    """Optimal open-loop controls of every episode in `realisation` (batched over episodes and axes).

    realisation: AUVEnv.episode_realisation() (init_position, init_velocity [N, 3], disturbance_table).
    init_controls [N, T, 3] overrides `warm_start` (dobc | rise | zero | best). polish_iter > 0 runs that
    many L-BFGS-B iterations after iLQR (a cross-check of the optimum)."""
    if solver not in SOLVERS:
        raise ValueError(f"trajopt solver must be one of {SOLVERS}, got {solver!r}")
    t0 = time.perf_counter()
    problem = make_problem(realisation, env_cfg, device=device)
    u0 = warm_start_controls(problem, warm_start, method_cfgs) if init_controls is None else \
        init_controls.to(device=problem.position.device, dtype=torch.float64)
    init_cost = rollout_cost(problem, u0).sum(-1)
    info: dict[str, Any] = {"warm_start": "given" if init_controls is not None else warm_start}
    predicted = None
    if solver == "ilqr":
        out = ilqr(problem, u0, max_iter, ftol=ftol)
        controls, history, iterations, predicted = out.controls, out.history, out.iterations, out.predicted_decrease
        if polish_iter > 0:
            controls, _, hist2, it2, msg = _lbfgsb(problem, controls, polish_iter)
            history = history + hist2[1:]
            iterations += it2
            info["polish"] = msg
    else:
        controls, _, history, iterations, msg = _lbfgsb(problem, u0, max_iter)
        info["message"] = msg
    return _finish(problem, controls, init_cost, history, iterations, t0, solver, round_controls, predicted, info)


def solve_mpc(realisation: Mapping[str, torch.Tensor], env_cfg: Mapping[str, Any], *, horizon: int = 20,
              replan_every: int = 1, max_iter: int = 30, ftol: float = 1e-10, terminal_weight: float = 1.0,
              warm_start: str = "dobc", round_controls: bool = True, device: torch.device | str | None = None,
              method_cfgs: Mapping[str, Mapping[str, Any]] | None = None) -> TrajOptResult:
    """Receding-horizon MPC with perfect disturbance preview over `horizon` steps, re-solved every
    `replan_every` steps from the true state, all episodes at once (iLQR inner solver). Because the env is
    deterministic the closed loop is precomputed here and played back by OpenLoopPolicy; the returned
    history is the realised episode cost (one entry), the optimality fields refer to the full problem."""
    if horizon < 1 or replan_every < 1 or replan_every > horizon:
        raise ValueError(f"mpc needs 1 <= replan_every <= horizon, got horizon={horizon}, replan_every={replan_every}")
    t0 = time.perf_counter()
    full = make_problem(realisation, env_cfg, device=device)
    T = full.horizon
    u_max = full.params.u_max
    guess = warm_start_controls(full, warm_start, method_cfgs)  # first plan's warm start
    init_cost = rollout_cost(full, guess).sum(-1)
    # Feed-forward guess for steps that enter the preview: cancel the (known) mean disturbance of the period.
    stride = 2 * full.substeps
    simpson = torch.zeros(stride + 1, dtype=torch.float64, device=u_max.device)
    for s in range(full.substeps):
        simpson[2 * s:2 * s + 3] += torch.tensor([1.0, 4.0, 1.0], dtype=torch.float64,
                                                 device=u_max.device) / (6 * full.substeps)
    feedforward = -(full.windows * simpson.reshape(1, 1, -1, 1)).sum(2)
    feedforward = torch.maximum(torch.minimum(feedforward, u_max), -u_max)
    plan_u = guess[:, :horizon].clone()
    p, v = full.position, full.velocity
    applied, inner_iters = [], []
    t = 0
    while t < T:
        h = min(horizon, T - t)
        sub = full.with_start(p, v, full.windows[:, t:t + h])
        # The last plan ends at the episode end: the true terminal cost; otherwise Q at the horizon.
        if t + h < T:
            sub.terminal_cost = full.state_cost * float(terminal_weight)
        out = ilqr(sub, plan_u[:, :h], max_iter, ftol=ftol)
        inner_iters.append(out.iterations)
        n = min(replan_every, T - t)
        for j in range(n):
            u = out.controls[:, j]
            applied.append(u.float().double() if round_controls else u)
            p, v = full.step(p, v, applied[-1], t + j)
        # Shift the plan; steps newly inside the preview start from the feed-forward guess.
        tail_end = min(t + n + horizon, T)
        plan_u = torch.cat([out.controls[:, n:], feedforward[:, t + h:tail_end]], 1)
        t += n
    controls = torch.stack(applied, 1)
    cost = rollout_cost(full, controls)
    info = {"mode": "mpc", "horizon": horizon, "replan_every": replan_every, "inner_iterations": inner_iters}
    return _finish(full, controls, init_cost, [cost], len(inner_iters), t0, "ilqr-mpc", round_controls, None, info)


def plan(realisation: Mapping[str, torch.Tensor], env_cfg: Mapping[str, Any], method_cfg: Mapping[str, Any],
         device: torch.device | str | None = None) -> TrajOptResult:
    """Dispatch on method.mode (full | mpc) with the gains of conf/method/trajopt.yaml (read as the file has them)."""
    mode = method_cfg["mode"]
    common = dict(warm_start=method_cfg["warm_start"], round_controls=method_cfg["round_controls"], device=device)
    if mode == "full":
        return solve_trajopt(realisation, env_cfg, solver=method_cfg["solver"], max_iter=int(method_cfg["max_iter"]),
                             ftol=float(method_cfg["ftol"]), polish_iter=int(method_cfg["polish_iter"]), **common)
    if mode == "mpc":
        mpc = method_cfg["mpc"]
        return solve_mpc(realisation, env_cfg, horizon=int(method_cfg["horizon"]),
                         replan_every=int(method_cfg["replan_every"]), max_iter=int(mpc["max_iter"]),
                         ftol=float(mpc["ftol"]), terminal_weight=float(mpc["terminal_weight"]), **common)
    raise ValueError(f"trajopt mode must be full or mpc, got {mode!r}")


# ------------------------------------------------------------------------------------------------ policies
class OpenLoopPolicy(TensorDictModuleBase):
    """Plays back controls [N, T, 3] by the env's step counter ("step_count", StepCounter): row i at step t
    gets controls[i, t]. Writes a float32 "action" as every other policy does."""

    def __init__(self, controls: torch.Tensor):
        super().__init__()
        self.in_keys = ["step_count"]
        self.out_keys = ["action"]
        self.register_buffer("controls", controls.detach().clone())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        steps = tensordict.get("step_count").reshape(-1).clamp(0, self.controls.shape[1] - 1)
        rows = torch.arange(self.controls.shape[0], device=steps.device)
        action = self.controls[rows, steps].to(torch.float32).reshape(*tensordict.batch_size, 3)
        tensordict.set("action", action)
        return tensordict


class OraclePolicy(OpenLoopPolicy):
    """The oracle through the ordinary rollout path: whenever rows start an episode (is_init) it reads their
    realisation from the base env (the oracle's privilege), plans them in one batched solve and plays the plan
    back. Needs the env instance in this process (not for multi-process collectors)."""

    def __init__(self, base_env: Any, env_cfg: Mapping[str, Any], method_cfg: Mapping[str, Any]):
        n, T = base_env.num_envs, base_env.max_steps
        super().__init__(torch.zeros(n, T, 3, dtype=torch.float64, device=base_env.device))
        self.in_keys = ["step_count", "is_init"]
        self._env = [base_env]  # a list: keep the env out of nn.Module attribute handling
        self.env_cfg = env_cfg
        self.method_cfg = method_cfg
        self.results: list[TrajOptResult] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get("is_init").reshape(-1)
        if bool(is_init.any()):
            rows = is_init.nonzero().squeeze(-1)
            real = {k: v[rows] for k, v in self._env[0].episode_realisation().items()}
            result = plan(real, self.env_cfg, self.method_cfg, device=self.controls.device)
            self.controls[rows] = result.controls.to(self.controls.dtype)
            self.results.append(result)
        return super().forward(tensordict)


def make_oracle_policy(cfg: DictConfig, env: Any) -> OraclePolicy:
    base = getattr(env, "base_env", env)
    return OraclePolicy(base, cfg.env, cfg.method)
