"""Evaluation-time perturbations (`perturb.*` of evaluate and compare): the vehicle, its sensors and the sea differ
from what the controllers were built or trained for, while every controller keeps its nominal model.

- `mass_scale` (mass and added mass), `drag_scale` (linear and quadratic drag), `thrust_scale` (the real thrust
  limit: the vehicle clips at thrust_scale x u_max, the controllers still believe u_max): the simulated vehicle
  only (`AUVEnv.set_simulated_vehicle`); DOBC and the predictive MPC keep planning with the nominal one.
- `amplitude_scale`: every disturbance sample x this (beyond the training range above 1).
- `position_noise`, `velocity_noise` (std in m, m/s, Gaussian, independent per step and axis) and `delay_steps`
  (the controller sees the state of k control periods ago; at an episode's start, its first state): what the
  policy reads as "observation". The true state stays in "true_observation", which the metrics use.

The defaults (all scales 1, no noise, no delay) leave the evaluation bit-identical to one without `perturb`.

Domain randomisation (`train.domain_randomization`, training only) draws the same quantities per vehicle and
episode instead: a factor U(lo, hi) on the mass, the drag and the thrust limit (`AUVEnv.set_vehicle_randomization`),
a noise std U(0, max) for the position and one for the velocity, and a delay of 0..max steps (`RandomizedSensors`).
`nominal_fraction` p keeps a share of the episodes exact: each vehicle, at each episode start, keeps the nominal
vehicle with probability p (the vehicle draw) and, independently, exact sensors with probability p (the sensor draw).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from dobnet_trl.envs.physics import VehicleParams

NOMINAL = {"mass_scale": 1.0, "drag_scale": 1.0, "thrust_scale": 1.0, "amplitude_scale": 1.0,
           "position_noise": 0.0, "velocity_noise": 0.0, "delay_steps": 0}
TRUE_OBSERVATION = "true_observation"


def check_perturbation(perturb: Mapping[str, Any] | None) -> dict[str, float]:
    """perturb.* as numbers, every key known and in range (ValueError naming the key otherwise)."""
    given = dict(perturb or {})
    unknown = sorted(set(given) - set(NOMINAL))
    if unknown:
        raise ValueError(f"unknown perturb key(s) {unknown}; valid: {', '.join(NOMINAL)}")
    out: dict[str, float] = {}
    for key, default in NOMINAL.items():
        try:
            value = float(given.get(key, default))
        except (TypeError, ValueError):
            raise ValueError(f"perturb.{key} must be a number, got {given.get(key)!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"perturb.{key} must be finite, got {given.get(key)!r}")
        if key.endswith("_scale") and value <= 0:
            raise ValueError(f"perturb.{key} must be > 0 (1: nominal), got {value:g}")
        if key.endswith("_noise") and value < 0:
            raise ValueError(f"perturb.{key} must be >= 0 (a standard deviation), got {value:g}")
        if key == "delay_steps" and (value < 0 or value != int(value)):
            raise ValueError(f"perturb.delay_steps must be an integer >= 0, got {given.get(key)!r}")
        out[key] = int(value) if key == "delay_steps" else value
    return out


def changed_perturbation(perturb: Mapping[str, Any] | None) -> dict[str, float]:
    """The perturb.* keys that differ from the nominal vehicle, checked (for titles and records)."""
    return {k: v for k, v in check_perturbation(perturb).items() if v != NOMINAL[k]}


def is_nominal(perturb: Mapping[str, Any] | None) -> bool:
    return check_perturbation(perturb) == {k: (int(v) if k == "delay_steps" else float(v)) for k, v in NOMINAL.items()}


def perturbed_vehicle(env_cfg: Mapping[str, Any], perturb: Mapping[str, float]) -> VehicleParams:
    """The simulated vehicle: env_cfg's with its mass, drag and thrust limit scaled."""
    def scaled(key: str, factor: float):
        value = env_cfg[key]
        return [float(v) * factor for v in value] if not isinstance(value, (int, float)) else float(value) * factor

    cfg = dict(env_cfg)
    cfg.update(mass=scaled("mass", perturb["mass_scale"]), added_mass=scaled("added_mass", perturb["mass_scale"]),
               linear_drag=scaled("linear_drag", perturb["drag_scale"]),
               drag_coefficient=scaled("drag_coefficient", perturb["drag_scale"]),
               u_max=scaled("u_max", perturb["thrust_scale"]))
    return VehicleParams.from_config(cfg)


class CorruptObservation(Transform):
    """What the controller reads: the state `delay_steps` control periods old, plus Gaussian noise (std
    position_noise on the first three entries, velocity_noise on the last three), drawn from its own seeded
    generator. The true observation is kept as "true_observation". Evaluation only: whole-batch resets."""

    def __init__(self, position_noise: float, velocity_noise: float, delay_steps: int, seed: int):
        super().__init__(in_keys=["observation"], out_keys=["observation"])
        self.delay = int(delay_steps)
        self.std = torch.tensor([position_noise] * 3 + [velocity_noise] * 3)
        self.generator = torch.Generator().manual_seed(int(seed))
        self._history: torch.Tensor | None = None  # [delay + 1, N, 6], newest last

    def _corrupt(self, td: TensorDictBase, fresh: bool) -> TensorDictBase:
        true = td.get("observation")
        if fresh or self._history is None:
            self._history = true.unsqueeze(0).repeat(self.delay + 1, *([1] * true.dim()))
        else:
            self._history = torch.cat([self._history[1:], true.unsqueeze(0)], 0)
        seen = self._history[0]
        if bool((self.std > 0).any()):
            noise = torch.randn(seen.shape, generator=self.generator, dtype=seen.dtype) * self.std.to(seen.dtype)
            seen = seen + noise.to(seen.device)
        td.set(TRUE_OBSERVATION, true.clone())
        td.set("observation", seen)
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._corrupt(next_tensordict, fresh=False)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._corrupt(tensordict_reset, fresh=True)

    def transform_observation_spec(self, observation_spec):
        observation_spec[TRUE_OBSERVATION] = observation_spec["observation"].clone()
        return observation_spec


def apply_perturbation(env, perturb: Mapping[str, Any] | None, env_cfg: Mapping[str, Any], seed: int) -> None:
    """Perturb a built TransformedEnv in place, after its policy was built from the nominal env and before its
    first reset; a no-op for the nominal perturbation."""
    p = check_perturbation(perturb)
    base = env.base_env
    if (p["mass_scale"], p["drag_scale"], p["thrust_scale"]) != (1.0, 1.0, 1.0):
        base.set_simulated_vehicle(perturbed_vehicle(env_cfg, p))
    base.disturbance_scale = p["amplitude_scale"]
    if p["position_noise"] or p["velocity_noise"] or p["delay_steps"]:
        # first in the chain: every later transform (the previous action, history frames) and the policy see the
        # corrupted observation
        env.insert_transform(0, CorruptObservation(p["position_noise"], p["velocity_noise"], p["delay_steps"],
                                                   seed=int(seed) + 7919))


# ---------------------------------------------------------------------------------------- domain randomisation
RANDOMIZATION_OFF = {"mass_scale": [1.0, 1.0], "drag_scale": [1.0, 1.0], "thrust_scale": [1.0, 1.0],
                     "position_noise": 0.0, "velocity_noise": 0.0, "delay_steps": 0, "nominal_fraction": 0.0}
RANGES = ("mass_scale", "drag_scale", "thrust_scale", "position_noise", "velocity_noise", "delay_steps")


def check_randomization(randomization: Mapping[str, Any] | None) -> dict[str, Any]:
    """train.domain_randomization as numbers: every key known, scales [lo, hi] with 0 < lo <= hi, noise maxima
    >= 0 (m, m/s), the largest delay an integer >= 0, nominal_fraction in [0, 1] (ValueError naming the key
    otherwise). A key left out (e.g. a checkpoint from before it) takes its off value."""
    given = dict(randomization or {})
    unknown = sorted(set(given) - set(RANDOMIZATION_OFF))
    if unknown:
        raise ValueError(f"unknown train.domain_randomization key(s) {unknown}; valid: {', '.join(RANDOMIZATION_OFF)}")
    out: dict[str, Any] = {}
    for key, default in RANDOMIZATION_OFF.items():
        value, name = given.get(key, default), f"train.domain_randomization.{key}"
        if key.endswith("_scale"):
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be [lo, hi] (factors on the nominal value), got {value!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name} must be [lo, hi] with 0 < lo <= hi, got {value!r}")
            out[key] = [lo, hi]
            continue
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {value!r}") from None
        if not math.isfinite(number) or number < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if key == "delay_steps" and number != int(number):
            raise ValueError(f"{name} must be an integer >= 0 (the largest delay drawn), got {value!r}")
        if key == "nominal_fraction" and number > 1:
            raise ValueError(f"{name} must be in [0, 1] (the share of nominal episodes), got {value!r}")
        out[key] = int(number) if key == "delay_steps" else number
    return out


def is_randomized(randomization: Mapping[str, Any] | None) -> bool:
    """Whether any range differs from the nominal (nominal_fraction alone, or 1, randomises nothing)."""
    r = check_randomization(randomization)
    return r["nominal_fraction"] < 1 and any(r[key] != RANDOMIZATION_OFF[key] for key in RANGES)


class RandomizedSensors(Transform):
    """Training-time sensor randomisation: at each episode start every vehicle draws a position-noise std
    U(0, max_position_noise), a velocity-noise std U(0, max_velocity_noise) and a delay of 0..max_delay control
    periods; the observation it reads is its state that many periods old plus that Gaussian noise. The true
    observation is kept as "true_observation". Rows reset alone (partial resets) redraw alone. With
    nominal_fraction p, each draw is exact sensors (no noise, no delay) with probability p."""

    def __init__(self, max_position_noise: float, max_velocity_noise: float, max_delay: int, seed: int,
                 nominal_fraction: float = 0.0):
        super().__init__(in_keys=["observation"], out_keys=["observation"])
        if not 0.0 <= float(nominal_fraction) <= 1.0:  # the config is checked before; a direct user is not
            raise ValueError(f"nominal_fraction must be in [0, 1], got {nominal_fraction!r}")
        self.max_delay = int(max_delay)
        self.nominal_fraction = float(nominal_fraction)
        self.max_std = torch.tensor([float(max_position_noise), float(max_velocity_noise)])
        self.generator = torch.Generator().manual_seed(int(seed))
        self._history: torch.Tensor | None = None  # [max_delay + 1, N, 6], newest last
        self.std: torch.Tensor | None = None  # [N, 6]
        self.delay: torch.Tensor | None = None  # [N]

    def _draw(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        std = (torch.rand(k, 2, generator=self.generator) * self.max_std).repeat_interleave(3, dim=-1)
        delay = torch.randint(0, self.max_delay + 1, (k,), generator=self.generator)
        if self.nominal_fraction > 0:  # drawn after the ranges: with p = 0 the stream is the one from before p
            exact = torch.rand(k, generator=self.generator) < self.nominal_fraction
            std, delay = std.masked_fill(exact[:, None], 0.0), delay.masked_fill(exact, 0)
        return std, delay

    def _emit(self, td: TensorDictBase, true: torch.Tensor) -> TensorDictBase:
        n = true.shape[0]
        seen = self._history[self.max_delay - self.delay.to(true.device), torch.arange(n, device=true.device)]
        noise = torch.randn(n, 6, generator=self.generator) * self.std
        td.set(TRUE_OBSERVATION, true.clone())
        td.set("observation", seen + noise.to(device=true.device, dtype=true.dtype))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        true = next_tensordict.get("observation")
        self._history = torch.cat([self._history[1:], true.unsqueeze(0)], 0)
        return self._emit(next_tensordict, true)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        true = tensordict_reset.get("observation")
        n = true.shape[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = None if mask is None else mask.reshape(n).nonzero().squeeze(-1)
        if self._history is None or rows is None or rows.numel() == n:
            self._history = true.unsqueeze(0).repeat(self.max_delay + 1, 1, 1)
            self.std, self.delay = self._draw(n)
        elif rows.numel() > 0:  # the vehicles starting an episode: a fresh history at their first state
            self._history = self._history.index_copy(1, rows, true[rows].unsqueeze(0).expand(self.max_delay + 1, -1, -1))
            std, delay = self._draw(rows.numel())
            self.std = self.std.index_copy(0, rows.cpu(), std)
            self.delay = self.delay.index_copy(0, rows.cpu(), delay)
        return self._emit(tensordict_reset, true)

    def transform_observation_spec(self, observation_spec):
        observation_spec[TRUE_OBSERVATION] = observation_spec["observation"].clone()
        return observation_spec


def apply_domain_randomization(env, randomization: Mapping[str, Any] | None, seed: int) -> None:
    """Randomise a built training TransformedEnv in place (before its first reset); a no-op when off."""
    r = check_randomization(randomization)
    if not is_randomized(r):
        return
    if (r["mass_scale"], r["drag_scale"], r["thrust_scale"]) != ([1.0, 1.0],) * 3:
        env.base_env.set_vehicle_randomization(r["mass_scale"], r["drag_scale"], r["thrust_scale"],
                                               seed=int(seed) + 104_729, nominal_fraction=r["nominal_fraction"])
    if r["position_noise"] or r["velocity_noise"] or r["delay_steps"]:
        # first in the chain, as perturb's: the previous action, the history frames and the policy see what it reads
        env.insert_transform(0, RandomizedSensors(r["position_noise"], r["velocity_noise"], r["delay_steps"],
                                                  seed=int(seed) + 130_363, nominal_fraction=r["nominal_fraction"]))
