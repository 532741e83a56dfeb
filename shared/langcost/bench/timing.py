"""How every benchmark times a call: warm up first, then the median of repeats, in milliseconds."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

WARMUP = 3


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)
