"""Watch a method hold station: one seeded episode as an animation (RL Zoo's `enjoy`).

    python -m dobnet_trl.replay +method=dobnet_n64 disturbance=large seed=1000 out=dobnet.gif
    python -m dobnet_trl.replay +method=dobnet_n64 checkpoint=outputs/2026-12-13/10-00-00 out=mine.gif
    python -m dobnet_trl.replay +method=dobc disturbance=collected out=dobc.mp4      # mp4 needs ffmpeg

The episode is run by evaluate's own rollout (`dobnet_trl.evaluation.evaluate.rollout_method`: the same environment, the
same policies, deterministic actions), so `episodes=E episode=K seed=S` shows exactly the K-th episode that
`evaluate episodes=E seed=S` scores. Frames are drawn by `dobnet_trl.evaluation.render.EpisodeArtist`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from omegaconf import DictConfig

from dobnet_trl import files
from dobnet_trl.config import METHODS, method_kind
from dobnet_trl.envs.perturb import TRUE_OBSERVATION, changed_perturbation, is_nominal

SUFFIXES = (".gif", ".mp4")


class ReplayError(ValueError):
    """A replay that cannot run as asked (bad output name, missing ffmpeg, checkpoint for a method without one)."""


def ffmpeg_available() -> bool:
    """Whether matplotlib's ffmpeg writer can run (its configured binary, default `ffmpeg` on PATH)."""
    from matplotlib import animation

    return animation.writers.is_available("ffmpeg")


def output_path(cfg: DictConfig) -> Path:
    """The animation file, checked before the episode runs: a .gif or .mp4 name, ffmpeg present for .mp4, not an
    existing file unless overwrite=true, in a folder that can be written."""
    if not cfg.get("out"):
        raise ReplayError("out= is required: out=FILE.gif (pillow) or out=FILE.mp4 (needs ffmpeg)")
    out = Path(str(cfg.out))
    if out.suffix.lower() not in SUFFIXES:
        raise ReplayError(f"out={out}: the animation must be a .gif or an .mp4 file, not {out.suffix or 'no suffix'!r}")
    if out.is_dir():
        raise IsADirectoryError(f"out={out} is a folder: name the animation file, e.g. {out / 'replay.gif'}")
    if out.suffix.lower() == ".mp4" and not ffmpeg_available():
        raise ReplayError(f"out={out}: an .mp4 needs the ffmpeg program, which is not on PATH: install it "
                          "(e.g. `apt-get install ffmpeg` or `conda install ffmpeg`) or write a .gif instead")
    if out.exists() and not cfg.get("overwrite", False):
        raise FileExistsError(f"{out} exists: choose another out=, or add overwrite=true to replace it")
    files.check_writable_folder(out.parent, f"out={out}")
    return out


def _checkpoint(cfg: DictConfig) -> Path | None:
    """The weights a learned method replays (checkpoint= or the shipped model); none for the others."""
    kind, checkpoint = method_kind(str(cfg.method.name)), cfg.get("checkpoint")
    if kind != "learned":
        if checkpoint:
            raise ReplayError(f"method {cfg.method.name} is {kind}: it has no trained weights, so "
                              f"checkpoint={checkpoint} would be ignored; remove checkpoint=")
        return None
    from dobnet_trl.control.policies import resolve_checkpoint  # the one checkpoint helper this module uses

    return resolve_checkpoint(cfg, checkpoint)


def run_episode(cfg: DictConfig) -> dict[str, Any]:
    """One seeded episode of cfg.method: positions [T+1, 3] relative to the target (row 0: the start),
    disturbance and applied thrust [T, 3] (N), the return, and what ran (method, scenario, seed, checkpoint)."""
    from dobnet_trl.evaluation.evaluate import rollout_method  # evaluate's rollout: one path for every method

    episodes, episode = int(cfg.get("episodes", 1)), int(cfg.get("episode", 0))
    if episodes < 1:
        raise ReplayError(f"episodes must be >= 1, got {episodes}")
    if not 0 <= episode < episodes:
        raise ReplayError(f"episode={episode} is not one of the {episodes} episode(s) of the batch (0..{episodes - 1})")
    checkpoint = _checkpoint(cfg)
    rollout, info = rollout_method(cfg, episodes, int(cfg.seed), str(checkpoint) if checkpoint else None)
    k = episode
    start = info["realisation"]["init_position"][k].reshape(1, 3)
    # the true path: under perturb's noise or delay, "observation" is what the controller read
    truth = TRUE_OBSERVATION if TRUE_OBSERVATION in rollout["next"].keys() else "observation"
    positions = torch.cat([start, rollout["next", truth][k, :, :3]], 0)
    if not torch.isfinite(positions).all():
        raise FloatingPointError(f"method {cfg.method.name}: the episode produced non-finite states")
    return {
        "positions": positions.double().cpu().numpy(),
        "disturbance": rollout["next", "disturbance"][k].double().cpu().numpy(),
        "thrust": rollout["next", "applied_action"][k].double().cpu().numpy(),
        "return": float(rollout["next", "reward"][k].sum()),
        "u_max": [float(u) for u in cfg.env.u_max],
        "dt": float(cfg.env.dt),
        "method": str(cfg.method.name),
        "disturbance_name": str(cfg.disturbance.name),
        "seed": int(cfg.seed),
        "episode": episode,
        "episodes": episodes,
        "checkpoint": str(checkpoint) if checkpoint else None,
        "perturb": {} if is_nominal(cfg.get("perturb")) else changed_perturbation(cfg.get("perturb")),
    }


def frame_indices(states: int, stride: int) -> list[int]:
    """Every stride-th state, and always the last one."""
    if stride < 1:
        raise ReplayError(f"stride must be >= 1, got {stride}")
    idx = list(range(0, states, stride))
    if idx[-1] != states - 1:
        idx.append(states - 1)
    return idx


def _title(ep: dict[str, Any]) -> str:
    from dobnet_trl.evaluation.plotting import LABELS

    what = LABELS.get(ep["method"], ep["method"])
    source = f", {Path(ep['checkpoint']).name}" if ep["checkpoint"] else ""
    batch = f", episode {ep['episode']} of {ep['episodes']}" if ep["episodes"] > 1 else ""
    perturbed = "".join(f", {k} {v:g}" for k, v in ep.get("perturb", {}).items())
    return (f"{what}{source} on '{ep['disturbance_name']}' (seed {ep['seed']}{batch}{perturbed}): "
            f"return {ep['return']:.1f}, "
            f"final distance {np.linalg.norm(ep['positions'][-1]):.3f} m")


def _gif_sink(path: Path, fps: float) -> tuple[Callable[[np.ndarray], None], Callable[[Path], None]]:
    from PIL import Image

    frames: list[Any] = []

    def add(rgb: np.ndarray) -> None:  # palette images: a quarter of the memory of RGB frames
        frames.append(Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE))

    def write(tmp: Path) -> None:
        with tmp.open("wb") as handle:  # a file object and an explicit format: the staging name is NAME.tmpPID
            frames[0].save(handle, format="GIF", save_all=True, append_images=frames[1:],
                           duration=max(10, round(1000 / fps)), loop=0)

    return add, write


def write_animation(ep: dict[str, Any], out: Path, fps: float | None = None, stride: int = 1, dpi: int = 80,
                    progress_bar: bool = False) -> int:
    """Draw the episode into out (.gif or .mp4) through a staging file; returns the number of frames. Drawing
    is the slow part (about 0.3 s a frame): progress_bar shows it with an ETA."""
    from tqdm import tqdm

    from dobnet_trl.evaluation.render import EpisodeArtist

    frames = frame_indices(len(ep["positions"]), int(stride))
    idx = tqdm(frames, desc=f"replay: drawing {out.name}", unit="frame", dynamic_ncols=True, disable=not progress_bar)
    fps = float(fps) if fps else 1.0 / (ep["dt"] * int(stride))
    if fps <= 0:
        raise ReplayError(f"fps must be > 0, got {fps}")
    artist = EpisodeArtist(ep["positions"], ep["disturbance"], ep["thrust"], ep["u_max"], ep["dt"], _title(ep), dpi=dpi)
    try:
        if out.suffix.lower() == ".gif":
            add, write = _gif_sink(out, fps)
            for k in idx:
                artist.draw(k)
                add(artist.rgb())
            files.write_atomic(out, write)
        else:
            import logging

            from matplotlib.animation import FFMpegWriter

            logging.getLogger("matplotlib.animation").setLevel(logging.WARNING)  # not the ffmpeg command line

            # -f mp4: the staging name has no suffix for ffmpeg to go by; even sizes: yuv420p needs them
            writer = FFMpegWriter(fps=fps, extra_args=["-vf", "scale=trunc(iw/2)*2:trunc(ih/2)*2", "-f", "mp4"])

            def write(tmp: Path) -> None:
                with writer.saving(artist.fig, str(tmp), dpi):
                    for k in idx:
                        artist.draw(k)
                        writer.grab_frame()

            files.write_atomic(out, write)
    finally:
        idx.close()
        artist.close()
    return len(frames)


def run_replay(cfg: DictConfig, quiet: bool = False) -> Path:
    """Check the output, run the episode, write the animation; prints one line."""
    if "method" not in cfg or cfg.method is None:
        raise ReplayError(f"choose a method with +method=NAME, NAME one of: {', '.join(METHODS)}")
    out = output_path(cfg)  # before the episode: a refusal after the rollout helps nobody
    files.remove_stale_temporaries(out.parent, names=[out.name])  # a killed earlier write of this out=
    start = time.perf_counter()
    ep = run_episode(cfg)
    n = write_animation(ep, out, cfg.get("fps"), int(cfg.get("stride", 1)), int(cfg.get("dpi", 80)),
                        progress_bar=bool(cfg.get("progress_bar", True)) and not quiet)
    if not quiet:
        print(f"replay: {_title(ep)}; {n} frames -> {out} ({time.perf_counter() - start:.1f} s)")
    return out


def record_checkpoint_video(checkpoint: Path, out: Path, stride: int = 2) -> Path:
    """One seeded episode (evaluate's seed 1000, episode 0) of a checkpoint's deterministic policy on its own
    training scenario, drawn to `out` (.gif; every `stride`-th step): train.video's end-of-run video."""
    from dobnet_trl.checkpoints import load_checkpoint
    from dobnet_trl.config import compose

    run = load_checkpoint(checkpoint)["cfg"]
    scenario = [f"disturbance={run['disturbance']['name']}"]
    if run["disturbance"].get("path"):  # a recorded scenario: the same record
        scenario.append(f"disturbance.path={run['disturbance']['path']}")
    cfg = compose([f"+method={run['method']['name']}", f"checkpoint={checkpoint}", f"out={out}", *scenario,
                   f"stride={int(stride)}", "progress_bar=false"], config_name="replay")
    return run_replay(cfg, quiet=True)
