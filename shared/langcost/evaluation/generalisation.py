"""Generalisation (the paper's Table IV): one correction on the hard episodes under new conditions.

In the 2-D world: (a) templates never used in training, (b) object expressions never used in
training, (c) scenes with a third object added in the background (off the start, the goal and the
shortest path; one of the four objects), (d) corrections naming an object no model trained on (a mug or
a banana added to the scene, named by a new word: it must be grounded or refused, never taken for another
object; run as goal-as-language, the correction the only goal). Unseen poses
are not run there: the Scene type holds yaws that are multiples of 90 degrees only (see
``UNSEEN_POSES_NOTE``). In the Franka world: real clutter from pybullet_data and unseen object poses.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from langcost.config import FrankaConfig
from langcost.evaluation.correction_runs import (
    CorrectionTask,
    RunSettings,
    load_planner_tasks,
    model_info,
    rate,
    run_corrections,
    subset,
)
from langcost.evaluation.language_eval import LanguageTask, predict_tasks, sample_tasks
from langcost.evaluation.speakers import ModelSpeaker, OracleSpeaker
from langcost.geometry import footprint_distance
from langcost.instructions import OBJECT_RELATIVE_TYPES
from langcost.language.templates import Phrasings, load_phrasings
from langcost.rollout.corrector import CorrectorConfig
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.rollout.routes import Grid, astar, path_to_world
from langcost.world.objects import NOVEL_OBJECT_KEYS, OBJECT_KEYS, ORIENTATIONS_DEG
from langcost.world.scene import PlacedObject, Scene
from langcost.worlds import fitted_tasks

UNSEEN_POSES_NOTE = (
    "not run in the 2-D world: PlacedObject.yaw_deg is an int whose half_extents, contains() and the renderer "
    "(_draw_object's accent lookup, axis-aligned rectangles) assume multiples of 90 degrees; unseen poses need a "
    "rotated footprint in contains()/in_collision, rotated polygons in render_frame and collision_mask, edge goals "
    "along the rotated edge normals, and oriented boxes in World2D (the Franka world has FrankaConfig.unseen_poses)"
)


def mixed_phrasings(templates: Phrasings, objects: Phrasings, name: str) -> Phrasings:
    """One file's templates with another's object expressions."""
    return Phrasings(templates=templates.templates, objects=objects.objects, name=name)


# what a person might call the novel objects (the words no training phrasing holds)
NOVEL_EXPRESSIONS: dict[str, list[str]] = {
    "mug": ["the mug", "the coffee mug", "the red mug"],
    "banana": ["the banana", "the yellow banana", "the ripe banana"],
}
# a robot that ends within this of another object's footprint was taken there: the correction was misapplied
OTHER_OBJECT_M = 0.03


def add_background_object(
    scene: Scene,
    keep_clear: list[np.ndarray],
    rng: np.random.Generator,
    clear_m: float = 0.03,
    tries: int = 400,
    keys: tuple[str, ...] = OBJECT_KEYS,
) -> Scene | None:
    """The scene with one more object of ``keys`` (one it lacks) placed off ``keep_clear`` points by ``clear_m``."""
    spare = [k for k in keys if k not in {o.key for o in scene.objects}]
    if not spare:
        return None
    pts = np.concatenate([np.atleast_2d(p) for p in keep_clear])
    size = scene.config.size_m
    for _ in range(tries):
        probe = PlacedObject(str(rng.choice(spare)), 0.0, 0.0, int(rng.choice(ORIENTATIONS_DEG)))
        hx, hy = probe.half_extents
        cand = PlacedObject(
            probe.key, float(rng.uniform(hx, size - hx)), float(rng.uniform(hy, size - hy)), probe.yaw_deg
        )
        grown = Scene(scene.seed, [cand], [], scene.config)
        if any(cand.overlaps(o, gap_m=0.01) for o in scene.objects):
            continue
        if min(footprint_distance(grown, pts).values()) < clear_m:
            continue
        return Scene(scene.seed, [*scene.objects, cand], list(scene.starts), scene.config)
    return None


def cluttered_tasks(
    tasks: list[CorrectionTask], seed: int, cfg: CorrectorConfig | None = None
) -> tuple[list[CorrectionTask], int]:
    """The tasks in scenes with a background object added (off start, goal and the A* path); skipped count."""
    cfg = cfg or CorrectorConfig()
    rng = np.random.default_rng(seed + 23)
    out, skipped = [], 0
    for t in tasks:
        grid = Grid.of(t.scene, cfg.grid_px)
        cells = astar(grid, grid.cell(t.start), grid.cell(t.goal))
        path = path_to_world(grid, cells) if cells else np.array([t.start, t.goal])
        sc = add_background_object(t.scene, [np.array(t.start), np.array(t.goal), path], rng)
        if sc is None:
            skipped += 1
            continue
        out.append(dataclasses.replace(t, scene=sc, index=len(out)))
    return out, skipped


def unseen_object_tasks(tasks: list[CorrectionTask], seed: int) -> tuple[list[LanguageTask], int]:
    """Each task's scene with a mug or a banana added off its start, and a goal beside that object.

    The goal is one the scene defines for the new object from the task's start (an edge, ``behind`` or
    ``in_front_of``), drawn from ``seed``; a task whose scene has no room, or no such goal, is skipped.
    """
    rng = np.random.default_rng(seed + 41)
    out: list[LanguageTask] = []
    for k, t in enumerate(tasks):
        novel = NOVEL_OBJECT_KEYS[k % len(NOVEL_OBJECT_KEYS)]
        sc = add_background_object(t.scene, [np.array(t.start)], rng, clear_m=0.05, keys=(novel,))
        goals = [] if sc is None else [g for g in sc.goals_for_start(t.start) if g.object == novel]
        goals = [g for g in goals if g.type in OBJECT_RELATIVE_TYPES]
        if sc is None or not goals:
            continue
        g = goals[int(rng.integers(len(goals)))]
        out.append(LanguageTask(sc, t.start, g.type, novel, (g.x, g.y), None))
    return out, len(tasks) - len(out)


def evaluate_unseen_objects(speaker: ModelSpeaker, tasks: list[CorrectionTask], run: RunSettings) -> dict:
    """Corrections naming a mug or a banana in scenes that hold one: grounded and reached, refused, or misapplied.

    Each is the only goal the planner gets (goal-as-language), worded with the training templates and
    :data:`NOVEL_EXPRESSIONS`. ``other_object`` counts applied corrections that took the robot to within
    :data:`OTHER_OBJECT_M` of another object's footprint and not to the named one's goal.
    """
    t0 = time.time()
    wcfg = run.world
    ltasks, skipped = unseen_object_tasks(tasks, run.seed)
    phr = Phrasings(load_phrasings("default").templates, NOVEL_EXPRESSIONS, "unseen-objects")
    ltasks = sample_tasks(ltasks, 0, phr, np.random.default_rng([run.seed, 41]))
    speaker.use_world(run.world_kind)
    preds, refused = predict_tasks(speaker.predictor, ltasks, speaker.camera, wcfg, run.progress)
    specs = [
        EpisodeSpec(t.scene, t.start, t.goal, None, [p.language_cost(f"novel-{i}", t.text, wcfg.image_px)], {"i": i})
        for i, (t, p) in enumerate(zip(ltasks, preds, strict=True))
        if p is not None
    ]
    results = {r.spec.meta["i"]: r for r in run_episodes(specs, wcfg, run.planner, world_kind=run.world_kind)}
    reached = other = 0
    reasons: dict[str, int] = {}
    for i, t in enumerate(ltasks):
        if refused[i] is not None:
            reasons[refused[i]] = reasons.get(refused[i], 0) + 1  # type: ignore[index]
            continue
        r = results[i]
        if r.success:
            reached += 1
            continue
        gaps = footprint_distance(t.scene, r.trajectory[-1:])
        if min((d, k) for k, d in gaps.items())[1] != t.object and min(gaps.values()) < OTHER_OBJECT_M:
            other += 1
    n = len(ltasks)
    return {
        "what": f"a mug or a banana added, named by a new word ({skipped} episodes skipped: no room or no goal)",
        "phrasings": phr.name,
        "protocol": "goal-as-language: the correction is the only goal",
        "episodes": n,
        "successes": reached,
        "success_rate": reached / n if n else None,
        "refused": sum(reasons.values()),
        "refused_rate": sum(reasons.values()) / n if n else None,
        "refusal_reasons": reasons,
        "other_object": other,
        "other_object_rate": other / n if n else None,
        "seconds": time.time() - t0,
    }


def _ring(radius_m: float, n: int = 16) -> np.ndarray:
    """(n, 2) offsets on a circle: a point and its ring probe "within radius of" against a footprint test."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


def _clear_of(points: list[tuple[float, float]], fcfg: FrankaConfig, scene: Scene, margin_m: float) -> bool:
    """No point within ``margin_m`` of what the Franka scene adds: a turned object's footprint or a clutter item's disc.

    Objects standing as in the 2-D scene are not checked: the task was valid there.
    """
    from langcost.franka.assets import CLUTTER_ITEMS, clutter_positions, object_poses

    poses = object_poses(scene, fcfg)
    turned = [pose for pose, obj in zip(poses, scene.objects, strict=True) if pose.yaw_deg != obj.yaw_deg]
    ring = _ring(margin_m)
    for pt in points:
        probe = np.vstack([pt, np.asarray(pt) + ring])
        if any(pose.contains(probe).any() for pose in turned):
            return False
        if any(
            math.dist(pt, (x, y)) < CLUTTER_ITEMS[i].radius_m + margin_m
            for i, x, y in clutter_positions(scene, fcfg, poses)
        ):
            return False
    return True


def turned_goal(
    goal: tuple[float, float], fcfg: FrankaConfig, scene: Scene, clearance_m: float
) -> tuple[float, float] | None:
    """The task goal kept beside its object when an unseen pose turns that object over it.

    An edge goal sits 4.9 mm off its object; turned, the object may cover it. The goal then moves away from
    the object's centre, along the line through the old goal, until it is ``clearance_m`` clear of the turned
    footprint: the same side of the same object. None if that leaves the workspace or hits another object.
    """
    from langcost.franka.assets import object_poses

    poses = object_poses(scene, fcfg)
    ring = _ring(clearance_m)

    def covered(pt: np.ndarray) -> list:
        probe = np.vstack([pt, pt + ring])
        return [pose for pose in poses if pose.contains(probe).any()]

    g = np.asarray(goal, np.float64)
    hit = covered(g)
    if not hit:
        return goal
    centre = np.array([hit[0].x, hit[0].y])
    d = (g - centre) / max(float(np.linalg.norm(g - centre)), 1e-9)
    size = scene.config.size_m
    for step in np.arange(1, 121) * 1e-3:
        pt = g + step * d
        if not (0 <= pt[0] <= size and 0 <= pt[1] <= size):
            return None
        if not covered(pt):
            return (float(pt[0]), float(pt[1]))
    return None


def franka_variant_tasks(
    tasks: list[CorrectionTask], fcfg: FrankaConfig, margin_m: float = 0.01
) -> tuple[list[CorrectionTask], int]:
    """The tasks as the Franka scene places clutter and turned objects, with the skipped count.

    Clutter goes into free space away from the objects only, and an unseen pose turns an object about its
    centre, so either may cover a start or a goal that was free in the 2-D scene. A covered start, or a goal
    under clutter, makes the task unsolvable and it is left out; a goal a turned object covers moves to the
    same side of the turned object (:func:`turned_goal`).
    """
    out: list[CorrectionTask] = []
    for t in tasks:
        if not _clear_of([t.start], fcfg, t.scene, margin_m):
            continue
        goal = turned_goal(t.goal, fcfg, t.scene, clearance_m=0.005) if fcfg.unseen_poses else t.goal
        if goal is None or not _clear_of([goal], fcfg, t.scene, 0.004):
            continue
        out.append(dataclasses.replace(t, goal=goal, index=len(out)))
    return out, len(tasks) - len(out)


def evaluate_generalisation(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    split: str = "test",
    run: RunSettings | None = None,
) -> dict:
    """Table IV's rows, each the single-correction protocol on the split's hard episodes.

    In 2-D: training language, new templates, new object expressions and a fourth-object background. In the
    Franka world the same language rows, and clutter from pybullet_data (mug, blocks, tray, ...) and unseen
    object poses (yaws off the four of training), which the Franka scene builder draws from the scene seed.
    """
    t0 = time.time()
    run = run or RunSettings()
    wcfg, corrector = run.world, run.corrector
    default, unseen = load_phrasings("default"), load_phrasings("unseen")
    tasks, counts = load_planner_tasks(data_dir, split, "hard")
    tasks = subset(tasks, run.max_episodes, run.seed)
    tasks, dropped_for_arm = fitted_tasks(run.world_kind, tasks, world=wcfg)  # where the Panda's whole arm fits
    for i, t in enumerate(tasks):
        t.index = i
    variants = {
        "reference": (tasks, default, "training templates and expressions"),
        "new_language": (
            tasks,
            mixed_phrasings(unseen, default, "unseen-templates"),
            "templates never used in training",
        ),
        "unseen_references": (
            tasks,
            mixed_phrasings(default, unseen, "unseen-expressions"),
            "object expressions never used in training",
        ),
    }
    franka_of: dict[str, FrankaConfig | None] = {name: None for name in variants}
    if run.world_kind == "2d":
        clutter, skipped = cluttered_tasks(tasks, run.seed, corrector)
        variants["clutter"] = (
            clutter,
            default,
            f"a third object in the background ({skipped} episodes skipped: no room)",
        )
    else:
        for name, fcfg, what in (
            ("clutter", FrankaConfig(clutter=True), "pybullet_data clutter (mug, blocks, tray, ...) on the table"),
            ("unseen_poses", FrankaConfig(unseen_poses=True), "object yaws off the four training ones"),
        ):
            ts, skipped = franka_variant_tasks(tasks, fcfg)
            ts, unfit = fitted_tasks(run.world_kind, ts, fcfg, wcfg)  # the arm fits the turned objects, the clutter
            ts = [dataclasses.replace(t, index=i) for i, t in enumerate(ts)]
            variants[name] = (
                ts,
                default,
                f"{what} ({skipped} episodes skipped: start or goal covered; {unfit}: the arm does not fit)",
            )
            franka_of[name] = fcfg
    out: dict[str, dict] = {}
    for name, (ts, phr, what) in variants.items():
        t1 = time.time()
        speaker.use_world(run.world_kind, franka_of.get(name))
        eps = run_corrections(
            ts,
            speaker,
            phr,
            1,
            run.seed,
            wcfg,
            run.planner,
            corrector=corrector,
            progress=run.progress,
            desc=f"gen: {name}",
            world_kind=run.world_kind,
            franka=franka_of.get(name),
        )
        ok = [e.success_with(1, wcfg.success_radius_m) for e in eps]
        out[name] = {
            "what": what,
            "phrasings": phr.name,
            "episodes": len(ok),
            "successes": int(sum(ok)),
            "success_rate": rate(ok),
            "entered_object_rate": rate([e.result.entered_object for e in eps]),
            "contact_rate": rate([e.result.contact_steps > 0 for e in eps]),
            "seconds": time.time() - t1,
        }
    if isinstance(speaker, ModelSpeaker):
        out["unseen_objects"] = evaluate_unseen_objects(speaker, tasks, run)
    else:
        out["unseen_objects"] = {
            "what": "not run with oracle maps: ground truth needs no word for an object",
            "episodes": 0,
            "successes": None,
            "success_rate": None,
        }
    if run.world_kind == "2d":
        out["unseen_poses"] = {
            "what": "object yaws off the four training ones",
            "episodes": 0,
            "successes": None,
            "success_rate": None,
            "note": UNSEEN_POSES_NOTE,
        }
    return {
        "mode": "generalisation",
        "world": run.world_kind,
        "split": split,
        "seed": run.seed,
        "data": str(data_dir),
        **model_info(speaker),
        "protocol": "single-correction on the split's hard episodes",
        "split_counts": counts,
        "tasks_dropped_arm_does_not_fit": dropped_for_arm,
        "episodes": sum(v["episodes"] for v in out.values()),
        "success_rate": out["reference"]["success_rate"] or 0.0,
        "table4": out,
        "seconds": time.time() - t0,
    }
