"""The dataset written by ``langcost datagen``, as tensors for training.

Shapes (B batch, P map side):
  image (B, 3, P, P) in [0, 1]; state (B, 1, P, P); text (B, text_dim)
  cost (B, P, P) and velocity (B,) in [0, 1]; mask (B, P, P) in {0, 1};
  everywhere (B,) True when C is supervised over the whole map (D_cmap).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from langcost.encoders import CachedEncoder
from langcost.world.render import PixelMap, robot_state_map


@dataclass
class LoadedDataset:
    images: np.ndarray  # (S, P, P, 3) uint8, one per scene
    scene_index: np.ndarray
    robot_xy: np.ndarray
    cost: np.ndarray  # (n, P, P) uint8
    mask: np.ndarray  # (n, P, P) uint8
    velocity: np.ndarray
    everywhere: np.ndarray
    records: list[dict]
    summary: dict
    text_emb: np.ndarray  # (n, text_dim)
    image_emb: np.ndarray  # (S, image_dim)

    @property
    def px(self) -> int:
        return int(self.images.shape[1])

    def indices(self, split: str) -> np.ndarray:
        return np.array([i for i, r in enumerate(self.records) if r["split"] == split], np.int64)


def load_dataset(data_dir: str | Path, encoder: CachedEncoder) -> LoadedDataset:
    d = Path(data_dir)
    if not (d / "dataset.npz").exists():
        raise FileNotFoundError(f"{d}: no dataset.npz here; make one with `langcost datagen --out {d}`")
    z = np.load(d / "dataset.npz")
    records = json.loads((d / "samples.json").read_text())
    summary = json.loads((d / "summary.json").read_text())
    texts = [r["text"] for r in records]
    text_emb = encoder.encode_text(texts)
    image_emb = encoder.encode_image(z["images"])
    encoder.save()
    return LoadedDataset(
        images=z["images"],
        scene_index=z["scene_index"],
        robot_xy=z["robot_xy"],
        cost=z["cost"],
        mask=z["mask"],
        velocity=z["velocity"],
        everywhere=z["cost_everywhere"],
        records=records,
        summary=summary,
        text_emb=text_emb,
        image_emb=image_emb,
    )


def make_batch(ds: LoadedDataset, idx: np.ndarray) -> dict[str, torch.Tensor]:
    pm = PixelMap(float(ds.summary.get("size_m", 0.5)), ds.px)
    sc = ds.scene_index[idx]
    image = torch.from_numpy(ds.images[sc]).permute(0, 3, 1, 2).float() / 255.0
    state = torch.from_numpy(robot_state_map(ds.robot_xy[idx], pm))[:, None]
    batch = {
        "image": image,
        "state": state,
        "text": torch.from_numpy(ds.text_emb[idx]),
        "vision": torch.from_numpy(ds.image_emb[sc]) if ds.image_emb.shape[1] else None,
        "cost": torch.from_numpy(ds.cost[idx]).float() / 255.0,
        "mask": torch.from_numpy(ds.mask[idx]).float(),
        "velocity": torch.from_numpy(ds.velocity[idx]),
        "everywhere": torch.from_numpy(ds.everywhere[idx]),
    }
    return batch
