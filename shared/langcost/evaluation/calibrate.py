"""``langcost calibrate``: choose how a checkpoint's goal masks are read, on the validation split.

The mask network is trained with path pixels weighted up, so its probabilities are not calibrated and
the best cut differs from model to model. This runs goal-as-language on a seeded set of the split's
goal directives (the constraint types do not read the mask) once per candidate reading, from one set
of predictions, and keeps the best; ``write`` stores it in the checkpoint's meta as ``mask_reading``,
which :class:`~langcost.model.inference.CostPredictor` then uses.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from langcost.config import WorldConfig
from langcost.evaluation.language_eval import load_tasks, predict_tasks, sample_tasks
from langcost.language.templates import load_phrasings
from langcost.model.checkpoint import update_meta
from langcost.model.inference import CostPredictor
from langcost.perception.scene_camera import SceneCamera
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.world.scene import CONSTRAINT_TYPES

# (low, high): the literal cut, tighter cuts, and blends from a wide band to a confident core
CANDIDATES: tuple[tuple[float, float], ...] = ((0.5, 0.5), (0.7, 0.7), (0.8, 0.8), (0.5, 0.9), (0.3, 0.9))


def calibrate_mask_reading(
    predictor: CostPredictor,
    data_dir: str | Path,
    split: str = "val",
    episodes: int = 800,
    seed: int = 0,
    candidates: tuple[tuple[float, float], ...] = CANDIDATES,
    world: WorldConfig | None = None,
    progress: bool = True,
) -> dict:
    """Success of each candidate reading on the same episodes; ``best`` is the highest (ties: the earlier)."""
    from tqdm import tqdm

    t0 = time.time()
    wcfg = world or WorldConfig()
    tasks, _ = load_tasks(Path(data_dir), split, "solvable")
    tasks = [t for t in tasks if t.type not in CONSTRAINT_TYPES]
    if not tasks:
        raise ValueError(f"{data_dir}: no goal-directive tasks in the {split} split")
    tasks = sample_tasks(tasks, episodes, load_phrasings(), np.random.default_rng(seed))
    camera = SceneCamera("2d", wcfg)
    preds, _ = predict_tasks(predictor, tasks, camera, wcfg, progress)
    kept = [(t, p) for t, p in zip(tasks, preds, strict=True) if p is not None]  # a refused text has no mask to read
    tasks, preds = [t for t, _ in kept], [p for _, p in kept]
    rows = []
    for low, high in tqdm(candidates, desc="readings", unit="reading", disable=not progress):
        reading = dataclasses.replace(predictor.reading, low=low, high=high)
        specs = [
            EpisodeSpec(
                t.scene,
                t.start,
                t.goal,
                None,
                [dataclasses.replace(p, reading=reading).language_cost(f"cal-{i}", t.text, wcfg.image_px)],
            )
            for i, (t, p) in enumerate(zip(tasks, preds, strict=True))
        ]
        results = run_episodes(specs, wcfg)
        rows.append({"low": low, "high": high, "success_rate": float(np.mean([r.success for r in results]))})
    best = max(rows, key=lambda r: r["success_rate"])
    return {
        "split": split,
        "episodes": len(tasks),
        "seed": seed,
        "readings": rows,
        "best": [best["low"], best["high"]],
        "seconds": time.time() - t0,
    }


def store_mask_reading(checkpoint: str | Path, reading: list[float], calibration: dict) -> None:
    """Write ``mask_reading`` (and the table it was chosen from) into a checkpoint's meta, in place."""
    update_meta(
        checkpoint,
        mask_reading=[float(reading[0]), float(reading[1])],
        mask_calibration={k: v for k, v in calibration.items() if k != "best"},
    )
