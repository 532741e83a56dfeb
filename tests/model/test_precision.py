"""bfloat16 autocast: chosen only where native, and close enough to float32 that results do not change."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from langcost.config import WorldConfig
from langcost.config.model import ModelConfig, TrainConfig
from langcost.model.inference import CostPredictor
from langcost.model.precision import native_bf16, resolve_precision
from langcost.model.train import train
from langcost.world.render import render_frame
from langcost.world.scene import generate_scene


def test_auto_picks_bf16_only_where_native_and_rejects_unknown_names() -> None:
    assert resolve_precision("auto") == ("bf16" if native_bf16() else "fp32")
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    assert not native_bf16("meta")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp8")
    with pytest.raises(ValueError, match="precision"):
        TrainConfig(precision="half")


def test_shipped_model_in_bf16_agrees_with_fp32() -> None:
    wcfg = WorldConfig()
    scenes = [generate_scene(3000 + i, wcfg) for i in range(4)]
    ims = np.stack([render_frame(s).rgb for s in scenes])
    xy = np.array([s.starts[0] for s in scenes])
    p32, p16 = CostPredictor(precision="fp32"), CostPredictor(precision="bf16")
    assert p16.precision == "bf16"
    for text in ("go to the left of the bleach", "stay away from the mustard", "go slower"):
        for a, b in zip(p32.predict(text, ims, xy), p16.predict(text, ims, xy), strict=True):
            assert a.kind == b.kind
            assert np.abs(a.position - b.position).mean() < 0.02
            assert ((a.mask > 0.5) == (b.mask > 0.5)).mean() > 0.98
            assert np.abs(a.velocity - b.velocity).mean() < 0.02


@pytest.mark.slow
def test_tiny_bf16_training_run_lowers_the_loss_and_records_its_precision(tiny_dataset: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    meta = train(
        tiny_dataset,
        tmp_path / "m.pt",
        ModelConfig(px=32, base_channels=4, depth=3),
        TrainConfig(epochs=3, batch_size=8, lr=3e-3, threads=1, precision="bf16"),
        progress=False,
    )
    assert meta["precision"] == "bf16"
    assert meta["history"][-1]["train"]["loss"] < meta["history"][0]["train"]["loss"]
