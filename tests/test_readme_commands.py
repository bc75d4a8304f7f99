"""The README's commands run as written on a fresh clone: every `python -m dobnet_trl.<command>` line composes (its
overrides are keys and values the command accepts), and the quick ones run for real in a scratch folder (the
evaluations with 2 episodes instead of 100, the export, the Python snippet). Nothing is written into the checkout."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
HYDRA_COMMANDS = ("train", "evaluate", "compare", "replay")
# placeholders a reader replaces with their own files: the command is checked, not run
PLACEHOLDERS = ("RUN_OR_SWEEP", "my_record.csv", "outputs/2026-")


def fenced_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def readme_commands(text: str | None = None) -> list[str]:
    """Every shell command of the README's bash blocks, continuation lines joined, comments dropped."""
    commands = []
    for block in fenced_blocks(README.read_text() if text is None else text, "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" # ")[0].strip() if not line.lstrip().startswith("#") else ""
            if line:
                commands.append(line)
    return commands


def module_commands() -> list[list[str]]:
    """The `python -m dobnet_trl.X ...` commands (the last of an `&&` chain: the quick start's job), as argv."""
    found = []
    for command in readme_commands():
        last = command.split("&&")[-1].strip()
        argv = shlex.split(last)
        if argv[:2] == ["python", "-m"] and argv[2].startswith("dobnet_trl."):
            found.append(argv)
    return found


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "PYTHONPATH": str(REPO)}


def _scratch(tmp_path: Path) -> Path:
    """A working folder where the README's relative paths resolve: the checkout's shipped models and results,
    read through links (the commands write only under my_results/ and other new names, here)."""
    for name in ("pretrained", "results", "conf", "sweeps"):
        (tmp_path / name).symlink_to(REPO / name)
    return tmp_path


def test_the_readme_has_the_commands_a_user_needs():
    commands = readme_commands()
    quick = [c for c in commands if c.startswith("python3 -m venv")]
    assert len(quick) == 2  # the quick start: one runs the main job, one the tests
    assert quick[0].endswith("python -m dobnet_trl.train +method=dobnet_n64")
    assert quick[1].endswith('python -m pytest -q -m "not slow and not heavy"')
    assert all("pip install torch==2.13.0 && pip install -e" in c for c in quick)  # torch first (no CUDA build)
    names = {argv[2].split(".", 1)[1] for argv in module_commands()}
    assert set(HYDRA_COMMANDS) | {"export", "convert", "plotting"} <= names
    for argv in module_commands():  # no example overwrites a committed result
        for arg in argv[3:]:
            key, _, value = arg.partition("=")
            if key in ("out", "out_dir") or arg.startswith("--out"):
                assert not value.startswith(("results/", "pretrained/")), argv


@pytest.mark.heavy
@pytest.mark.parametrize("argv", [a for a in module_commands() if a[2].split(".", 1)[1] in HYDRA_COMMANDS],
                         ids=lambda a: " ".join(a[2:])[:60])
def test_every_hydra_command_of_the_readme_composes(argv, tmp_path):
    # --cfg job: the command's own checks and hydra's composition, without the run (a sweep: its base point)
    argv = argv[:3] + [a for a in argv[3:] if a not in ("-m", "--multirun")]
    proc = subprocess.run([sys.executable, *argv[1:], "--cfg", "job"], cwd=_scratch(tmp_path), env=_env(),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not (tmp_path / "outputs").exists()


def _runnable() -> list[list[str]]:
    quick = []
    for argv in module_commands():
        command = argv[2].split(".", 1)[1]
        if any(p in " ".join(argv) for p in PLACEHOLDERS):
            continue
        if command == "evaluate" or command == "export" or argv[3:] == ["record", "--help"]:
            # 2 episodes instead of 100; the oracle's ratio needs its own 100 realisations, so it goes with them
            quick.append([re.sub(r"^episodes=\d+$", "episodes=2", a) for a in argv if not a.startswith("oracle=")])
    return quick


@pytest.mark.heavy
@pytest.mark.parametrize("argv", _runnable(), ids=lambda a: " ".join(a[2:])[:60])
def test_the_quick_readme_commands_run_as_written(argv, tmp_path):
    proc = subprocess.run([sys.executable, *argv[1:]], cwd=_scratch(tmp_path), env=_env(), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for arg in argv[3:]:  # what it was asked to write is there
        key, _, value = arg.partition("=")
        if key == "out":
            assert (tmp_path / value).is_file()
    if "--out" in argv:
        assert (tmp_path / argv[argv.index("--out") + 1]).is_file()


@pytest.mark.heavy
def test_the_readmes_python_snippet_runs(tmp_path):
    (snippet,) = fenced_blocks(README.read_text(), "python")
    proc = subprocess.run([sys.executable, "-c", snippet + "\nassert td.shape[-1] == 200\n"], cwd=tmp_path,
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
