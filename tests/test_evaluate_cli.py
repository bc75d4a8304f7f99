"""evaluate / compare end to end: identical realisations across methods, the JSON contract, the shipped models."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dobnet_trl.config import compose
from dobnet_trl.control.policies import PRETRAINED_DIR
from dobnet_trl.evaluation.evaluate import evaluate, realisation_fingerprint, rollout_method

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("distance", "converged_radius", "return_mean", "realisation_sha256")


def _eval_cfg(method: str, *extra: str):
    return compose([f"+method={method}", "disturbance=large", "episodes=6", "seed=11", *extra], config_name="evaluate")


def _random_checkpoint(tmp_path: Path, method: str) -> Path:
    """A checkpoint as train writes it, with untrained weights (enough to test loading and evaluation)."""
    from dobnet_trl.checkpoints import make_method_env, make_models

    cfg = compose([f"+method={method}", "env.num_envs=2"])
    env = make_method_env(cfg)
    actor, critic = make_models(cfg, env)
    from omegaconf import OmegaConf

    path = tmp_path / f"{method}.pt"
    torch.save({"cfg": OmegaConf.to_container(cfg, resolve=True), "actor": actor.state_dict(),
                "critic": critic.state_dict()}, path)
    return path


@pytest.mark.heavy
def test_every_kind_of_method_faces_the_same_realisations(tmp_path):
    ckpt = _random_checkpoint(tmp_path, "dobnet_n3")
    prints, first_states = {}, {}
    for method, extra in (("rise", ()), ("dobc", ()), ("dobnet_n3", (f"checkpoint={ckpt}",)), ("trajopt", ("method.max_iter=3",))):
        cfg = _eval_cfg(method, *extra)
        rollout, info = rollout_method(cfg, 6, 11, cfg.get("checkpoint"))
        prints[method] = realisation_fingerprint(info["realisation"])
        first_states[method] = rollout["observation"][:, 0]
        # the disturbance the vehicle felt is the same table whatever the policy did
        assert torch.isfinite(rollout["next", "observation"]).all()
    assert len(set(prints.values())) == 1
    for s in first_states.values():
        torch.testing.assert_close(s, first_states["rise"])


def test_learned_policy_evaluates_deterministically(tmp_path):
    ckpt = _random_checkpoint(tmp_path, "a2c")
    m1, _ = evaluate(_eval_cfg("a2c", f"checkpoint={ckpt}"))
    m2, _ = evaluate(_eval_cfg("a2c", f"checkpoint={ckpt}"))
    assert m1["distance"] == m2["distance"] and m1["return_mean"] == m2["return_mean"]


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint=PATH"):
        evaluate(_eval_cfg("a2c", f"checkpoint={tmp_path / 'nope.pt'}"))


def test_wrong_method_checkpoint_is_refused(tmp_path):
    ckpt = _random_checkpoint(tmp_path, "a2c")
    with pytest.raises(ValueError, match="holds method 'a2c'"):
        evaluate(_eval_cfg("ra2c_x", f"checkpoint={ckpt}"))


@pytest.mark.heavy
def test_cli_writes_the_metrics_contract_and_never_overwrites(tmp_path):
    oracle, out = tmp_path / "trajopt.json", tmp_path / "rise.json"
    base = [sys.executable, "-m", "dobnet_trl.evaluate", "disturbance=large", "episodes=4", "seed=3"]
    subprocess.run(base + ["+method=trajopt", f"out={oracle}", "method.max_iter=20"], check=True, cwd=ROOT,
                   capture_output=True)
    subprocess.run(base + ["+method=rise", f"out={out}", f"oracle={oracle}"], check=True, cwd=ROOT, capture_output=True)
    metrics = json.loads(out.read_text())
    for key in KEYS + ("median_ratio_to_oracle",):
        assert key in metrics
    for half in ("steps_1_100", "steps_101_200"):
        assert set(metrics["distance"][half]) >= {"median", "q25", "q75"}
    assert set(metrics["converged_radius"]) >= {"median", "p95"}
    assert metrics["median_ratio_to_oracle"] > 1.0  # the oracle is the ideal case
    assert out.with_suffix(".npz").is_file()
    before = out.read_text()
    again = subprocess.run(base + ["+method=rise", f"out={out}"], cwd=ROOT, capture_output=True, text=True)
    assert again.returncode != 0 and "overwrite=true" in again.stderr + again.stdout
    assert out.read_text() == before
    bad = subprocess.run(base + ["+method=nonsense", f"out={tmp_path / 'x.json'}"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "dobnet_n64" in bad.stderr + bad.stdout


SHIPPED = sorted(PRETRAINED_DIR.glob("*-*.pt"))


@pytest.mark.heavy
@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_models_load_and_run(path):
    method, scenario = path.stem.rsplit("-", 1)
    cfg = compose([f"+method={method}", f"disturbance={scenario}", "episodes=2", "seed=0", f"checkpoint={path}"],
                  config_name="evaluate")
    metrics, arrays = evaluate(cfg)
    assert metrics["method"] == method
    assert arrays["position"].shape == (2, 200, 3)
