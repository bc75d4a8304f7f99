"""Plots and tables of one's own runs (dobnet_trl.evaluation.runs, `python -m dobnet_trl.plotting --runs`), on tiny real
training runs: a csv-logged pair of seeds, a run logged nowhere (curve from its checkpoints), a classical job."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from dobnet_trl import plotting
from dobnet_trl.config import compose
from dobnet_trl.evaluation import runs
from dobnet_trl.train import train

REPO = Path(__file__).resolve().parent.parent
TINY = ["preset=a2c", "env.num_envs=4", "env.max_steps=20", "train.total_frames=1600",
        "train.checkpoint_every_frames=800", "train.progress_bar=false", "train.log_every_updates=1"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """A sweep-like folder: a2c seeds 0 and 1 (logger=csv), dobnet_n3 seed 0 (logger=none), a dobc job."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("sweep")
    for seed in (0, 1):
        train(compose(["+method=a2c", *TINY, "logger=csv", f"seed={seed}", f"train.run_dir={root}/a2c-large-s{seed}"]))
    train(compose(["+method=dobnet_n3", *TINY, "logger=none", f"train.run_dir={root}/deeper/dobnet_n3-large-s0"]))
    job = root / "dobc-large-s0"  # what a sweep's classical job leaves: its config and evaluation.json
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "config.yaml").write_text(OmegaConf.to_yaml(compose(["+method=dobc"])))
    shutil.copy(REPO / "results" / "large" / "dobc.json", job / "evaluation.json")
    (root / "a2c-large-s0" / "replaced-2026-01-01" / ".hydra").mkdir(parents=True)  # set aside: not a run
    return root


@pytest.mark.heavy
def test_runs_are_found_and_read(sweep):
    found = runs.find_runs(sweep)
    assert sorted(p.relative_to(sweep).as_posix() for p in found) == [
        "a2c-large-s0", "a2c-large-s1", "deeper/dobnet_n3-large-s0", "dobc-large-s0"]
    rec = {r.path.relative_to(sweep).as_posix(): r for r in runs.read_runs([sweep])}
    a2c = rec["a2c-large-s0"]
    assert (a2c.method, a2c.disturbance, a2c.seed, a2c.num_envs, a2c.frames) == ("a2c", "large", 0, 4, 1600)
    assert a2c.curve_source == "csv" and len(a2c.curve[0]) == 1600 // (4 * 20)  # one row per update here
    assert np.all(np.diff(a2c.curve[0]) > 0) and np.all(a2c.curve[1] < 0)
    n3 = rec["deeper/dobnet_n3-large-s0"]
    assert n3.curve_source == "checkpoints" and n3.curve[0].tolist() == [800.0, 1600.0]
    assert n3.final_reward == pytest.approx(n3.curve[1][-1]) and n3.wall_s is not None
    dobc = rec["dobc-large-s0"]
    assert dobc.kind == "classical" and dobc.frames is None and dobc.evaluation["method"] == "dobc"


def test_seed_band_is_the_median_and_range_over_seeds():
    a = (np.arange(10.0), np.zeros(10))
    b = (np.arange(10.0), np.full(10, 2.0))
    c = (np.arange(12.0), np.full(12, 10.0))
    grid, med, low, high = runs.seed_band([a, b, c], points=5)
    assert grid[0] == 0 and grid[-1] == 9  # the frames every seed reached
    assert np.allclose(med, 2.0) and np.allclose(low, 0.0) and np.allclose(high, 10.0)


def test_table_and_figure_from_the_command_line(sweep, tmp_path, capsys):
    out, table = tmp_path / "curves.png", tmp_path / "table.md"
    assert plotting.main(["--runs", str(sweep), "--out", str(out), "--table-out", str(table)]) == 0
    printed = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.read_text().splitlines()[2:]}
    assert set(rows) == {"a2c", "dobnet_n3", "dobc"} and "4 run(s)" in printed
    assert rows["a2c"].startswith("| a2c | large | 0,1 | 4 | 1,600 | ") and rows["a2c"].endswith("| csv |")
    reference = json.loads((REPO / "results" / "large" / "dobc.json").read_text())
    assert f"| {reference['distance']['steps_101_200']['median']:.3f} |" in rows["dobc"]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and [p.name for p in tmp_path.iterdir()] == sorted(
        ["curves.png", "table.md"])
    # nothing is replaced without --force, and the refusal comes before any reading
    assert plotting.main(["--runs", str(sweep), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert plotting.main(["--runs", str(sweep / "a2c-large-s1"), "--out", str(out), "--force"]) == 0


def test_bad_inputs(tmp_path, capsys):
    assert plotting.main(["--runs", str(tmp_path)]) == 2
    assert "no run folder" in capsys.readouterr().err
    assert plotting.main(["--runs", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        plotting.main(["results/large", "--runs", str(tmp_path)])
    with pytest.raises(SystemExit):
        plotting.main([])
    assert plotting.main(["--runs", str(tmp_path), "--out", str(tmp_path / "x.txt")]) == 2
    assert ".png, .pdf or .svg" in capsys.readouterr().err
