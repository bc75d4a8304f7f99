"""The evaluation command: `python -m dobnet_trl.evaluate +method=NAME disturbance=SCENARIO ... out=FILE.json` (the
`dobnet-evaluate` script). The evaluation itself lives in dobnet_trl.evaluation.evaluate; this module is the hydra
CLI (conf/evaluate.yaml: its options and its --help).
"""

from __future__ import annotations

import sys

import hydra
import torch
from omegaconf import DictConfig

from dobnet_trl import files
from dobnet_trl.checkpoints import TrainingError
from dobnet_trl.config import CONF_DIR, METHODS, check_composes, resolve_threads, unknown_method_message
from dobnet_trl.evaluation.evaluate import run_evaluation


@hydra.main(config_path=str(CONF_DIR), config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    if "method" not in cfg:
        raise SystemExit(f"evaluate: choose a method with +method=NAME, NAME one of: {', '.join(METHODS)}")
    try:
        torch.set_num_threads(resolve_threads(cfg))
        run_evaluation(cfg)
    except (OSError, ValueError, TrainingError) as err:  # bad input or a refused out=: one line, no traceback
        raise SystemExit(f"evaluate: error: {err}") from None
    finally:
        files.discard_hydra_folder()  # hydra's outputs/evaluate/<time>/ holds nothing (the results go to out=)


def cli(argv: list[str] | None = None) -> None:
    """`python -m dobnet_trl.evaluate`: an unknown +method= is one line with the valid names (hydra would print a
    schema traceback), and so is a config hydra would refuse (an unknown key, a value of the wrong type: the
    schema's, dobnet_trl/schema.py); then the hydra app."""
    args = sys.argv[1:] if argv is None else argv
    for arg in args:
        key, _, value = arg.lstrip("+").partition("=")
        if key == "method" and value not in METHODS:
            raise SystemExit(f"evaluate: error: {unknown_method_message(value)}")
    try:
        check_composes([a for a in args if not a.startswith("-") and "=" in a], config_name="evaluate")
    except ValueError as err:
        raise SystemExit(f"evaluate: error: {err}") from None
    main()


if __name__ == "__main__":
    cli()
