"""The [train] lines: printed, and written to the run folder's train.log (run_folder attaches a handler per run)."""

from __future__ import annotations

import logging

RUN_LOG_NAME = "train.log"

# The [train] lines go to the console (print) and, through this logger, to the run folder's train.log. It does not
# propagate: under hydra the root logger's console handler would print every line twice.
RUN_LOG = logging.getLogger("dobnet_trl.train.run")
RUN_LOG.propagate = False
RUN_LOG.setLevel(logging.INFO)


def say(message: str) -> None:
    """Print `message` as a [train] line and log it to the run's train.log."""
    print(f"[train] {message}", flush=True)
    RUN_LOG.info(message)
