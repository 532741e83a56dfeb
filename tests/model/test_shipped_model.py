"""Regression: the shipped model keeps a minimum goal-as-language success on a small fixed evaluation.

The scenes come from a seed the shipped model never trained on; the planner
runs first (as datagen does) so only solvable goals are asked for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from langcost.data.datagen import generate_dataset
from langcost.evaluation.language_eval import evaluate_goal_as_language
from langcost.language.templates import load_phrasings
from langcost.model.checkpoint import default_checkpoint, load_checkpoint
from langcost.model.inference import CostPredictor

# floors below what the shipped model scores here (the test prints it), leaving room for the planner's sampling
# and for float32 machines; a retrained model must not fall below them
MIN_SUCCESS = 0.65
# the same evaluation worded with phrasings/heldout.json (never trained or chosen on), read by the intent reader
MIN_SUCCESS_HELDOUT = 0.65
EPISODES = 40
# the Franka model on the same scenes through the Franka world (tasks where the arm fits)
MIN_SUCCESS_FRANKA = 0.7
FRANKA_EPISODES = 60


@pytest.fixture(scope="module")
def fixed_eval_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("regression") / "data"
    generate_dataset(out, envs=4, starts=3, seed=2024, px=64, progress=False, min_hard=0)
    return out


def test_shipped_checkpoint_is_small_and_self_describing() -> None:
    path = default_checkpoint()
    assert path.stat().st_size < 25 * 2**20
    _, blob = load_checkpoint(path)
    meta = blob["meta"]
    assert meta["encoder_id"].startswith("minilm")
    assert meta["data_fingerprint"] and meta["val_metrics"]


def test_the_franka_model_is_the_shipped_model_fine_tuned_for_the_arms_camera() -> None:
    path = default_checkpoint("franka")
    assert path.stat().st_size < 25 * 2**20
    _, base = load_checkpoint(default_checkpoint())
    _, arm = load_checkpoint(None, world="franka")
    assert arm["model_config"] == base["model_config"]
    assert arm["meta"]["fine_tuned_from"]["data_fingerprint"] == base["meta"]["data_fingerprint"]
    assert arm["meta"]["mask_reading"] == base["meta"]["mask_reading"]  # calibrated in 2-D, kept
    with pytest.raises(ValueError, match="no shipped model"):
        default_checkpoint("mars")


def test_the_shipped_speaker_takes_each_worlds_model_and_a_given_checkpoint_stays() -> None:
    from langcost.config import WorldConfig
    from langcost.evaluation.speakers import make_speaker

    shipped = make_speaker(None, WorldConfig())
    two_d = shipped.predictor
    assert "fine_tuned_from" not in two_d.blob["meta"]
    shipped.use_world("franka")
    assert "fine_tuned_from" in shipped.predictor.blob["meta"]
    shipped.use_world("2d")
    assert shipped.predictor is two_d
    given = make_speaker(str(default_checkpoint()), WorldConfig())
    mine = given.predictor
    given.use_world("franka")
    assert given.predictor is mine


def test_the_small_model_is_named_an_eighth_of_the_work_and_fine_tuned_for_the_arm_the_same_way() -> None:
    from torch.utils.flop_counter import FlopCounterMode

    from langcost.world.render import render_frame
    from langcost.world.scene import generate_scene

    pred = CostPredictor("small")
    assert pred.cfg.trunk == "shared" and pred.loaded_from == "shipped small.pt"
    ims = np.stack([render_frame(generate_scene(s)).rgb for s in (1, 2)])
    xy = np.array([[0.1, 0.1], [0.2, 0.3]])

    pred.predict("go to the left of the bleach", ims[:1], xy[:1])  # the text's encoding cached, as envs share it

    def flops(n: int) -> int:
        with FlopCounterMode(display=False) as c:
            pred.predict("go to the left of the bleach", ims[:n], xy[:n])
        return c.get_total_flops()

    assert (flops(2) - flops(1)) / 1e9 <= 0.12  # an env's share of a batched call
    _, base = load_checkpoint("small")
    _, arm = load_checkpoint("small", world="franka")
    assert arm["model_config"] == base["model_config"] and arm["meta"]["mask_reading"] == base["meta"]["mask_reading"]
    assert arm["meta"]["fine_tuned_from"]["data_fingerprint"] == base["meta"]["data_fingerprint"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["default", "small"])
def test_shipped_model_goal_as_language_success(fixed_eval_data: Path, name: str) -> None:
    res = evaluate_goal_as_language(
        CostPredictor(name),
        fixed_eval_data,
        split="all",
        suite="solvable",
        seed=0,
        max_episodes=EPISODES,
        progress=False,
    )
    assert res["episodes"] == EPISODES
    print(f"shipped model {name}, training phrasings: {res['success_rate']:.1%} of {EPISODES}")
    assert res["success_rate"] >= MIN_SUCCESS, res["by_type"]


@pytest.mark.slow
def test_shipped_model_goal_as_language_success_with_heldout_wording(fixed_eval_data: Path) -> None:
    res = evaluate_goal_as_language(
        CostPredictor(),
        fixed_eval_data,
        split="all",
        suite="solvable",
        seed=0,
        max_episodes=EPISODES,
        phrasings=load_phrasings("heldout"),
        progress=False,
    )
    assert res["episodes"] == EPISODES
    print(f"shipped model, held-out phrasings: {res['success_rate']:.1%} of {EPISODES}")
    assert res["success_rate"] >= MIN_SUCCESS_HELDOUT, res["by_type"]


@pytest.mark.slow
@pytest.mark.franka
@pytest.mark.parametrize("name", ["default", "small"])
def test_shipped_franka_model_goal_as_language_success(fixed_eval_data: Path, name: str) -> None:
    res = evaluate_goal_as_language(
        CostPredictor(name, world="franka"),
        fixed_eval_data,
        split="all",
        suite="solvable",
        seed=0,
        max_episodes=FRANKA_EPISODES,
        progress=False,
        world_kind="franka",
    )
    # at least 20 episodes counted (tasks the arm does not fit are dropped): one episode moves the rate 5 points
    assert res["episodes"] >= 20 and res["entered_object_rate"] == 0.0, res["episodes"]
    print(f"shipped Franka model {name}: {res['success_rate']:.1%} of {res['episodes']}")
    assert res["success_rate"] >= MIN_SUCCESS_FRANKA, res["by_type"]


def test_behind_is_drawn_as_the_edge_the_robot_means_where_the_object_is_seen() -> None:
    from langcost.perception.objects import objects_seen
    from langcost.world.render import render_frame
    from langcost.world.scene import generate_scene

    scene = generate_scene(3)
    frame = render_frame(scene)
    seen = objects_seen(frame.rgb, frame.height, scene.config.size_m)
    obj = scene.objects[0]
    robot = np.array([[max(0.02, obj.x - 0.15), obj.y]])  # to the object's left: behind it is its right edge
    p = CostPredictor()
    behind = p.predict(f"go behind the {obj.key}", frame.rgb[None], robot, object_xy=[seen])[0]
    right = p.predict(f"go to the right of the {obj.key}", frame.rgb[None], robot, object_xy=[seen])[0]
    assert np.array_equal(behind.position, right.position) and np.array_equal(behind.mask, right.mask)
    unresolved = p.predict(f"go behind the {obj.key}", frame.rgb[None], robot)[0]
    assert not np.array_equal(unresolved.position, right.position)  # without positions the network reads "behind"
