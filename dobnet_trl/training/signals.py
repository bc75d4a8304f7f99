"""SIGINT / SIGTERM during training: a flag the loop polls (StopOnSignal), and the line a stop in the warm
start prints."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any


def warm_start_interrupted(signum: int, rounds: int, total: int, progress: Path, resume: str) -> str:
    """The one line a stop during the warm start prints: where its state is and the command that goes on."""
    if not progress.is_file():
        return (f"interrupted by {signal.Signals(signum).name} during the warm start (after round {rounds} of "
                f"{total}); no state was saved, so start the run again")
    return (f"interrupted by {signal.Signals(signum).name} during the warm start after round {rounds} of {total}; "
            f"its state is saved in {progress}. Resume with: {resume}")


class StopOnSignal:
    """SIGINT / SIGTERM during training only set a flag: the loop finishes the update in flight, writes a
    checkpoint and stops (an exception raised inside the collector or the optimizer step could leave either
    half-done). A second signal stops at once, without a checkpoint. Handlers can only be set from the main
    thread; elsewhere (a launcher's worker thread) the signals keep their default behaviour."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopOnSignal":
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt  # the second one: the CLI prints one line and exits without a checkpoint
        self.signum = signum
        print(f"\n[train] {signal.Signals(signum).name} received: finishing the step in flight, then saving "
              "(send it again to stop at once; a save in progress still completes)", flush=True)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
