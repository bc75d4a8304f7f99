"""The run folder: everything before the first update that can refuse a run (start_run: the checkpoint to resume,
the folder, its lock, existing checkpoints), then the folder's train.log and .hydra/ files; and the messages that
tell how to go on in it (resume_command, checkpoint_write_failed)."""

from __future__ import annotations

import logging
import os
import shlex
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from dobnet_trl import files
from dobnet_trl.checkpoints import (CHECKPOINT_NAMES, CHECKPOINT_RE, FINAL_NAME, LEARNER_DIR, WARM_START_PROGRESS,
                                    TrainingError, is_run_checkpoint_name, run_checkpoints)
from dobnet_trl.config import resolve_threads
from dobnet_trl.files import (discard_if_empty, hydra_output_dir, remove_stale_temporaries, same_path,
                              write_atomic)
from dobnet_trl.training.console import RUN_LOG, RUN_LOG_NAME, say
from dobnet_trl.training.resume import load_population_resume, load_resume, resume_config

HYDRA_SUBDIR = ".hydra"


class Run:
    """A started training run: the config that runs (for a resume: the checkpoint's, see resume_config), its
    folder, the checkpoint it resumes (or None) and the log file attached for it (close() detaches it)."""

    def __init__(self, cfg: DictConfig, run_dir: Path, resume: dict | None, start_note: str,
                 log_handler: logging.Handler | None, lock: "files.FileLock | None" = None):
        self.cfg, self.run_dir, self.resume, self.start_note = cfg, run_dir, resume, start_note
        self._log_handler, self._lock = log_handler, lock

    def close(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self._log_handler is not None:
            RUN_LOG.removeHandler(self._log_handler)
            self._log_handler.close()
            self._log_handler = None


def start_run(cfg: DictConfig, population: bool = False) -> Run:
    """Everything before the first update that can refuse a run, in an order that writes nothing when it does:
    load the checkpoint to resume (clear errors naming the file), take its config (refusing conflicting
    overrides), choose the folder (a resume continues in the run's own folder unless told otherwise), refuse or
    set aside existing checkpoints, and only then create the folder, its train.log and its .hydra/ files. A
    failed start leaves no empty folder behind (hydra creates its run folder before train is called).

    population: a run of train.learners learners (dobnet_trl/training/population.py), whose checkpoints live in
    <run dir>/learner_k/; a resume then loads one checkpoint per learner (resume.load_population_resume) and
    run.resume is {"cfg": the population's config, "frames", "learners": the K states, "paths": their files}."""
    hydra_dir = hydra_output_dir()
    lock: files.FileLock | None = None
    created = False
    try:
        if population:
            resume, resume_paths = load_population_resume(cfg)
        else:
            resume, resume_path = load_resume(cfg)
            resume_paths = [resume_path] if resume_path is not None else []
        if resume is not None:
            cfg = resume_config(cfg, resume, resume_paths[0] if len(resume_paths) == 1 else
                                f"the learners' checkpoints {', '.join(map(str, resume_paths))}")
        torch.set_num_threads(resolve_threads(cfg))
        home = _resume_home(resume_paths, population)
        run_dir = choose_run_dir(cfg, home)
        if run_dir.exists() and not run_dir.is_dir():
            raise TrainingError(f"the run folder {run_dir} is a file, not a folder: choose another hydra.run.dir "
                                "(or train.run_dir)")
        # One writer per run folder: a second start (or resume) there while the first runs is refused, before
        # it looks at the folder's checkpoints (both would otherwise see none and write over each other).
        created = not run_dir.exists()
        lock = files.FileLock(run_dir / files.LOCK_NAME, f"run folder {run_dir}", say=say)
        try:
            lock.acquire()
        except files.LockHeld as err:
            raise TrainingError(f"{err} (two trainings in one folder would overwrite each other's checkpoints)"
                                ) from None
        in_place = home is not None and same_path(home, run_dir)
        folders = _checkpoint_folders(cfg, run_dir, population)
        for folder in folders:
            _refuse_existing(folder, resume_paths[0] if resume_paths else None, in_place,
                             overwrite=bool(cfg.train.overwrite), home=run_dir)
        if resume is not None:
            _refuse_finished(cfg, resume, resume_paths)
        run_dir.mkdir(parents=True, exist_ok=True)
    except BaseException:
        try:
            if lock is not None:
                lock.release()
                if created:
                    discard_if_empty(run_dir)
            discard_if_empty(hydra_dir)
        except OSError:  # tidying up must not hide the reason the start failed
            pass
        raise
    if hydra_dir is not None and not same_path(hydra_dir, run_dir):
        _move_hydra_log(hydra_dir, run_dir)  # hydra's own log follows the run; its empty folder goes
        discard_if_empty(hydra_dir)
    handler = logging.FileHandler(run_dir / RUN_LOG_NAME, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter("[%(asctime)s] %(message)s"))
    RUN_LOG.addHandler(handler)
    run = Run(cfg, run_dir, resume, "", handler, lock)
    try:
        if in_place:
            run.start_note = f"; resuming {resume_paths[0].name} ({int(resume['frames']):,} frames) in place"
            for folder, path in zip(folders, resume_paths):
                _prepare_in_place_resume(cfg, folder, path, int(resume["frames"]))
        else:
            if bool(cfg.train.overwrite):
                for folder in dict.fromkeys([*folders, run_dir]):  # a population's .hydra/ is in run_dir
                    old = (run_checkpoints(folder) + [p for p in [folder / HYDRA_SUBDIR] if p.is_dir()]
                           + [p for p in [folder / WARM_START_PROGRESS] if p.is_file()])
                    _set_aside(folder, old, "train.overwrite=true")
            if resume_paths:
                run.start_note = (f"; resuming {', '.join(map(str, resume_paths))} "
                                  f"({int(resume['frames']):,} frames)")
        remove_stale_checkpoint_temporaries(run_dir)
        write_hydra_files(run_dir, cfg)
    except BaseException:
        run.close()
        raise
    return run


def _refuse_finished(cfg: DictConfig, resume: dict, paths: list[Path]) -> None:
    """A resume with nothing left to train (its frames >= train.total_frames) is refused: it used to rewrite the
    finished run's final.pt (a new file recording the lower budget), which a later extension then diverged from."""
    done, total = int(resume["frames"]), int(cfg.train.total_frames)
    if done >= total:
        names = ", ".join(map(str, paths))
        raise TrainingError(
            f"{names} already holds {done:,} frames and train.total_frames={total}: nothing to train, and the "
            f"finished run is left as it is. To train it further, pass train.total_frames above {done} "
            f"(e.g. train.total_frames={2 * done if done else 1})")




def _hydra_run_dir_given() -> bool:
    """hydra.run.dir on the command line, or a multirun (each job has its own folder): a resume goes there."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return False
    if hc.mode == RunMode.MULTIRUN:
        return True
    return any(str(o).lstrip("+").split("=", 1)[0] == "hydra.run.dir" for o in hc.overrides.hydra)


def choose_run_dir(cfg: DictConfig, home: Path | None = None) -> Path:
    """train.run_dir, else (for a resume of a run folder's checkpoints, unless hydra.run.dir is given) the run's
    own folder `home`, else hydra's run folder (or runs/<timestamp> outside hydra). Does not create it."""
    if cfg.train.get("run_dir"):
        return Path(cfg.train.run_dir)
    if home is not None and not _hydra_run_dir_given():
        return home
    hydra_dir = hydra_output_dir()
    if hydra_dir is not None:
        return hydra_dir
    return Path("runs") / time.strftime("%Y-%m-%d_%H-%M-%S")


def _resume_home(paths: list[Path], population: bool) -> Path | None:
    """The run folder a resume of `paths` continues in place: a checkpoint's own folder when this writer named
    it; for a population, the folder above learner_0/ ... learner_{K-1}/ when path k is in learner_k/. Else None."""
    if not paths or not all(is_run_checkpoint(p) for p in paths):
        return None
    if not population:
        return paths[0].parent
    homes = {os.path.abspath(p.parent.parent) for p in paths}
    if len(homes) != 1 or any(p.parent.name != LEARNER_DIR.format(k) for k, p in enumerate(paths)):
        return None
    return paths[0].parent.parent


def _checkpoint_folders(cfg: DictConfig, run_dir: Path, population: bool) -> list[Path]:
    """Where the run writes its checkpoints: the run folder, or a population's learner_k/ folders in it."""
    if not population:
        return [run_dir]
    return [run_dir / LEARNER_DIR.format(k) for k in range(int(cfg.train.learners))]


def is_run_checkpoint(path: Path) -> bool:
    """A checkpoint this writer names (final.pt, checkpoint_<frames>.pt): its folder is a run folder. Any other
    .pt (e.g. pretrained/NAME.pt) is not continued in place."""
    return is_run_checkpoint_name(path.name)


def _refuse_existing(run_dir: Path, resume_path: Path | None, in_place: bool, overwrite: bool,
                     home: Path | None = None) -> None:
    """Refuse to write into run_dir when it holds another run's checkpoints. home: the folder a resume of that
    run names (a population's run folder when run_dir is one of its learner_k/ folders; default run_dir)."""
    existing = run_checkpoints(run_dir) if run_dir.is_dir() else []
    if not existing or overwrite or in_place:
        return
    if resume_path is None:
        raise TrainingError(
            f"{run_dir} already holds checkpoints ({existing[-1].name}, ...): refusing to overwrite them. "
            f"Continue that run with train.resume={home or run_dir}, choose another hydra.run.dir, "
            "or pass train.overwrite=true (the old checkpoints are then moved to a replaced-<time>/ folder).")
    raise TrainingError(
        f"{run_dir} already holds checkpoints of another run ({existing[-1].name}, ...): refusing to resume "
        f"{resume_path} into it. Resume in the checkpoint's own folder (leave out hydra.run.dir / train.run_dir), "
        "choose an empty folder, or pass train.overwrite=true (the old checkpoints are then moved aside).")


def _set_aside(run_dir: Path, paths: list[Path], why: str) -> Path | None:
    """Move paths into a new run_dir/replaced-<time>/ (nothing is deleted) and say so in one line."""
    if not paths:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    backup, n = run_dir / f"replaced-{stamp}", 1
    while backup.exists():
        n += 1
        backup = run_dir / f"replaced-{stamp}-{n}"
    backup.mkdir()
    for path in paths:
        os.replace(path, backup / path.name)
    say(f"{why}: moved {', '.join(p.name for p in paths)} to {backup}")
    return backup


def _prepare_in_place_resume(cfg: DictConfig, run_dir: Path, resume_path: Path, frames: int) -> None:
    """Checkpoints later than the one resumed belong to a future this run rewrites: set them aside. When a
    finished run is extended (train.total_frames above its frames), its final.pt becomes checkpoint_<frames>.pt,
    so the folder's latest checkpoint is right even if the extension stops before its first checkpoint."""
    later = []
    for path in run_checkpoints(run_dir):
        if same_path(path, resume_path):
            continue
        match = CHECKPOINT_RE.fullmatch(path.name)
        if match is None or int(match.group(1)) > frames:  # final.pt is never earlier than a periodic one
            later.append(path)
    _set_aside(run_dir, later, f"resuming {resume_path.name} ({frames:,} frames) in place")
    if resume_path.name == FINAL_NAME and int(cfg.train.total_frames) > frames:
        target = run_dir / f"checkpoint_{frames:012d}.pt"
        if target.exists():
            _set_aside(run_dir, [resume_path], "extending the run")
        else:
            os.replace(resume_path, target)
            say(f"extending the run to {int(cfg.train.total_frames):,} frames: its final.pt ({frames:,} frames) "
                 f"is now {target.name}")


def write_hydra_files(run_dir: Path, cfg: DictConfig) -> None:
    """.hydra/{config,overrides,hydra}.yaml, written here (conf/config.yaml sets hydra.output_subdir: null) only
    once the run folder checks passed: a refused run must not rewrite the record of the run beside its
    checkpoints. config.yaml is the config that runs (a resumed run's: the checkpoint's)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return
    if hc.output_subdir is not None:
        return  # hydra wrote them itself (hydra.output_subdir given on the command line)
    out = run_dir / HYDRA_SUBDIR
    out.mkdir(exist_ok=True)
    for name, content in (("config.yaml", cfg), ("overrides.yaml", hc.overrides.task),
                          ("hydra.yaml", HydraConfig.instance().cfg)):
        text = OmegaConf.to_yaml(content)
        write_atomic(out / name, lambda tmp, text=text: tmp.write_text(text, encoding="utf-8"))


def _move_hydra_log(hydra_dir: Path, run_dir: Path) -> None:
    """Point hydra's job log file handler (hydra_dir/<job>.log) at the same name in run_dir."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        if isinstance(handler, logging.FileHandler) and same_path(Path(handler.baseFilename).parent, hydra_dir):
            moved = logging.FileHandler(run_dir / Path(handler.baseFilename).name, mode="a", encoding="utf-8")
            moved.setFormatter(handler.formatter)
            moved.setLevel(handler.level)
            root.removeHandler(handler)
            handler.close()
            root.addHandler(moved)


def remove_stale_checkpoint_temporaries(run_dir: Path) -> list[Path]:
    """Remove the temporaries of interrupted checkpoint writes in run_dir (this writer's names only, and only
    those whose process is gone) and say so in one line."""
    removed = remove_stale_temporaries(run_dir, CHECKPOINT_NAMES)
    if removed:
        say(f"removed {len(removed)} stale temporary file(s) of an interrupted checkpoint write in "
             f"{run_dir}: {', '.join(p.name for p in removed)}")
    return removed


def resume_command(cfg: DictConfig, run_dir: Path) -> str:
    """The command that continues this run in its folder (the resumed run takes its config from the checkpoint)."""
    return f"python -m dobnet_trl.train +method={cfg.method.name} train.resume={shlex.quote(str(run_dir))}"


def checkpoint_write_failed(err: Exception, cfg: DictConfig, folder: Path, frames: int,
                            resume_dir: Path | None = None) -> str:
    """The message of a checkpoint write into `folder` that failed at `frames`: why, the last good checkpoint, how
    to go on (resume_dir: the folder a resume names, a population's above its learner folders; default folder)."""
    good = run_checkpoints(folder)
    last = f"the last good checkpoint is {good[-1]}" if good else "no earlier checkpoint of this run exists"
    again = (f"resume with: {resume_command(cfg, resume_dir or folder)}" if good else
             "start the run again with the same command")
    return f"{err} (at {frames:,} frames); {last}, which is kept as it was. Once the cause is fixed, {again}"
