"""train.video: a finished run draws its final checkpoint's seeded episode; without it no empty videos/ folder."""

from __future__ import annotations

import pytest
from PIL import Image

from dobnet_trl.config import compose
from dobnet_trl.train import train

TINY = ["+method=a2c", "env.num_envs=4", "env.max_steps=20", "train.total_frames=160", "train.progress_bar=false",
        "logger=csv"]


@pytest.mark.heavy  # drawing 101 frames takes about 30 s
def test_a_finished_run_writes_its_video_and_leaves_no_empty_folders(tmp_path):
    run = tmp_path / "run"
    train(compose([*TINY, "train.video=true", f"train.run_dir={run}"]))
    with Image.open(run / "videos" / "final.gif") as gif:
        assert gif.n_frames == 101  # an evaluation episode (200 steps, 201 states), every 2nd state
    assert not list(run.glob("*/videos"))  # the csv logger's own, empty, is gone
    plain = tmp_path / "plain"
    train(compose([*TINY, f"train.run_dir={plain}"]))
    assert not (plain / "videos").exists() and not list(plain.glob("*/videos"))
    assert list(plain.glob("*/scalars/train/*.csv"))  # the logger's scalars stay
