"""One optimiser step of the default model on a batch of 32, in float32 and in bfloat16 autocast."""

from __future__ import annotations

import torch

from langcost.bench.timing import median_ms


def bench_train(repeats: int, batch_size: int = 32) -> dict:
    from langcost.config.model import ModelConfig, TrainConfig
    from langcost.model.precision import native_bf16
    from langcost.model.train import losses
    from langcost.model.unet import LanguageCostModel

    cfg, tc = ModelConfig(), TrainConfig()
    g = torch.Generator().manual_seed(0)
    p, b = cfg.px, batch_size
    batch = {
        "image": torch.rand(b, 3, p, p, generator=g),
        "state": torch.rand(b, 1, p, p, generator=g),
        "text": torch.randn(b, cfg.text_dim, generator=g),
        "vision": None,
        "cost": torch.rand(b, p, p, generator=g),
        "mask": (torch.rand(b, p, p, generator=g) > 0.9).float(),
        "velocity": torch.rand(b, generator=g),
        "everywhere": torch.rand(b, generator=g) > 0.8,
    }
    out: dict[str, object] = {"batch_size": b, "model_px": p, "native_bf16": native_bf16()}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = LanguageCostModel(cfg).train()
        opt = torch.optim.AdamW(model.parameters(), lr=tc.lr)

        def step(
            model: LanguageCostModel = model, opt: torch.optim.Optimizer = opt, precision: str = precision
        ) -> None:
            loss = losses(model, batch, tc.mask_pos_weight, precision)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        out[f"train_step_ms_{precision}"] = median_ms(step, repeats, warmup=2)
    out["bf16_speedup"] = out["train_step_ms_fp32"] / out["train_step_ms_bf16"]  # type: ignore[operator]
    return out
