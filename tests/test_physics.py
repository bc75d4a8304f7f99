"""Closed-form checks of the vehicle dynamics and the RK4 integrator, through the environment where possible."""

from __future__ import annotations

import re

import pytest
import torch

from dobnet_trl.envs.disturbances import EpisodeGrid, SinusoidDisturbance, _sum_of_sines
from dobnet_trl.envs.physics import (
    VehicleParams,
    acceleration,
    hydro_force,
    integrate_period,
    quadratic_cost,
    rk4_reference,
    rk4_step,
)

F64 = "env.sim_dtype=float64"
NONE = "disturbance=none"


def _run_constant(env, force, steps):
    """Step a base env with a constant force; returns times [T+1] and positions/velocities [T+1, N, 3]."""
    td = env.reset()
    pos, vel = [env.position.clone()], [env.velocity.clone()]
    action = torch.as_tensor(force, dtype=torch.float32).expand(env.num_envs, 3).clone()
    for _ in range(steps):
        td.set("action", action)
        td = env.step(td)["next"]
        pos.append(env.position.clone())
        vel.append(env.velocity.clone())
    t = torch.arange(steps + 1, dtype=torch.float64) * env.dt
    return t, torch.stack(pos), torch.stack(vel)


def test_params_from_config_default_numbers(cfg):
    p = VehicleParams.from_config(cfg.env, dtype=torch.float64)
    # docs/design/physics.md: M = diag(90, 90, 140), Dq = 0.5 rho Cd A = diag(102.5, 102.5, 393.6)
    assert p.inertia.tolist() == pytest.approx([90.0, 90.0, 140.0])
    assert p.quadratic_drag.tolist() == pytest.approx([102.5, 102.5, 393.6])
    assert p.linear_drag.tolist() == pytest.approx([15.0, 15.0, 40.0])


def test_params_validation(make_cfg):
    c = make_cfg()
    c.env.added_mass = [30.0, 30.0]
    with pytest.raises(ValueError, match="added_mass"):
        VehicleParams.from_config(c.env)
    c = make_cfg()
    c.env.linear_drag = -1.0
    with pytest.raises(ValueError, match="env.linear_drag must be >= 0"):
        VehicleParams.from_config(c.env)
    # issue 30, item 10: a negative mass once trained (mass + added mass was still > 0), u_max=1e30 ended in NaN
    # actions blamed on the policy
    for key, value, message in (("mass", -1.0, "env.mass must be > 0"), ("u_max", [1e30] * 3, "at most 1e+06 N"),
                                ("u_max", [float("nan"), 1.0, 1.0], "env.u_max must be finite"),
                                ("dt", 0.0, "env.dt must be > 0"), ("num_envs", 0, "env.num_envs must be an integer")):
        c = make_cfg()
        c.env[key] = value
        with pytest.raises(ValueError, match=re.escape(message)):
            VehicleParams.from_config(c.env)


def test_free_decay_pure_linear_drag(make_base_env):
    # drag_coefficient 0 -> Dq = 0: M v' = -Dl v  =>  v = v0 exp(-Dl t / M),  x = x0 + v0 M / Dl (1 - exp(-Dl t / M))
    env = make_base_env(8, NONE, F64, "env.drag_coefficient=0", "env.init_velocity_range=2.0", seed=1)
    t, pos, vel = _run_constant(env, [0.0, 0.0, 0.0], 200)
    assert torch.all(env.params.quadratic_drag == 0)
    m, dl = env.params.inertia, env.params.linear_drag
    x0, v0 = env.init_position, env.init_velocity
    decay = torch.exp(-dl * t[:, None, None] / m)
    assert torch.allclose(vel, v0 * decay, rtol=1e-8, atol=1e-9)
    assert torch.allclose(pos, x0 + v0 * m / dl * (1 - decay), rtol=1e-7, atol=1e-8)
    # the float32 observation tells the same story
    assert torch.allclose(env._observation()[:, 3:].double(), vel[-1], atol=1e-6)


def test_free_decay_pure_quadratic_drag(make_base_env):
    # Dl = 0: M v' = -Dq |v| v  =>  v = v0 / (1 + Dq |v0| t / M),  x = x0 + sign(v0) M / Dq ln(1 + Dq |v0| t / M)
    # (RK4's error grows like (h Dq |v| / M)^4: at |v0| <= 1 m/s it stays below ~1e-6 over the episode)
    env = make_base_env(8, NONE, F64, "env.linear_drag=0", "env.init_velocity_range=1.0", seed=2)
    t, pos, vel = _run_constant(env, [0.0, 0.0, 0.0], 200)
    m, dq = env.params.inertia, env.params.quadratic_drag
    x0, v0 = env.init_position, env.init_velocity
    s = 1 + dq * v0.abs() * t[:, None, None] / m
    assert torch.allclose(vel, v0 / s, rtol=0, atol=5e-6)
    assert torch.allclose(pos, x0 + torch.sign(v0) * m / dq * torch.log(s), rtol=0, atol=5e-6)


def test_terminal_velocity_under_constant_force(make_base_env):
    # Dl v + Dq v^2 = F  =>  v = (-Dl + sqrt(Dl^2 + 4 Dq F)) / (2 Dq)   (signed by F)
    env = make_base_env(4, NONE, F64, seed=3)
    force = torch.tensor([60.0, -100.0, 120.0], dtype=torch.float64)
    _, _, vel = _run_constant(env, force.tolist(), 200)
    dl, dq = env.params.linear_drag, env.params.quadratic_drag
    f = force.abs()
    expected = torch.sign(force) * (-dl + torch.sqrt(dl**2 + 4 * dq * f)) / (2 * dq)
    assert torch.allclose(vel[-1], expected.expand(4, 3), atol=1e-9)
    # docs/design/physics.md: 120 N holds 1.01 m/s horizontally and 0.50 m/s vertically
    _, _, vel = _run_constant(env, [120.0, 120.0, 120.0], 200)
    assert vel[-1, 0].tolist() == pytest.approx([1.01, 1.01, 0.50], abs=0.006)


def test_added_mass_sets_the_initial_acceleration(make_base_env):
    # From rest (no drag yet), qddot(0) = F / (m + A) per axis: 120/90 horizontally, 120/140 in heave.
    env = make_base_env(2, NONE, F64, "env.init_velocity_range=0", "env.dt=1e-4", seed=0)
    _, _, vel = _run_constant(env, [120.0, 120.0, 120.0], 1)
    accel0 = vel[1, 0] / env.dt
    expected = torch.tensor([120.0 / 90.0, 120.0 / 90.0, 120.0 / 140.0], dtype=torch.float64)
    assert torch.allclose(accel0, expected, rtol=1e-3)
    assert accel0[2] < 0.7 * accel0[0]  # heave has the larger added mass
    # and exactly, from the model function
    p = env.params
    a = acceleration(torch.zeros(3, dtype=torch.float64), torch.full((3,), 120.0, dtype=torch.float64),
                     torch.zeros(3, dtype=torch.float64), p)
    assert torch.allclose(a, 120.0 / (60.0 + p.added_mass))


def test_hydro_force_and_cost_formulae(cfg):
    p = VehicleParams.from_config(cfg.env, dtype=torch.float64)
    v = torch.tensor([[0.5, -1.0, 2.0]], dtype=torch.float64)
    expected = p.linear_drag * v + p.quadratic_drag * v.abs() * v
    assert torch.allclose(hydro_force(v, p), expected)
    x = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    u = torch.tensor([[100.0, -50.0, 10.0]])
    q, r = torch.tensor(cfg.env.state_cost), torch.tensor(cfg.env.action_cost)
    by_hand = 1 + 4 + 9 + 0.1 * (16 + 25 + 36) + 1e-7 * (1e4 + 2500 + 100)
    assert quadratic_cost(x, u, q, r).item() == pytest.approx(by_hand)
    assert quadratic_cost(x, None, q, r).item() == pytest.approx(1 + 4 + 9 + 0.1 * 77)


def test_fast_rk4_equals_textbook_rk4(cfg):
    p = VehicleParams.from_config(cfg.env, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    x, v = torch.randn(64, 3, generator=g, dtype=torch.float64), torch.randn(64, 3, generator=g, dtype=torch.float64)
    u = 150 * torch.randn(64, 3, generator=g, dtype=torch.float64)
    d = 150 * torch.randn(64, 5, 3, generator=g, dtype=torch.float64)
    ref = rk4_reference(x, v, u, d[:, 0], d[:, 1], d[:, 2], 0.025, p)
    ref = rk4_reference(*ref, u, d[:, 2], d[:, 3], d[:, 4], 0.025, p)
    fast = integrate_period(x, v, u, d, 0.05, 2, p)
    assert torch.allclose(fast[0], ref[0], atol=1e-12) and torch.allclose(fast[1], ref[1], atol=1e-12)
    one = rk4_step(x, v, u, d[:, 0], d[:, 1], d[:, 2], 0.025, p)
    assert torch.allclose(one[1], rk4_reference(x, v, u, d[:, 0], d[:, 1], d[:, 2], 0.025, p)[1], atol=1e-12)
    # a non-zero restoring term g is honoured
    c = dict(cfg.env)
    c["restoring_force"] = [0.0, 0.0, -5.0]
    pg = VehicleParams.from_config(c, dtype=torch.float64)
    ref = rk4_reference(x, v, u, d[:, 0], d[:, 1], d[:, 2], 0.05, pg)
    fast = integrate_period(x, v, u, d[:, :3], 0.05, 1, pg)
    assert torch.allclose(fast[1], ref[1], atol=1e-12)


def _episode_error(cfg, substeps_ref: int, substeps: int, steps: int = 200, seed: int = 0):
    """Max position error of `substeps` RK4 against a `substeps_ref` reference, with d(t) evaluated exactly."""
    p = VehicleParams.from_config(cfg.env, dtype=torch.float64)
    n, dt = 32, 0.05
    g = torch.Generator().manual_seed(seed)
    source = SinusoidDisturbance(EpisodeGrid(dt, 1, steps), p.u_max, peak_ratio_range=(1.3, 1.5))
    par = source.draw_parameters(n, g, "cpu", torch.float64)
    controls = (2 * torch.rand(steps, n, 3, generator=g, dtype=torch.float64) - 1) * 120.0

    def run(sub):
        t = torch.arange(2 * sub * steps + 1, dtype=torch.float64) * (dt / sub / 2)
        table = _sum_of_sines(par["amplitude"], par["period"], par["phase"], t).transpose(-1, -2)
        x = torch.zeros(n, 3, dtype=torch.float64)
        v = torch.zeros(n, 3, dtype=torch.float64)
        out = []
        for k in range(steps):
            x, v = integrate_period(x, v, controls[k], table[:, 2 * sub * k : 2 * sub * (k + 1) + 1], dt, sub, p)
            out.append(x)
        return torch.stack(out)

    return (run(substeps) - run(substeps_ref)).abs().max().item()


def test_rk4_accuracy_against_fine_reference(cfg):
    # physics-reference.md: RK4 at one sub-step stays within ~3e-5 m of a 50-sub-step reference over 10 s.
    err1 = _episode_error(cfg, 50, 1)
    assert err1 < 1e-4
    # halving the step cuts the error well beyond a second-order method's 4x (RK4 is 4th order where |v| v is
    # smooth; each zero crossing of the velocity costs a little of that, ~6-7x measured here)
    err2 = _episode_error(cfg, 50, 2)
    assert err1 / err2 > 5.0


def test_env_substeps_agree(make_base_env):
    # the same start and force integrated with 1 and 2 sub-steps per period differ by the integration error only
    runs = []
    for sub in (1, 2):
        env = make_base_env(4, F64, NONE, f"env.substeps={sub}", seed=5)
        _, pos, _ = _run_constant(env, [50.0, -50.0, 20.0], 100)
        runs.append(pos)
    err = (runs[0] - runs[1]).abs().max().item()
    assert 0 < err < 2e-6
