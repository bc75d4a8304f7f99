"""Metric computation against hand-computed values, and identical realisations across methods."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dobnet_trl.config import compose
from dobnet_trl.envs import make_env_from_config
from dobnet_trl.evaluation.evaluate import (add_oracle_ratio, distance_metrics, realisation_fingerprint,
                                            write_json_atomic)
from dobnet_trl.evaluation.plotting import linear_probe


def test_distance_metrics_hand_computed():
    # Two episodes of 200 steps; episode 0 sits at 1 m in the first half and 0.1 m after; episode 1 at 3 m / 0.3 m.
    d = torch.zeros(2, 200)
    d[0, :100], d[0, 100:] = 1.0, 0.1
    d[1, :100], d[1, 100:] = 3.0, 0.3
    d[1, 170] = 0.9  # a late excursion inside the last-50-step window of episode 1
    m = distance_metrics(d)
    # Pooled first half: 100 values of 1 and 100 of 3 -> median 2 (linear interpolation), q25 1, q75 3.
    assert m["distance"]["steps_1_100"] == pytest.approx({"median": 2.0, "q25": 1.0, "q75": 3.0})
    # Second half: 100 x 0.1, 99 x 0.3, 1 x 0.9 -> median between the 100th and 101st sorted = (0.1 + 0.3) / 2.
    assert m["distance"]["steps_101_200"]["median"] == pytest.approx(0.2)
    assert m["distance"]["steps_101_200"]["q25"] == pytest.approx(0.1)
    assert m["distance"]["steps_101_200"]["q75"] == pytest.approx(0.3)
    # Converged radius = max over the last 50 steps: 0.1 and 0.9 -> median 0.5, p95 = 0.1 + 0.95 * 0.8.
    assert m["converged_radius"]["median"] == pytest.approx(0.5)
    assert m["converged_radius"]["p95"] == pytest.approx(0.1 + 0.95 * 0.8)


def test_distance_metrics_rejects_bad_shapes():
    with pytest.raises(ValueError, match="episodes, steps"):
        distance_metrics(torch.zeros(200))
    with pytest.raises(ValueError, match="at least"):
        distance_metrics(torch.zeros(3, 40))


def test_oracle_ratio_requires_same_realisation():
    base = {"distance": {k: {"median": v} for k, v in (("steps_1_100", 1.0), ("steps_101_200", 0.5), ("all_steps", 0.75))}}
    method = dict(base, realisation_sha256="a")
    oracle = {"distance": {k: {"median": v} for k, v in (("steps_1_100", 0.5), ("steps_101_200", 0.1), ("all_steps", 0.25))},
              "realisation_sha256": "a"}
    add_oracle_ratio(method, oracle)
    assert method["median_ratio_to_oracle"] == pytest.approx(5.0)
    assert method["median_ratio_to_oracle_steps_1_100"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="different disturbance realisations"):
        add_oracle_ratio(dict(base, realisation_sha256="b"), oracle)


def test_same_seed_same_realisation_regardless_of_transforms():
    cfg = compose(["disturbance=large"])
    a = make_env_from_config(cfg, num_envs=5, seed=3, history=True)
    b = make_env_from_config(cfg, num_envs=5, seed=3, history=False)
    c = make_env_from_config(cfg, num_envs=5, seed=4, history=True)
    fingerprints = []
    for env in (a, b, c):
        env.reset()
        fingerprints.append(realisation_fingerprint(env.base_env.episode_realisation()))
    assert fingerprints[0] == fingerprints[1] != fingerprints[2]


def test_results_are_never_overwritten(tmp_path):
    out = tmp_path / "m.json"
    write_json_atomic(out, {"a": 1})
    with pytest.raises(FileExistsError, match="overwrite=true"):
        write_json_atomic(out, {"a": 2})
    assert json.loads(out.read_text()) == {"a": 1}
    write_json_atomic(out, {"a": 3}, overwrite=True)
    assert json.loads(out.read_text()) == {"a": 3}


def test_linear_probe_recovers_a_linear_map():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(10, 50, 4))
    w = rng.normal(size=(4, 3))
    target = feats @ w + 2.0
    pred, r2 = linear_probe(feats, target)
    assert r2 == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(pred, target, atol=1e-8)


@pytest.mark.heavy
def test_constant_push_integral_action_holds_it_a_memoryless_clone_keeps_an_offset(tmp_path):
    """constant_push_error (0.5 u_max = 60 N on x): RISE's integral action and DOBC's disturbance observer hold the
    target to under a millimetre; the default recipe's A2C clone (no memory: a proportional offset) does not."""
    from dobnet_trl.evaluation.evaluate import constant_push_error

    assert constant_push_error("rise", episodes=4, record_dir=tmp_path) < 1e-3
    assert constant_push_error("dobc", episodes=4, record_dir=tmp_path) < 1e-3
    clone = Path(__file__).parent.parent / "pretrained" / "seeds" / "a2c-large-s0-distill-0M-64envs.pt"
    assert constant_push_error("a2c", clone, episodes=4) > 5e-3
    assert (tmp_path / "constant_push_axis0_0.5.csv").read_text().splitlines()[1] == "0.0,60.0,0.0,0.0"
    with pytest.raises(ValueError, match="axis must be 0, 1 or 2"):
        constant_push_error("rise", axis=3)
