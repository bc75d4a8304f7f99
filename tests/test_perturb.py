"""Evaluation-time perturbations (dobnet_trl/envs/perturb.py): each changes the simulated vehicle, sensors or sea as
physics says, the controllers keep their nominal model, and the nominal case is bit-identical."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import open_dict

from dobnet_trl.config import compose
from dobnet_trl.envs import AUVEnv
from dobnet_trl.envs.perturb import TRUE_OBSERVATION, CorruptObservation, check_perturbation, perturbed_vehicle
from dobnet_trl.evaluation import evaluate as ev


def _cfg(*extra: str, method: str = "rise"):
    return compose([f"+method={method}", "episodes=4", "seed=5", *extra], config_name="evaluate")


def _first_step_velocity(perturb: dict, force: float = 60.0, drag: bool = False) -> torch.Tensor:
    no_drag = [] if drag else ["env.linear_drag=0", "env.drag_coefficient=0"]
    cfg = compose(["disturbance=none", "env.sim_dtype=float64", "env.init_position_range=0",
                   "env.init_velocity_range=0", *no_drag], config_name="evaluate")
    env = AUVEnv(cfg.env, cfg.disturbance, num_envs=1, seed=0)
    env.set_simulated_vehicle(perturbed_vehicle(cfg.env, check_perturbation(perturb)))
    td = env.reset()
    td["action"] = torch.full((1, 3), force)
    return env.step(td)["next", "observation"][0, 3:]


def test_double_mass_halves_the_acceleration_and_a_weak_thruster_clips_lower():
    nominal = _first_step_velocity({})
    heavy = _first_step_velocity({"mass_scale": 2.0})
    # without drag, from rest under a constant thrust: v = F dt / M (RK4 is exact), so twice the inertia, half the speed
    torch.testing.assert_close(heavy / nominal, torch.full((3,), 0.5, dtype=nominal.dtype), atol=1e-12, rtol=0)
    weak = _first_step_velocity({"thrust_scale": 0.25}, force=120.0)  # clipped at 30 N of the asked 120 N
    torch.testing.assert_close(weak, _first_step_velocity({}, force=30.0))
    assert (_first_step_velocity({"drag_scale": 1.0}) == nominal).all()
    with_drag, less_drag = _first_step_velocity({}, drag=True), _first_step_velocity({"drag_scale": 0.5}, drag=True)
    assert ((with_drag < less_drag) & (less_drag < nominal)).all()  # drag slows it; half the drag, less so


def test_the_controllers_keep_the_nominal_model_while_the_simulation_changes():
    cfg = _cfg("perturb.mass_scale=1.3", method="dobc")
    env = ev.make_env_from_config(cfg, num_envs=2, seed=0, history=True)
    policy = ev.make_policy(cfg, env)
    nominal_inertia = env.base_env.params.inertia.clone()
    ev.apply_perturbation(env, cfg.perturb, cfg.env, 0)
    assert torch.equal(env.base_env.params.inertia, nominal_inertia)  # what DOBC was built with
    torch.testing.assert_close(env.base_env.simulated_params.inertia, nominal_inertia * 1.3)
    assert policy is not None


def test_a_delay_of_k_steps_shifts_the_observation_by_k_and_noise_has_its_std():
    cfg = _cfg("perturb.delay_steps=2")
    env = ev.make_env_from_config(cfg, num_envs=3, seed=0, history=False)
    env.insert_transform(0, CorruptObservation(0.0, 0.0, 2, seed=0))
    policy = ev.make_policy(cfg, env)
    rollout = env.rollout(12, policy, break_when_any_done=False)
    seen, true = rollout["next", "observation"], rollout["next", TRUE_OBSERVATION]
    start = rollout["observation"][:, 0]  # the reset's state: what the controller sees for the first steps
    assert torch.equal(seen[:, 2:], true[:, :-2])
    assert torch.equal(seen[:, 0], start) and torch.equal(seen[:, 1], start)
    noisy = CorruptObservation(0.05, 0.2, 0, seed=1)
    td = rollout[:, 0].clone()
    out = noisy._call(td.clone().set("observation", torch.zeros(3, 6)).expand(2000, 3).clone().reshape(6000))
    std = out["observation"].std(0)
    torch.testing.assert_close(std, torch.tensor([0.05] * 3 + [0.2] * 3), rtol=0.06, atol=0)


@pytest.mark.heavy
def test_the_nominal_perturbation_is_bit_identical_and_each_one_changes_the_result():
    with_section, arrays = ev.evaluate(_cfg())
    bare = _cfg()
    with open_dict(bare):
        del bare["perturb"]
    without, arrays_without = ev.evaluate(bare)
    for key in arrays:
        np.testing.assert_array_equal(arrays[key], arrays_without[key])
    assert with_section["settings_sha256"] == without["settings_sha256"] and "perturb" not in with_section
    base = with_section["distance"]["steps_101_200"]["median"]
    for override in ("perturb.mass_scale=1.3", "perturb.drag_scale=0.7", "perturb.thrust_scale=0.6",
                     "perturb.position_noise=0.05", "perturb.delay_steps=2", "perturb.amplitude_scale=1.5"):
        metrics, _ = ev.evaluate(_cfg(override))
        assert metrics["distance"]["steps_101_200"]["median"] != base, override
        assert metrics["perturb"][override.split("=")[0].split(".")[1]] == pytest.approx(float(override.split("=")[1]))
        assert metrics["settings_sha256"] != with_section["settings_sha256"]


@pytest.mark.parametrize("perturb,message", [({"mass_scale": 0}, "perturb.mass_scale must be > 0"),
                                             ({"position_noise": -1}, "must be >= 0"),
                                             ({"delay_steps": 1.5}, "integer >= 0"), ({"bogus": 1}, "unknown perturb")])
def test_bad_perturbations_are_refused_by_name(perturb, message):
    with pytest.raises(ValueError, match=message):
        check_perturbation(perturb)


@pytest.mark.heavy
def test_the_robustness_sweep_writes_its_table_and_figures_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    import importlib.util
    import json
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("robustness", Path(__file__).resolve().parent.parent / "scripts"
                                                  / "robustness.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = ["robustness.py", "--episodes", "2", "--methods", "rise", "--out", str(tmp_path / "rob")]
    monkeypatch.setattr(sys, "argv", argv)
    assert module.main() == 0
    results = json.loads((tmp_path / "rob" / "metrics.json").read_text())
    cells = results["rows"]["rise"]
    assert set(cells) == {"nominal"} | {f"{k}={v:g}" for k, vs in module.PERTURBATIONS.items() for v in vs}
    assert cells["thrust_scale=0.6"]["d_101_200"] > cells["nominal"]["d_101_200"]
    assert "| rise |" in (tmp_path / "rob" / "table.md").read_text()
    assert all((tmp_path / "rob" / f"{k}.png").stat().st_size > 0 for k in module.PERTURBATIONS)
    before = (tmp_path / "rob" / "metrics.json").read_bytes()
    assert module.main() == 1 and "pass --force" in capsys.readouterr().err
    assert (tmp_path / "rob" / "metrics.json").read_bytes() == before


@pytest.mark.heavy
def test_the_distilled_domain_randomisation_table_measures_each_test_point_and_refuses_to_overwrite(
        tmp_path, monkeypatch):
    import importlib.util
    import json
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("dr_compare", Path(__file__).resolve().parent.parent / "scripts"
                                                  / "dr_compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = ["dr_compare.py", "--distilled", "r60p30", "--seeds", "0", "--episodes", "2", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", argv)
    module.main()  # the clone: the shipped seed, as a fresh checkout has no runs/dagger/
    results = json.loads((tmp_path / "domain_randomization_distilled.json").read_text())
    rows = results["arms"]["r60p30"]["0"]["rows"]
    assert set(rows) == {module.point_name(k, v) for k, v in module.TEST_POINTS}
    assert rows["thrust_scale=0.6"]["d_101_200"] > rows["nominal"]["d_101_200"]  # the weak thruster loses ground
    assert rows["nominal"]["push_error_m"] >= 0
    assert "| DOB-Net n=64, `r60p30` | 0 | - |" in (tmp_path / "domain_randomization_distilled.md").read_text()
    before = (tmp_path / "domain_randomization_distilled.json").read_bytes()
    with pytest.raises(SystemExit, match="--force"):
        module.main()
    assert (tmp_path / "domain_randomization_distilled.json").read_bytes() == before
    # --force again: the same checkpoint file on the same episodes keeps its rows, measured nothing again
    monkeypatch.setattr(module, "measure", lambda *a: pytest.fail("measured a checkpoint it had measured"))
    monkeypatch.setattr(sys, "argv", argv + ["--force"])
    module.main()
    again = json.loads((tmp_path / "domain_randomization_distilled.json").read_text())
    assert again["arms"]["r60p30"]["0"]["rows"] == rows and again["arms"]["r60p30"]["0"]["sha256"]
