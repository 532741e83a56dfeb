"""The corrections evaluation end to end: constructed hard episodes, the JSON it returns, the report."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from langcost.config import WorldConfig
from langcost.evaluation import correction_runs as runs
from langcost.evaluation import generalisation, speakers
from langcost.evaluation.corrections import run_corrections_mode
from langcost.language.templates import load_phrasings
from langcost.rollout.corrector import Corrector
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec
from langcost.world.scene import PlacedObject, Scene


@pytest.fixture(autouse=True)
def one_thread():
    """The planner's small batches run faster on one thread than fighting over two."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def hard_scene() -> Scene:
    """A long box in the middle and a can in a corner; starts pressed against the box's long sides."""
    objs = [PlacedObject("cheezit", 0.25, 0.25, 0), PlacedObject("spam", 0.08, 0.42, 0)]
    return Scene(seed=7, objects=objs, starts=[(0.25, 0.205), (0.25, 0.295), (0.27, 0.205)], config=WorldConfig())


def hard_tasks() -> list[runs.CorrectionTask]:
    sc = hard_scene()
    goals = {g.type: g for g in sc.edge_goals() if g.object == "cheezit"}
    above, below = goals["above"], goals["below"]
    pairs = [(sc.starts[0], above), (sc.starts[1], below), (sc.starts[2], above)]
    return [
        runs.CorrectionTask(i, sc, 0, st, (g.x, g.y), g.type, g.object, False, 200) for i, (st, g) in enumerate(pairs)
    ]


def write_dataset(root: Path, tasks: list[runs.CorrectionTask] | None = None) -> Path:
    """The files the evaluation reads, for the constructed episodes (all recorded as planner failures)."""
    (root / "planner").mkdir(parents=True)
    tasks = tasks or hard_tasks()
    sc = tasks[0].scene
    (root / "planner" / "scenes.json").write_text(json.dumps([sc.to_dict()]))
    (root / "planner" / "split.json").write_text(json.dumps({"0": "test"}))
    rows = [
        {
            "episode": t.index,
            "scene_index": 0,
            "start_index": 0,
            "type": t.type,
            "object": t.object,
            "goal": list(t.goal),
            "start": list(t.start),
            "success": False,
            "steps": 200,
            "split": "test",
        }
        for t in tasks
    ]
    (root / "planner" / "episodes.json").write_text(json.dumps(rows))
    (root / "samples.json").write_text("[]")
    return root


def run_mode(data: Path, mode: str, model: str | None = None, **kw: object) -> dict:
    """One experiment as ``langcost eval --mode MODE`` runs it."""
    args = {"split": "test", "suite": "hard", "model": model, "seed": 0, "rows": True, "progress": False, **kw}
    return run_corrections_mode(mode, str(data), **args)  # type: ignore[arg-type]


def test_the_correction_tables_refuse_a_solvable_suite_instead_of_changing_it(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "d")
    with pytest.raises(ValueError, match="--suite solvable"):
        run_mode(data, "single-correction", model="oracle", suite="solvable")


def test_oracle_corrections_get_the_robot_round_the_box() -> None:
    """The planner alone stalls behind the box; the corrector with ground-truth maps gets it home."""
    tasks = hard_tasks()
    speaker = speakers.OracleSpeaker(WorldConfig())
    alone = runs.run_corrections(tasks, speaker, load_phrasings(), 0, progress=False)
    helped = runs.run_corrections(tasks, speaker, load_phrasings(), 2, progress=False)
    r = WorldConfig().success_radius_m
    assert not any(e.success_with(0, r) for e in alone)
    assert all(e.user.said for e in helped)
    assert sum(e.success_with(2, r) for e in helped) >= 2
    for e in helped:
        assert e.result.steps <= e.user.budget or not e.success_with(2, r)
        assert [s.kind for s in e.spoken] == ["goal"] * len(e.spoken)


def test_two_corrections_cli_with_the_shipped_model(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "d")
    res = run_mode(data, "two-corrections", max_episodes=2)
    for key in (
        "episodes",
        "success_rate",
        "table1",
        "budget",
        "seed",
        "model",
        "model_path",
        "corrector",
        "rows",
        "seconds",
    ):
        assert key in res
    assert res["episodes"] == 2 and res["seed"] == 0
    t1 = res["table1"]
    assert set(t1) >= {"planner", "planner_rerun", "single_correction", "two_corrections"}
    assert t1["planner"]["hard"] == 0.0 and t1["planner"]["solvable_plus_hard"] == 0.0
    for row in ("single_correction", "two_corrections"):
        assert set(t1[row]) >= {"hard", "solvable_plus_hard"}
        assert 0.0 <= t1[row]["hard"] <= 1.0
    assert t1["single_correction"]["hard"] <= t1["two_corrections"]["hard"]
    assert res["budget"]["base_steps"] == 200 and res["budget"]["extra_steps_per_correction"] == 150
    said = [c for r in res["rows"] for c in r["corrections"]]
    assert said and all(c["predicted_kind"] in ("goal", "constraint") and c["text"] for c in said)
    assert all(r["budget"] >= 200 for r in res["rows"])
    json.dumps(res)  # the result is plain JSON


def test_single_correction_cli_drops_rows_unless_asked(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "d")
    res = run_mode(data, "single-correction", model="oracle", rows=False, phrasings="unseen")
    assert "rows" not in res and res["phrasings"] == "unseen" and res["model"] == "oracle"
    assert "two_corrections" not in res["table1"] and "single_correction" in res["table1"]
    assert res["corrections_said"] and set(res["corrections_said"]) <= {"0", "1"}


def test_composition_cli(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "d")
    res = run_mode(data, "composition", model="oracle", max_episodes=2)
    assert res["episodes"] == 2
    for key in (
        "success_rate",
        "sequence_success_rate",
        "constraint_effect_rate",
        "by_constraint",
        "definition",
        "budget",
    ):
        assert key in res
    for r in res["rows"]:
        assert len(r["said"]) >= 1 and r["constraint"] in ("slower", "stay_away")
        assert r["success"] == (r["sequence_success"] and r["constraint_effect"])
        assert (r["cause"] is None) == r["success"]
    assert sum(res["failures_by_cause"].values()) == sum(not r["success"] for r in res["rows"])


def test_a_failed_composition_is_put_down_to_its_first_cause() -> None:
    from langcost.evaluation.composition import failure_cause

    ok = {"success": True}
    base = {"success": False, "sequence_success": False, "sequence_success_without_constraint": True}
    assert failure_cause(ok) is None
    assert failure_cause({**base, "reached": [12, None]}) == "directive 2 never reached (constraint in the way)"
    assert failure_cause({**base, "reached": [40, 30]}) == "directives out of order (constraint in the way)"
    assert failure_cause({**base, "reached": [10, 30], "sequence_success_without_constraint": False}) == (
        "task goal not reached after the directives (fails without the constraint too)"
    )
    effect = {"success": False, "sequence_success": True, "constraint": "stay_away", "approach_without_m": 0.12}
    assert failure_cause(effect) == "stay_away: the route never came near the object"
    assert failure_cause({**effect, "approach_without_m": 0.01}) == "stay_away: no measurable effect"


def test_stay_away_is_asked_about_an_object_the_route_passes() -> None:
    from langcost.evaluation.composition import object_on_the_way

    objs = [PlacedObject("bleach", 0.25, 0.25, 0), PlacedObject("mustard", 0.25, 0.40, 0)]
    sc = Scene(seed=1, objects=objs, starts=[(0.1, 0.1)], config=WorldConfig())
    near = [(0.1, 0.1), (0.1, 0.38), (0.4, 0.38)]  # the last leg runs right past the mustard
    far = [(0.1, 0.1), (0.4, 0.1), (0.4, 0.2)]  # keeps 15 cm and more below it
    assert object_on_the_way(sc, near, around="bleach") == "mustard"
    assert object_on_the_way(sc, far, around="bleach") is None
    assert object_on_the_way(sc, near, around="mustard") is None  # every leg keeps 9.7 cm or more off the bleach
    assert object_on_the_way(sc, [(0.1, 0.25), (0.18, 0.25)], around="mustard") == "bleach"  # 2 cm short of it


def test_route_lengths_go_round_the_object_and_no_route_ends_opposite_its_goal(tmp_path: Path) -> None:
    from langcost.evaluation.composition import RouteLengths, route_tasks

    sc = hard_scene()
    around = RouteLengths(sc)
    edges = {g.type: g for g in sc.edge_goals() if g.object == "cheezit"}
    above, below = edges["above"], edges["below"]
    straight = math.dist((above.x, above.y), (below.x, below.y))
    assert around.between(above, (below.x, below.y)) > straight + 0.05  # round the 16 cm-wide box, not through it
    assert around.between(above, (above.x, above.y)) < 0.01

    opposite = {"above": "below", "below": "above", "left_of": "right_of", "right_of": "left_of"}
    tasks = route_tasks(write_dataset(tmp_path / "d"), split="all", seed=0)
    assert tasks
    for t in tasks:
        assert opposite[t.directives[-1].type] != t.goal.type, (t.directives, t.goal)


def test_the_former_rules_draw_the_same_tasks_and_only_reorder_them(tmp_path: Path) -> None:
    """The report's before/after per cause compares the same routes: only the order of the two directives moves."""
    from langcost.evaluation.composition import FORMER_RULES, route_tasks

    data = write_dataset(tmp_path / "d")
    now, former = route_tasks(data, split="all", seed=0), route_tasks(data, split="all", seed=0, rules=FORMER_RULES)
    assert len(now) == len(former) > 0

    def straight(start: tuple[float, float], stops: list) -> float:
        pts = [start, *[(g.x, g.y) for g in stops]]
        return sum(math.dist(p, q) for p, q in zip(pts[:-1], pts[1:], strict=True))

    for a, b in zip(now, former, strict=True):
        same = ("scene_index", "start", "goal", "constraint", "avoid")
        assert [getattr(a, k) for k in same] == [getattr(b, k) for k in same]
        assert {(g.x, g.y) for g in a.directives} == {(g.x, g.y) for g in b.directives}
        ab, ba = [*b.directives, b.goal], [*b.directives[::-1], b.goal]
        assert straight(b.start, ab) <= straight(b.start, ba) + 1e-12  # the former rule: shorter straight legs


def test_the_report_counts_each_cause_before_and_after() -> None:
    from langcost.evaluation.report_render import causes_before_after

    former = {
        "episodes": 10,
        "success_rate": 0.5,
        "failures_by_cause": {"task goal not reached after the directives": 4, "x": 1},
        "rules": {"what": "old"},
    }
    now = {"episodes": 10, "success_rate": 0.8, "failures_by_cause": {"x": 2}, "rules": {"what": "new"}}
    text = causes_before_after(former, now)
    assert "| task goal not reached after the directives | 4 | 0 |" in text
    assert "| x | 1 | 2 |" in text and "| **succeeded** | 50% | 80% |" in text and "(old)" in text and "(new)" in text


def test_background_object_stays_off_the_route() -> None:
    tasks, skipped = generalisation.cluttered_tasks(hard_tasks(), seed=0)
    assert len(tasks) + skipped == 3 and tasks
    for t in tasks:
        assert len(t.scene.objects) == 3
        assert (
            not t.scene.in_collision(*t.start, margin=0.02)
            or t.scene.objects[2].contains(*t.start, 0.02).item() is False
        )
        assert not t.scene.objects[2].contains(*t.goal, 0.02).item()


def test_unseen_object_tasks_put_a_new_object_in_the_scene_and_the_goal_beside_it() -> None:
    from langcost.geometry import footprint_distances

    tasks, skipped = generalisation.unseen_object_tasks(hard_tasks(), seed=0)
    assert len(tasks) + skipped == 3 and tasks
    for t in tasks:
        assert t.object in ("mug", "banana") and t.object in {o.key for o in t.scene.objects}
        gap = float(footprint_distances(t.scene.object(t.object), np.array([t.goal]))[0])
        assert gap < 0.02 and not t.scene.in_collision(*t.goal).item()


def test_the_shipped_model_grounds_or_refuses_an_unseen_object_and_never_drives_to_another() -> None:
    res = generalisation.evaluate_unseen_objects(
        speakers.make_speaker(None, WorldConfig()), hard_tasks(), runs.RunSettings(progress=False)
    )
    assert res["episodes"] >= 1 and res["other_object"] == 0
    assert res["refused"] + res["successes"] <= res["episodes"]
    assert all("does not know" in why for why in res["refusal_reasons"])
    json.dumps(res)


@pytest.mark.franka
def test_single_correction_in_the_franka_world(tmp_path: Path) -> None:
    """The same protocol with the pybullet Panda: tasks where the arm does not fit are dropped, the rest run solid."""
    sc = hard_scene()
    above = next(g for g in sc.edge_goals() if g.object == "cheezit" and g.type == "above")
    far = Scene(sc.seed, sc.objects, [(0.25, 0.1), *sc.starts], sc.config)  # 12 cm below the box: the arm fits
    tasks = [
        runs.CorrectionTask(0, far, 0, (0.25, 0.1), (above.x, above.y), "above", "cheezit", False, 200),
        *[dataclasses.replace(t, index=t.index + 1, scene=far) for t in hard_tasks()],  # starts pressed to the box
    ]
    data = write_dataset(tmp_path / "d", tasks)
    res = run_mode(data, "single-correction", model="oracle", world_kind="franka")
    assert res["world"] == "franka" and res["episodes"] == 1 and res["tasks_dropped_arm_does_not_fit"] == 3
    assert set(res["table1"]) >= {"planner", "planner_rerun", "single_correction"}
    assert res["entered_object_rate"] == 0.0 and 0.0 <= res["contact_rate"] <= 1.0
    row = res["rows"][0]
    assert row["entered_object"] is False and row["goal"][1] > above.y + 0.05  # moved out to where the hand fits
    json.dumps(res)


@pytest.mark.franka
def test_franka_variants_drop_tasks_that_clutter_or_a_turned_object_covers() -> None:
    from langcost.config import FrankaConfig
    from langcost.franka.assets import CLUTTER_ITEMS, clutter_positions, object_poses

    tasks = hard_tasks()
    same, skipped = generalisation.franka_variant_tasks(tasks, FrankaConfig())
    assert skipped == 0 and [t.start for t in same] == [t.start for t in tasks]  # nothing added, nothing dropped
    for fcfg in (FrankaConfig(unseen_poses=True), FrankaConfig(clutter=True, clutter_count=8)):
        kept, skipped = generalisation.franka_variant_tasks(tasks, fcfg)
        assert len(kept) + skipped == len(tasks) and [t.index for t in kept] == list(range(len(kept)))
        for t in kept:
            poses = object_poses(t.scene, fcfg)
            for pt in (t.start, t.goal):
                assert not any(
                    p.contains(pt) for p, o in zip(poses, t.scene.objects, strict=True) if p.yaw_deg != o.yaw_deg
                )
                assert all(
                    math.dist(pt, (x, y)) >= CLUTTER_ITEMS[i].radius_m
                    for i, x, y in clutter_positions(t.scene, fcfg, poses)
                )
    # the box's long sides are 4.5 mm from these starts: any turn of the box covers them
    kept, skipped = generalisation.franka_variant_tasks(tasks, FrankaConfig(unseen_poses=True))
    assert skipped == len(tasks)


@pytest.mark.franka
def test_a_goal_a_turned_object_covers_moves_to_the_same_side() -> None:
    from langcost.config import FrankaConfig
    from langcost.franka.assets import object_poses

    sc = hard_scene()
    fcfg = FrankaConfig(unseen_poses=True)
    box = object_poses(sc, fcfg)[0]
    for g in (g for g in sc.edge_goals() if g.object == "cheezit"):
        new = generalisation.turned_goal((g.x, g.y), fcfg, sc, clearance_m=0.005)
        assert new is not None
        assert not box.contains(np.array(new))
        # moved outward along the line from the box's centre: the same side of the box
        out_old = np.array([g.x - box.x, g.y - box.y])
        out_new = np.array([new[0] - box.x, new[1] - box.y])
        assert np.dot(out_old, out_new) > 0 and np.linalg.norm(out_new) >= np.linalg.norm(out_old) - 1e-9
    assert generalisation.turned_goal((0.45, 0.45), fcfg, sc, 0.005) == (0.45, 0.45)  # nothing near: unchanged


@pytest.mark.slow
@pytest.mark.franka
def test_report_quick(tmp_path: Path, tiny_dataset: Path) -> None:
    from langcost.evaluation.report import main

    out = tmp_path / "rep"
    assert main(["--quick", "--out", str(out), "--data", str(tiny_dataset), "--split", "all", "--threads", "1"]) == 0
    text = (out / "REPORT.md").read_text()
    for needle in ("Table I", "Table III", "Table IV", "Fig. 7", "Single-correction", "paper", "Reproduce with"):
        assert needle in text
    assert (out / "success_vs_radius.png").stat().st_size > 0
    assert (out / "table1-hard.json").exists() and (out / "composition.json").exists()
    assert (out / "composed_episodes.png").stat().st_size > 0 and "composed_episodes.png" in text
    assert "former rules" in text and (out / "composition-former-rules.json").exists()
    assert "held-out phrasings" in text and "New language, goal-as-language" in text
    held = json.loads((out / "goal-as-language-heldout.json").read_text())
    assert held["phrasings"] == "heldout" and held["episodes"] >= 1
    assert "Grounding: which envs a correction applies in" in text
    for name in ("training", "heldout"):
        g = json.loads((out / f"grounding-{name}.json").read_text())
        assert g["episodes"] >= 1 and g["mode"] == "grounding"
    assert "The Franka world" in text and "Hard (Franka)" in text
    assert json.loads((out / "franka-table1-hard.json").read_text())["world"] == "franka"
    gal = json.loads((out / "franka-goal-as-language.json").read_text())
    assert gal["world"] == "franka" and gal["episodes"] >= 1
    assert set(json.loads((out / "franka-generalisation.json").read_text())["table4"]) >= {"clutter", "unseen_poses"}


def test_success_counts_a_step_that_crosses_the_goal_between_two_positions() -> None:
    """The runner stops an episode whose last step passed through the goal; the table must count it too."""
    task = hard_tasks()[0]
    gx, gy = task.goal
    r = WorldConfig().success_radius_m
    traj = np.array(
        [[gx - 0.05, gy], [gx - 0.008, gy], [gx + 0.008, gy]]
    )  # both positions 8 mm off, the step through it
    spec = EpisodeSpec(task.scene, task.start, task.goal, task.goal)
    res = EpisodeResult(spec, True, 2, traj, 0.0, {}, 0.008)
    user = Corrector(task.scene, task.goal, load_phrasings(), np.random.default_rng(0), base_steps=200)
    ep = runs.CorrectedEpisode(task, res, user)
    assert ep.first_reach(r) == 2
    assert ep.success_with(0, r) and ep.success_with(1, r)
    beside = EpisodeResult(spec, False, 2, traj + [0.0, 0.008], 0.0, {}, 0.008)  # the same step 8 mm to the side
    assert runs.CorrectedEpisode(task, beside, user).first_reach(r) is None
