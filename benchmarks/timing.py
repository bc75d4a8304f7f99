"""Side-by-side timing of update variants (benchmarks.bench train, benchmarks.population): the clocks and the
interleaved rounds that give every variant the same machine load."""

from __future__ import annotations

import time
from typing import Callable

CLOCKS = {"wall": time.perf_counter, "process": time.process_time}


def interleaved_rounds(variants: dict, seconds: float, repeats: int, warmup: int, timer: Callable[[], float],
                       min_updates: int = 1, max_updates: int = 10**9, sync: Callable[[], None] = lambda: None
                       ) -> tuple[dict, dict]:
    """Time `.update()` of each variant side by side: `warmup` untimed updates each, then `repeats` interleaved
    rounds (so every variant meets the same load), each of a number of updates chosen from the variant's last
    warm-up update so that its round lasts about seconds / repeats (within [min_updates, max_updates]).
    Returns ({name: best seconds per update}, {name: updates per round})."""
    per_round = {}
    for name, v in variants.items():
        for _ in range(max(1, warmup)):
            start = timer()
            v.update()
            sync()
        last = timer() - start
        per_round[name] = int(min(max_updates, max(min_updates, round(seconds / max(repeats, 1) / max(last, 1e-6)))))
    best = {name: float("inf") for name in variants}
    for _ in range(repeats):
        for name, v in variants.items():
            start = timer()
            for _ in range(per_round[name]):
                v.update()
            sync()
            best[name] = min(best[name], (timer() - start) / per_round[name])
    return best, per_round
