"""The replay command: `python -m dobnet_trl.replay +method=NAME disturbance=SCENARIO seed=S out=FILE.gif|.mp4`
(the `dobnet-replay` script): one seeded episode as an animation. The replay itself lives in
dobnet_trl.evaluation.replay; this module is the hydra CLI (conf/replay.yaml).
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

from dobnet_trl import files
from dobnet_trl.config import CONF_DIR, METHODS, resolve_threads
from dobnet_trl.evaluation.replay import run_replay


@hydra.main(config_path=str(CONF_DIR), config_name="replay", version_base=None)
def main(cfg: DictConfig) -> None:
    if "method" not in cfg:
        raise SystemExit(f"replay: choose a method with +method=NAME, NAME one of: {', '.join(METHODS)}")
    from dobnet_trl.checkpoints import CheckpointError  # an empty or corrupt checkpoint file

    torch.set_num_threads(resolve_threads(cfg))
    try:
        run_replay(cfg)
    except (ValueError, OSError, CheckpointError) as err:  # bad input: ReplayError, a checkpoint's method, out=
        raise SystemExit(f"replay: error: {err}") from None
    finally:
        files.discard_hydra_folder()  # hydra's outputs/replay/<time>/ holds nothing (the animation goes to out=)


if __name__ == "__main__":
    main()
