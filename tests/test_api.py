"""The Python API: load_policy (TorchRL loop) and Controller (numpy loop, e.g. the gymnasium id) act exactly as
the evaluated policies; docs/guide/python-api.md's snippets run as written."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import dobnet_trl  # noqa: F401  (registers the gymnasium id)
from dobnet_trl.api import Controller, load_policy
from dobnet_trl.config import compose

REPO = Path(__file__).resolve().parent.parent
STEPS = 12


@pytest.mark.parametrize("method", ["dobnet_n64", "hwa2c_x", "dobc"])  # recurrent, history windows, observer state
def test_controller_in_a_gymnasium_loop_matches_the_evaluated_rollout(method):
    from dobnet_trl.evaluation.evaluate import rollout_method

    cfg = compose([f"+method={method}", "disturbance=large", f"env.max_steps={STEPS}"])
    rollout, _ = rollout_method(cfg, episodes=1, seed=7)
    env = gymnasium.make("dobnet_trl/AUVStationKeeping-v0", disturbance="large", max_steps=STEPS)
    controller = Controller(method)
    for _ in range(2):  # a second episode: reset() clears the history and the state
        obs, _ = env.reset(seed=7)
        controller.reset()
        actions, observations = [], []
        for _ in range(STEPS):
            action = controller.act(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(info["applied_action"])
            observations.append(obs)
        np.testing.assert_allclose(np.array(actions), rollout["next", "applied_action"][0].numpy(), atol=1e-4)
        np.testing.assert_allclose(np.array(observations), rollout["next", "observation"][0].numpy(), atol=1e-5)
        assert truncated


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="unknown method 'dobnet'"):
        load_policy("dobnet")
    with pytest.raises(ValueError, match="unknown disturbance 'huge'"):
        load_policy("dobc", disturbance="huge")
    with pytest.raises(ValueError, match="no step-by-step policy"):
        load_policy("trajopt")
    with pytest.raises(ValueError, match="no trained weights"):
        load_policy("rise", checkpoint="pretrained/a2c-large.pt")
    with pytest.raises(ValueError, match="6 finite numbers"):
        Controller("rise").act(np.zeros(5))


def test_the_documented_snippets_run(tmp_path, monkeypatch):
    text = (REPO / "docs" / "guide" / "python-api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(REPO)  # the snippets name pretrained/ as a user in the checkout would
    for block in blocks:
        namespace: dict = {}
        exec(compile(block.replace("range(200)", f"range({STEPS})"), "docs/guide/python-api.md", "exec"), namespace)
