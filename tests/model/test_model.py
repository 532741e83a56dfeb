"""The language-cost model: shapes, loss masking, a tiny training run, checkpoints, encoders, batched inference."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from langcost.config import Algorithm1Config
from langcost.config.model import ABLATIONS, ModelConfig, TrainConfig
from langcost.encoders import CachedEncoder, ClipEncoder, make_encoder
from langcost.model.checkpoint import load_checkpoint, save_checkpoint
from langcost.model.data import load_dataset, make_batch
from langcost.model.train import losses, train
from langcost.model.unet import LanguageCostModel

TINY = dict(px=32, base_channels=4, depth=3, text_dim=8, embed_channels=8)


def _inputs(b: int = 2, px: int = 32, text_dim: int = 8) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    return (
        torch.rand(b, 3, px, px, generator=g),
        torch.rand(b, 1, px, px, generator=g),
        torch.rand(b, text_dim, generator=g),
    )


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_output_shapes_for_every_variant(ablation: str) -> None:
    m = LanguageCostModel(ModelConfig(**TINY, ablation=ablation))
    with torch.no_grad():
        cost, logits = m(*_inputs())
    assert cost.shape == (2, 2, 32, 32) and logits.shape == (2, 1, 32, 32)
    assert float(cost.min()) >= 0 and float(cost.max()) <= 1


@pytest.mark.parametrize("trunk", ["pair", "shared"])
def test_a_shared_trunk_draws_both_maps_for_half_the_work(trunk: str, tmp_path: Path) -> None:
    from torch.utils.flop_counter import FlopCounterMode

    torch.manual_seed(0)
    m = LanguageCostModel(ModelConfig(**TINY, trunk=trunk)).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        cost, logits = m(*_inputs())
    assert cost.shape == (2, 2, 32, 32) and logits.shape == (2, 1, 32, 32)
    pair = LanguageCostModel(ModelConfig(**TINY)).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as pair_counter:
        pair(*_inputs())
    share = counter.get_total_flops() / pair_counter.get_total_flops()
    assert share == pytest.approx(1.0 if trunk == "pair" else 0.5, abs=0.02)
    path = save_checkpoint(tmp_path / "m.pt", m, {"encoder_id": "test"})
    back, _ = load_checkpoint(path)
    assert back.cfg.trunk == trunk
    with torch.no_grad():
        torch.testing.assert_close(back(*_inputs())[1], logits, atol=2e-2, rtol=0)  # float16 storage


def test_no_language_ignores_the_text_and_full_model_does_not() -> None:
    im, st, tx = _inputs()
    for ablation, same in (("no-language", True), ("none", False)):
        torch.manual_seed(0)
        m = LanguageCostModel(ModelConfig(**TINY, ablation=ablation)).eval()
        with torch.no_grad():
            a = m(im, st, tx)[0]
            b = m(im, st, torch.rand_like(tx) * 10)[0]
        assert torch.equal(a, b) == same


def test_clip_image_embedding_is_used() -> None:
    m = LanguageCostModel(ModelConfig(**{**TINY, "image_dim": 8})).eval()
    im, st, tx = _inputs()
    with torch.no_grad():
        assert not torch.equal(m(im, st, tx, torch.zeros(2, 8))[0], m(im, st, tx, torch.ones(2, 8) * 10)[0])


def _batch(everywhere: bool) -> dict[str, torch.Tensor]:
    im, st, tx = _inputs()
    mask = torch.zeros(2, 32, 32)
    mask[:, 10:12, :] = 1
    return {
        "image": im,
        "state": st,
        "text": tx,
        "vision": None,
        "cost": torch.rand(2, 32, 32),
        "mask": mask,
        "velocity": torch.ones(2),
        "everywhere": torch.tensor([everywhere, everywhere]),
    }


def test_demo_cost_loss_sees_only_trajectory_pixels_and_cmap_sees_all() -> None:
    m = LanguageCostModel(ModelConfig(**TINY)).eval()
    for everywhere in (False, True):
        b = _batch(everywhere)
        with torch.no_grad():
            base = float(losses(m, b, 3.0)["pos"])
        off = b["mask"] == 0
        b["cost"] = torch.where(off, 1 - b["cost"], b["cost"])  # change the target off the path only
        with torch.no_grad():
            changed = float(losses(m, b, 3.0)["pos"])
        assert (abs(changed - base) > 1e-4) == everywhere


def test_no_mask_ablation_has_no_mask_loss() -> None:
    m = LanguageCostModel(ModelConfig(**TINY, ablation="no-mask"))
    with torch.no_grad():
        assert float(losses(m, _batch(False), 3.0)["mask"]) == 0.0


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    m = LanguageCostModel(ModelConfig(**TINY)).eval()
    p = save_checkpoint(
        tmp_path / "m.pt", m, {"encoder_id": "x", "data_fingerprint": "abc", "val_metrics": {"mask_iou": 0.5}}
    )
    m2, blob = load_checkpoint(p)
    assert blob["meta"]["data_fingerprint"] == "abc" and m2.cfg == m.cfg
    inp = _inputs()
    a, b = m(*inp), m2(*inp)
    assert torch.allclose(a[0], b[0], atol=2e-2) and torch.allclose(a[1], b[1], atol=5e-2)  # weights stored as float16
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(Exception):  # noqa: B017 - torch raises its own unpickling error types
        load_checkpoint(tmp_path / "bad.pt")


def test_datagen_writes_consistent_samples(tiny_dataset: Path) -> None:
    z = np.load(tiny_dataset / "dataset.npz")
    recs = json.loads((tiny_dataset / "samples.json").read_text())
    assert len(recs) == len(z["cost"]) == len(z["mask"]) == len(z["robot_xy"])
    types = {r["type"] for r in recs}
    assert {"faster", "slower", "stay_away"} <= types and types & {"above", "below", "left_of", "right_of"}
    for r, m, cost_everywhere in zip(recs, z["mask"], z["cost_everywhere"], strict=True):
        assert {"template_id", "expression_id", "text", "split"} <= set(r)
        assert bool(cost_everywhere) == (r["source"] == "cmap")
        assert (m.min() == 1) == (r["source"] == "cmap")  # D_cmap masks are all ones; demo masks are paths
    assert (tiny_dataset / "sheet.png").stat().st_size > 1000
    assert json.loads((tiny_dataset / "summary.json").read_text())["fingerprint"]


@pytest.mark.slow
def test_tiny_training_run_lowers_the_loss(tiny_dataset: Path, tmp_path: Path) -> None:
    meta = train(
        tiny_dataset,
        tmp_path / "m.pt",
        ModelConfig(px=32, base_channels=4, depth=3),
        TrainConfig(epochs=4, batch_size=8, lr=3e-3, threads=1),
        progress=False,
    )
    first, last = meta["history"][0]["train"]["loss"], meta["history"][-1]["train"]["loss"]
    assert last < first
    assert meta["encoder_id"].startswith("minilm") and meta["data_fingerprint"]
    assert meta["path_mask_offset_px"] == 0.0  # trained on masks that lie on their paths: read as they are
    # resuming a finished run trains no further and keeps the history
    meta2 = train(
        tiny_dataset,
        tmp_path / "m.pt",
        ModelConfig(px=32, base_channels=4, depth=3),
        TrainConfig(epochs=4, batch_size=8, lr=3e-3, threads=1),
        resume=True,
        progress=False,
    )
    assert len(meta2["history"]) == 4


def test_minilm_encoder_is_offline_normalised_and_cached(tmp_path: Path) -> None:
    enc = make_encoder("minilm", cache=tmp_path / "cache.npz")
    e = enc.encode_text(["go to the left of the bleach", "go faster", "go to the left of the bleach"])
    assert e.shape == (3, 384)
    assert np.allclose(np.linalg.norm(e, axis=1), 1, atol=1e-4)
    assert np.allclose(e[0], e[2])
    enc.save()
    again = CachedEncoder(enc.inner, tmp_path / "cache.npz")
    assert len(again._cache) == 2


def test_clip_encoder_loads_a_local_checkpoint(tmp_path: Path) -> None:
    import open_clip

    cfg = {
        "embed_dim": 32,
        "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 16, "head_width": 16},
        "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
    }
    (tmp_path / "lc-test-clip.json").write_text(json.dumps(cfg))
    open_clip.add_model_config(tmp_path)
    torch.manual_seed(0)
    ref = open_clip.create_model("lc-test-clip")
    torch.save(ref.state_dict(), tmp_path / "clip.pt")
    enc = CachedEncoder(ClipEncoder("lc-test-clip", str(tmp_path / "clip.pt")))
    assert enc.text_dim == enc.image_dim == 32
    t = enc.encode_text(["go left", "go right"])
    i = enc.encode_image(np.zeros((2, 64, 64, 3), np.uint8))
    assert t.shape == (2, 32) and i.shape == (2, 32)
    # the weights really came from the file: same text embedding as the reference model
    with torch.no_grad():
        r = ref.encode_text(open_clip.get_tokenizer("lc-test-clip")(["go left"]))
    assert np.allclose(t[0], (r / r.norm()).numpy()[0], atol=1e-5)


def test_dataset_batches_have_documented_shapes(tiny_dataset: Path) -> None:
    ds = load_dataset(tiny_dataset, make_encoder("minilm"))
    b = make_batch(ds, np.arange(4))
    assert b["image"].shape == (4, 3, 32, 32) and b["state"].shape == (4, 1, 32, 32)
    assert b["text"].shape == (4, 384) and b["cost"].shape == (4, 32, 32)


def test_goal_as_language_tasks_are_demos_from_starts_and_constraints(tiny_dataset: Path, tmp_path: Path) -> None:
    """Samples from a stalled position are training data only: no goal-as-language task starts there."""
    import shutil

    from langcost.evaluation.language_eval import load_tasks

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    recs = json.loads((data / "samples.json").read_text())
    demo = next(r for r in recs if r["source"] == "demo")
    recs.append({**demo, "source": "stuck", "length": None, "goal": [0.1, 0.1]})
    (data / "samples.json").write_text(json.dumps(recs))
    tasks, _ = load_tasks(data, "all", "solvable")
    assert len(tasks) == sum(r["source"] in ("demo", "cmap") for r in recs)
    for t in tasks:
        assert (t.type in ("faster", "slower", "stay_away")) == bool(np.isnan(t.goal[0]))


def test_goal_mask_reading_cuts_blends_and_leaves_constraints_whole() -> None:
    """Under mask_low a state is ruled out, over mask_high it keeps C, in between C blends to the off cost."""
    from langcost.model.inference import MaskReading, Prediction

    prob = np.full((8, 8), 0.1, np.float32)
    prob[2:6, 3] = 0.9  # the confident path
    prob[2:6, 4] = 0.6  # a band the literal 0.5 cut keeps
    cost = np.full((8, 8), 0.2, np.float32)
    vel = np.ones((8, 8), np.float32)
    literal = Prediction(cost, vel, prob, "goal").language_cost("a", "go left", 8)
    assert literal.mask[2:6, 3:5].all() and literal.mask.sum() == 8
    assert np.allclose(literal.masked_cost(Algorithm1Config())[2:6, 3:5], 0.2)
    tight = Prediction(cost, vel, prob, "goal", MaskReading(0.8, 0.8)).language_cost("b", "go left", 8)
    assert tight.mask[2:6, 3].all() and tight.mask.sum() == 4
    soft = Prediction(cost, vel, prob, "goal", MaskReading(0.5, 0.9)).language_cost("c", "go left", 8)
    mc = soft.masked_cost(Algorithm1Config())
    assert np.allclose(mc[2:6, 3], 0.2) and np.allclose(mc[2:6, 4], 0.2 * 0.25 + 0.75) and np.allclose(mc[0], 1.0)
    const = Prediction(cost, vel, prob, "constraint", MaskReading(0.8, 0.8)).language_cost("d", "slower", 8)
    assert const.mask.all() and np.allclose(const.position, 0.2)


def test_predictor_takes_the_reading_its_checkpoint_carries(tmp_path: Path) -> None:
    from langcost.model.inference import CostPredictor, MaskReading

    model = LanguageCostModel(ModelConfig(px=32, base_channels=4, depth=2))
    plain = save_checkpoint(tmp_path / "plain.pt", model, {"encoder_id": "minilm:all-MiniLM-L6-v2"})
    read = save_checkpoint(
        tmp_path / "read.pt", model, {"encoder_id": "minilm:all-MiniLM-L6-v2", "mask_reading": [0.3, 0.9]}
    )
    assert CostPredictor(plain).reading == MaskReading(0.5, 0.5)
    p = CostPredictor(read)
    assert p.reading == MaskReading(0.3, 0.9)
    out = p.predict(
        "go to the left of the bleach", np.zeros((2, 32, 32, 3), np.uint8), np.array([[0.1, 0.1], [0.2, 0.3]])
    )
    assert all(o.reading == p.reading for o in out)


@pytest.mark.parametrize("kind", ["goal", "constraint"])
def test_goal_maps_of_a_checkpoint_trained_on_offset_masks_are_moved_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str
) -> None:
    from langcost.model import inference
    from langcost.model.inference import CostPredictor, shift_map

    monkeypatch.setattr(inference, "classify_mask", lambda mask, cfg: kind)  # an untrained mask decides nothing

    m = np.zeros((16, 16), np.float32)
    m[8, 8] = 1.0
    moved = shift_map(m, -0.5)
    rows, cols = np.mgrid[0:16, 0:16]
    assert np.isclose((moved * rows).sum() / moved.sum(), 7.5) and np.isclose((moved * cols).sum() / moved.sum(), 7.5)

    model = LanguageCostModel(ModelConfig(px=32, base_channels=4, depth=2))
    old = CostPredictor(save_checkpoint(tmp_path / "old.pt", model, {"encoder_id": "minilm:all-MiniLM-L6-v2"}))
    new = CostPredictor(
        save_checkpoint(tmp_path / "new.pt", model, {"encoder_id": "minilm:all-MiniLM-L6-v2", "path_mask_offset_px": 0})
    )
    assert old.map_offset_px == 0.5 and new.map_offset_px == 0.0
    args = ("go to the left of the bleach", np.zeros((1, 32, 32, 3), np.uint8), np.array([[0.1, 0.1]]))
    a, b = old.predict(*args)[0], new.predict(*args)[0]
    assert a.kind == b.kind == kind
    if kind == "goal":
        np.testing.assert_allclose(a.mask, shift_map(b.mask, -0.5), atol=1e-6)
    else:  # constraint maps were never offset
        np.testing.assert_array_equal(a.mask, b.mask)


@pytest.mark.slow
def test_calibration_scores_each_reading_and_stores_the_best(tiny_dataset: Path, tmp_path: Path) -> None:
    from langcost.evaluation.calibrate import calibrate_mask_reading, store_mask_reading
    from langcost.model.inference import CostPredictor, MaskReading

    path = save_checkpoint(
        tmp_path / "m.pt",
        LanguageCostModel(ModelConfig(px=32, base_channels=4, depth=2)),
        {"encoder_id": "minilm:all-MiniLM-L6-v2"},
    )
    cands = ((0.5, 0.5), (0.3, 0.9))
    res = calibrate_mask_reading(
        CostPredictor(path), tiny_dataset, split="all", episodes=4, seed=0, candidates=cands, progress=False
    )
    assert res["episodes"] == 4 and [(r["low"], r["high"]) for r in res["readings"]] == list(cands)
    best = max(res["readings"], key=lambda r: r["success_rate"])
    assert res["best"] == [best["low"], best["high"]]
    store_mask_reading(path, [0.3, 0.9], res)
    assert CostPredictor(path).reading == MaskReading(0.3, 0.9)
    assert load_checkpoint(path)[1]["meta"]["mask_calibration"]["readings"] == res["readings"]
