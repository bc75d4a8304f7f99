"""The trajectory-optimisation oracle: beats every other method on the same realisations, respects the limits,
decreases monotonically, replays exactly through the env, and runs through the rollout path (full and MPC)."""

from __future__ import annotations

import pytest
import torch
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.config import compose
from dobnet_trl.control.controllers import make_controller
from dobnet_trl.control.trajopt import (OpenLoopPolicy, OraclePolicy, make_problem, rollout_cost, solve_mpc,
                                        solve_trajopt)
from dobnet_trl.envs import make_env_from_config

torch.set_num_threads(1)

N = 4


class ZeroPolicy(OpenLoopPolicy):
    def __init__(self, n: int, steps: int):
        super().__init__(torch.zeros(n, steps, 3))


def _episode_cost(env, policy, rng_state) -> torch.Tensor:
    """-return of one full episode per env, on the realisations drawn from rng_state."""
    env.base_env.set_rng_state(rng_state)
    td = env.rollout(200, policy)
    return -td["next", "reward"].sum((1, 2)).double()


@pytest.fixture(scope="module")
def large_setup():
    cfg = compose(["+method=trajopt", "disturbance=large", "env.sim_dtype=float64", "method.max_iter=60"])
    env = make_env_from_config(cfg, num_envs=N, seed=11, history=False)
    rng = env.base_env.get_rng_state()
    costs = {}
    for name in ("rise", "dobc"):
        mcfg = compose([f"+method={name}", "disturbance=large", "env.sim_dtype=float64"])
        policy = make_controller(mcfg, env)
        e = make_env_from_config(mcfg, num_envs=N, seed=11, history=False)
        e.append_transform(get_primers_from_module(policy))
        costs[name] = _episode_cost(e, policy, rng)
        real = e.base_env.episode_realisation()
    costs["zero"] = _episode_cost(env, ZeroPolicy(N, 200), rng)
    assert torch.equal(env.base_env.episode_realisation()["disturbance_table"], real["disturbance_table"])
    result = solve_trajopt(real, cfg.env, max_iter=60)
    return cfg, env, rng, real, costs, result


@pytest.mark.heavy
def test_oracle_beats_every_other_method(large_setup):
    cfg, _, _, _, costs, result = large_setup
    u_max = torch.tensor(cfg.env.u_max, dtype=torch.float64)
    assert (result.controls.abs() <= u_max).all()
    assert result.controls.shape == (N, 200, 3)
    for name, c in costs.items():
        assert (result.cost < c).all(), (name, result.cost, c)
    # Near a KKT point: the projected gradient is tiny next to the warm start's, and the cost is the optimum's
    # scale from physics-reference.md (median J about 30-33 on large).
    assert (result.projected_gradient_inf < 1e-3).all()
    assert (result.predicted_decrease < 1e-6).all()


def test_oracle_cost_monotone_over_iterations(large_setup):
    *_, result = large_setup
    hist = result.history  # [iters + 1, N]
    assert hist.shape[0] == result.iterations + 1 >= 2
    assert (hist[1:] <= hist[:-1] + 1e-12).all()  # every episode, every iteration
    assert (hist[-1] < hist[0]).all()
    assert torch.allclose(hist[-1], result.cost, rtol=1e-9)


def test_lbfgsb_monotone_and_agrees(large_setup):
    cfg, _, _, real, _, result = large_setup
    sub = {k: v[:2] for k, v in real.items()}
    lb = solve_trajopt(sub, cfg.env, solver="lbfgsb", init_controls=result.controls[:2], max_iter=6)
    total = lb.history.sum(1)
    assert (total[1:] <= total[:-1] + 1e-12).all()
    # Started at the iLQR optimum, L-BFGS-B finds (essentially) nothing left.
    assert (lb.cost >= result.cost[:2] - 1e-6 * result.cost[:2]).all()


def test_replay_reproduces_the_trajectory(large_setup):
    cfg, env, rng, _, _, result = large_setup
    env.base_env.set_rng_state(rng)
    td = env.rollout(200, OpenLoopPolicy(result.controls))
    assert torch.equal(td["action"].double(), result.controls)  # float32-representable plan
    # sim_dtype float64: the env integrates exactly what the optimiser integrated.
    assert torch.allclose(env.base_env.position, result.positions[:, -1], atol=1e-12, rtol=0)
    assert torch.allclose(env.base_env.velocity, result.velocities[:, -1], atol=1e-12, rtol=0)
    obs = td["next", "observation"][..., :3].double()
    assert torch.allclose(obs, result.positions[:, 1:], atol=1e-6)
    ret = -td["next", "reward"].sum((1, 2)).double()
    assert torch.allclose(ret, result.cost, rtol=1e-5)


@pytest.mark.heavy
def test_oracle_policy_through_rollout_with_partial_replan():
    cfg = compose(["+method=trajopt", "disturbance=small", "method.max_iter=15"])
    env = make_env_from_config(cfg, num_envs=2, seed=5, history=False)
    policy = make_controller(cfg, env)
    assert isinstance(policy, OraclePolicy)
    td = env.rollout(200, policy)
    assert len(policy.results) == 1
    ret = -td["next", "reward"].sum((1, 2)).double()
    assert torch.allclose(ret, policy.results[0].cost, rtol=1e-4)  # float32 env: small integration differences
    assert (td["action"].abs() <= torch.tensor(cfg.env.u_max) + 1e-6).all()
    # A partial reset re-plans only the rows that start a new episode.
    kept = policy.controls[1].clone()
    reset = env.reset(td[:, -1]["next"].exclude("done", "terminated", "truncated").set(
        "_reset", torch.tensor([[True], [False]])))
    reset["step_count"] = torch.zeros_like(reset["step_count"])
    policy(reset)
    assert len(policy.results) == 2 and policy.results[1].cost.shape == (1,)
    assert torch.equal(policy.controls[1], kept)
    new_real = env.base_env.episode_realisation()
    assert torch.equal(policy.results[1].controls, solve_trajopt({k: v[:1] for k, v in new_real.items()}, cfg.env,
                                                                 max_iter=15).controls)


@pytest.mark.heavy
def test_mpc_preview_degrades_gracefully(large_setup):
    cfg, _, _, real, _, result = large_setup
    sub = {k: v[:2] for k, v in real.items()}
    short = solve_mpc(sub, cfg.env, horizon=5, replan_every=5, max_iter=8)
    long = solve_mpc(sub, cfg.env, horizon=40, replan_every=20, max_iter=8)
    u_max = torch.tensor(cfg.env.u_max, dtype=torch.float64)
    for r in (short, long):
        assert r.controls.shape == (2, 200, 3) and (r.controls.abs() <= u_max).all()
        # Re-check the reported cost against an independent rollout of the applied controls.
        assert torch.allclose(rollout_cost(make_problem(sub, cfg.env), r.controls).sum(-1), r.cost)
    assert long.cost.sum() < short.cost.sum()
    assert (result.cost[:2] <= long.cost * (1 + 1e-6)).all()  # the full-horizon oracle is the best


@pytest.mark.heavy
def test_mpc_mode_through_config_and_rollout():
    cfg = compose(["+method=trajopt", "disturbance=large", "method.mode=mpc", "method.horizon=10",
                   "method.replan_every=10", "method.mpc.max_iter=3"])
    env = make_env_from_config(cfg, num_envs=2, seed=1, history=False)
    policy = make_controller(cfg, env)
    td = env.rollout(200, policy)
    res = policy.results[0]
    assert res.info["mode"] == "mpc" and len(res.info["inner_iterations"]) == 20
    ret = -td["next", "reward"].sum((1, 2)).double()
    assert torch.allclose(ret, res.cost, rtol=1e-4)
