"""Nothing lost, nothing stale: evaluate and compare refuse to replace files of other settings, check their outputs
before the run, and leave no temporary file behind on a write error."""

from __future__ import annotations

import errno
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dobnet_trl.config import compose
from dobnet_trl.evaluation import evaluate as ev
from dobnet_trl.evaluation.compare import run_comparison

ROOT = Path(__file__).resolve().parent.parent


def _compare_cfg(out_dir: Path, *extra: str):
    return compose(["episodes=4", "seed=1", "disturbance=large", f"out_dir={out_dir}", "methods=[rise,dobc]", *extra],
                   config_name="compare")


def _eval_cfg(out: Path, *extra: str):
    return compose(["+method=rise", "disturbance=large", "episodes=3", "seed=5", f"out={out}", *extra],
                   config_name="evaluate")


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


# ------------------------------------------------------------------------------------------------------ compare
@pytest.mark.heavy
def test_compare_refuses_results_of_other_settings(tmp_path):
    run_comparison(_compare_cfg(tmp_path))
    before = _snapshot(tmp_path)
    for extra in (("disturbance=small", "episodes=5", "seed=2"), ("episodes=5",), ("seed=2",), ("disturbance=small",)):
        cfg = _compare_cfg(tmp_path, *extra)
        with pytest.raises(FileExistsError, match="overwrite=true") as err:
            run_comparison(cfg)
        assert "rise.json" in str(err.value) and "summary.json" in str(err.value)
    assert _snapshot(tmp_path) == before  # not a byte changed: no JSON, no summary, no figure
    summary = run_comparison(_compare_cfg(tmp_path, "disturbance=small", "episodes=5", "seed=2", "overwrite=true"))
    assert summary["scenario"] == "small" and summary["episodes"] == 5 and summary["reused"] == []
    assert json.loads((tmp_path / "rise.json").read_text())["episodes"] == 5


@pytest.mark.heavy
def test_compare_reuses_matching_results_and_says_so(tmp_path, capsys):
    run_comparison(_compare_cfg(tmp_path))
    rise = (tmp_path / "rise.json").read_bytes()
    capsys.readouterr()
    summary = run_comparison(_compare_cfg(tmp_path))
    out = capsys.readouterr().out
    assert summary["reused"] == ["rise", "dobc"] and "rise: reusing" in out
    # the committed JSONs come without their .npz: the arrays are recomputed, the JSON is kept as it is
    (tmp_path / "rise.npz").unlink()
    run_comparison(_compare_cfg(tmp_path))
    assert (tmp_path / "rise.json").read_bytes() == rise and (tmp_path / "rise.npz").is_file()
    assert "warning" not in capsys.readouterr().out


@pytest.mark.heavy
def test_compare_refuses_an_npz_of_other_realisations(tmp_path):
    run_comparison(_compare_cfg(tmp_path))
    shutil.copy(tmp_path / "rise.npz", tmp_path / "keep.npz")
    other = tmp_path / "other"
    run_comparison(_compare_cfg(other, "seed=2"))
    shutil.copy(other / "rise.npz", tmp_path / "rise.npz")  # the JSON matches, the arrays do not
    with pytest.raises(FileExistsError, match="rise.npz"):
        run_comparison(_compare_cfg(tmp_path))


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_compare_refuses_results_of_another_checkpoint(tmp_path):
    from tests.test_evaluate_cli import _random_checkpoint

    ckpt_dir = tmp_path / "ckpt"
    ckpt_dir.mkdir()
    _random_checkpoint(ckpt_dir, "a2c").rename(ckpt_dir / "a2c-large.pt")
    out = tmp_path / "out"
    run_comparison(_compare_cfg(out, "methods=[a2c]", f"checkpoint_dir={ckpt_dir}"))
    torch.manual_seed(123)
    _random_checkpoint(ckpt_dir, "a2c").rename(ckpt_dir / "a2c-large.pt")  # other weights, same name
    with pytest.raises(FileExistsError, match="checkpoint_sha256"):
        run_comparison(_compare_cfg(out, "methods=[a2c]", f"checkpoint_dir={ckpt_dir}"))


@pytest.mark.heavy
@pytest.mark.parametrize("scenario", ["large", "small"])
def test_shipped_results_are_reused_by_their_own_command(tmp_path, scenario):
    """`compare disturbance=S episodes=100 seed=1000 out_dir=results/S` reuses the committed JSONs unchanged."""
    for m in ("rise", "dobc"):
        shutil.copy(ROOT / "results" / scenario / f"{m}.json", tmp_path / f"{m}.json")
    before = {m: (tmp_path / f"{m}.json").read_bytes() for m in ("rise", "dobc")}
    cfg = compose([f"disturbance={scenario}", "episodes=100", "seed=1000", f"out_dir={tmp_path}",
                   "methods=[rise,dobc]"], config_name="compare")
    summary = run_comparison(cfg)
    assert {m: (tmp_path / f"{m}.json").read_bytes() for m in ("rise", "dobc")} == before
    assert summary["reused"] == ["rise", "dobc"]


# ------------------------------------------------------------------------------------------------------ evaluate
def test_evaluate_out_npz_is_refused_before_the_run(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(ev, "evaluate", lambda cfg: ran.append(1))
    with pytest.raises(ValueError, match=r"out=.*x\.npz.*metrics JSON"):
        ev.run_evaluation(_eval_cfg(tmp_path / "x.npz"))
    assert not ran and not list(tmp_path.iterdir())


def test_evaluate_refuses_an_existing_sidecar_npz(tmp_path):
    npz = tmp_path / "rise.npz"
    npz.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="rise.npz"):
        ev.run_evaluation(_eval_cfg(tmp_path / "rise.json"))
    assert npz.read_bytes() == b"precious" and not (tmp_path / "rise.json").exists()
    ev.run_evaluation(_eval_cfg(tmp_path / "rise.json", "save_arrays=false"))  # no sidecar written: allowed
    assert npz.read_bytes() == b"precious"


def test_evaluate_checks_the_out_folder_before_the_run(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(ev, "evaluate", lambda cfg: ran.append(1))
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    # once "cannot write in folder ...: File exists" (issue 30, item 11): the file in the way is named as such
    with pytest.raises(NotADirectoryError, match="not_a_folder is a file, not a folder"):
        ev.run_evaluation(_eval_cfg(blocker / "rise.json"))
    assert not ran


def test_evaluate_disk_full_leaves_nothing_and_the_rerun_works(tmp_path, monkeypatch):
    def full(handle, **arrays):
        handle.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", full)
    out = tmp_path / "rise.json"
    with pytest.raises(OSError, match="No space"):
        ev.run_evaluation(_eval_cfg(out))
    assert list(tmp_path.iterdir()) == []  # no JSON without its arrays, no temporary file
    monkeypatch.undo()
    metrics = ev.run_evaluation(_eval_cfg(out))
    assert json.loads(out.read_text())["realisation_sha256"] == metrics["realisation_sha256"]
    assert str(np.load(out.with_suffix(".npz"))["realisation_sha256"]) == metrics["realisation_sha256"]


def test_evaluate_prints_a_short_summary_not_the_json(tmp_path, capsys):
    ev.run_evaluation(_eval_cfg(tmp_path / "rise.json"))
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) <= 2 and "rise on large" in out and "{" not in out


@pytest.mark.heavy  # ~5 s: the fast tier stays under its 4-minute bound
def test_compare_prints_the_table_not_the_jsons(tmp_path, capsys):
    run_comparison(_compare_cfg(tmp_path))
    out = capsys.readouterr().out
    assert '"distance"' not in out and "{" not in out
    assert len(out.strip().splitlines()) <= 8 and "| RISE |" in out


def test_write_atomic_removes_its_temporary_on_error(tmp_path):
    from dobnet_trl import files

    def boom(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError):
        files.write_atomic(tmp_path / "a.json", boom)
    assert list(tmp_path.iterdir()) == []


def test_evaluate_accepts_a_run_folder_as_checkpoint(tmp_path):
    from tests.test_evaluate_cli import _random_checkpoint

    run = tmp_path / "run"
    run.mkdir()
    _random_checkpoint(tmp_path, "a2c").rename(run / "checkpoint_000000002000.pt")
    cfg = compose(["+method=a2c", "disturbance=large", "episodes=2", "seed=0", f"checkpoint={run}"],
                  config_name="evaluate")
    metrics, _ = ev.evaluate(cfg)
    assert metrics["checkpoint"] == str(run / "checkpoint_000000002000.pt")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        ev.evaluate(compose(["+method=a2c", "episodes=2", f"checkpoint={empty}"], config_name="evaluate"))


@pytest.mark.parametrize("method", ["rise", "trajopt"])
def test_evaluate_refuses_a_checkpoint_for_a_method_without_weights(tmp_path, method):
    cfg = compose([f"+method={method}", "episodes=2", f"checkpoint={tmp_path / 'a2c.pt'}"], config_name="evaluate")
    with pytest.raises(ValueError, match="no trained weights"):
        ev.evaluate(cfg)
