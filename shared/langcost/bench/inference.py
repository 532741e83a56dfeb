"""One correction through C and M for 1, 16 and 64 envs batched, and 64 single calls one after another."""

from __future__ import annotations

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
    return out
