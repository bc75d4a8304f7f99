"""The replay command: one seeded episode -> an animation; refusals before anything runs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dobnet_trl.config import compose
from dobnet_trl.evaluation import replay

REPO = Path(__file__).resolve().parent.parent
SHORT = "env.max_steps=8"  # a few steps: the animation machinery is what is under test, not the controller


def _cfg(*overrides: str):
    return compose([SHORT, *overrides], config_name="replay")


def test_classical_method_writes_a_gif_with_one_frame_per_state(tmp_path):
    out = tmp_path / "dobc.gif"
    assert replay.run_replay(_cfg("+method=dobc", f"out={out}"), quiet=True) == out
    with Image.open(out) as gif:
        assert gif.n_frames == 9  # the start and 8 steps
        assert gif.size == (720, 360)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(8)
        last = np.asarray(gif.convert("RGB"))
    assert first.std() > 0 and not np.array_equal(first, last)  # drawn, and the vehicle moved
    assert [p.name for p in tmp_path.iterdir()] == ["dobc.gif"]  # no staging file left


@pytest.mark.heavy
def test_stride_keeps_the_last_state_and_the_refusal_to_overwrite(tmp_path):
    out = tmp_path / "a.gif"
    cfg = _cfg("+method=rise", f"out={out}", "stride=3", "dpi=40")
    replay.run_replay(cfg, quiet=True)
    with Image.open(out) as gif:
        assert gif.n_frames == len([0, 3, 6, 8]) and gif.size == (360, 180)
    before = out.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=true"):
        replay.run_replay(cfg, quiet=True)
    assert out.read_bytes() == before
    cfg.overwrite = True
    cfg.stride = 1
    replay.run_replay(cfg, quiet=True)
    with Image.open(out) as gif:
        assert gif.n_frames == 9


def test_learned_method_runs_the_shipped_model_and_an_episode_of_a_batch(tmp_path):
    ep = replay.run_episode(_cfg("+method=dobnet_n64", "episodes=3", "episode=2"))
    assert ep["checkpoint"].endswith("pretrained/dobnet_n64-large.pt")
    assert ep["positions"].shape == (9, 3) and ep["thrust"].shape == (8, 3) and ep["disturbance"].shape == (8, 3)
    assert np.abs(ep["thrust"]).max() <= 120.0 + 1e-4
    # the same episode as the batch's third: evaluate's rollout, so the same start as the realisation's row 2
    alone = replay.run_episode(_cfg("+method=dobnet_n64", "episodes=3", "episode=0"))
    assert not np.allclose(alone["positions"][0], ep["positions"][0])
    assert replay.write_animation(ep, tmp_path / "x.gif", stride=4) == 3


def test_drawing_shows_a_progress_bar_with_an_eta(tmp_path, capsys):
    ep = replay.run_episode(_cfg("+method=dobc"))
    assert replay.write_animation(ep, tmp_path / "x.gif", stride=4, progress_bar=True) == 3
    err = capsys.readouterr().err
    assert "replay: drawing x.gif" in err and "3/3" in err and "<" in err  # tqdm: elapsed<remaining
    replay.write_animation(ep, tmp_path / "y.gif", stride=4)
    assert capsys.readouterr().err == ""  # off by default for callers (the command turns it on)


@pytest.mark.parametrize("overrides, error, match", [
    (("+method=dobc", "out=x.png"), replay.ReplayError, "must be a .gif or an .mp4"),
    (("+method=dobc",), replay.ReplayError, "out= is required"),
    (("+method=dobc", "out=OUT/x.gif", "checkpoint=pretrained/a2c-large.pt"), replay.ReplayError, "no trained weights"),
    (("+method=a2c", "out=OUT/x.gif", "checkpoint=OUT/missing.pt"), FileNotFoundError, "missing.pt does not exist"),
    (("+method=a2c", "out=OUT/x.gif", "checkpoint=pretrained/dobnet_n3-large.pt"), ValueError, "holds method 'dobnet_n3'"),
    (("+method=a2c", "out=OUT/x.gif", "checkpoint=OUT/empty.pt"), RuntimeError, "empty.pt is empty"),
    (("+method=dobc", "out=OUT/x.gif", "episodes=2", "episode=2"), replay.ReplayError, "episode=2 is not one of"),
    (("+method=dobc", "out=OUT/x.gif", "stride=0"), replay.ReplayError, "stride must be >= 1"),
])
def test_refusals_name_the_problem_and_write_nothing(tmp_path, overrides, error, match):
    overrides = tuple(o.replace("OUT", str(tmp_path)) for o in overrides)
    (tmp_path / "empty.pt").touch()
    with pytest.raises(error, match=match):
        replay.run_replay(_cfg(*overrides), quiet=True)
    assert [p.name for p in tmp_path.iterdir()] == ["empty.pt"]


def test_mp4_without_ffmpeg_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.setattr(replay, "ffmpeg_available", lambda: False)
    with pytest.raises(replay.ReplayError, match="apt-get install ffmpeg.*or write a .gif"):
        replay.output_path(_cfg("+method=dobc", f"out={tmp_path / 'x.mp4'}"))


@pytest.mark.heavy
@pytest.mark.skipif(not replay.ffmpeg_available(), reason="ffmpeg is not installed")
def test_mp4_with_ffmpeg(tmp_path):
    out = tmp_path / "x.mp4"
    replay.run_replay(_cfg("+method=dobc", f"out={out}"), quiet=True)
    assert out.stat().st_size > 1000 and [p.name for p in tmp_path.iterdir()] == ["x.mp4"]
    if shutil.which("ffprobe"):
        probe = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-count_frames", "-show_entries",
                                "stream=nb_read_frames,width,height", "-of", "csv=p=0", str(out)],
                               capture_output=True, text=True, check=True)
        assert probe.stdout.strip() == "720,360,9"


@pytest.mark.heavy
def test_command_line_help_and_errors(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.replay", "--help"], cwd=REPO, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0 and proc.stdout.startswith("== dobnet_trl.replay ==")
    assert proc.stdout.index("out=FILE.gif") < proc.stdout.index("== Configuration groups")
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.replay", "+method=dobc", f"out={tmp_path / 'x.avi'}",
                           f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=REPO, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1 and "replay: error: out=" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "dobnet_trl.replay", "+method=nosuch", "out=x.gif",
                           f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=REPO, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1 and "method/nosuch" in proc.stderr and "dobnet_n64" in proc.stderr


def test_perturb_reaches_the_replay_and_the_drawn_path_is_the_true_one():
    nominal = replay.run_episode(_cfg("+method=dobc"))
    noisy = replay.run_episode(_cfg("+method=dobc", "perturb.position_noise=0.05"))
    heavy = replay.run_episode(_cfg("+method=dobc", "perturb.mass_scale=2.0"))
    assert nominal["perturb"] == {} and noisy["perturb"] == {"position_noise": 0.05}
    assert "position_noise 0.05" in replay._title(noisy) and "mass_scale 2" in replay._title(heavy)
    # the same start; the noisy reading changes the controller's thrust, and the path drawn is the true state's
    np.testing.assert_array_equal(noisy["positions"][0], nominal["positions"][0])
    assert not np.allclose(noisy["thrust"], nominal["thrust"]) and not np.allclose(heavy["positions"], nominal["positions"])
    steps = np.diff(noisy["positions"], axis=0)  # a noisy observation would jump by ~5 cm per step
    assert np.abs(steps).max() < 0.05

