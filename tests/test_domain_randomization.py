"""Training-time domain randomisation (train.domain_randomization, dobnet_trl/envs/perturb.py): each vehicle draws its
own mass, drag, thrust limit, noise and delay per episode, as physics says; off, the training env is bit-identical."""

from __future__ import annotations

import pytest
import torch

from dobnet_trl.checkpoints import make_method_env
from dobnet_trl.config import compose
from dobnet_trl.envs import AUVEnv
from dobnet_trl.envs.perturb import (TRUE_OBSERVATION, RandomizedSensors, apply_domain_randomization,
                                     check_randomization)


def _bare_env(num_envs: int, drag: bool = False) -> AUVEnv:
    no_drag = [] if drag else ["env.linear_drag=0", "env.drag_coefficient=0"]
    cfg = compose(["+method=a2c", "disturbance=none", "env.sim_dtype=float64", "env.init_position_range=0",
                   "env.init_velocity_range=0", *no_drag])
    return AUVEnv(cfg.env, cfg.disturbance, num_envs=num_envs, seed=0)


def _first_velocity(env: AUVEnv, force: float) -> torch.Tensor:
    td = env.reset()
    td["action"] = torch.full((env.num_envs, 3), force, dtype=torch.float32)
    return env.step(td)["next", "observation"][:, 3:]


def test_each_vehicle_gets_its_own_mass_and_thrust_limit_as_physics_says():
    env = _bare_env(64)
    nominal = _first_velocity(env, 60.0)
    env.set_vehicle_randomization([0.5, 2.0], [1.0, 1.0], [1.0, 1.0], seed=1)
    heavy = _first_velocity(env, 60.0)
    mass = env.vehicle_factors[:, 0]
    assert mass.min() >= 0.5 and mass.max() <= 2.0 and mass.std() > 0.1  # drawn per vehicle
    # from rest without drag under a constant thrust: v = F dt / (s M), so the speed scales as 1 / s
    torch.testing.assert_close(heavy, nominal / mass[:, None].float(), atol=1e-7, rtol=1e-6)
    assert torch.equal(env.params.inertia, _bare_env(1).params.inertia)  # the controllers' model stays nominal
    env.set_vehicle_randomization([1.0, 1.0], [1.0, 1.0], [0.25, 0.5], seed=2)
    weak = _first_velocity(env, 120.0)  # asks 120 N: each vehicle clips at its own fraction of u_max (120 N)
    limit = 120.0 * env.vehicle_factors[:, 2]
    torch.testing.assert_close(weak, nominal * (limit / 60.0)[:, None].float(), atol=1e-7, rtol=1e-6)


def test_factors_are_redrawn_per_episode_and_only_for_the_vehicles_that_reset():
    env = _bare_env(8, drag=True)
    env.set_vehicle_randomization([0.7, 1.3], [0.5, 1.5], [0.6, 1.0], seed=3)
    env.reset()
    first = env.vehicle_factors.clone()
    mask = torch.zeros(8, 1, dtype=torch.bool)
    mask[[1, 5]] = True
    from tensordict import TensorDict

    env.reset(TensorDict({"_reset": mask}, batch_size=[8]))
    after = env.vehicle_factors
    keep = [0, 2, 3, 4, 6, 7]
    assert torch.equal(after[keep], first[keep]) and not torch.equal(after[[1, 5]], first[[1, 5]])
    assert env.simulated_params.inertia.shape == (8, 3)


def test_off_is_bit_identical_and_the_draws_leave_the_disturbances_unchanged():
    cfg = compose(["+method=dobnet_n64", "env.num_envs=4"])
    plain = make_method_env(cfg, seed=7)
    randomized_cfg = compose(["+method=dobnet_n64", "env.num_envs=4", "train.domain_randomization.mass_scale=[0.7,1.3]"])
    randomized = make_method_env(randomized_cfg, seed=7)
    untouched = make_method_env(cfg, seed=7)
    push = lambda td: td.set("action", torch.full((4, 3), 40.0))  # noqa: E731 (the same actions in every env)
    a, b, c = (e.rollout(30, push, break_when_any_done=False) for e in (plain, randomized, untouched))
    assert (a == c).all()  # off: the same env as before the option
    # the vehicle's own generator: the same initial states and disturbances, another vehicle
    assert torch.equal(a["next", "disturbance"], b["next", "disturbance"])
    assert torch.equal(a["observation"][:, 0], b["observation"][:, 0])
    assert not torch.equal(a["next", "observation"], b["next", "observation"])
    # the env a policy is loaded into (actor_from_checkpoint, export) stays nominal
    loaded = make_method_env(randomized_cfg, seed=7, randomize=False)
    assert (loaded.rollout(30, push, break_when_any_done=False) == a).all()


def test_each_vehicle_reads_its_state_its_own_delay_old():
    env = _bare_env(6, drag=True)
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(env)
    sensors = RandomizedSensors(0.0, 0.0, max_delay=3, seed=0)
    env.append_transform(sensors)
    td = env.reset()
    assert torch.equal(td["observation"], td[TRUE_OBSERVATION])  # at the start: its first state
    truth, seen = [td[TRUE_OBSERVATION]], [td["observation"]]
    for _ in range(6):
        td["action"] = torch.full((6, 3), 30.0)
        td = env.step(td)["next"]
        truth.append(td[TRUE_OBSERVATION])
        seen.append(td["observation"])
    delay = sensors.delay
    assert set(delay.tolist()) <= {0, 1, 2, 3} and len(set(delay.tolist())) > 1
    for t in range(4, 7):
        for n in range(6):
            assert torch.equal(seen[t][n], truth[t - int(delay[n])][n])


def test_noise_has_its_drawn_std_per_vehicle():
    env = _bare_env(2000)
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(env)
    sensors = RandomizedSensors(0.05, 0.2, max_delay=0, seed=1)
    env.append_transform(sensors)
    td = env.reset()
    error = td["observation"] - td[TRUE_OBSERVATION]
    # the error over vehicles is a scale mixture: std U(0, max) per vehicle -> E[err^2] = max^2 / 3
    assert sensors.std[:, :3].max() <= 0.05 and sensors.std[:, 3:].max() <= 0.2
    torch.testing.assert_close(error[:, :3].pow(2).mean().sqrt(), torch.tensor(0.05 / 3 ** 0.5), rtol=0.08, atol=0)
    torch.testing.assert_close(error[:, 3:].pow(2).mean().sqrt(), torch.tensor(0.2 / 3 ** 0.5), rtol=0.08, atol=0)


def test_a_nominal_fraction_keeps_that_share_of_vehicles_and_sensors_exact_and_zero_changes_no_draw():
    env = _bare_env(4000)
    env.set_vehicle_randomization([0.5, 2.0], [0.5, 1.5], [0.5, 1.0], seed=4, nominal_fraction=0.3)
    env.reset()
    exact = (env.vehicle_factors == 1.0).all(-1)
    assert abs(exact.float().mean().item() - 0.3) < 0.03  # whole vehicles nominal, the rest drawn as before
    drawn = env.vehicle_factors[~exact]
    assert drawn[:, 0].min() >= 0.5 and drawn[:, 0].max() <= 2.0 and (drawn != 1.0).all()
    from torchrl.envs import TransformedEnv

    sensors = RandomizedSensors(0.05, 0.2, max_delay=3, seed=1, nominal_fraction=0.3)
    td = TransformedEnv(_bare_env(4000), sensors).reset()
    clean = (sensors.std == 0).all(-1) & (sensors.delay == 0)
    assert abs(clean.float().mean().item() - 0.3) < 0.03
    assert torch.equal(td["observation"][clean], td[TRUE_OBSERVATION][clean])
    # p = 0 draws exactly what the option's absence draws (the mask comes after the ranges, only when p > 0)
    plain, zero = (RandomizedSensors(0.05, 0.2, max_delay=3, seed=1, **kw) for kw in ({}, {"nominal_fraction": 0.0}))
    for a, b in zip(plain._draw(50), zero._draw(50)):
        assert torch.equal(a, b)
    assert torch.equal(sensors._draw(0)[0], plain._draw(0)[0])  # empty draws: no error
    for bad in (-0.1, 1.5):  # built directly (no config check before): refused all the same
        with pytest.raises(ValueError, match=r"nominal_fraction must be in \[0, 1\]"):
            RandomizedSensors(0.05, 0.2, max_delay=3, seed=1, nominal_fraction=bad)
        with pytest.raises(ValueError, match=r"nominal_fraction must be in \[0, 1\]"):
            _bare_env(2).set_vehicle_randomization([0.5, 2.0], [1, 1], [1, 1], seed=0, nominal_fraction=bad)
    # all nominal: apply_domain_randomization adds nothing, the env is the plain one
    cfg = compose(["+method=a2c", "env.num_envs=2", "train.domain_randomization.position_noise=0.05",
                   "train.domain_randomization.nominal_fraction=1.0"])
    env = make_method_env(cfg, seed=0, randomize=False)
    transforms = len(env.transform)
    apply_domain_randomization(env, cfg.train.domain_randomization, 0)
    assert len(env.transform) == transforms and env.base_env.vehicle_factors is None


@pytest.mark.parametrize("key, value, match", [
    ("mass_scale", [1.3, 0.7], "0 < lo <= hi"),
    ("thrust_scale", 0.6, r"\[lo, hi\]"),
    ("position_noise", -0.1, ">= 0"),
    ("delay_steps", 1.5, "integer"),
    ("nominal_fraction", 1.5, r"\[0, 1\]"),
    ("nominal_fraction", -0.1, ">= 0"),
    ("inertia", 1.0, "unknown"),
])
def test_bad_ranges_are_refused_naming_the_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        check_randomization({key: value})


def test_apply_is_a_no_op_when_off():
    cfg = compose(["+method=a2c", "env.num_envs=2"])
    env = make_method_env(cfg, seed=0, randomize=False)
    transforms = len(env.transform)
    apply_domain_randomization(env, cfg.train.domain_randomization, 0)
    assert len(env.transform) == transforms and env.base_env.vehicle_factors is None


def test_train_refuses_a_bad_range_before_any_folder(tmp_path):
    from dobnet_trl.checkpoints import TrainingError
    from dobnet_trl.train import validate_config

    cfg = compose(["+method=a2c", f"train.run_dir={tmp_path / 'run'}", "train.domain_randomization.mass_scale=[1.3,0.7]"])
    with pytest.raises(TrainingError, match="train.domain_randomization.mass_scale"):
        validate_config(cfg)
    assert not (tmp_path / "run").exists()
