"""The Franka camera's fine-tuning set (``langcost datagen --world franka``) and fine-tuning (``train --init``)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from langcost.config import WorldConfig
from langcost.config.model import ModelConfig, TrainConfig
from langcost.data.arm_datagen import generate_arm_dataset
from langcost.encoders import make_encoder
from langcost.franka.fit import ArmFit
from langcost.model.checkpoint import default_checkpoint, load_checkpoint, save_checkpoint
from langcost.model.data import load_dataset, load_mixture, parse_source
from langcost.model.train import train
from langcost.model.unet import LanguageCostModel
from langcost.perception.scene_camera import SceneCamera
from langcost.rollout.planner_sweep import split_of_scenes
from langcost.world.render import PixelMap
from langcost.world.scene import Scene


@pytest.fixture(scope="module")
def arm_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("arm") / "data"
    generate_arm_dataset(out, envs=2, starts=4, seed=2024, demos_per_position=2, contact=2, progress=False)
    return out


def _load(d: Path) -> tuple[dict, list[dict], list[Scene]]:
    z = dict(np.load(d / "dataset.npz"))
    records = json.loads((d / "samples.json").read_text())
    scenes = [Scene.from_dict(s) for s in json.loads((d / "planner" / "scenes.json").read_text())]
    return z, records, scenes


def test_arm_demos_lead_to_goals_where_the_hand_fits(arm_data: Path) -> None:
    z, records, scenes = _load(arm_data)
    fit = ArmFit()
    pm = PixelMap(0.5, z["cost"].shape[1])
    routes = [i for i, r in enumerate(records) if r["source"] in ("route", "stuck")]
    assert routes and any(records[i]["source"] == "stuck" for i in routes)
    for i in routes:
        r, sc = records[i], scenes[records[i]["scene_index"]]
        robot, goal = tuple(z["robot_xy"][i].tolist()), tuple(r["goal"])
        assert fit.fits(sc, robot) and fit.fits(sc, goal), r
        assert np.hypot(goal[0] - robot[0], goal[1] - robot[1]) >= 0.02
        (gc, gr), (rc, rr) = pm.to_pixel(np.array([goal, robot])).astype(int)
        assert z["mask"][i][gr, gc] == 1 and z["mask"][i][rr, rc] == 1  # the path runs from the robot to the goal
        assert z["cost"][i][gr, gc] < z["cost"][i][rr, rc]  # and its cost falls along it
        assert not z["cost_everywhere"][i]
    cmap = [i for i, r in enumerate(records) if r["source"] == "cmap"]
    assert cmap and all(z["mask"][i].all() and z["cost_everywhere"][i] for i in cmap)


def test_arm_images_are_the_franka_cameras_and_the_split_the_planner_evaluations(arm_data: Path) -> None:
    z, records, scenes = _load(arm_data)
    camera = SceneCamera("franka", WorldConfig())
    try:
        for k, sc in enumerate(scenes):
            want = cv2.resize(camera.rgb(sc), z["images"].shape[1:3], interpolation=cv2.INTER_AREA)
            assert np.array_equal(z["images"][k], want)
    finally:
        camera.close()
    split = split_of_scenes(len(scenes), 2024)
    assert all(r["split"] == split[r["scene_index"]] for r in records)


def test_fine_tuning_starts_from_the_checkpoint_and_keeps_its_whitening_and_reading(
    arm_data: Path, tmp_path: Path
) -> None:
    start, start_blob = load_checkpoint(default_checkpoint())
    meta = train(
        arm_data,
        tmp_path / "ft.pt",
        train_cfg=TrainConfig(epochs=1, batch_size=8, lr=1e-4, threads=1, precision="fp32"),
        init=default_checkpoint(),
        progress=False,
        limit_samples=16,
    )
    tuned, blob = load_checkpoint(tmp_path / "ft.pt")
    # compared as configs: a checkpoint written before a field existed lacks its key and reads as its default
    assert ModelConfig(**blob["model_config"]) == ModelConfig(**start_blob["model_config"])
    assert meta["fine_tuned_from"]["data_fingerprint"] == start_blob["meta"]["data_fingerprint"]
    assert meta["mask_reading"] == start_blob["meta"]["mask_reading"]
    assert torch.equal(tuned.text_whiten, start.text_whiten) and torch.equal(tuned.text_mean, start.text_mean)
    changed = [
        k for k, v in tuned.state_dict().items() if v.is_floating_point() and not torch.equal(v, start.state_dict()[k])
    ]
    assert changed  # it trained


def test_fine_tuning_refuses_a_checkpoint_made_for_other_maps(arm_data: Path, tmp_path: Path) -> None:
    small = save_checkpoint(
        tmp_path / "small.pt", LanguageCostModel(ModelConfig(px=32)), {"encoder_id": "minilm:all-MiniLM-L6-v2"}
    )
    with pytest.raises(ValueError, match="32-px model"):
        train(arm_data, tmp_path / "ft.pt", train_cfg=TrainConfig(epochs=1), init=small, progress=False)


def test_a_mixture_draws_each_sources_count_and_keeps_each_samples_scene(arm_data: Path, tiny_dataset: Path) -> None:
    enc = make_encoder("minilm")
    one = load_dataset(arm_data, enc)
    mix = load_mixture([f"{arm_data}:3", str(arm_data)], enc, seed=0)
    train, val = one.indices("train"), one.indices("val")
    assert len(mix.indices("train")) == 3 + len(train)
    assert len(mix.images) == 2 * len(one.images)
    kept = np.sort(np.concatenate([train, val]))  # all of a source without a count: its train and val samples
    assert np.array_equal(mix.scene_index[-len(kept) :], one.scene_index[kept] + len(one.images))
    assert np.array_equal(mix.cost[-len(kept) :], one.cost[kept])
    assert mix.summary["sources"] == [f"{arm_data}:3", str(arm_data)]
    assert parse_source(f"{arm_data}:3") == (arm_data, 3) and parse_source(arm_data) == (arm_data, 0)
    with pytest.raises(ValueError, match="map sizes"):
        load_mixture([f"{arm_data}:3", f"{tiny_dataset}:3"], enc)
