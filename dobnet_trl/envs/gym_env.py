"""Gymnasium view of one vehicle (`gymnasium.make("dobnet_trl/AUVStationKeeping-v0")`) for users of other
libraries. It runs the same AUVEnv (batch of one) so that the physics and disturbances are identical."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch


class AUVStationKeepingEnv(gymnasium.Env):
    metadata = {"render_modes": []}

    def __init__(self, disturbance: str = "large", overrides: list[str] | None = None, **kwargs: Any):
        from dobnet_trl.config import compose, group_choices, kwargs_to_overrides
        from dobnet_trl.envs.auv import AUVEnv

        ov = kwargs_to_overrides({"disturbance": group_choices("disturbance")}, disturbance=disturbance, **kwargs)
        cfg = compose(ov + list(overrides or []))
        self._env = AUVEnv(cfg.env, cfg.disturbance, num_envs=1, device="cpu", seed=cfg.seed)
        u_max = self._env.params.u_max.to(torch.float32).numpy()
        self.action_space = gymnasium.spaces.Box(-u_max, u_max, dtype=np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self._td = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        return self._td["observation"][0].numpy().copy(), self._info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        act = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, 3))
        self._td.set("action", act)
        out = self._env.step(self._td)["next"]
        self._td = out.exclude("reward", "done", "terminated", "truncated")
        obs = out["observation"][0].numpy().copy()
        return obs, float(out["reward"]), bool(out["terminated"]), bool(out["truncated"]), self._info(out)

    @staticmethod
    def _info(td) -> dict[str, Any]:
        return {"disturbance": td["disturbance"][0].numpy().copy(), "applied_action": td["applied_action"][0].numpy().copy()}
