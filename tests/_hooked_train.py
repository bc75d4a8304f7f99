"""`python tests/_hooked_train.py STAGE N MARKER [overrides...]`: the training CLI with a checkpoint hook that
stops the writer at an exact point, for the kill tests. At the N-th checkpoint write's STAGE ("written": the
temporary is complete, not renamed yet; "renamed": the checkpoint is in place) it writes MARKER and blocks; the
test then SIGKILLs the process. At "written" the temporary is first cut to half its size, as a kill inside
torch.save would leave it."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import dobnet_trl.checkpoints as C
import dobnet_trl.train as T


def main() -> None:
    stage, nth, marker = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
    calls = {"n": 0}

    def hook(at: str, path: Path) -> None:
        if at == "written":
            calls["n"] += 1
        if at != stage or calls["n"] != nth:
            return
        if at == "written":
            with open(path, "r+b") as f:
                f.truncate(path.stat().st_size // 2)
        marker.write_text(str(path))
        while True:  # block until killed
            time.sleep(60)

    C.checkpoint_write_hook = hook
    sys.argv = [sys.argv[0], *sys.argv[4:]]
    T.cli()


if __name__ == "__main__":
    main()
