"""Atomic writes (dobnet_trl.files) and the removal of stale temporaries (issue 17): only this writer's exact names, only dead
writers' files; evaluate removes those of its out= before writing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dobnet_trl.checkpoints import CHECKPOINT_NAMES
from dobnet_trl.files import remove_stale_temporaries, temp_path, write_atomic


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_only_this_writers_stale_temporaries_are_removed(tmp_path):
    dead, alive = _dead_pid(), os.getppid()
    stale = [f"checkpoint_000000000080.pt.tmp{dead}", f"final.pt.tmp{dead}", f"final.pt.tmp{os.getpid()}"]
    kept = [f"checkpoint_000000000080.pt.tmp{alive}",  # a live writer's
            f"checkpoint_80.pt.tmp{dead}", f"notes.pt.tmp{dead}", f"final.pt.tmp{dead}.bak", "final.pt.tmp",
            f"xfinal.pt.tmp{dead}", "checkpoint_000000000080.pt"]
    for name in stale + kept:
        (tmp_path / name).write_bytes(b"x")
    removed = remove_stale_temporaries(tmp_path, CHECKPOINT_NAMES)
    assert sorted(p.name for p in removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)
    assert remove_stale_temporaries(tmp_path, names=[]) == []


def test_write_atomic_removes_its_temporary_on_an_exception(tmp_path):
    target = tmp_path / "out.json"

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, fail)
    assert list(tmp_path.iterdir()) == []
    write_atomic(target, lambda tmp: tmp.write_text("{}"))
    assert target.read_text() == "{}" and not temp_path(target).exists()


def test_evaluate_removes_stale_temporaries_of_its_outputs(tmp_path, capsys):
    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.evaluate import run_evaluation

    dead = _dead_pid()
    out = tmp_path / "rise.json"
    stale = [tmp_path / f"rise.json.tmp{dead}", tmp_path / f"rise.npz.tmp{dead}"]
    other = tmp_path / f"dobc.json.tmp{dead}"  # another evaluation's: not this writer's
    for p in stale + [other]:
        p.write_text("half")
    cfg = compose(["+method=rise", "episodes=2", "seed=3", f"out={out}"], config_name="evaluate")
    run_evaluation(cfg)
    assert out.is_file() and out.with_suffix(".npz").is_file()
    assert not any(p.exists() for p in stale) and other.exists()
    assert "removed 2 stale temporary file(s)" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["rise.json", "rise.npz", other.name])
