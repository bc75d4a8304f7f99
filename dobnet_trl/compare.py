"""The comparison command: `python -m dobnet_trl.compare disturbance=large episodes=100 seed=1000 out_dir=DIR` (the
`dobnet-compare` script): every method on one scenario's realisations, one table and the figures. The comparison
itself lives in dobnet_trl.evaluation.compare; this module is the hydra CLI (conf/compare.yaml).
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

from dobnet_trl import files
from dobnet_trl.checkpoints import TrainingError
from dobnet_trl.config import CONF_DIR, resolve_threads
from dobnet_trl.evaluation.compare import run_comparison


@hydra.main(config_path=str(CONF_DIR), config_name="compare", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        torch.set_num_threads(resolve_threads(cfg))
        run_comparison(cfg)
    except (OSError, ValueError, TrainingError) as err:  # a refusal or bad input: its message, no traceback
        raise SystemExit(f"compare: error: {err}") from None
    finally:
        files.discard_hydra_folder()  # hydra's outputs/compare/<time>/ holds nothing (the results go to out_dir=)


if __name__ == "__main__":
    main()
