"""One correction through C and M for 1, 16 and 64 envs batched, and 64 single calls one after another.

``gflop_per_env`` is what one more env adds to a batched call (torch's FLOP counter on 2 envs minus 1: the
network's convolutions and the image encoder, not the text encoding the envs share), and ``achieved_gflops``
that work over the 64-env batched latency, to read the figure against what the CPU can do: ``matmul_gflops`` is a
float32 2048 x 2048 matrix product on the same torch threads in the same run, and ``achieved_share`` the one over
the other (above 1 where the model runs in a lower precision than float32).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from langcost.bench.timing import median_ms
from langcost.config import WorldConfig
from langcost.world.render import render_frame
from langcost.world.scene import generate_scene


def bench_inference(repeats: int, model: str | None, precision: str = "auto") -> dict:
    from langcost.model.inference import CostPredictor

    pred = CostPredictor(model, precision=precision)
    wcfg = WorldConfig()
    scenes = [generate_scene(2000 + i, wcfg) for i in range(64)]
    ims = np.stack([render_frame(s).rgb for s in scenes])
    xy = np.array([s.starts[0] for s in scenes])
    text = "go to the left of the bleach"
    out: dict[str, object] = {"model_px": pred.px, "precision": pred.precision}
    for n in (1, 16, 64):
        out[f"latency_ms_{n}env" if n < 64 else "latency_ms_64env_batched"] = median_ms(
            lambda n=n: pred.predict(text, ims[:n], xy[:n]), repeats
        )
    out["latency_ms_64env_sequential"] = median_ms(
        lambda: [pred.predict(text, ims[i : i + 1], xy[i : i + 1]) for i in range(64)], max(3, repeats // 4), warmup=1
    )
    out["batching_gain_64"] = out["latency_ms_64env_sequential"] / out["latency_ms_64env_batched"]  # type: ignore[operator]
    per_env = _flops(lambda: pred.predict(text, ims[:2], xy[:2])) - _flops(lambda: pred.predict(text, ims[:1], xy[:1]))
    out["gflop_per_env"] = round(per_env / 1e9, 3)
    achieved = per_env * 64 / (out["latency_ms_64env_batched"] / 1e3) / 1e9  # type: ignore[operator]
    out["achieved_gflops"] = round(achieved, 1)
    peak = matmul_gflops()
    out["matmul_gflops"] = round(peak, 1)
    out["achieved_share"] = round(achieved / peak, 3)
    return out


def matmul_gflops(n: int = 2048, repeats: int = 5) -> float:
    """GFLOP/s of an n x n float32 matrix product (2 n^3 flops) on torch's current threads: what the CPU can do."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    ms = median_ms(lambda: torch.mm(a, b), repeats, warmup=2)
    return 2 * n**3 / (ms / 1e3) / 1e9


def _flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())
