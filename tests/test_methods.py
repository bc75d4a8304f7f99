"""The method registry (dobnet_trl.config): read from conf/method/, the one place that knows each method's kind."""

from __future__ import annotations

import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from dobnet_trl import config
from dobnet_trl.config import CONF_DIR, METHODS, method_kind, methods_of_kind


def test_registry_is_the_method_folder_with_each_files_kind():
    files = sorted(p.stem for p in (CONF_DIR / "method").glob("*.yaml"))
    assert sorted(METHODS) == files
    for name in METHODS:
        assert method_kind(name) == OmegaConf.load(CONF_DIR / "method" / f"{name}.yaml").kind
    # the contract's names, the paper's order first
    assert METHODS[:10] == ("rise", "dobc", "a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3",
                            "dobnet_n64", "trajopt")
    assert methods_of_kind("oracle") == ("trajopt",)
    assert set(methods_of_kind("classical")) == {"rise", "dobc", "predictive_mpc"}
    assert sum(len(methods_of_kind(k)) for k in config.METHOD_KINDS) == len(METHODS)


def test_unknown_method_lists_the_names_with_a_hint():
    with pytest.raises(ValueError, match="unknown method 'dobnet_n65' \\(did you mean 'dobnet_n64'\\?\\); "
                                         "valid choices: " + ", ".join(METHODS)):
        method_kind("dobnet_n65")
    with pytest.raises(ValueError, match="kind must be one of learned, classical, oracle"):
        methods_of_kind("neural")


def test_a_method_file_with_a_wrong_name_or_kind_is_refused(tmp_path, monkeypatch):
    (tmp_path / "method").mkdir()
    (tmp_path / "method" / "mine.yaml").write_text("name: mine\nkind: learned\n")
    (tmp_path / "method" / "new_one.yaml").write_text("name: new_one\nkind: classical\n")
    monkeypatch.setattr(config, "CONF_DIR", tmp_path)
    config.method_registry.cache_clear()
    try:
        assert list(config.method_registry()) == ["mine", "new_one"]  # not in the display order: alphabetical
        (tmp_path / "method" / "bad.yaml").write_text("name: bad\nkind: neural\n")
        config.method_registry.cache_clear()
        with pytest.raises(ValueError, match="bad.yaml: kind must be one of learned, classical, oracle"):
            config.method_registry()
        (tmp_path / "method" / "bad.yaml").write_text("name: other\nkind: learned\n")
        config.method_registry.cache_clear()
        with pytest.raises(ValueError, match="bad.yaml: name must be 'bad'"):
            config.method_registry()
    finally:
        config.method_registry.cache_clear()


@pytest.mark.heavy
@pytest.mark.parametrize("command", ["dobnet_trl.train", "dobnet_trl.evaluate"])
def test_every_command_refuses_an_unknown_method_listing_the_names(command, tmp_path):
    proc = subprocess.run([sys.executable, "-m", command, "+method=dobnet", f"hydra.run.dir={tmp_path}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "dobnet" in proc.stderr and all(name in proc.stderr for name in METHODS)  # hydra's list, or ours


@pytest.mark.heavy
@pytest.mark.parametrize("method", ["rise", "predictive_mpc", "a2c", "trajopt"])
def test_one_policy_factory_serves_every_kind(method):
    """policies.make_policy builds any method (classical, learned from its shipped checkpoint, the oracle), as
    evaluate uses it; the actions respect the thrust limits."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from dobnet_trl.config import compose
    from dobnet_trl.envs import make_env_from_config
    from dobnet_trl.control.policies import make_policy

    cfg = compose([f"+method={method}", "disturbance=large", "env.max_steps=120"])
    env = make_env_from_config(cfg, num_envs=2, seed=4)
    policy = make_policy(cfg, env)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(120, policy, break_when_any_done=False)
    u_max = torch.tensor(list(cfg.env.u_max))
    assert td["action"].shape == (2, 120, 3) and (td["action"].abs() <= u_max + 1e-4).all()
    assert torch.isfinite(td["next", "observation"]).all()
    if method == "trajopt":
        assert len(policy.results) == 1  # one batched plan when the episodes start
