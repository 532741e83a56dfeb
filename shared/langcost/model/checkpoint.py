"""Checkpoints that carry what is needed to trust and reuse them.

A checkpoint holds the model config, the encoder id, the data fingerprint,
validation metrics and the training history beside the weights. Weights are
stored in float16 (the shipped model stays well under 25 MB) and loaded back
as float32.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from langcost.config.model import ModelConfig
from langcost.model.unet import LanguageCostModel

FORMAT = "langcost-checkpoint/1"


# world -> the checkpoint shipped for its camera (franka.pt: default.pt fine-tuned on the Franka camera's scenes)
SHIPPED = {"2d": "weights/default.pt", "franka": "weights/franka.pt"}


def default_checkpoint(world: str = "2d") -> Path:
    """The model shipped with the package for a world's camera."""
    if world not in SHIPPED:
        raise ValueError(f"world: {world!r} has no shipped model (one of {tuple(SHIPPED)})")
    return Path(str(resources.files("langcost").joinpath(SHIPPED[world])))


def save_checkpoint(
    path: str | Path, model: LanguageCostModel, meta: dict[str, Any], extra: dict[str, Any] | None = None
) -> Path:
    path = Path(path)
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    blob = {"format": FORMAT, "model_config": dataclasses.asdict(model.cfg), "state_dict": state, "meta": meta}
    if extra:
        blob.update(extra)
    return _write(blob, path)


def update_meta(path: str | Path, **fields: Any) -> Path:
    """Add or replace fields of a checkpoint's meta in place; the weights are left as stored."""
    path = Path(path)
    blob = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a langcost checkpoint")
    blob["meta"].update(fields)
    return _write(blob, path)


def _write(blob: dict, path: Path) -> Path:
    """Write through a temporary file, so a reader never sees half a checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(
    path: str | Path | None = None, device: str = "cpu", world: str = "2d"
) -> tuple[LanguageCostModel, dict]:
    """Load a checkpoint (default: the model shipped for ``world``); returns the model in eval mode and the blob."""
    path = Path(path) if path else default_checkpoint(world)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    blob = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(
            f"{path}: not a langcost checkpoint (format {blob.get('format') if isinstance(blob, dict) else type(blob)})"
        )
    cfg = ModelConfig(**blob["model_config"])
    model = LanguageCostModel(cfg)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()})
    model.to(device).eval()
    return model, blob
