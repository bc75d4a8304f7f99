"""The training command: `python -m dobnet_trl.train +method=NAME` (A2C by default, train.algorithm=ppo: PPO; the
`dobnet-train` script). The training itself lives in dobnet_trl.training (training.loop.train: one loop for one
learner or train.learners=K); this module is the hydra CLI, and keeps the names code written against it imports.
"""

from __future__ import annotations

import signal
import sys

from omegaconf import DictConfig

from dobnet_trl.checkpoints import (CheckpointError, TrainingError, TrainingInterrupted, load_checkpoint,
                                    make_method_env)
from dobnet_trl.config import CONF_DIR
from dobnet_trl.training.checks import check_overrides, validate_config
from dobnet_trl.training.loop import train
from dobnet_trl.training.resume import ABSENT_MEANS

# The names this module defined or re-exported before dobnet_trl.training existed (docs/guide/python-api.md, scripts)
make_env = make_method_env
__all__ = ["ABSENT_MEANS", "CheckpointError", "TrainingError", "TrainingInterrupted", "check_overrides", "cli",
           "load_checkpoint", "make_env", "train", "validate_config"]


def _hydra_main():
    import hydra

    @hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
    def main(cfg: DictConfig) -> float:
        try:
            return train(cfg)
        except TrainingInterrupted as err:  # already said (one line, with the resume command): no traceback
            raise SystemExit(err.exit_code) from None
        except TrainingError as err:  # a refused config or run folder: the message names the problem; hydra
            # would print a traceback of our own raise before it. A sweep's job re-raises: its launcher (joblib,
            # submitit) reports a job's exception, where a SystemExit would take down the worker
            from hydra.core.hydra_config import HydraConfig
            from hydra.types import RunMode

            if HydraConfig.get().mode == RunMode.MULTIRUN:
                raise
            print(f"error: {err}", file=sys.stderr)
            raise SystemExit(1) from None

    return main


def cli(argv: list[str] | None = None) -> None:
    """The command line: check the overrides (unknown methods and keys, with the valid choices), then run hydra."""
    argv = sys.argv[1:] if argv is None else argv
    overrides = [a for a in argv if not a.startswith("-") and "=" in a]
    try:
        check_overrides(overrides)
    except TrainingError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    try:
        _hydra_main()()
    except TrainingError as err:  # raised outside the job (main prints and exits for those inside)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:  # before training started, or a second Ctrl-C: no checkpoint, no traceback
        print("[train] interrupted: stopped at once, no checkpoint written by this stop", file=sys.stderr)
        sys.exit(128 + signal.SIGINT)


if __name__ == "__main__":
    cli()
