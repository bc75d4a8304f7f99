"""docs/guide/model-zoo.md is generated from the shipped checkpoints (scripts/model_zoo.py) and current; the command it
derives for a checkpoint reproduces that checkpoint's training config."""

from __future__ import annotations

import importlib.util
import shlex
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from dobnet_trl.config import compose
from dobnet_trl.train import load_checkpoint, train

REPO = Path(__file__).resolve().parent.parent


def _zoo():
    spec = importlib.util.spec_from_file_location("model_zoo", REPO / "scripts" / "model_zoo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.heavy
def test_the_page_is_current_and_lists_every_checkpoint():
    zoo = _zoo()
    text = zoo.build()
    assert (REPO / zoo.PAGE).read_text() == text, \
        "stale: python scripts/model_zoo.py --out docs/guide/model-zoo.md --force"
    shipped = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "pretrained").rglob("*.pt"))
    listed = [line.split(" | ")[0].strip("|` ") for line in text.splitlines() if line.startswith("| `pretrained/")]
    assert listed == shipped
    row = next(line for line in text.splitlines() if line.startswith("| `pretrained/dobnet_n64-large.pt`"))
    # the distillation recipe's clone, trained with one critic-only update after it (train.total_frames=1)
    assert "| 1,280 | 64 | 0 | DAgger from predictive_mpc + PPO |" in row and "large 0.118 m" in row and "sha256" in row
    assert row.endswith("`python -m dobnet_trl.train +method=dobnet_n64 disturbance=large preset=distill "
                        "train.total_frames=1 seed=0` |")
    # the pure-RL default's seeds: the main command, seed for seed
    row = next(line for line in text.splitlines() if line.startswith("| `pretrained/rl/dobnet_n64-large-s1.pt`"))
    assert "| 50,000,000 | 16 | 1 | A2C |" in row and "large 0.211 m" in row
    assert row.endswith("`python -m dobnet_trl.train +method=dobnet_n64 disturbance=large seed=1` |")
    row = next(line for line in text.splitlines() if line.startswith("| `pretrained/seeds/dobnet_n64-large-s2-warm_mpc"))
    # fine-tuned from a clone (train.warm_start_from, a local path): shown as the one run that does both stages
    assert "large 0.170 m" in row
    assert row.endswith("`python -m dobnet_trl.train +method=dobnet_n64 disturbance=large preset=warm_mpc seed=2` |")
    row = next(line for line in text.splitlines() if line.startswith("| `pretrained/ppo-recipe/dobnet_n64-large.pt`"))
    assert row.endswith("`python -m dobnet_trl.train +method=dobnet_n64 disturbance=large preset=ppo seed=2` |")


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_the_derived_command_reproduces_the_training_config(tmp_path):
    torch.set_num_threads(1)
    overrides = ["+method=a2c", "preset=a2c", "disturbance=small", "env.num_envs=4", "env.max_steps=20",
                 "train.total_frames=160", "train.lr=0.001", "train.obs_scale=[2,2,2,1,1,1]", "seed=3",
                 "train.progress_bar=false", "logger=none"]
    train(compose(overrides + [f"train.run_dir={tmp_path}"]))
    stored = load_checkpoint(tmp_path / "final.pt")["cfg"]
    zoo = _zoo()
    command, preset, predates = zoo.derive_command(stored)
    assert preset == "a2c" and predates == []
    assert command.startswith("python -m dobnet_trl.train +method=a2c disturbance=small preset=a2c ")
    again = OmegaConf.to_container(compose(shlex.split(command)[3:]), resolve=True)
    keep = lambda tree: {k: v for k, v in zoo._flatten(tree).items() if zoo._training(k)}  # noqa: E731
    assert keep(again) == keep(stored)


def test_refuses_to_replace_the_page_without_force(tmp_path, capsys, monkeypatch):
    zoo = _zoo()
    monkeypatch.setattr(zoo, "build", lambda root=REPO: "new\n")  # the page's content is the first test's
    page = tmp_path / "zoo.md"
    page.write_text("old")
    assert zoo.main(["--out", str(page)]) == 2 and page.read_text() == "old"
    assert zoo.main(["--check", str(page)]) == 1 and "stale" in capsys.readouterr().err
    assert zoo.main(["--out", str(page), "--force"]) == 0 and page.read_text() == "new\n"
    assert zoo.main(["--check", str(page)]) == 0
