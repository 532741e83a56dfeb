"""How every benchmark times a call: warm up first, then the median of repeats, in milliseconds."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def emit(result: dict[str, Any], json_out: str | None) -> None:
    """Print a benchmark's result as JSON and, with ``--json OUT``, write it there too."""
    text = json.dumps(result, indent=2)
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(text + "\n")
    print(text)


def run_stack_bench(
    name: str,
    workdir: str | None,
    json_out: str | None,
    body: Callable[[Path], dict[str, Any]],
    passed: Callable[[dict[str, Any]], bool] = lambda _: True,
) -> int:
    """A benchmark over real stacks: ``body(workdir)`` in ``workdir`` (or a temporary one, removed after), its
    result emitted; exit 1 when a stack failed (the reason printed) or ``passed`` says the result failed."""
    from langcost.stack.compose import workdir_or_temp

    where, tmp = workdir_or_temp(workdir, f"lc-bench-{name}-")
    try:
        out = body(where)
    except (RuntimeError, TimeoutError) as e:
        print(f"langcost bench {name}: {e}", file=sys.stderr)
        return 1
    finally:
        if tmp is not None:
            tmp.cleanup()
    emit(out, json_out)
    return 0 if passed(out) else 1
