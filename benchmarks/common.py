"""Helpers for benchmark scripts: interleaved repeats so that machine noise hits both sides alike."""
from __future__ import annotations

import json
import statistics
import time
from typing import Callable


def interleaved_medians(fns: dict[str, Callable[[], object]], repeats: int = 30, warmup: int = 3) -> dict[str, float]:
    """Median seconds per call of each function, calling them in turn within every repeat."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(v) for name, v in times.items()}


def print_result(figures: dict) -> None:
    """The last line of every benchmark: one JSON object (ratios end in _ratio, seconds in _s)."""
    print(json.dumps(figures, sort_keys=True))
