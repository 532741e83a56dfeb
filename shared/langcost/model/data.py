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


def parse_source(text: str | Path) -> tuple[Path, int]:
    """``DIR`` or ``DIR:N``: a dataset directory and how many of its training samples to draw (0: all)."""
    s = str(text)
    head, sep, tail = s.rpartition(":")
    if sep and tail.isdigit() and head:
        return Path(head), int(tail)
    return Path(s), 0


def load_mixture(sources: list[str | Path], encoder: CachedEncoder, seed: int = 0) -> LoadedDataset:
    """Several datasets as one (``DIR:N`` draws N training samples of DIR and a tenth as many validation ones).

    One generator seeded ``seed`` draws every source in turn; each keeps its own scenes, so images are
    concatenated and scene indices shifted. A single source without a count is :func:`load_dataset` itself.
    """
    parsed = [parse_source(s) for s in sources]
    if len(parsed) == 1 and parsed[0][1] == 0:
        return load_dataset(parsed[0][0], encoder)
    rng = np.random.default_rng(seed)
    parts: list[tuple[LoadedDataset, np.ndarray]] = []
    for d, n in parsed:
        ds = load_dataset(d, encoder)
        train, val = ds.indices("train"), ds.indices("val")
        if n:
            train, val = rng.permutation(train)[:n], rng.permutation(val)[: max(n // 10, 1)]
        parts.append((ds, np.sort(np.concatenate([train, val]))))
    offsets = np.cumsum([0] + [len(ds.images) for ds, _ in parts[:-1]])
    pxs = {ds.px for ds, _ in parts}
    if len(pxs) != 1:
        raise ValueError(f"datasets of different map sizes cannot be mixed: {sorted(pxs)} px")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(ds, name)[keep] for ds, keep in parts])

    return LoadedDataset(
        images=np.concatenate([ds.images for ds, _ in parts]),
        scene_index=np.concatenate(
            [ds.scene_index[keep] + off for (ds, keep), off in zip(parts, offsets, strict=True)]
        ),
        robot_xy=cat("robot_xy"),
        cost=cat("cost"),
        mask=cat("mask"),
        velocity=cat("velocity"),
        everywhere=cat("everywhere"),
        records=[ds.records[i] for ds, keep in parts for i in keep],
        summary={
            "size_m": parts[0][0].summary.get("size_m", 0.5),
            "seed": [ds.summary.get("seed") for ds, _ in parts],
            "fingerprint": "+".join(str(ds.summary.get("fingerprint")) for ds, _ in parts),
            "sources": [f"{d}:{n}" if n else str(d) for d, n in parsed],
        },
        text_emb=cat("text_emb"),
        image_emb=np.concatenate([ds.image_emb for ds, _ in parts]),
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
