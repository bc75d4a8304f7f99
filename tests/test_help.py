"""Every command's --help is its own, with its own options first; commands print summaries, not JSON."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dobnet_trl import plotting

REPO = Path(__file__).resolve().parent.parent


def _help_header(config_name: str) -> str:
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from dobnet_trl.config import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name=config_name, return_hydra_config=True)
    return f"{cfg.hydra.help.app_name}\n{cfg.hydra.help.header}\n{cfg.hydra.help.footer}"


@pytest.mark.parametrize("command, options", [
    ("evaluate", ("checkpoint=PATH", "episodes=E", "out=FILE.json", "overwrite=true", "oracle=FILE.json")),
    ("compare", ("out_dir=DIR", "methods=", "checkpoint_dir=DIR", "overwrite=true", "realisation hash")),
])
def test_evaluate_and_compare_have_their_own_help(command, options):
    text = _help_header(command)
    assert text.startswith(f"dobnet_trl.{command}") and "A2C training" not in text
    for option in options:
        assert option in text


def test_train_help_is_unchanged():
    assert _help_header("config").startswith("dobnet_trl.train")


@pytest.mark.parametrize("config_name", ["config", "evaluate", "compare", "replay"])
def test_help_is_short_and_says_where_the_full_config_is(config_name):
    # CleanRL/tyro style: the options that matter, not hydra's dump of every key ($CONFIG)
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from dobnet_trl.config import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name=config_name, return_hydra_config=True)
    template = cfg.hydra.help.template
    assert "$CONFIG" not in template and "--cfg job" in template and "$APP_CONFIG_GROUPS" in template
    assert len(cfg.hydra.help.header.splitlines()) < 35


@pytest.mark.heavy
def test_evaluate_help_on_the_command_line():
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.evaluate", "--help"], cwd=REPO, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0
    assert proc.stdout.startswith("== dobnet_trl.evaluate ==")
    assert proc.stdout.index("checkpoint=PATH") < proc.stdout.index("== Configuration groups")
    assert len(proc.stdout.splitlines()) < 60 and "--cfg job" in proc.stdout  # short: no config dump


def test_plotting_help_and_table(capsys):
    with pytest.raises(SystemExit) as exc:
        plotting.main(["--help"])
    assert exc.value.code == 0 and "results folder" in capsys.readouterr().out
    assert plotting.main([str(REPO / "results" / "large")]) == 0
    table = capsys.readouterr().out
    assert table.splitlines()[2].startswith("| RISE | 0.361 | 0.175 |") and "| Traj. opt. |" in table
    shipped = (REPO / "docs" / "results.md").read_text()  # the shipped models' table there, row for row
    assert all(shipped.count(row) == 1 for row in table.strip().splitlines()[2:])


def test_every_command_has_a_console_script_pointing_at_its_entry_point():
    """`dobnet-train`, `dobnet-evaluate`, ... (pyproject [project.scripts]) are the `python -m` commands."""
    import importlib
    import tomllib
    from pathlib import Path

    scripts = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]["scripts"]
    for name in ("train", "evaluate", "compare", "replay", "export", "convert"):
        target = scripts[f"dobnet-{name}"]
        module, _, function = target.partition(":")
        assert module == f"dobnet_trl.{name}"
        assert callable(getattr(importlib.import_module(module), function)), target
