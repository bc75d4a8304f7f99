"""The typed configs (dobnet_trl/schema.py, issue 29): the yaml files' defaults equal the schemas', a typo'd key or a
wrong type fails at composition with one line naming the key and what it accepts, and every shipped checkpoint's
recorded config fits the schema (or resumes and loads despite keys it lacks or carries)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from dobnet_trl import schema
from dobnet_trl.checkpoints import TrainingError, load_checkpoint
from dobnet_trl.config import CONF_DIR, check_composes, compose
from dobnet_trl.training.checks import check_overrides, validate_config

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}


def _yaml(name: str) -> dict:
    tree = OmegaConf.to_container(OmegaConf.load(CONF_DIR / name))
    return {k: v for k, v in tree.items() if k not in ("defaults", "hydra")}


def _schema(node: type) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(node))


def test_the_schema_defaults_are_the_yaml_defaults():
    """The yaml files are where the defaults are read (with their comments): the schemas hold the same values and
    exactly the same keys."""
    assert _schema(schema.TrainConfig) == _yaml("config.yaml")["train"]
    assert _schema(schema.EnvConfig) == _yaml("env/auv.yaml")
    for name in ("evaluate.yaml", "compare.yaml", "replay.yaml"):
        assert _schema(schema.PerturbConfig) == _yaml(name)["perturb"], name
    top = {k: v for k, v in _schema(schema.EvaluateConfig).items() if k not in ("env", "disturbance", "method")}
    assert top == _yaml("evaluate.yaml")


def test_the_choices_are_the_code_s():
    from dobnet_trl.training.warm_start import TEACHERS

    train = schema.choices_of(schema.TrainConfig)
    assert train["warm_start"] == train["anchor_teacher"] == (None, *TEACHERS)
    assert set(train["algorithm"]) == {"a2c", "ppo"} and set(train["optimizer"]) == {"rmsprop", "adam"}
    assert schema.choices_of(schema.EnvConfig)["sim_dtype"] == ("float32", "float64")
    for field in dataclasses.fields(schema.TrainConfig):  # a choice's default is its first allowed value
        if "choices" in field.metadata:
            assert field.default == field.metadata["choices"][0]


def test_every_composed_config_is_typed_and_passes_its_choices():
    for name, overrides in (("config", ["+method=dobnet_n64"]), ("config", ["+method=a2c", "preset=paper"]),
                            ("config", ["+method=a2c", "preset=distill"]), ("evaluate", ["+method=dobc"]),
                            ("compare", []), ("replay", ["+method=dobc"])):
        cfg = compose(overrides, config_name=name)
        schema.check_schema_choices(cfg)
        if "train" in cfg:
            assert OmegaConf.get_type(cfg.train) is schema.TrainConfig
        assert OmegaConf.get_type(cfg.env) is schema.EnvConfig
        if "perturb" in cfg:
            assert OmegaConf.get_type(cfg.perturb) is schema.PerturbConfig
    assert OmegaConf.get_type(compose(["+method=dobc"], config_name="evaluate")) is schema.EvaluateConfig


@pytest.mark.parametrize("config_name, override, message", [
    ("config", "train.lrr=1", r"unknown config key 'train.lrr' \(did you mean 'train.lr'\?\); valid keys of train: "
                              r"total_frames, frames_per_env"),
    ("config", "train.total_frames=abc", "train.total_frames must be an integer, got 'abc'"),
    ("config", "train.total_frames=1e30", r"train.total_frames must be an integer, got 1e\+30$"),
    ("config", "train.total_frames=5e6", r"got 5000000.0 \(write it without an exponent: 5000000 or 5_000_000\)"),
    ("config", "train.normalize_return=maybe", "train.normalize_return must be true or false, got 'maybe'"),
    ("config", "train.desired_kl=abc", "train.desired_kl must be a number or null, got 'abc'"),
    ("config", "train.domain_randomization.mass_scal=[1,1]", "valid keys of train.domain_randomization: mass_scale"),
    ("config", "env.dt=fast", "env.dt must be a number, got 'fast'"),
    ("evaluate", "perturb.mass_scal=2", r"did you mean 'perturb.mass_scale'.*valid keys of perturb: mass_scale"),
    ("evaluate", "episodes=many", "episodes must be an integer, got 'many'"),
    ("replay", "perturb.delay_steps=0.5", "perturb.delay_steps must be an integer, got 0.5"),
])
def test_a_typo_or_a_wrong_type_fails_at_composition_in_one_line(config_name, override, message):
    overrides = ["+method=a2c", override]
    with pytest.raises(ConfigCompositionException, match=message) as err:  # compose(): hydra's type, our words
        compose(overrides, config_name=config_name)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=message):  # the commands' pre-check
        check_composes(overrides, config_name)
    if config_name == "config":
        with pytest.raises(TrainingError, match=message):
            check_overrides(overrides)


@pytest.mark.parametrize("override, message", [
    ("train.algorithm=ppp", "train.algorithm must be one of a2c, ppo; got 'ppp'"),
    ("train.optimizer=sgd", "train.optimizer must be one of rmsprop, adam; got 'sgd'"),
    ("train.warm_start=mpc", "train.warm_start must be null or one of predictive_mpc, dobc, rise; got 'mpc'"),
    ("env.sim_dtype=float16", "env.sim_dtype must be one of float32, float64; got 'float16'"),
])
def test_a_value_outside_its_choices_names_them(override, message):
    with pytest.raises(TrainingError, match=message):
        check_overrides(["+method=a2c", override])
    with pytest.raises(TrainingError, match=message):  # also from Python, before any folder
        validate_config(compose(["+method=a2c", override]))


def test_a_sweep_checks_its_first_point_and_adding_a_key_still_works():
    check_overrides(["+method=a2c,dobc", "train.lr=1e-3,2e-3", "train.algorithm=a2c,ppo", "+train.new_key=1"])
    with pytest.raises(TrainingError, match="unknown config key 'train.lrr'"):
        check_overrides(["+method=a2c", "train.lrr=1e-3,2e-3"])


def test_an_uncomposed_config_is_type_checked_too():
    cfg = OmegaConf.create(OmegaConf.to_container(compose(["+method=a2c"])))
    cfg.train.total_frames = "lots"
    cfg.train.removed_long_ago = 1  # a key today's schema lacks: left alone (a checkpoint's record may have one)
    with pytest.raises(TrainingError, match="train.total_frames must be an integer, got 'lots'"):
        validate_config(cfg)


def _shipped() -> list[Path]:
    return sorted((REPO / "pretrained").rglob("*.pt"))


@pytest.mark.heavy  # reads all 110 shipped checkpoints: ~7 s
def test_every_shipped_checkpoint_config_fits_the_schema():
    """The recorded configs of pretrained/ (older than many keys) have the schema's types and choices; keys they
    lack are the resume's business (ABSENT_MEANS, today's defaults)."""
    assert _shipped()
    for path in _shipped():
        stored = OmegaConf.create(load_checkpoint(path)["cfg"])
        schema.check_types(stored)
        schema.check_schema_choices(stored)


def test_a_checkpoint_with_a_removed_key_still_loads_and_resumes_its_config():
    from dobnet_trl.checkpoints import actor_from_checkpoint
    from dobnet_trl.training.resume import resume_config

    state = load_checkpoint(REPO / "pretrained" / "a2c-large.pt")
    state["cfg"]["train"]["a_removed_key"] = 1  # a key of an older config
    state["cfg"]["env"]["another_removed_key"] = 2
    state["cfg"]["train"].pop("video", None)  # and one newer than the checkpoint
    actor_from_checkpoint(state)
    cfg = compose(["+method=a2c", f"train.resume={REPO / 'pretrained' / 'a2c-large.pt'}"])
    resumed = resume_config(cfg, state)
    assert resumed.train.a_removed_key == 1 and resumed.train.video is False


@pytest.mark.heavy
@pytest.mark.parametrize("module, argv, message", [
    ("dobnet_trl.train", ["+method=a2c", "train.total_frames=abc"], "train.total_frames must be an integer"),
    ("dobnet_trl.train", ["+method=a2c", "train.lrr=1"], "did you mean 'train.lr'"),
    ("dobnet_trl.evaluate", ["+method=dobc", "perturb.mass_scal=2"], "did you mean 'perturb.mass_scale'"),
])
def test_the_cli_refuses_a_bad_key_in_one_line(module, argv, message, tmp_path):
    proc = subprocess.run([sys.executable, "-m", module, *argv, f"hydra.run.dir={tmp_path / 'run'}"], cwd=REPO,
                          env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "run").exists()
