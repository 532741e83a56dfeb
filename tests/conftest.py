"""Shared fixtures: a tiny dataset written by the real datagen (planner runs included)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

torch.set_num_threads(2)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset of 3 scenes x 3 starts made by the real datagen (planner runs included)."""
    from langcost.data.datagen import generate_dataset

    out = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(out, envs=3, starts=3, seed=123, px=32, progress=False, min_hard=0)
    return out
