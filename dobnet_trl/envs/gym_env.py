"""Gymnasium view of one vehicle (`gymnasium.make("dobnet_trl/AUVStationKeeping-v0")`) for users of other
libraries. It runs the same AUVEnv (batch of one) so that the physics, disturbances and rewards are identical.

    import gymnasium, dobnet_trl
    env = gymnasium.make("dobnet_trl/AUVStationKeeping-v0", disturbance="small")   # any make_env keyword
    obs, info = env.reset(seed=0)       # obs = [q - q_target, qdot] (6, float32)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The action is the thrust force in newtons (Box +-u_max; out-of-range values are clipped by the environment,
`info["applied_action"]` is the force applied), or in [-1, 1] x u_max with `normalized_actions=True` (what
libraries such as Stable-Baselines3 prefer). `info["disturbance"]` is the disturbance force of the step (N);
it is for analysis, not for the policy. Episodes truncate after env.max_steps (200) steps; the registered id's
`spec.max_episode_steps` is that default (a `max_steps=` keyword shortens the episode, the env truncates itself).

`render_mode="rgb_array"`: `render()` returns the current state as an [H, W, 3] uint8 picture (matplotlib Agg:
the vehicle and its path relative to the target, the disturbance and thrust vectors of the last step, the
distance so far; dobnet_trl.evaluation.render). Drawing costs ~0.1 s a frame, so render only the frames you keep.

Seeding follows gymnasium: `reset(seed=s)` makes the episode sequence reproducible; a first `reset()` without a
seed draws one from `self.np_random` (fresh entropy), so unseeded copies (e.g. in a vector env) differ, unless
`seed=` was given to `make`, which seeds the environment at construction.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch


class AUVStationKeepingEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # 20: 1 / dt of conf/env/auv.yaml

    def __init__(
        self,
        disturbance: str = "large",
        normalized_actions: bool = False,
        render_mode: str | None = None,
        overrides: list[str] | None = None,
        **kwargs: Any,
    ):
        from dobnet_trl.config import compose, group_choices, kwargs_to_overrides
        from dobnet_trl.envs.auv import AUVEnv

        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"AUVStationKeepingEnv: render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        for key in ("num_envs", "device"):
            if key in kwargs:
                raise TypeError(f"the gymnasium environment is one vehicle on the CPU: {key}= is not accepted "
                                "(use dobnet_trl.envs.make_env for batched TorchRL environments)")
        seed = kwargs.get("seed")
        ov = kwargs_to_overrides({"disturbance": group_choices("disturbance")}, disturbance=disturbance, **kwargs)
        self.cfg = compose(ov + list(overrides or []))
        self._env = AUVEnv(self.cfg.env, self.cfg.disturbance, num_envs=1, device="cpu", seed=self.cfg.seed)
        self._seeded = seed is not None
        self.u_max = self._env.params.u_max.to(torch.float32).numpy().copy()
        self.normalized_actions = bool(normalized_actions)
        if self.normalized_actions:
            self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        else:
            self.action_space = gymnasium.spaces.Box(-self.u_max, self.u_max, dtype=np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self._td = None
        self._episode_over = False
        self._trace: dict[str, list[np.ndarray]] = {"position": [], "disturbance": [], "thrust": []}
        self._artist = None

    @property
    def auv(self):
        """The underlying batch-of-one AUVEnv (episode_realisation(), params, ...)."""
        return self._env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(int(seed))
            self._seeded = True
        elif not self._seeded:
            self._env.set_seed(int(self.np_random.integers(0, 2**62)))
            self._seeded = True
        self._td = self._env.reset()
        self._episode_over = False
        obs = self._td["observation"][0].numpy().copy()
        if self.render_mode is not None:  # the episode so far, for render()
            self._trace = {"position": [obs[:3]], "disturbance": [], "thrust": []}
        return obs, self._info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("AUVStationKeepingEnv: call reset() before step()")
        if self._episode_over:
            raise RuntimeError("AUVStationKeepingEnv: the episode is over (terminated or truncated); call reset()")
        act = np.asarray(action, dtype=np.float32).reshape(1, 3)
        if self.normalized_actions:
            act = act * self.u_max
        self._td.set("action", torch.from_numpy(np.ascontiguousarray(act)))
        out = self._env.step(self._td)["next"]
        self._td = out.exclude("reward")
        obs = out["observation"][0].numpy().copy()
        terminated, truncated = bool(out["terminated"]), bool(out["truncated"])
        self._episode_over = terminated or truncated
        info = self._info(out)
        if self.render_mode is not None:
            self._trace["position"].append(obs[:3])
            self._trace["disturbance"].append(info["disturbance"])
            self._trace["thrust"].append(info["applied_action"])
        return obs, float(out["reward"]), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """render_mode="rgb_array": the current state as [H, W, 3] uint8; None without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("AUVStationKeepingEnv.render() without a render_mode: make the env with "
                                  "render_mode='rgb_array'")
            return None
        if self._td is None:
            raise RuntimeError("AUVStationKeepingEnv: call reset() before render()")
        from dobnet_trl.evaluation.render import EpisodeArtist

        trace = {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in self._trace.items()}
        if self._artist is None:
            dt, steps = float(self.cfg.env.dt), int(self.cfg.env.max_steps)
            # fixed axes: the start box (+-init_position_range) and the vehicle's half-size beside it
            limit = float(self.cfg.env.init_position_range) + 0.5
            self._artist = EpisodeArtist(trace["position"], trace["disturbance"], trace["thrust"], self.u_max, dt,
                                         title=f"dobnet_trl/AUVStationKeeping-v0, disturbance "
                                               f"'{self.cfg.disturbance.name}'", limit=limit, duration=dt * steps)
        else:
            self._artist.set_episode(trace["position"], trace["disturbance"], trace["thrust"])
        self._artist.draw(self._artist.frames - 1)
        return self._artist.rgb()

    def close(self) -> None:
        if self._artist is not None:
            self._artist.close()
            self._artist = None
        super().close()

    @staticmethod
    def _info(td) -> dict[str, Any]:
        return {
            "disturbance": td["disturbance"][0].numpy().copy(),
            "applied_action": td["applied_action"][0].numpy().copy(),
        }
