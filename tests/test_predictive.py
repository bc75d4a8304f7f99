"""The causal predictive MPC: predictor exactness, observer deconvolution, the TorchRL rollout path, causality,
and the closed-loop claim that prediction beats DOBC on `large`."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.modules.utils import get_primers_from_module

from dobnet_trl.config import compose
from dobnet_trl.control.controllers import make_controller
from dobnet_trl.control.predictive import (PredictiveMPCController, _stage_windows, ar_fit, ar_forecast,
                                           deconvolve_observer, predict_step_means)
from dobnet_trl.envs import make_env_from_config

torch.set_num_threads(1)


def _sinusoids(n: int, length: int, dt: float = 0.05, seed: int = 0) -> torch.Tensor:
    """n noiseless sums of three sinusoids with periods 3-10 s (the `large` family) [n, length], float64."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(length, dtype=torch.float64) * dt
    period = 3 + 7 * torch.rand(n, 3, 1, generator=g, dtype=torch.float64)
    phase = 2 * math.pi * torch.rand(n, 3, 1, generator=g, dtype=torch.float64)
    amp = 20 + 80 * torch.rand(n, 3, 1, generator=g, dtype=torch.float64)
    return (amp * torch.sin(2 * math.pi * t / period + phase)).sum(1)


@pytest.mark.parametrize("form", ["ar", "symmetric"])
@pytest.mark.parametrize("lag", [1, 4])
def test_predictor_is_exact_on_noiseless_sum_of_sinusoids(form, lag):
    """Order 6 is the exact recurrence of three sinusoids at any lag: 2 s ahead to micro-newtons."""
    window, horizon = 120, 40
    x = _sinusoids(50, window + horizon)
    past, future = x[:, :window], x[:, window:]
    coef, ok = ar_fit(past, torch.full((50,), window), order=6, lag=lag, ridge=0.0, form=form)
    assert ok.all()
    pred = ar_forecast(past, coef, lag, horizon)
    assert (pred - future).abs().max() < 1e-4, (pred - future).abs().max()  # amplitudes are up to 300 N
    if form == "symmetric":  # the palindromic constraint: a_p = -1, a_i = a_{p-i}
        assert torch.equal(coef[:, -1], torch.full((50,), -1.0, dtype=torch.float64))
        torch.testing.assert_close(coef[:, :2], coef[:, 3:5].flip(-1))


def test_predictor_masks_history_and_holds_without_enough_of_it():
    x = _sinusoids(4, 160)
    past = x[:, :120].clone()
    past[:, :40] = 1e6  # garbage before the valid tail must not enter the fit
    valid = torch.tensor([80, 80, 20, 0])
    means = predict_step_means(past, valid, 40, 6, 4, 0.0, "ar", None, torch.full((4,), 1e9, dtype=torch.float64))
    assert (means[:2, 1:] - x[:2, 120:]).abs().max() < 1e-4
    assert torch.equal(means[2:], past[2:, -1:].expand(-1, 41))  # too little history: hold the last value


def test_deconvolution_inverts_the_observer_low_pass():
    """dhat_{t+1} = (1 - c dt) dhat_t + c dt d_t (the corrected DOB) is undone exactly."""
    d = _sinusoids(3, 100)
    cdt = 0.5
    dhat = torch.zeros(3, 101, dtype=torch.float64)
    for t in range(100):
        dhat[:, t + 1] = (1 - cdt) * dhat[:, t] + cdt * d[:, t]
    torch.testing.assert_close(deconvolve_observer(dhat, cdt), d)


def test_stage_windows_interpolate_a_ramp_exactly():
    means = torch.arange(6, dtype=torch.float64).reshape(1, 6, 1).expand(2, 6, 3)  # step mean of period j = j
    w = _stage_windows(means, substeps=1)  # [2, 5, 3 stage times, 3]
    assert w.shape == (2, 5, 3, 3)
    torch.testing.assert_close(w[0, :4, :, 0], torch.tensor([[0.5, 1.0, 1.5], [1.5, 2.0, 2.5], [2.5, 3.0, 3.5],
                                                             [3.5, 4.0, 4.5]], dtype=torch.float64))


def _setup(overrides=(), num_envs=3, seed=0):
    cfg = compose(["+method=predictive_mpc", *overrides])
    env = make_env_from_config(cfg, num_envs=num_envs, seed=seed, history=False)
    policy = make_controller(cfg, env)
    env.append_transform(get_primers_from_module(policy))
    return cfg, env, policy


def test_rollout_state_round_trip_and_causal_inputs():
    cfg, env, policy = _setup(["disturbance=large", "method.mpc.max_iter=3"], num_envs=3)
    assert isinstance(policy, PredictiveMPCController)
    assert "disturbance" not in policy.in_keys and ("next", "disturbance") not in policy.in_keys
    td = env.rollout(60, policy)
    u_max = torch.tensor(cfg.env.u_max)
    assert (td["action"].abs() <= u_max + 1e-6).all()
    for key in policy.state_keys:
        assert torch.equal(td[key][:, 1:], td["next", key][:, :-1])
    # replans every 4 steps: the plan age cycles 0..3 (stored after the increment: 1..4)
    assert td["next", "mpc_age"][0, :8, 0].tolist() == [1, 2, 3, 4, 1, 2, 3, 4]
    assert torch.isfinite(td["next", "observation"]).all()


@pytest.mark.heavy
def test_future_disturbance_does_not_change_past_actions():
    """Two vehicles with the same start and the same d up to step 60, different afterwards: identical actions
    through step 60 (the controller cannot see the future)."""
    _, env, policy = _setup(["disturbance=large", "method.mpc.max_iter=3"], num_envs=2)
    td = env.reset()
    base = env.base_env
    table = base.disturbance_table.clone()
    table[1] = table[0]
    cut = 2 * 61 * base.substeps if hasattr(base, "substeps") else 2 * 61
    table[1, cut:] = -table[1, cut:]
    base.disturbance_table = table
    base.position = base.position[:1].expand(2, 3).clone()
    base.velocity = base.velocity[:1].expand(2, 3).clone()
    td["observation"] = torch.cat([base.position, base.velocity], -1).float()
    out = env.rollout(80, policy, auto_reset=False, tensordict=td)
    assert torch.equal(out["action"][0, :61], out["action"][1, :61])
    assert not torch.equal(out["action"][0, 61:], out["action"][1, 61:])


@pytest.mark.heavy
def test_predictive_mpc_beats_dobc_on_large():
    """Seeded, 6 episodes of `large`: the median distance over steps 101-200 falls below DOBC's."""
    from dobnet_trl.evaluation.evaluate import evaluate

    median = {}
    for method in ("dobc", "predictive_mpc"):
        cfg = compose([f"+method={method}", "disturbance=large", "episodes=6", "seed=1000"], config_name="evaluate")
        metrics, _ = evaluate(cfg)
        median[method] = metrics["distance"]["steps_101_200"]["median"]
    assert median["predictive_mpc"] < 0.75 * median["dobc"], median
