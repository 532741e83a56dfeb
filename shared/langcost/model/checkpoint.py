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
# the shared-trunk model, an eighth of the work an env (MODEL_CARD.md): the same pair of files
SHIPPED_SMALL = {"2d": "weights/small.pt", "franka": "weights/franka-small.pt"}
# what a checkpoint argument may name instead of a path: the shipped models, each world's own file
MODEL_NAMES = {"default": SHIPPED, "small": SHIPPED_SMALL}


def default_checkpoint(world: str = "2d", name: str = "default") -> Path:
    """The model shipped with the package under ``name`` for a world's camera."""
    if name not in MODEL_NAMES:
        raise ValueError(f"model: {name!r} is not a shipped model (one of {tuple(MODEL_NAMES)})")
    files = MODEL_NAMES[name]
    if world not in files:
        raise ValueError(f"world: {world!r} has no shipped model (one of {tuple(files)})")
    return Path(str(resources.files("langcost").joinpath(files[world])))


def resolve_checkpoint(checkpoint: str | Path | None, world: str = "2d") -> Path:
    """A checkpoint argument as a file: empty for the default shipped model, a shipped model's name, or a path."""
    if not checkpoint:
        return default_checkpoint(world)
    if str(checkpoint) in MODEL_NAMES:
        return default_checkpoint(world, str(checkpoint))
    return Path(checkpoint)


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
    """Load a checkpoint (a path, a shipped model's name, or None: the default shipped for ``world``); returns the
    model in eval mode and the blob."""
    path = resolve_checkpoint(path, world)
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
