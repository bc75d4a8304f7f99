"""RISE and DOBC as TorchRL policies: rollout path, saturation, convergence, observer dynamics, state resets."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.config import compose
from dobnet_trl.control.classical import DOBCController, RISEController
from dobnet_trl.control.controllers import make_controller
from dobnet_trl.envs import make_env_from_config

torch.set_num_threads(1)


def _setup(method: str, overrides: list[str] = (), num_envs: int = 4, seed: int = 0):
    cfg = compose([f"+method={method}", *overrides])
    env = make_env_from_config(cfg, num_envs=num_envs, seed=seed, history=False)
    policy = make_controller(cfg, env)
    env.append_transform(get_primers_from_module(policy))
    return cfg, env, policy


@pytest.mark.parametrize("method", ["rise", "dobc"])
def test_rollout_with_primers_and_saturation(method):
    cfg, env, policy = _setup(method, ["disturbance=large"], num_envs=6)
    td = env.rollout(200, policy)
    assert td.batch_size == (6, 200)
    u_max = torch.tensor(cfg.env.u_max)
    assert (td["action"].abs() <= u_max + 1e-6).all(), "saturation exceeded"
    assert (td["action"].abs() >= u_max - 1e-3).any(), "large disturbance should saturate sometimes"
    for key in policy.state_keys:  # state round-trips: what a step reads is what the previous step wrote
        assert key in td.keys()
        assert torch.equal(td[key][:, 1:], td["next", key][:, :-1])
    if method == "dobc":
        assert td["dhat"].shape == (6, 200, 3)
        assert (td["dhat"][:, 0] == 0).all()  # dhat_0 = 0
    assert torch.isfinite(td["next", "observation"]).all()


@pytest.mark.parametrize("method", ["rise", "dobc"])
def test_no_disturbance_from_1m_offset(method):
    """From a 1 m offset (several directions, at rest) into 0.05 m within the episode, and staying there."""
    _, env, policy = _setup(method, ["disturbance=none", "env.sim_dtype=float64"], num_envs=5)
    td = env.reset()
    base = env.base_env
    direction = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0], [-1.0, 0.5, -0.3]],
                             dtype=torch.float64)
    base.position = direction / direction.norm(dim=-1, keepdim=True)
    base.velocity = torch.zeros_like(base.position)
    td["observation"] = torch.cat([base.position, base.velocity], -1).float()
    out = env.rollout(200, policy, auto_reset=False, tensordict=td)
    dist = out["next", "observation"][..., :3].norm(dim=-1)
    assert (dist[:, 0] > 0.9).all()
    assert (dist[:, -50:].amax(1) < 0.05).all(), dist[:, -50:].amax(1)


@pytest.mark.parametrize("c", [5.0, 10.0])
def test_dob_converges_to_constant_disturbance(c):
    """Corrected NDOB: the estimate error of a constant d is a first-order decay with pole 1 - c dt, so it is
    below e^-1 of the initial error after 1/c s and below 1 % after 5/c s."""
    cfg, env, policy = _setup("dobc", ["disturbance=none", "env.sim_dtype=float64", f"method.c={c}"], num_envs=3)
    td = env.reset()
    d = torch.tensor([[60.0, -40.0, 100.0], [-90.0, 20.0, -50.0], [10.0, 80.0, 0.0]], dtype=torch.float64)
    env.base_env.disturbance_table = d.unsqueeze(1).expand_as(env.base_env.disturbance_table).clone()
    out = env.rollout(60, policy, auto_reset=False, tensordict=td)
    err = (out["dhat"].double() - d.unsqueeze(1)).norm(dim=-1)  # [N, T]
    dt = cfg.env.dt
    e0 = err[:, 0]
    assert (e0 > 0).all()
    t1, t5 = math.ceil(1.0 / (c * dt)), math.ceil(5.0 / (c * dt))
    assert (err[:, t1] < math.exp(-1.0) * e0).all(), (err[:, t1] / e0)
    assert (err[:, t5] < 0.01 * e0).all(), (err[:, t5] / e0)
    # The vehicle holds position against it (|d| < u_max): the loop settles.
    assert (out["next", "observation"][:, -1, :3].norm(dim=-1) < 0.05).all()


def test_dob_paper_form_converges_slower_but_converges():
    _, env, policy = _setup("dobc", ["disturbance=none", "env.sim_dtype=float64", "method.observer_form=paper"], 2)
    td = env.reset()
    d = torch.tensor([[60.0, -40.0, 100.0], [-90.0, 20.0, -50.0]], dtype=torch.float64)
    env.base_env.disturbance_table = d.unsqueeze(1).expand_as(env.base_env.disturbance_table).clone()
    out = env.rollout(120, policy, auto_reset=False, tensordict=td)
    err = (out["dhat"].double() - d.unsqueeze(1)).norm(dim=-1)
    assert (err[:, -1] < 0.01 * err[:, 0]).all()


@pytest.mark.parametrize("method", ["rise", "dobc"])
def test_state_resets_at_episode_boundaries(method):
    """Partial resets in a batched env (terminations at different times, auto-reset by rollout): rows that start
    an episode re-initialise the controller state from their observation; the others carry it on."""
    cfg, env, policy = _setup(method, ["disturbance=large", "env.terminate_distance=1.1"], num_envs=8, seed=3)
    td = env.rollout(40, policy, break_when_any_done=False)
    is_init = td["is_init"].squeeze(-1)  # [N, T]
    mixed = is_init[:, 1:].any(0) & ~is_init[:, 1:].all(0)
    assert mixed.any(), "the test needs partial resets"
    assert is_init[:, 1:].any(), "the test needs mid-rollout episode starts"
    obs = td["observation"]
    if method == "dobc":
        fresh_y = -policy.c * policy.m_n * obs[..., 3:]
        assert torch.allclose(td["next", "dob_y"][is_init], fresh_y[is_init])
        assert (td["dhat"][is_init] == 0).all()
        assert torch.equal(td["next", "dob_x_prev"][is_init], obs[is_init])
        assert (td["dhat"][~is_init].abs().sum(-1) > 0).all()
    else:
        e2 = -obs[..., 3:] - policy.alpha1 * obs[..., :3]
        fresh_j = (-policy.ks1 * e2).clamp(-policy.integral_limit, policy.integral_limit)
        assert torch.allclose(td["next", "rise_integral"][is_init], fresh_j[is_init])
        # Non-initial steps integrate: J_t - J_{t-1} = dt/2 (g_t + g_{t-1}) before the clip.
        not_init = ~is_init[:, 1:]
        j_prev, j_now = td["next", "rise_integral"][:, :-1], td["next", "rise_integral"][:, 1:]
        g = lambda e: policy.ks1 * policy.alpha2 * e + policy.beta * torch.sign(e)  # noqa: E731
        expect = (j_prev + 0.5 * cfg.env.dt * (g(e2[:, 1:]) + g(td["rise_e2_prev"][:, 1:])))
        expect = expect.clamp(-policy.integral_limit, policy.integral_limit)
        assert torch.allclose(j_now[not_init], expect[not_init], atol=1e-3)
    # Continuing rows read exactly what the previous step wrote.
    for key in policy.state_keys:
        cont = ~is_init[:, 1:]
        assert torch.equal(td[key][:, 1:][cont], td["next", key][:, :-1][cont])


def test_rbf_option_and_nominal_model():
    cfg, env, policy = _setup("dobc", ["disturbance=large", "method.rbf.enabled=true",
                                        "method.nominal.mass_scale=0.8", "method.nominal.drag_scale=0.7"], 4)
    assert isinstance(policy, DOBCController) and policy.rbf_enabled
    assert "rbf_weights" in policy.state_keys
    td = env.rollout(200, policy)
    w = td["next", "rbf_weights"]
    assert w.shape == (4, 200, 3, 9) and torch.isfinite(w).all() and w.abs().max() > 0
    assert (td["action"].abs() <= torch.tensor(cfg.env.u_max) + 1e-6).all()
    assert torch.allclose(policy.m_n, 0.8 * torch.tensor([90.0, 90.0, 140.0]))


def test_make_controller_dispatch():
    cfg = compose(["+method=rise"])
    env = make_env_from_config(cfg, num_envs=2, history=False)
    assert isinstance(make_controller(cfg, env), RISEController)
    with pytest.raises(ValueError):
        compose_bad = compose(["+method=dobc", "method.observer_form=nope"])
        make_controller(compose_bad, env)
